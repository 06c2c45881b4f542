"""The node's parameters: declared in one place with descriptors, validated, mapped to settings.

``SPECS`` is the single list: name, default (which fixes the ROS type), range or choices,
read-only, description. A parameter that sets a ``LocalizerConfig`` field has that field's name:
``top_k`` sets ``LocalizerConfig.top_k``, and the nested configs' fields are ``geometry.<field>``,
``fusion.<field>``, ``buffer.<field>`` and ``tracking.<field>`` (nested ``geometry:`` etc. in a
params file), with the config's defaults; the node's own parameters (files, frames, inputs, TF)
have no config field.
``declare_parameters`` declares them all on a node and collects every problem (wrong type, out
of range, not a choice, unknown name, inconsistent combination) into one ``ParameterError``;
``check_change`` validates run-time changes with the same rules (rclpy itself refuses changes to
read-only parameters). ``NodeSettings``, a dataclass generated from ``SPECS``, holds the values,
typed, and maps them onto ``LocalizerConfig``.
"""

from __future__ import annotations

import array
import dataclasses
import pathlib
import typing
from collections.abc import Collection, Mapping
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    InvalidTopicNameException,
)
from rclpy.parameter import Parameter
from rclpy.validate_topic_name import validate_topic_name

from relformer_ros.config import ConfigError
from relformer_ros.localizer.anchor_store import anchor_directory
from relformer_ros.localizer.anchors import BufferConfig
from relformer_ros.localizer.fusion import FusionConfig
from relformer_ros.localizer.geometric.config import Backend, Conflict, GeometryConfig, Mode
from relformer_ros.localizer.localizer import LocalizerConfig
from relformer_ros.localizer.tracking import TrackingConfig
from relformer_ros.model.inference import BACKENDS, PRECISIONS
from relformer_ros.ros.diagnostics import LOST_ERROR_S, LOST_TIMEOUT_S
from relformer_ros.ros.qos import SENSOR_RELIABILITIES
from relformer_ros.weights import default_model_path

Value = bool | int | float | str | tuple[float, ...]

# Parameters every rclpy node has, or that rclpy derives from the command line, which are
# therefore never "unknown" overrides.
_RCLPY_OWN = ("use_sim_time", "start_type_description_service")
QOS_OVERRIDES = "qos_overrides."
"""rclpy's per-topic QoS parameters: this node's publishers and subscriptions take none (their
QoS is fixed, docs/node.md Topics), so a ``qos_overrides.*`` for it is refused, not ignored."""


class ParameterError(ValueError):
    """One or more parameter values are invalid; the message lists each problem."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        lines = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(f"invalid parameters ({len(self.problems)}):\n{lines}")


@dataclasses.dataclass(frozen=True)
class Spec:
    """One parameter: its default fixes the type; ``bounds`` is an inclusive (lo, hi) range (of
    each element, for a tuple of doubles: a ROS double array of that length)."""

    name: str
    default: Value
    description: str
    read_only: bool = False
    bounds: tuple[float, float] | None = None
    choices: tuple[str, ...] = ()
    non_empty: bool = False
    frame_id: bool = False  # a TF frame name (empty unless non_empty): no space, no leading /
    rule: str = ""  # a further rule in words (the config's, checked in check_combination)

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(
            name=self.name, description=self.description, read_only=self.read_only
        )
        d.additional_constraints = "; ".join(self._constraints())
        if not isinstance(self.default, tuple) and self.bounds is not None:
            lo, hi = self.bounds
            if isinstance(self.default, int) and not isinstance(self.default, bool):
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
            else:
                d.floating_point_range = [
                    FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)
                ]
        return d

    def _constraints(self) -> list[str]:
        """What the descriptor's ranges cannot say, in words (ROS ranges are inclusive and
        for scalars only)."""
        parts = []
        if isinstance(self.default, tuple):
            lo, hi = self.bounds or (-float("inf"), float("inf"))
            parts.append(f"{len(self.default)} doubles, each in [{lo}, {hi}]")
        if self.choices:
            parts.append("one of: " + ", ".join(self.choices))
        if self.non_empty:
            parts.append("must not be empty")
        if self.frame_id:
            parts.append("a TF frame name: no spaces, no leading '/'")
        if self.rule:
            parts.append(self.rule)
        return parts

    @property
    def type_name(self) -> str:
        """The ROS parameter type of the default: bool, integer, double or string."""
        return {bool: "bool", int: "integer", float: "double", str: "string"}.get(
            type(self.default), "double_array"
        )

    def normalize(self, value: Any) -> Any:
        """``value`` as the settings hold it: a double array (list, array.array) as a tuple."""
        if isinstance(self.default, tuple) and isinstance(value, list | tuple | array.array):
            return tuple(value)
        return value

    def check(self, value: Any) -> str | None:
        """Why ``value`` is not acceptable for this parameter, or None."""
        if isinstance(self.default, tuple):
            return self._check_array(value)
        expected = type(self.default)
        if type(value) is not expected:
            hint = " (write doubles with a decimal point, e.g. 1.0)" if expected is float else ""
            return (
                f"{self.name}: expected type {self.type_name}, got {value!r} "
                f"({type(value).__name__}){hint}"
            )
        if self.bounds is not None and not self.bounds[0] <= value <= self.bounds[1]:
            return f"{self.name}: {value!r} is out of range [{self.bounds[0]}, {self.bounds[1]}]"
        if self.choices and value not in self.choices:
            return f"{self.name}: {value!r} is not one of {', '.join(self.choices)}"
        if self.non_empty and not value.strip():
            return f"{self.name}: must not be empty"
        if self.frame_id and (any(c.isspace() for c in value) or value.startswith("/")):
            return (
                f"{self.name}: {value!r} is not a TF frame name (no spaces; no leading '/', "
                "which tf2 refuses)"
            )
        return None

    def _check_array(self, value: Any) -> str | None:
        n = len(self.default)
        values = list(value) if isinstance(value, list | tuple | array.array) else None
        if values is None or len(values) != n or any(type(v) is not float for v in values):
            return (
                f"{self.name}: expected {n} doubles, e.g. {list(self.default)}, got {value!r} "
                "(write doubles with a decimal point, e.g. 1.0)"
            )
        if self.bounds is not None:
            lo, hi = self.bounds
            out = [v for v in values if not lo <= v <= hi]
            if out:
                return f"{self.name}: {out[0]!r} is out of range [{lo}, {hi}]"
        return None


_LOC = LocalizerConfig()
SECTIONS: dict[str, type] = {
    "geometry": GeometryConfig,
    "fusion": FusionConfig,
    "buffer": BufferConfig,
    "tracking": TrackingConfig,
}
"""The nested configs of ``LocalizerConfig`` whose fields are ``<section>.<field>`` parameters."""
RENAMED = {
    "precision": "feature_dtype",
    "symmetric_inference": "symmetric",
    "max_anchors": "buffer.capacity",
    "fusion_mode": "fusion.mode",
    "covariance_floor_position_m": "fusion.floor_position_m",
    "covariance_floor_rotation_deg": "fusion.floor_rotation_deg",
}
"""Parameters renamed to the config field they set: the old name is refused with the new one."""


def _nested(section: str, field: str, description: str, **kwargs: Any) -> Spec:
    """The spec of ``LocalizerConfig.<section>.<field>``, with the config's default."""
    default = getattr(getattr(_LOC, section), field)
    return Spec(f"{section}.{field}", default, description, **kwargs)


