"""Settings of the geometric stage of the hybrid localizer (one frozen dataclass)."""

from __future__ import annotations

import dataclasses
from typing import Literal

from relformer_ros.config import ConfigError

Mode = Literal["hybrid", "geometric", "relformer"]
Backend = Literal["orb", "sift"]
Conflict = Literal["refuse", "inflate"]

KEYPOINT_SIGMA_PX = {"orb": 0.8, "sift": 0.25}
"""1σ of a keypoint's position per backend, pixels (measured on the renderer's images)."""


@dataclasses.dataclass(frozen=True)
class GeometryConfig:
    """The geometric stage: features, the anchor map, the pose solvers and their verification.

    mode: ``hybrid`` (a verified geometric pose, else Relformer's fused pose), ``geometric``
        (geometric poses only; a frame that does not verify is not localized) or ``relformer``
        (the geometric stage off).
    features: local feature backend, ``orb`` (fast) or ``sift`` (slower, more accurate).
    max_keypoints: keypoints kept per image (strongest first).
    working_size: long side in pixels the image is shrunk to before extraction (0: native;
        never enlarged).
    ratio_test: Lowe's ratio of the best to the second-best descriptor distance.
    covisible_anchors: existing anchors an added anchor is matched and triangulated with.
    covisible_pool: the neighbours are chosen among the ``covisible_pool × covisible_anchors``
        most similar anchors, spread out for parallax (``AnchorMap.covisible``).
    covisible_max_angle_deg: largest angle between two anchors' optical axes for them to be
        matched (anchors near in position but facing elsewhere share nothing).
    max_epipolar_error_px: largest Sampson distance of an anchor–anchor match under the epipolar
        geometry of their known poses.
    max_triangulation_error_px: largest reprojection error of a triangulated point in any view.
    min_triangulation_angle_deg: smallest angle between the rays of a triangulated point.
    min_track_views: views (the anchor and its neighbours) a triangulated point must reproject
        well in; 2 cannot catch a wrong match that slides along its epipolar line.
    depth_range_m: (near, far) depth accepted from an anchor's depth image.
    keypoint_sigma_px: 1σ of a keypoint's position; with the triangulation angle it gives each
        map point's σ (``AnchorMap.sigmas``), which the covariance of a pose carries. 0: the
        backend's measured σ (``KEYPOINT_SIGMA_PX``: ORB's FAST corners ~0.8 px on the
        renderer's images, SIFT's ~0.25 px).
    depth_sigma_ratio: 1σ of a depth reading as a share of the depth.
    candidate_anchors: retrieved anchors the query is matched to (re-ranked by 3D matches).
    ransac_max_error_px: RANSAC inlier threshold (reprojection, working-size pixels).
    ransac_epipolar_error_px: RANSAC threshold of the generalized relative pose (Sampson).
    ransac_min_iterations / ransac_max_iterations: bounds of every RANSAC.
    min_inliers / min_inlier_ratio: the smallest verified inlier count and inlier share.
    max_rms_px: largest inlier reprojection RMS of a verified pose.
    min_inlier_spread: smallest share of the image's diagonal spanned by the inliers' box (a
        pose carried by one small cluster is not verified).
    prior_gate_sigmas: a geometric pose that disagrees with Relformer's fused pose by more than
        this many of the prior's σ is not verified (position: plus the inliers' median depth,
        which keeps the gate free of a fixed scale).
    relative_pose: where the absolute pose has too few inliers, try the generalized relative
        pose over the candidates' 2D–2D matches (off by default: on the 8 synthetic test scenes
        it verified 0 poses with ORB, and 3 with SIFT of which 2 were more than 0.5 m / 5° off,
        at ~30 ms a try; docs/results.md, "Hybrid localizer").
    relative_prior_gate_sigmas: the same gate for a relative pose, which needs a prior (its
        RANSAC has wrong solutions that fit as many matches as the right one).
    max_sigma_depth_ratio: a pose whose position σ exceeds this share of the inliers' median
        depth is not verified (ill-conditioned: a far, flat or poorly triangulated scene). The
        σ is the one the pose would state (``covariance_scale``, ``covariance_inlier_cap``, the
        floor): judged on the narrower Gauss–Newton σ, a pose 0.76 m / 8° off on 300 inliers
        passed on synth-2000.
    max_rival_share: an absolute pose is not verified when a second pose, searched among the
        matches it does not explain, fits at least this share of its inlier count (0: off): a
        repeated pattern or a symmetric scene, where two poses explain the matches about as
        well. On the 8 synthetic test scenes at 0.5 it refused SIFT's one wrong verified pose
        (0.36 m / 5.9° off on 34 inliers, a rival of 22) and one of the two of ORB with depth
        anchors, an ORB pose 0.39 m / 4.7° off, and three right poses, all of one scene's
        repeated pattern (rivals of 43 of 69, 83 of 157 and 40 of 51 inliers).
    min_pixel_sigma_px: smallest pixel σ in the covariance of a geometric pose.
    max_point_leverage: the covariance of a geometric pose leaves out the information of an
        inlier whose leverage (the share of the pose's six degrees of freedom its residual
        determines, 0–2) exceeds this, again after each removal (0: off). The other inliers
        cannot check such a point: the fit bends until it reprojects well. At 160×120 one wrong
        map point 0.5 m from the camera (the others 2.3 m) with a leverage of 1.96 made a pose
        0.15 m / 3.7° off state σ 2 cm / 0.5° (9σ); without it the σ is 0.10 m / 3.4°.
    covariance_scale: factor on the Gauss–Newton covariance (variance), calibrated so that the
        true pose lies inside the stated 95 % ellipsoid on the calibration scenes.
    floor_position_m / floor_rotation_deg: the accuracy (1σ) of the anchors' poses: added in
        quadrature to every geometric pose's covariance (a pose solved against them cannot beat
        them in the map), and the rotation to the lateral σ of the anchors' rays, so each map
        point's σ carries it too (the defaults suit exact anchor poses, as in the synthetic
        scenes).
    focal_sigma_ratio: the accuracy (1σ) of the query camera's focal length as a share of it
        (camera_info's calibration; 0: exact). A geometric pose's position covariance gains
        (ratio × the inliers' median depth)² along the camera's optical axis: with a focal length
        5 % too long, Herz-Jesus queries came out 0.6 m off at σ 3 cm (48σ), along that axis.
    covariance_inlier_cap: a geometric pose's covariance is multiplied by ``n / cap`` when it
        rests on n > cap inliers (0: off): the inliers' errors are not independent (their map
        points share anchors and keypoints), so the information stops growing with their count.
    fallback_covariance_scale: factor on the covariance (variance) of Relformer's pose when the
        hybrid falls back to it after the geometric stage ran and did not verify: those are the
        hard frames, where Relformer's error is several times its average.
    conflict: what the hybrid does when a geometric pose verified on its own evidence but
        disagreed with Relformer's prior (one of the two is grossly wrong): ``refuse`` (not
        localized, the reason says so) or ``inflate`` (Relformer's pose, its covariance widened
        by the disagreement).
    The last three are calibrated on synthetic scenes 2000–2003 (benchmarks/bench_uncertainty.py),
    not on the demo room (docs/results.md, "Uncertainty").
    """

    mode: Mode = "hybrid"
    features: Backend = "orb"
    max_keypoints: int = 1500
    working_size: int = 640
    ratio_test: float = 0.85
    covisible_anchors: int = 5
    covisible_pool: int = 3
    covisible_max_angle_deg: float = 60.0
    max_epipolar_error_px: float = 2.0
    max_triangulation_error_px: float = 3.0
    min_triangulation_angle_deg: float = 1.5
    min_track_views: int = 2
    depth_range_m: tuple[float, float] = (0.1, 20.0)
    keypoint_sigma_px: float = 0.0
    depth_sigma_ratio: float = 0.01
    candidate_anchors: int = 3
    ransac_max_error_px: float = 4.0
    ransac_epipolar_error_px: float = 2.0
    ransac_min_iterations: int = 100
    ransac_max_iterations: int = 2000
    min_inliers: int = 20
    min_inlier_ratio: float = 0.2
    max_rms_px: float = 2.5
    min_inlier_spread: float = 0.15
    prior_gate_sigmas: float = 6.0
    relative_pose: bool = False
    relative_prior_gate_sigmas: float = 2.0
    max_sigma_depth_ratio: float = 0.05
    max_rival_share: float = 0.5
    min_pixel_sigma_px: float = 0.3
    max_point_leverage: float = 1.5
    covariance_scale: float = 1.0
    floor_position_m: float = 0.002
    floor_rotation_deg: float = 0.02
    focal_sigma_ratio: float = 0.0
    covariance_inlier_cap: int = 150
    fallback_covariance_scale: float = 4.0
    conflict: Conflict = "inflate"

    @property
    def keypoint_sigma(self) -> float:
        """The keypoint σ in pixels: ``keypoint_sigma_px``, or the backend's when it is 0."""
        return self.keypoint_sigma_px or KEYPOINT_SIGMA_PX[self.features]

    def __post_init__(self) -> None:
        rules = {  # field: (holds, what it must be)
            "max_keypoints": (self.max_keypoints >= 8, ">= 8"),
            "working_size": (self.working_size == 0 or self.working_size >= 64, "0 or >= 64"),
            "ratio_test": (0.0 < self.ratio_test <= 1.0, "in (0, 1]"),
            "covisible_anchors": (self.covisible_anchors >= 0, ">= 0"),
            "covisible_pool": (self.covisible_pool >= 1, ">= 1"),
            "keypoint_sigma_px": (self.keypoint_sigma_px >= 0.0, ">= 0"),
            "min_track_views": (self.min_track_views >= 2, ">= 2"),
            "candidate_anchors": (self.candidate_anchors >= 1, ">= 1"),
            "ransac_min_iterations": (
                1 <= self.ransac_min_iterations <= self.ransac_max_iterations,
                f">= 1 and <= ransac_max_iterations ({self.ransac_max_iterations})",
            ),
            "min_inliers": (self.min_inliers >= 6, ">= 6"),
            "min_inlier_ratio": (0.0 <= self.min_inlier_ratio <= 1.0, "in [0, 1]"),
            "max_rival_share": (0.0 <= self.max_rival_share <= 1.0, "in [0, 1]"),
            "max_point_leverage": (0.0 <= self.max_point_leverage <= 2.0, "in [0, 2]"),
            "depth_range_m": (
                0.0 <= self.depth_range_m[0] < self.depth_range_m[1],
                "[near, far] with 0 <= near < far",
            ),
            "covariance_scale": (self.covariance_scale > 0.0, "> 0"),
            "covariance_inlier_cap": (self.covariance_inlier_cap >= 0, ">= 0"),
            "focal_sigma_ratio": (0.0 <= self.focal_sigma_ratio <= 1.0, "in [0, 1]"),
            "fallback_covariance_scale": (self.fallback_covariance_scale > 0.0, "> 0"),
            "conflict": (self.conflict in ("refuse", "inflate"), "refuse or inflate"),
        }
        bad = [f"{k} = {getattr(self, k)!r} must be {rule}" for k, (ok, rule) in rules.items()
               if not ok]  # fmt: skip
        if bad:
            raise ConfigError("geometry: " + "; ".join(bad))
