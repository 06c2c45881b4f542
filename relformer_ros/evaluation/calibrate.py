"""Measure a model's single-pair error on held-out scenes and store it in its checkpoint.

``calibrate`` runs the model on evaluation pairs (``EvalConfig``: scenes it was not trained on)
and summarises the errors as a ``Calibration`` (relformer_ros/model/calibration.py);
``write_calibration`` stores it in the checkpoint's ``extra`` (the weights and their fingerprint
do not change), where the localizer picks it up for its covariance.
"""

from __future__ import annotations

import logging
import os
import pathlib

import numpy as np

from relformer_ros.evaluation.evaluate import EvalConfig, build_pairs, predict_query_poses
from relformer_ros.evaluation.metrics import pose_errors
from relformer_ros.model.calibration import CALIBRATION_KEY, Calibration, sigma_from_errors
from relformer_ros.model.checkpoint import update_extra
from relformer_ros.model.relformer import Relformer

logger = logging.getLogger(__name__)


def calibrate(model: Relformer, cfg: EvalConfig, symmetric: bool = True) -> Calibration:
    """The model's error on ``cfg``'s evaluation pairs (held-out scenes; ``cfg.models`` unused).

    symmetric: measure the symmetric predictions (both pair orders averaged), as the localizer
        makes them by default (``LocalizerConfig.symmetric``); False: the forward pass alone.
    """
    pos_all, rot_all, scenes = [], [], []
    for sp in build_pairs(cfg):
        est = predict_query_poses(model, sp, cfg.device, symmetric=symmetric)
        gt = np.stack([f.world_from_cam for f in sp.queries])
        pos, rot = pose_errors(est, gt)
        pos_all.append(pos)
        rot_all.append(rot)
        scenes.append(sp.scene)
    if not scenes:
        raise ValueError(f"{cfg.data.root}: no evaluation pairs to calibrate on")
    pos, rot = np.concatenate(pos_all), np.concatenate(rot_all)
    rot_sigma = np.degrees(sigma_from_errors(np.radians(rot)))
    cal = Calibration(
        position_sigma_m=sigma_from_errors(pos),
        rotation_sigma_deg=float(rot_sigma),
        pairs=len(pos),
        scenes=tuple(scenes),
        root=str(cfg.data.root),
        references=cfg.references,
        median_position_m=float(np.median(pos)),
        median_rotation_deg=float(np.median(rot)),
        symmetric=symmetric,
    )
    logger.info(
        "%s calibration on %d pairs of %d scenes: 1σ %.3f m / %.2f° per axis "
        "(medians %.3f m / %.2f°)",
        "symmetric" if symmetric else "forward",
        cal.pairs,
        len(scenes),
        cal.position_sigma_m,
        cal.rotation_sigma_deg,
        cal.median_position_m,
        cal.median_rotation_deg,
    )
    return cal


def write_calibration(
    checkpoint: str | os.PathLike, calibration: Calibration, output: str | os.PathLike | None = None
) -> pathlib.Path:
    """Store ``calibration`` in the checkpoint's ``extra`` (atomically; in place unless
    ``output``); config, weights and fingerprint stay as stored (``update_extra``)."""
    path = pathlib.Path(output or checkpoint)
    update_extra(checkpoint, {CALIBRATION_KEY: calibration.to_dict()}, output=path)
    return path