def _geometry(field: str, description: str, **kwargs: Any) -> Spec:
    return _nested("geometry", field, description, **kwargs)


# Measured with benchmarks/bench_node_soak.py (30 Hz stream, 2 cores): threads 2 processed 14 Hz
# at 65 ms inference, threads 1 processed 22-26 Hz at 35-44 ms (OpenMP threads wait for a core
# that the image transport holds).
NODE_THREADS = 1
# Measured with the same benchmark on a 2-core AMD EPYC (2-min runs, docs/performance.md): with
# the local features on a second thread the node and the stream's publisher both starved
# (input 9-30 Hz, stamp -> pose up to 1.4 s); on one thread input held 30 Hz, at most 121 ms.
NODE_PARALLEL_GEOMETRY = False
# Measured with the same benchmark (the target AMD EPYC, AVX2 only, 2026-12-18,
# docs/performance.md): at Python's
# default 5 ms GIL switch interval, a localize thread busy with short Python steps (tracked
# frames: features, matching, pose solvers) kept the executor from taking images: 82 % of a
# 30 Hz stream received, 21 Hz processed. At 0.5 ms: 97 % received, 26 Hz processed.
NODE_GIL_SWITCH_INTERVAL_MS = 0.5
MAX_IMAGE_PIXELS = 9_123_840
"""4K UHD (3840 x 2160 = 8,294,400 px) plus 10 %: every common camera fits, a decompression bomb
does not (20000 x 20000 px would take 1.2 GB as RGB)."""
MAX_COORDINATE_M = 1e5

