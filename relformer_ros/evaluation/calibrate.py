"""Measure a model's single-pair error on held-out scenes and store it in its checkpoint.

``calibrate`` runs the model on evaluation pairs (``EvalConfig``: scenes it was not trained on)
and summarises the errors as a ``Calibration`` (relformer_ros/model/calibration.py);
``write_calibration`` stores it in the checkpoint's ``extra`` (the weights and their fingerprint
do not change), where the localizer picks it up for its covariance. Given ``shrink_on`` pairs it
first fits the model's ``TranslationShrink`` on them (``fit_translation_shrink``), and the
error is that of the shrunk predictions.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import pathlib
from collections.abc import Sequence

import numpy as np

from relformer_ros.evaluation.evaluate import EvalConfig, ScenePairs, build_pairs, scene_bank
from relformer_ros.geometry.errors import pose_errors
from relformer_ros.geometry.poses import apply_relative_pose, relative_pose
from relformer_ros.model.calibration import (
    CALIBRATION_KEY,
    Calibration,
    TranslationShrink,
    sigma_from_errors,
)
from relformer_ros.model.checkpoint import update_extra
from relformer_ros.model.relformer import Relformer
from relformer_ros.training.feature_bank import predict_on_bank

logger = logging.getLogger(__name__)

# the grid ``fit_translation_shrink`` searches (None: the same factor for every pair)
SHRINK_SCALES = tuple(round(0.05 * i, 2) for i in range(31))  # 0 .. 1.5
SHRINK_DISAGREEMENTS_M = (None, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5)
MIN_SHRINK_PAIRS = 50


def fit_translation_shrink(
    t: np.ndarray,
    disagreement: np.ndarray,
    t_true: np.ndarray,
    min_pairs: int = MIN_SHRINK_PAIRS,
) -> TranslationShrink:
    """The grid's shrink with the lowest median error |factor · t − t_true| over the pairs.

    t (P, 3): symmetric translations as predicted; disagreement (P,): their pair orders'
    |t_forward − t_backward|; t_true (P, 3): the true translations in the same frame. Ties keep
    the earlier grid point; scale 1 without a disagreement term (no shrink) is on the grid.
    Fewer than ``min_pairs`` pairs are refused (a median of a handful is no fit).
    """
    t, t_true = np.asarray(t, dtype=np.float64), np.asarray(t_true, dtype=np.float64)
    d = np.asarray(disagreement, dtype=np.float64)
    check_shrink_pairs(len(t), min_pairs)
    best, best_err = TranslationShrink(1.0, None), np.inf
    for d0 in SHRINK_DISAGREEMENTS_M:
        for scale in SHRINK_SCALES:
            cand = TranslationShrink(scale, d0)
            err = float(np.median(np.linalg.norm(cand.factor(d)[:, None] * t - t_true, axis=1)))
            if err < best_err - 1e-12:
                best, best_err = cand, err
    return best


def check_shrink_pairs(pairs: int, min_pairs: int = MIN_SHRINK_PAIRS) -> None:
    """ValueError when ``pairs`` are too few for ``fit_translation_shrink``."""
    if pairs < min_pairs:
        raise ValueError(
            f"{pairs} pairs are too few to fit a translation shrink (at least {min_pairs})"
        )


@dataclasses.dataclass(frozen=True)
class _Pooled:
    """Unshrunk predictions of pooled evaluation pairs and their ground truth."""

    t: np.ndarray
    R: np.ndarray
    disagreement: np.ndarray | None
    world_from_ref: np.ndarray
    world_from_query: np.ndarray
    scenes: tuple[str, ...]
    roots: str
    references: str


def _predict(
    model: Relformer, cfg: EvalConfig, scene_pairs: list[ScenePairs], symmetric: bool
) -> _Pooled:
    """Unshrunk predictions on one config's pairs (``build_pairs``, as ``relformer-eval``
    makes them)."""
    outputs = ("t", "R", "disagreement") if symmetric else ("t", "R")
    parts = []
    for sp in scene_pairs:
        bank, qi, ri = scene_bank(model, sp, cfg.device)
        pred = predict_on_bank(
            model, bank, qi, ri, cfg.device, symmetric=symmetric, outputs=outputs
        )
        parts.append(
            _Pooled(
                *pred[:2],
                pred[2] if symmetric else None,
                np.stack([f.world_from_cam for f in sp.references]),
                np.stack([f.world_from_cam for f in sp.queries]),
                (sp.scene,),
                str(cfg.data.root),
                cfg.references,
            )
        )
    if not parts:
        raise ValueError(f"{cfg.data.root}: no pairs to calibrate on")
    return _pool(parts)


def _pool(parts: Sequence[_Pooled]) -> _Pooled:
    def cat(name: str) -> np.ndarray | None:
        arrays = [getattr(p, name) for p in parts]
        return None if arrays[0] is None else np.concatenate(arrays)

    return _Pooled(
        *(cat(n) for n in ("t", "R", "disagreement", "world_from_ref", "world_from_query")),
        tuple(s for p in parts for s in p.scenes),
        ", ".join(dict.fromkeys(p.roots for p in parts)),
        ", ".join(dict.fromkeys(p.references for p in parts)),
    )


def calibrate(
    model: Relformer,
    cfg: EvalConfig | Sequence[EvalConfig],
    symmetric: bool = True,
    shrink_on: Sequence[EvalConfig] = (),
    min_shrink_pairs: int = MIN_SHRINK_PAIRS,
) -> Calibration:
    """The model's error on the evaluation pairs of ``cfg`` (held-out scenes; ``models``
    unused); several configs pool their pairs.

    symmetric: measure the symmetric predictions (both pair orders averaged), as the localizer
        makes them by default (``LocalizerConfig.symmetric``); False: the forward pass alone.
    shrink_on: evaluation configs (held-out scenes too; may include ``cfg``) whose pooled pairs
        a ``TranslationShrink`` is fitted on (symmetric only; ``min_shrink_pairs``: see
        ``fit_translation_shrink``); the error is then that of the shrunk predictions.
    """
    cfgs = [cfg] if isinstance(cfg, EvalConfig) else list(cfg)
    if shrink_on and not symmetric:
        raise ValueError("a translation shrink is fitted on symmetric predictions only")
    frame = model.cfg.translation_frame
    built: list[tuple[EvalConfig, list[ScenePairs]]] = []  # configs in both lists: once
    done: list[tuple[EvalConfig, _Pooled]] = []

    def pairs(c: EvalConfig) -> list[ScenePairs]:
        for seen, scene_pairs in built:
            if seen == c:
                return scene_pairs
        built.append((c, build_pairs(c)))
        return built[-1][1]

    def predict(c: EvalConfig) -> _Pooled:
        for seen, pred in done:
            if seen == c:
                return pred
        done.append((c, _predict(model, c, pairs(c), symmetric)))
        return done[-1][1]

    shrink = None
    if shrink_on:  # counted before any prediction: too few pairs fail at once
        check_shrink_pairs(
            sum(len(sp.queries) for c in shrink_on for sp in pairs(c)), min_shrink_pairs
        )
        fit = _pool([predict(c) for c in shrink_on])
        _, t_true = relative_pose(fit.world_from_ref, fit.world_from_query, frame=frame)
        best = fit_translation_shrink(fit.t, fit.disagreement, t_true, min_shrink_pairs)
        shrink = dataclasses.replace(best, pairs=len(fit.t), root=fit.roots)
    p = _pool([predict(c) for c in cfgs])
    t = p.t if shrink is None else p.t * shrink.factor(p.disagreement)[:, None]
    est = np.asarray(apply_relative_pose(p.world_from_ref, p.R, t, frame=frame))
    pos, rot = pose_errors(est, p.world_from_query)
    rot_sigma = np.degrees(sigma_from_errors(np.radians(rot)))
    cal = Calibration(
        position_sigma_m=sigma_from_errors(pos),
        rotation_sigma_deg=float(rot_sigma),
        pairs=len(pos),
        scenes=p.scenes,
        root=p.roots,
        references=p.references,
        median_position_m=float(np.median(pos)),
        median_rotation_deg=float(np.median(rot)),
        symmetric=symmetric,
        translation_shrink=shrink,
    )
    logger.info(
        "%s calibration on %d pairs of %d scenes: 1σ %.3f m / %.2f° per axis "
        "(medians %.3f m / %.2f°)%s",
        "symmetric" if symmetric else "forward",
        cal.pairs,
        len(p.scenes),
        cal.position_sigma_m,
        cal.rotation_sigma_deg,
        cal.median_position_m,
        cal.median_rotation_deg,
        f", with {shrink}" if shrink else "",
    )
    return cal


def write_calibration(
    checkpoint: str | os.PathLike, calibration: Calibration, output: str | os.PathLike | None = None
) -> pathlib.Path:
    """Store ``calibration`` in the checkpoint's ``extra`` (atomically; in place unless
    ``output``); config, weights and fingerprint stay as stored (``update_extra``)."""
    path = pathlib.Path(output or checkpoint)
    # what the localizer will read back must be valid (e.g. no NaN or zero sigma), or the file
    # would be written and then refused by every load
    Calibration.from_dict(calibration.to_dict())
    update_extra(checkpoint, {CALIBRATION_KEY: calibration.to_dict()}, output=path)
    return path
