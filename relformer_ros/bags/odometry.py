"""Odometry for a posed bag: ``odom -> base_link`` on /tf that drifts from the truth by a known
amount, and the static ``base_link -> camera`` extrinsic on /tf_static.

What a robot's wheel or visual odometry gives a localizer: smooth, but off the map by an error
that grows with time. Here the drift is a known rigid motion, ``odom_from_map(t)``: a yaw rate
about the map's z axis and a constant velocity, so a test or benchmark can check that a
localizer's ``map -> odom`` undoes it (``map_from_odom(t) = odom_from_map(t)⁻¹``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

TF_TOPIC, TF_STATIC_TOPIC = "/tf", "/tf_static"


def _yaw(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    R = np.eye(4)
    R[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return R


# A forward camera on a ground robot: optical z forward = base x, optical x right = base -y,
# optical y down = base -z; mounted 0.2 m ahead of and 0.5 m above the base origin.
FORWARD_CAMERA = np.array(
    [[0.0, 0.0, 1.0, 0.2], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.5], [0.0, 0.0, 0.0, 1.0]]
)


@dataclasses.dataclass(frozen=True)
class OdometryDrift:
    """The drifting odometry of a bag's camera trajectory.

    base_from_cam: the camera's extrinsic (published static); yaw_deg_per_s and
    velocity_m_per_s: the drift, from zero at the bag's first frame (``t`` seconds from it).
    """

    base_from_cam: np.ndarray = dataclasses.field(default_factory=lambda: FORWARD_CAMERA.copy())
    yaw_deg_per_s: float = 2.0
    velocity_m_per_s: tuple[float, float, float] = (0.05, -0.03, 0.0)
    odom_frame: str = "odom"
    base_frame: str = "base_link"

    def odom_from_map(self, t_s: float) -> np.ndarray:
        drift = _yaw(self.yaw_deg_per_s * t_s)
        drift[:3, 3] = np.asarray(self.velocity_m_per_s) * t_s
        return drift

    def odom_from_base(self, map_from_cam: np.ndarray, t_s: float) -> np.ndarray:
        """What the odometry reports for the base when the camera truly is at ``map_from_cam``."""
        cam_from_base = np.linalg.inv(self.base_from_cam)
        return self.odom_from_map(t_s) @ np.asarray(map_from_cam) @ cam_from_base