SPECS: tuple[Spec, ...] = (
    Spec(
        "model_path",
        "",
        "Relformer checkpoint file; empty: the model shipped inside the package.",
        read_only=True,
    ),
    Spec(
        "threads",
        NODE_THREADS,
        "torch intra-op CPU threads (0: leave torch's default). 1 by default: on a 2-core CPU "
        "that also receives a 30 Hz stream, 2 threads made inference slower (docs/performance.md).",
        read_only=True,
        bounds=(0, 256),
    ),
    Spec(
        "gil_switch_interval_ms",
        NODE_GIL_SWITCH_INTERVAL_MS,
        "How long a thread holding the Python GIL runs before one waiting for it gets a turn "
        "(sys.setswitchinterval, in the node's own process; 0: Python's default, 5 ms). Short, "
        "the executor takes each image while the localize thread works (docs/performance.md).",
        read_only=True,
        bounds=(0.0, 100.0),
    ),
    Spec(
        "feature_dtype",
        _LOC.feature_dtype,
        "Storage precision of the anchors' features (float16 halves their memory).",
        read_only=True,
        choices=("float16", "float32"),
    ),
    Spec(
        "inference_precision",
        _LOC.inference_precision,
        "Compute precision of the network: auto (bf16_full, the whole network in bf16, where "
        "the CPU has native bf16, else fp32), fp32, bf16 (the relative-pose branches only), "
        "bf16_full or int8 (docs/performance.md).",
        read_only=True,
        choices=PRECISIONS,
    ),
    Spec(
        "inference_backend",
        _LOC.inference_backend,
        "What runs the network: auto (ONNX Runtime for the backbone and, at fp32, the "
        "relative-pose branches, exported from the model at start and checked against "
        "PyTorch, unless the precision is bf16_full or it cannot run; then PyTorch), torch or "
        "onnxruntime (docs/performance.md).",
        read_only=True,
        choices=BACKENDS,
    ),
    Spec(
        "model_cache_dir",
        _LOC.model_cache_dir,
        "Folder of the cached ONNX graphs (empty: $XDG_CACHE_HOME/relformer_ros/onnx); a "
        "cached graph is checked against PyTorch at each start and rebuilt when it disagrees.",
        read_only=True,
    ),
    Spec(
        "symmetric",
        _LOC.symmetric,
        "Run each frame/anchor pair in both orders and average the two relative poses where "
        "Relformer's pose is the answer (geometry off, or a frame the geometric stage did not "
        "verify): twice the branch cost on those frames (more accurate, docs/results.md).",
        read_only=True,
    ),
    Spec(
        "parallel_geometry",
        NODE_PARALLEL_GEOMETRY,
        "Extract and match the frame's local features on a second thread beside the network "
        "(a frame uses both cores, faster alone); false by default: one thread in turn, "
        "leaving a core to the camera driver and image transport (docs/performance.md).",
        read_only=True,
    ),
    Spec(
        "top_k",
        _LOC.top_k,
        "Anchors retrieved per frame (by global-descriptor similarity) and fused.",
        bounds=(1, 64),
    ),
    Spec(
        "min_similarity",
        _LOC.min_similarity,
        "Smallest cosine similarity of a retrieved anchor; a frame with none above it is not "
        "localized.",
        bounds=(-1.0, 1.0),
    ),
    _nested(
        "fusion",
        "mode",
        "How candidates are fused: mean (robust mean of the candidates), rays (ray "
        "intersection; not localized when ill-conditioned) or auto (rays when well "
        "conditioned, else mean).",
        choices=("auto", "mean", "rays"),
    ),
    _nested(
        "fusion",
        "floor_position_m",
        "Smallest reported 1-sigma position uncertainty, metres.",
        bounds=(0.0, 100.0),
    ),
    _nested(
        "fusion",
        "floor_rotation_deg",
        "Smallest reported 1-sigma rotation uncertainty, degrees.",
        bounds=(0.0, 180.0),
    ),
    _nested(
        "buffer",
        "capacity",
        "Capacity of the anchor buffer; when full the oldest anchor is dropped.",
        read_only=True,
        bounds=(1, 1_000_000),
    ),
    _nested(
        "tracking",
        "max_age_s",
        "Longest time (by image stamps) a verified geometric pose serves as the next frames' "
        "prior: a tracked frame runs no network (its local features matched to the anchors "
        "the fix rests on); one whose pose does not verify goes the untracked way; 0: never.",
        bounds=(0.0, 60.0),
    ),
    _nested(
        "tracking",
        "speed_m_s",
        "Tracking: how fast the camera may move; the tracked prior's position sigma grows by "
        "this times its age, m/s.",
        bounds=(0.0, 1000.0),
    ),
    _nested(
        "tracking",
        "turn_rate_deg_s",
        "Tracking: how fast the camera may turn; the tracked prior's rotation sigma grows by "
        "this times its age, deg/s.",
        bounds=(0.0, 100000.0),
    ),
    Spec(
        "auto_keyframe",
        False,
        "Add a frame as an anchor automatically when anchor_pose gives its pose (matched by "
        "stamp) and it is keyframe_distance_m or keyframe_angle_deg away from every anchor.",
    ),
    Spec(
        "keyframe_distance_m",
        _LOC.keyframe_distance_m,
        "Automatic keyframing: distance to the nearest anchor that makes a new one, metres.",
        bounds=(0.0, 1000.0),
    ),
    Spec(
        "keyframe_angle_deg",
        _LOC.keyframe_angle_deg,
        "Automatic keyframing: rotation from the nearest anchor that makes a new one, degrees.",
        bounds=(0.0, 180.0),
    ),
    Spec(
        "time_tolerance_s",
        0.05,
        "Largest stamp difference between an image and the anchor_pose message matched to it, "
        "seconds.",
        bounds=(0.0, 60.0),
    ),
    Spec(
        "max_image_age_s",
        0.0,
        "Images stamped more than this before the node's clock are dropped as stale, seconds "
        "(0: no check; bag replays without /clock have old stamps).",
        bounds=(0.0, 1e6),
    ),
    Spec(
        "max_future_s",
        1.0,
        "Images stamped more than this after the node's clock are dropped as from the future, "
        "seconds (0: no check).",
        bounds=(0.0, 1e6),
    ),
    Spec(
        "max_image_pixels",
        MAX_IMAGE_PIXELS,
        "Largest image (width x height) taken from image, image/compressed, add_anchor and depth "
        "images; a larger one is refused before it is copied or decoded (a compressed image by "
        "the size in its PNG/JPEG header). Default: 4K UHD plus 10 %.",
        bounds=(256, 1 << 30),
    ),
    Spec(
        "max_coordinate_m",
        MAX_COORDINATE_M,
        "Largest absolute x, y or z of an anchor pose (add_anchor, anchor_pose) in map_frame, "
        "metres; a pose beyond it is refused.",
        bounds=(1.0, 1e9),
    ),
    Spec(
        "map_frame",
        _LOC.map_frame,
        "Frame of every anchor pose and every output pose.",
        read_only=True,
        non_empty=True,
        frame_id=True,
    ),
    Spec(
        "camera_frame",
        "",
        "Expected frame_id of images and camera_info (the camera optical frame); others are "
        "dropped. Empty: accept any.",
        frame_id=True,
    ),
    Spec(
        "anchor_file",
        "",
        "Anchor file loaded at start when it exists (an unusable one stops the node), and the "
        "path of save_anchors / load_anchors requests with an empty path. Set by the operator, "
        "so it may lie outside anchor_directory; a relative path is taken inside "
        "anchor_directory. Empty: none.",
        read_only=True,
    ),
    Spec(
        "anchor_directory",
        "",
        "The only folder whose files save_anchors / load_anchors requests may name: a relative "
        "name is taken inside it, and a path that resolves outside it (symlink, '..', absolute), "
        "names a device or other special file, holds a NUL or starts with '~' is refused. "
        "Empty: $XDG_DATA_HOME/relformer_ros/anchors (~/.local/share/relformer_ros/anchors).",
        read_only=True,
    ),
    Spec(
        "save_on_shutdown",
        False,
        "Save the anchors to anchor_file on a clean shutdown (SIGINT, SIGTERM, SIGHUP); "
        "anchor_file must be writable when it is set (at start too), and a failed save makes "
        "the exit code 1.",
    ),
    Spec(
        "image_distortion",
        "auto",
        "How the images relate to camera_info's distortion D: undistort (raw images, e.g. "
        "image_raw: a non-zero D is undistorted with K, the view cropped to what the lens "
        "sees), rectified (e.g. image_proc's image_rect: the camera is camera_info's P, D is "
        "ignored) or auto (rectified when the image topic's name starts with image_rect, else "
        "undistort).",
        read_only=True,
        choices=("auto", "undistort", "rectified"),
    ),
    Spec(
        "use_compressed",
        False,
        "Also subscribe to image/compressed (sensor_msgs/CompressedImage, jpeg or png).",
        read_only=True,
    ),
    Spec(
        "lost_timeout_s",
        LOST_TIMEOUT_S,
        "/diagnostics turns WARN when no frame was localized for this long (frames processed "
        "but not localized, rejected, or none arriving), seconds.",
        bounds=(0.1, 86400.0),
        rule="<= lost_error_s",
    ),
    Spec(
        "lost_error_s",
        LOST_ERROR_S,
        "... and ERROR ('lost') after this long without a localized frame, seconds (at least "
        "lost_timeout_s). The map -> odom correction is kept meanwhile, as AMCL keeps it.",
        bounds=(0.1, 86400.0),
        rule=">= lost_timeout_s",
    ),
    Spec(
        "prior_radius_m",
        3.0,
        "An initialpose restricts retrieval to anchors whose camera lies within its position "
        "uncertainty plus this radius (the distance from which an anchor still shares the "
        "camera's view; it covers the base-to-camera offset too), metres.",
        bounds=(0.01, 1e4),
    ),
    Spec(
        "prior_gate_sigmas",
        3.0,
        "The initialpose gate: anchors within this many sigmas of the covariance plus "
        "prior_radius_m are searched until a geometric fix releases the prior.",
        bounds=(0.1, 100.0),
    ),
    Spec(
        "publish_tf",
        True,
        "Publish map_frame -> odom_frame on /tf after every fix, as AMCL does: the fix composed "
        "with the odom_frame -> camera transform at the image's stamp (from /tf and /tf_static), "
        "republished at tf_broadcast_rate_hz. Without that transform nothing is published "
        "(/diagnostics says why).",
        read_only=True,
    ),
    Spec(
        "odom_frame",
        "odom",
        "The odometry frame of map_frame -> odom_frame (REP 105).",
        read_only=True,
        non_empty=True,
        frame_id=True,
    ),
    Spec(
        "base_frame",
        "base_link",
        "The robot's base frame: each fix is also published as the pose of this frame in "
        "map_frame (base_pose, base_pose_with_covariance) when the TF tree connects it to the "
        "images' frame_id. Empty: no base pose (and no /tf subscription without publish_tf).",
        read_only=True,
        frame_id=True,
    ),
    Spec(
        "tf_broadcast_rate_hz",
        20.0,
        "Rate at which the latest map -> odom is republished, Hz (0: only at each fix).",
        bounds=(0.0, 1000.0),
        read_only=True,
    ),
    Spec(
        "transform_tolerance_s",
        0.1,
        "map -> odom is stamped this far in the future (now + tolerance), so listeners can use "
        "it until the next broadcast, seconds.",
        bounds=(0.0, 10.0),
    ),
    Spec(
        "tf_max_sigma_m",
        0.2,
        "map -> odom follows only the fixes whose stated position sigma (the RMS of the "
        "per-axis sigmas) is at most this, metres; a fix above it is still published on pose "
        "and base_pose with its covariance (0: every fix).",
        bounds=(0.0, 100.0),
    ),
    Spec(
        "tf_two_d",
        False,
        "map -> odom keeps only x, y and yaw (z, roll and pitch 0), as for a robot on the "
        "floor (robot_localization's two_d_mode).",
    ),
    Spec(
        "image_reliability",
        "best_effort",
        "Reliability of the image, image/compressed, camera_info and depth subscriptions. "
        "best_effort matches every publisher (what camera drivers offer); reliable matches only "
        "reliable publishers, whose lost fragments of a large frame are then resent (an "
        "alternative to the Fast DDS large-images profile), and a best-effort publisher then "
        "sends nothing (reported in the log and /diagnostics).",
        read_only=True,
        choices=SENSOR_RELIABILITIES,
    ),
    Spec(
        "depth_topic",
        "",
        "Depth image topic aligned with image (16UC1 millimetres or 32FC1 metres, e.g. "
        "/camera/aligned_depth_to_color/image_raw). A frame that auto_keyframe (or add_anchor "
        "without a depth) makes an anchor takes the depth image of its stamp (within "
        "time_tolerance_s). Empty: no depth subscription.",
        read_only=True,
    ),
    Spec(
        "depth_wait_s",
        0.2,
        "How long a new anchor waits for the depth image of its stamp on depth_topic (colour "
        "and depth arrive in either order), seconds; an auto_keyframe waits on the frames' "
        "thread.",
        bounds=(0.0, 2.0),
    ),
    _geometry(
        "mode",
        "hybrid: the geometric pose when it verifies, else Relformer's fused pose; geometric: "
        "geometric poses only (a frame that does not verify is not localized); relformer: the "
        "geometric stage off.",
        choices=typing.get_args(Mode),
    ),
    _geometry(
        "features",
        "Local feature backend: orb (fast) or sift (slower, more accurate). Anchors are "
        "extracted with it (a file made with another is re-extracted from its kept images; "
        "one with depth anchors is refused, their depth would be lost).",
        read_only=True,
        choices=typing.get_args(Backend),
    ),
    _geometry(
        "max_keypoints",
        "Local features kept per image, strongest first (anchors are extracted with it).",
        read_only=True,
        bounds=(8, 100_000),
    ),
    _geometry(
        "working_size",
        "Long side in pixels an image is shrunk to before feature extraction (0: native; "
        "never enlarged; else at least 64). Anchors are extracted with it.",
        read_only=True,
        bounds=(0, 16384),
        rule="0 or >= 64",
    ),
    _geometry(
        "ratio_test",
        "Lowe's ratio test: largest ratio of the best to the second-best descriptor distance "
        "of a match (above 0).",
        read_only=True,
        bounds=(0.0, 1.0),
        rule="> 0",
    ),
    _geometry(
        "covisible_anchors",
        "Existing anchors an added anchor is matched and triangulated with (0: no "
        "triangulation; depth anchors still carry points).",
        read_only=True,
        bounds=(0, 64),
    ),
    _geometry(
        "covisible_pool",
        "The covisible anchors of an added anchor are chosen among the covisible_pool x "
        "covisible_anchors most similar ones, spread out for parallax.",
        read_only=True,
        bounds=(1, 64),
    ),
    _geometry(
        "covisible_max_angle_deg",
        "Largest angle between two anchors' optical axes for them to be matched, degrees.",
        read_only=True,
        bounds=(0.0, 180.0),
    ),
    _geometry(
        "max_epipolar_error_px",
        "Largest Sampson distance of an anchor-anchor match under the epipolar geometry of "
        "their known poses, pixels.",
        read_only=True,
        bounds=(0.0, 100.0),
    ),
    _geometry(
        "max_triangulation_error_px",
        "Largest reprojection error of a triangulated anchor point in any of its views, pixels.",
        read_only=True,
        bounds=(0.0, 100.0),
    ),
    _geometry(
        "min_track_views",
        "Views (the anchor and its covisible neighbours) a triangulated anchor point must "
        "reproject well in; 2 cannot catch a wrong match that slides along its epipolar line.",
        read_only=True,
        bounds=(2, 64),
    ),
    _geometry(
        "min_triangulation_angle_deg",
        "Smallest angle between the rays of a triangulated anchor point, degrees.",
        read_only=True,
        bounds=(0.0, 90.0),
    ),
    _geometry(
        "depth_range_m",
        "(near, far) depth accepted from an anchor's depth image, metres; other readings are "
        "ignored.",
        read_only=True,
        bounds=(0.0, 1000.0),
        rule="near < far",
    ),
    _geometry(
        "keypoint_sigma_px",
        "1-sigma of a keypoint's position, pixels (0: the feature backend's, ORB 0.8, SIFT "
        "0.25); with the triangulation angle it gives each anchor point's sigma, which a "
        "geometric pose's covariance carries.",
        read_only=True,
        bounds=(0.0, 100.0),
    ),
    _geometry(
        "depth_sigma_ratio",
        "1-sigma of a depth reading as a share of the depth.",
        read_only=True,
        bounds=(0.0, 1.0),
    ),
    _geometry(
        "candidate_anchors",
        "Retrieved anchors a frame's local features are matched to (re-ranked by their 3D "
        "matches).",
        bounds=(1, 64),
    ),
    _geometry(
        "ransac_max_error_px",
        "RANSAC inlier threshold of the absolute pose: reprojection error in working-size pixels.",
        bounds=(0.1, 100.0),
    ),
    _geometry(
        "ransac_epipolar_error_px",
        "RANSAC inlier threshold of the generalized relative pose: Sampson distance, pixels.",
        bounds=(0.1, 100.0),
    ),
    _geometry(
        "ransac_min_iterations",
        "Fewest iterations of every RANSAC (at most ransac_max_iterations).",
        bounds=(1, 1_000_000),
        rule="<= geometry.ransac_max_iterations",
    ),
    _geometry(
        "ransac_max_iterations",
        "Most iterations of every RANSAC (bounds the time of a frame's geometric stage).",
        bounds=(1, 1_000_000),
        rule=">= geometry.ransac_min_iterations",
    ),
    _geometry(
        "min_inliers",
        "Fewest inliers of a verified geometric pose.",
        bounds=(6, 100_000),
    ),
    _geometry(
        "min_inlier_ratio",
        "Smallest share of the matches that are inliers in a verified geometric pose.",
        bounds=(0.0, 1.0),
    ),
    _geometry(
        "max_rms_px",
        "Largest inlier reprojection RMS of a verified geometric pose, pixels.",
        bounds=(0.1, 100.0),
    ),
    _geometry(
        "min_inlier_spread",
        "Smallest share of the image diagonal spanned by the inliers' box (a pose carried by "
        "one small cluster is not verified).",
        bounds=(0.0, 1.0),
    ),
    _geometry(
        "prior_gate_sigmas",
        "A geometric pose further from Relformer's fused pose than this many of its sigma is "
        "not verified (position: plus the inliers' median depth).",
        bounds=(0.0, 1000.0),
    ),
    _geometry(
        "relative_pose",
        "Where the absolute pose has too few inliers, try the generalized relative pose over "
        "the anchors' 2D-2D matches (off: measured, it verified almost nothing and those few "
        "were often wrong; docs/results.md).",
    ),
    _geometry(
        "relative_prior_gate_sigmas",
        "The same gate for a generalized relative pose, which needs the Relformer prior (its "
        "RANSAC has wrong solutions that fit as many matches as the right one).",
        bounds=(0.0, 1000.0),
    ),
    _geometry(
        "max_sigma_depth_ratio",
        "A geometric pose whose stated position sigma exceeds this share of the inliers' median "
        "depth is not verified (a far, flat or poorly triangulated scene).",
        bounds=(0.0, 100.0),
    ),
    _geometry(
        "max_rival_share",
        "An absolute pose is not verified when a second pose, searched among the matches it "
        "does not explain, fits at least this share of its inliers (a repeated pattern; 0: off).",
        bounds=(0.0, 1.0),
    ),
    _geometry(
        "min_pixel_sigma_px",
        "Smallest pixel sigma in the covariance of a geometric pose, pixels.",
        bounds=(0.0, 100.0),
    ),
    _geometry(
        "max_point_leverage",
        "The covariance of a geometric pose leaves out an inlier whose leverage (the share of "
        "the six degrees of freedom it determines by itself, 0-2) exceeds this: the others "
        "cannot check it (0: off).",
        bounds=(0.0, 2.0),
    ),
    _geometry(
        "covariance_scale",
        "Factor on the Gauss-Newton covariance (variance) of a geometric pose (above 0).",
        bounds=(0.0, 1e6),
        rule="> 0",
    ),
    _geometry(
        "floor_position_m",
        "1-sigma position added to every geometric pose's covariance, metres: the accuracy of "
        "the anchors' positions (the default suits exact ones).",
        bounds=(0.0, 100.0),
    ),
    _geometry(
        "floor_rotation_deg",
        "The accuracy (1-sigma) of the anchors' rotations, degrees: added to every geometric "
        "pose's covariance and, turning the anchors' rays, to each anchor point's sigma.",
        read_only=True,
        bounds=(0.0, 180.0),
    ),
    _geometry(
        "focal_sigma_ratio",
        "The accuracy (1-sigma) of camera_info's focal length as a share of it (0: exact): a "
        "geometric pose's position covariance gains (ratio x the inliers' median depth)^2 "
        "along the camera's optical axis.",
        bounds=(0.0, 1.0),
    ),
    _geometry(
        "covariance_inlier_cap",
        "A geometric pose on n inliers above this many reports its covariance times n / cap "
        "(their errors are not independent); 0: off.",
        bounds=(0, 1_000_000),
    ),
    _geometry(
        "fallback_covariance_scale",
        "Factor on the covariance (variance) of Relformer's pose when the hybrid falls back to "
        "it after the geometric stage did not verify (above 0).",
        bounds=(0.0, 1e6),
        rule="> 0",
    ),
    _geometry(
        "conflict",
        "When a geometric pose verified on its own evidence but disagreed with Relformer's "
        "prior: refuse (not localized) or inflate (Relformer's pose, its covariance widened "
        "by the disagreement).",
        choices=typing.get_args(Conflict),
    ),
)
SPECS_BY_NAME: dict[str, Spec] = {s.name: s for s in SPECS}
DEFAULTS: dict[str, Value] = {s.name: s.default for s in SPECS}


