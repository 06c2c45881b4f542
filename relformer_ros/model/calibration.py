"""A model's measured single-pair error (its calibration), stored in the checkpoint's ``extra``.

The localizer's covariance = spread of the fused candidates + this error + a floor
(``localizer/fusion.py``). It is measured by ``relformer_ros.evaluation.calibrate`` on scenes the
model was not trained on: the per-axis 1σ matching the mean squared error (isotropic:
E|e|² = 3σ²), for position and for rotation (small angles). The RMS keeps the long tail in the
number, so the covariance errs on the side of caution.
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
class Calibration:
    """Per-axis 1σ of one relative-pose prediction, and what it was measured on.

    symmetric: measured on symmetric predictions (both pair orders averaged) or the forward pass.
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

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "scenes": list(self.scenes)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Calibration:
        fields = {f.name for f in dataclasses.fields(cls)}
        # calibrations written before symmetric inference existed measured the forward pass
        data = {"symmetric": False, **data}
        if set(data) != fields:
            raise ValueError(f"calibration fields {sorted(data)} != {sorted(fields)}")
        cal = cls(**{**data, "scenes": tuple(data["scenes"])})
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
