"""A model's measured single-pair error (its calibration), stored in the checkpoint's ``extra``.

The localizer's covariance = spread of the fused candidates + this error + a floor
(``localizer/fusion.py``). It is measured by ``relformer_ros.evaluation.calibrate`` on scenes the
model was not trained on: the per-axis 1σ matching the mean squared error (isotropic:
E|e|² = 3σ²), for position and for rotation (small angles). The RMS keeps the long tail in the
number, so the covariance errs on the side of caution.

A symmetric calibration may also hold a ``TranslationShrink``: how far to trust the predicted
translation against the retrieval prior (the query is near its anchor), by how much the two pair
orders disagree. It is fitted on held-out pairs too (``calibrate``'s ``shrink_on``) and applied
before the error is measured, so the 1σ is that of the shrunk predictions.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from relformer_ros.model.checkpoint import CheckpointError

CALIBRATION_KEY = "calibration"


@dataclasses.dataclass(frozen=True)
class TranslationShrink:
    """t ← factor · t with factor = scale / (1 + (d / disagreement_m)²).

    d = |t_forward − t_backward| (m): how far the two pair orders' translations disagree
    (``model.symmetric``). A pair the two orders agree on keeps ``scale`` of its translation; one
    they disagree on by ``disagreement_m`` half of that, and less beyond: an unsure translation
    falls back towards the anchor's own position. ``disagreement_m`` None: ``scale`` for every
    pair. pairs / root: what it was fitted on (``relformer_ros.evaluation.calibrate``).
    """

    scale: float
    disagreement_m: float | None
    pairs: int = 0
    root: str = ""

    def __post_init__(self) -> None:
        if not (isinstance(self.scale, float | int) and math.isfinite(self.scale)):
            raise ValueError(
                f"translation_shrink.scale must be a finite number, got {self.scale!r}"
            )
        if not 0.0 <= self.scale <= 2.0:
            raise ValueError(f"translation_shrink.scale must be in [0, 2], got {self.scale}")
        d0 = self.disagreement_m
        if d0 is not None and not (isinstance(d0, float | int) and math.isfinite(d0) and d0 > 0):
            raise ValueError(
                f"translation_shrink.disagreement_m must be a positive number or null, got {d0!r}"
            )

    def factor(self, disagreement_m: np.ndarray | float) -> np.ndarray | float:
        """The factor for pairs whose orders disagree by ``disagreement_m`` (any array shape)."""
        if self.disagreement_m is None:
            return self.scale + 0.0 * disagreement_m
        return self.scale / (1.0 + (disagreement_m / self.disagreement_m) ** 2)


@dataclasses.dataclass(frozen=True)
class Calibration:
    """Per-axis 1σ of one relative-pose prediction, and what it was measured on.

    symmetric: measured on symmetric predictions (both pair orders averaged) or the forward pass.
    translation_shrink: applied to the symmetric predictions before their error was measured
        (and by the localizer), or None.
    """

    position_sigma_m: float
    rotation_sigma_deg: float
    pairs: int
    scenes: tuple[str, ...]
    root: str
    references: str
    median_position_m: float
    median_rotation_deg: float
    symmetric: bool = False
    translation_shrink: TranslationShrink | None = None

    def __post_init__(self) -> None:
        if self.translation_shrink is not None and not self.symmetric:
            raise ValueError("a translation shrink needs a symmetric calibration (both orders)")

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "scenes": list(self.scenes)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Calibration:
        fields = {f.name for f in dataclasses.fields(cls)}
        # calibrations written before symmetric inference existed measured the forward pass;
        # those written before the translation shrink existed have none
        data = {"symmetric": False, "translation_shrink": None, **data}
        if set(data) != fields:
            raise ValueError(f"calibration fields {sorted(data)} != {sorted(fields)}")
        shrink = data["translation_shrink"]
        if shrink is not None:
            names = {f.name for f in dataclasses.fields(TranslationShrink)}
            if (
                not isinstance(shrink, Mapping)
                or not {"scale", "disagreement_m"} <= set(shrink) <= names
            ):
                raise ValueError(
                    f"translation_shrink must hold scale and disagreement_m (and optionally "
                    f"pairs, root), got {shrink!r}"
                )
            shrink = TranslationShrink(**shrink)
        cal = cls(**{**data, "scenes": tuple(data["scenes"]), "translation_shrink": shrink})
        for name in ("position_sigma_m", "rotation_sigma_deg"):
            value = getattr(cal, name)
            if not (isinstance(value, float | int) and math.isfinite(value) and value > 0):
                raise ValueError(f"calibration {name} must be a positive number, got {value!r}")
        return cal


def sigma_from_errors(errors: np.ndarray) -> float:
    """Per-axis 1σ of isotropic 3-D errors with magnitudes ``errors``: sqrt(mean(e²) / 3)."""
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        raise ValueError("no errors to calibrate from")
    return float(np.sqrt(np.mean(e**2) / 3.0))


def read_calibration(extra: Mapping[str, Any]) -> Calibration | None:
    """The calibration stored in a checkpoint's ``extra`` (None when there is none)."""
    data = extra.get(CALIBRATION_KEY)
    if data is None:
        return None
    try:
        return Calibration.from_dict(data)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"the checkpoint's calibration is invalid: {e}") from e