def check_value(name: str, value: Any) -> str | None:
    """Why ``value`` is not acceptable for parameter ``name``, or None."""
    spec = SPECS_BY_NAME.get(name)
    if spec is None:
        return unknown_parameter(name)
    problem = spec.check(value)
    if problem is None and name == "model_path" and value:
        path = pathlib.Path(value).expanduser()
        if not path.is_file():
            problem = f"model_path: no such file {path}"
    if problem is None and name == "depth_topic" and value:
        try:
            validate_topic_name(value)
        except InvalidTopicNameException as e:
            why = str(e).splitlines()[0].removeprefix("Invalid topic name: ").rstrip(":")
            problem = f"depth_topic: {value!r} is not a valid topic name: {why}"
    return problem


def check_combination(values: Mapping[str, Any]) -> list[str]:
    """Problems of the combination of (otherwise valid) values; pairs with a missing (invalid)
    member are not judged."""
    problems = []
    save, path = values.get("save_on_shutdown"), values.get("anchor_file")
    if save is True and path is not None and not path.strip():
        problems.append("save_on_shutdown is true but anchor_file is empty")
    warn_s, error_s = values.get("lost_timeout_s"), values.get("lost_error_s")
    if warn_s is not None and error_s is not None and error_s < warn_s:
        problems.append(
            f"lost_error_s ({error_s}) is below lost_timeout_s ({warn_s}): /diagnostics would "
            "go from OK to ERROR without its WARN"
        )
    problems += frame_clashes(values)
    for section in SECTIONS:
        fields = section_values(values, section)
        if fields is None:
            continue
        # the config's own rules (near < far, min <= max iterations, working_size 0 or >= 64,
        # ratio_test above 0, ...): whatever it refuses, the node refuses before applying it
        try:
            dataclasses.replace(getattr(_LOC, section), **fields)
        except (ConfigError, TypeError, ValueError) as e:
            problems.append(str(e))
    return problems


def frame_clashes(values: Mapping[str, Any]) -> list[str]:
    """Frame parameters naming the same frame where REP 105 needs distinct ones (map -> odom
    -> base, the camera below the base; base_frame may be the camera's own frame, a camera
    without a robot); an empty or missing one is not judged."""
    frames = {k: values.get(k) for k in ("map_frame", "odom_frame", "base_frame", "camera_frame")}
    if values.get("publish_tf") is False:
        frames["odom_frame"] = None  # no map -> odom: the odometry frame is never used
    problems = []
    for i, (name, frame) in enumerate(frames.items()):
        for other, other_frame in list(frames.items())[i + 1 :]:
            if frame and frame == other_frame and {name, other} != {"base_frame", "camera_frame"}:
                problems.append(
                    f"{name} and {other} are both {frame!r}: map -> odom -> base -> camera "
                    "are distinct frames (REP 105)"
                )
    return problems


def unknown_parameter(name: str) -> str:
    """The refusal of an unknown parameter name (naming the new name of a renamed one)."""
    if name in RENAMED:
        return f"parameter '{name}' is now '{RENAMED[name]}' (the name of the config field it sets)"
    if name.startswith(QOS_OVERRIDES):
        return (
            f"{name}: the node takes no QoS overrides (its QoS is fixed, docs/node.md Topics); "
            "the sensor subscriptions' reliability is image_reliability"
        )
    return f"unknown parameter '{name}' (a typo?); known: {', '.join(SPECS_BY_NAME)}"


def section_values(values: Mapping[str, Any], section: str) -> dict[str, Any] | None:
    """The ``<section>.<field>`` values of ``values`` by field, normalised, or None when one is
    missing (a field without a parameter keeps its default; test_parameters asks for one per
    geometry field)."""
    out = {}
    for name, spec in SPECS_BY_NAME.items():
        if name.startswith(section + "."):
            if name not in values:
                return None
            out[name.removeprefix(section + ".")] = spec.normalize(values[name])
    return out


def check_change(changes: Mapping[str, Any], current: Mapping[str, Any]) -> str | None:
    """Why a run-time change of ``changes`` on top of ``current`` is refused, or None."""
    problems = [p for n, v in changes.items() if (p := check_value(n, v))]
    if not problems:
        problems = check_combination({**current, **changes})
    return "; ".join(problems) or None


class _Settings:
    """The methods of ``NodeSettings`` (its fields come from ``SPECS``)."""

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> NodeSettings:
        """The settings of parameter values by ROS name (validated: see ``check_change``)."""
        missing = [n for n in SPECS_BY_NAME if n not in values]
        if missing:
            raise KeyError(f"no value for {', '.join(missing)}")
        plain = {n: values[n] for n in SPECS_BY_NAME if "." not in n}
        nested = {
            section: dataclasses.replace(getattr(_LOC, section), **section_values(values, section))
            for section in SECTIONS
        }
        return cls(**plain, **nested)

    def values(self) -> dict[str, Value]:
        """Parameter values by ROS name (``<section>.<field>``, double arrays as tuples)."""
        out: dict[str, Value] = {}
        for name in SPECS_BY_NAME:
            section, _, field = name.rpartition(".")
            out[name] = getattr(getattr(self, section) if section else self, field)
        return out

    def localizer_config(self) -> LocalizerConfig:
        """The ``LocalizerConfig`` these settings describe: every parameter named for one of its
        fields, the nested configs whole (fields without a parameter at their defaults)."""
        top = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(LocalizerConfig)
            if f.name in SPECS_BY_NAME
        }
        return dataclasses.replace(_LOC, **top, **{s: getattr(self, s) for s in SECTIONS})

    def anchor_store(self) -> pathlib.Path:
        """The resolved ``anchor_directory`` (its per-user default when empty)."""
        return anchor_directory(self.anchor_directory)

    def anchor_file_path(self) -> pathlib.Path | None:
        """``anchor_file`` (``~`` expanded, a relative one inside the store), or None."""
        if not self.anchor_file:
            return None
        return self.anchor_store() / pathlib.Path(self.anchor_file).expanduser()

    def resolved_model_path(self) -> pathlib.Path:
        """``model_path``, or the shipped default model when it is empty."""
        if not self.model_path:
            return default_model_path()
        return pathlib.Path(self.model_path).expanduser()


def _field_type(default: Value) -> type:
    return tuple if isinstance(default, tuple) else type(default)


NodeSettings = dataclasses.make_dataclass(
    "NodeSettings",
    [(n, _field_type(v.default)) for n, v in SPECS_BY_NAME.items() if "." not in n]
    + list(SECTIONS.items()),
    bases=(_Settings,),
    frozen=True,
    namespace={
        "__doc__": "Every parameter value, typed (fields generated from ``SPECS``: see there "
        "for their meaning); the ``<section>.*`` parameters as that section's config "
        "(``geometry``: ``GeometryConfig``, ``fusion``: ``FusionConfig``, ``buffer``: "
        "``BufferConfig``)."
    },
)
NodeSettings.__module__ = __name__


def declare_parameters(node: Any, foreign: Collection[str] = ()) -> NodeSettings:
    """Declare every parameter of ``SPECS`` on ``node`` and return the validated settings.

    foreign: names a params file gives only in wildcard sections (``params_files``): an
        unknown one there is another node's, logged and ignored rather than refused.

    Raises:
        ParameterError: listing every invalid value, unknown parameter name and inconsistent
            combination at once.
    """
    problems: list[str] = []
    values: dict[str, Any] = {}
    for spec in SPECS:
        try:
            values[spec.name] = spec.normalize(
                node.declare_parameter(spec.name, spec.default, spec.descriptor()).value
            )
        except InvalidParameterTypeException:
            given = _override_value(node, spec.name)
            problems.append(spec.check(given) or f"{spec.name}: wrong type {given!r}")
        except InvalidParameterValueException as e:
            problems.append(_reason(e, spec, _override_value(node, spec.name)))
    unknown = _unknown_overrides(node)
    ignored = [name for name in unknown if name in foreign]
    if ignored:
        node.get_logger().info(
            f"ignoring {', '.join(ignored)} from a wildcard section of the params file: "
            "not parameters of this node"
        )
    problems += [unknown_parameter(name) for name in unknown if name not in foreign]
    problems += check_combination(values)
    if problems:
        raise ParameterError(problems)
    return NodeSettings.from_values(values)


def _reason(exc: Exception, spec: Spec, given: Any) -> str:
    # Re-derive the message from our own rules (rclpy's wording names neither range nor choices)
    return check_value(spec.name, given) or f"{spec.name}: {exc}"


def _overrides(node: Any) -> dict[str, Parameter]:
    # rclpy keeps the -p / --params-file values for this node here and has no public accessor;
    # without it unknown names are not reported, but everything else still works.
    overrides = getattr(node, "_parameter_overrides", None)
    return overrides if isinstance(overrides, dict) else {}


def _override_value(node: Any, name: str) -> Any:
    param = _overrides(node).get(name)
    return None if param is None else param.value


def _unknown_overrides(node: Any) -> list[str]:
    return sorted(
        name for name in _overrides(node) if name not in SPECS_BY_NAME and name not in _RCLPY_OWN
    )
