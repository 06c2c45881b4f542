"""The ``relformer_localizer`` node: camera frames in, poses in the map frame out.

Thin glue over ``relformer_ros.localizer.Localizer``: messages are converted at the edge
(``conversions``), parameters come from ``parameters``, QoS from ``qos``; the sensor inputs'
callbacks and checks are ``sensor_inputs``, the anchor services' handlers ``anchor_services``,
the process around the node (signals, spin, exit code) ``node_runner``. Threading:

* the image callbacks (``image``, ``image/compressed``) convert the message and put the frame
  into a one-slot ``Mailbox`` (the newest frame replaces a waiting one); they never run the model;
* a ``Worker`` thread takes frames, localizes them and publishes ``pose`` and
  ``pose_with_covariance`` stamped with the image's own stamp (nothing when not localized), and
  ``localization_info`` (which method made the pose, or why there is none) for every frame;
* services run in a reentrant callback group on a multi-threaded executor (``executor``: rclpy's,
  without its busy loop), separate from the input callbacks and the diagnostics timer, so a busy
  model never delays a service call.

Bad input never stops the node: it is logged (identical messages at most every few seconds),
counted on /diagnostics and, for services, explained in the response; the anchor buffer is
unchanged.
"""

from __future__ import annotations

import collections
import functools
import pathlib
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import QoSRequestedIncompatibleQoSInfo, SubscriptionEventCallbacks
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import qos_policy_name_from_kind
from rclpy.service import Service
from relformer_interfaces.msg import LocalizationInfo
from relformer_interfaces.srv import AddAnchor, LoadAnchors, Localize, RemoveAnchor, SaveAnchors
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from relformer_ros.atomic import remove_stale_temp_files, remove_stale_temp_files_in
from relformer_ros.cpu import this_cpu
from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.undistortion import Undistortion, distortion_mode
from relformer_ros.localizer.anchor_store import (
    unwritable_reason,
)
from relformer_ros.localizer.localizer import Localized, Localizer, NotLocalized
from relformer_ros.localizer.persistence import AnchorFileError
from relformer_ros.localizer.preprocess import ImageError
from relformer_ros.ros import base_pose, conversions, qos
from relformer_ros.ros.anchor_services import AnchorServices
from relformer_ros.ros.auto_keyframe import AutoKeyframes
from relformer_ros.ros.bond import BondHeartbeat
from relformer_ros.ros.camera_frame import Frame, describe_camera
from relformer_ros.ros.conversions import ConversionError
from relformer_ros.ros.diagnostics import FrameStats, diagnostic_status
from relformer_ros.ros.entities import destroy_entity
from relformer_ros.ros.heap import FullCollections, release, settle
from relformer_ros.ros.map_odom import MapOdomBroadcaster
from relformer_ros.ros.markers import AnchorMarkers
from relformer_ros.ros.parameters import (
    SPECS_BY_NAME,
    NodeSettings,
    check_change,
    check_value,
    declare_parameters,
)
from relformer_ros.ros.params_files import wildcard_only_names
from relformer_ros.ros.sensor_inputs import TAKEN_STAMPS, SensorInputs
from relformer_ros.ros.service_calls import ServiceCalls
from relformer_ros.ros.stamped_history import StampedHistory
from relformer_ros.ros.tf_listener import TfListener
from relformer_ros.ros.worker import Mailbox, Worker

NODE_NAME = "relformer_localizer"
DIAGNOSTICS_PERIOD_S = 1.0
MARKERS_PERIOD_S = 0.5
"""How often the latched ``anchors`` array is republished at most when the anchors changed:
adds and removals only leave it stale until then; load and clear publish at once."""
MARKERS_DUTY = 0.05
MARKERS_MAX_PERIOD_S = 3.0
"""Largest share of the time spent publishing markers: rclpy holds the GIL while it converts
the array (2,000 markers at 1,000 anchors: ~0.1-0.3 s here), so after a throttled publish that
took d seconds the next one waits max(MARKERS_PERIOD_S, d / MARKERS_DUTY), at most
MARKERS_MAX_PERIOD_S (the publishes at start, load and clear do not count)."""
RCLError = _rclpy.RCLError  # what rcl's failures raise (rclpy has no public name for it)
# how long a deactivation waits for the service calls running to respond (launch escalates
# SIGINT to SIGTERM after 5 s and to SIGKILL after 5 s more; the shutdown save follows)
SERVICE_DRAIN_S = 5.0
POSE_HISTORY = 512
"""anchor_pose messages kept for matching by stamp."""
SILENT_PUBLISHER_S = 3.0
"""A matched image publisher from which no frame has come for this long (since activation or
the last frame) is named in /diagnostics with the likely cause."""
DEPTH_HISTORY = 30
"""Depth images kept for matching by stamp (1 s at 30 Hz; about 18 MB of 640x480 16UC1)."""


class StartupError(RuntimeError):
    """The node cannot start (model or anchor file unusable); the message says why.

    exit_code: the process's exit code (1: the model, 2: the anchor file, like invalid
    parameters: a setting to fix).
    """

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class LocalizerNode(SensorInputs, AutoKeyframes, AnchorServices, LifecycleNode):
    """The relocalization node (see the module docstring), a managed (lifecycle) node.

    configure: load the model and ``anchor_file``, create the publishers; activate: the
    subscriptions, services, timers and the localize thread go live; deactivate: they stop and
    nothing more is published; cleanup: the model and anchors are released (saved first with
    ``save_on_shutdown``); shutdown: deactivate and save. ``run(managed=False)`` configures and
    activates it at start, as a plain node. ``close()`` before destroying it.
    """

    def __init__(self, command_line: Sequence[str] = (), **node_kwargs: Any) -> None:
        """``command_line``: the arguments rclpy was started with (their params files tell
        another node's wildcard parameters from this node's typos)."""
        # ~/get_logger_levels, ~/set_logger_levels: log levels changed while it runs
        super().__init__(NODE_NAME, enable_logger_service=True, **node_kwargs)
        try:
            self._declare(wildcard_only_names(command_line, self.get_fully_qualified_name()))
        except BaseException:
            self.destroy_node()
            raise

    def _declare(self, foreign: set[str]) -> None:
        """Parameters and what lives as long as the node (locks, callback groups)."""
        self._log = self.get_logger()
        self._answer_invalid_transitions()
        self._settings: NodeSettings | None = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._settings = declare_parameters(self, foreign)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self.localizer: Localizer | None = None
        self.startup_error: StartupError | None = None
        self._outputs: list[Any] = []  # publishers: configure -> cleanup
        self._live: list[Any] = []  # subscriptions, services, timers: activate -> deactivate
        self._worker: Worker[Frame] | None = None
        self._kept_correction: Any = None  # map -> odom over a deactivation (MapOdomBroadcaster)
        self._kept_base_state = ""  # what the latched base pose is, over a deactivation
        self._bond: BondHeartbeat | None = None  # while active
        self._calls = ServiceCalls()  # running service calls, drained on deactivate
        self._deactivating = threading.Lock()
        self._closing = threading.Lock()
        self._closed: bool | None = None  # close()'s result, once it ran
        self._frame_lock = threading.Lock()
        self._repeats: dict[str, tuple[float, int]] = {}
        self._repeats_lock = threading.Lock()
        self._camera_changes: collections.deque[float] = collections.deque()  # when, recent
        self._markers_lock = threading.Lock()
        # one frame at a time through the localizer: the stream's worker or a localize call
        self._localize_lock = threading.Lock()
        self._input_group = MutuallyExclusiveCallbackGroup()
        self._service_group = ReentrantCallbackGroup()
        self._timer_group = MutuallyExclusiveCallbackGroup()
        self._collections = FullCollections()

    # -- lifecycle ---------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure(self.settings)
        except StartupError as e:
            self.startup_error = e
            self._log.error(str(e))
            self._release()
            return TransitionCallbackReturn.FAILURE
        except Exception as e:  # a bug: rclpy's transition would end it silently with exit 1
            self.startup_error = StartupError(f"configure failed: {e!r}", 1)
            self._log.error(f"configure failed:\n{traceback.format_exc()}")
            self._release()
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._activate(self.settings)
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        if not self._save_on_shutdown():
            return TransitionCallbackReturn.FAILURE  # the anchors stay, for another try
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()  # the process's exit code is its result (close() again)
        return TransitionCallbackReturn.SUCCESS

    def _answer_invalid_transitions(self) -> None:
        """rclpy's ``change_state`` service raises on a transition id the current state does
        not have (configure twice, two managers at once): the caller got no answer and the
        exception ended the process. Such a request is answered ``success=False``."""
        service = self._service_change_state
        change_state = service.callback

        def guarded(request: Any, response: Any) -> Any:
            try:
                return change_state(request, response)
            except RCLError as e:
                t = request.transition
                self._log.warning(
                    f"change_state refused: transition {t.id} '{t.label}' is not valid in "
                    f"state {self.lifecycle_state} ({e})"
                )
                response.success = False
                return response

        service.callback = guarded

    @property
    def lifecycle_state(self) -> str:
        """``unconfigured``, ``inactive``, ``active`` or ``finalized`` (or a transition)."""
        return self._state_machine.current_state[1]

    def _configure(self, s: NodeSettings) -> None:
        self.startup_error = None
        self.localizer = self._load_model(s)
        self._load_anchor_file_at_start(s)
        self.stats = FrameStats()
        self._poses: StampedHistory[np.ndarray] = StampedHistory(POSE_HISTORY)
        self._keyframe_waiting: list[Frame] = []  # the worker's (auto_keyframe.KEYFRAME_WAITING)
        self._depths: StampedHistory[Image] = StampedHistory(DEPTH_HISTORY)
        self._depth_counts = {"received": 0, "keyframes": 0}
        self._latest: Frame | None = None
        # the stamps of the last frames taken (twins of any of them are dropped)
        # (stamp, topic kind) of the last frames taken and rejected: a frame of one of their
        # stamps is a twin (sensor_inputs)
        self._taken_stamps: collections.deque[tuple[int, str]] = collections.deque(
            maxlen=TAKEN_STAMPS
        )
        self._rejected_stamps: collections.deque[tuple[int, str]] = collections.deque(
            maxlen=TAKEN_STAMPS
        )
        self._intrinsics: Intrinsics | None = None
        self._undistortion: Undistortion | None = None  # of the latest camera_info
        self._markers = AnchorMarkers()
        self._markers_due = 0.0  # monotonic time the next throttled publish may happen
        self._pose_pub = self._output(PoseStamped, "pose", qos.POSE_QOS)
        self._pose_cov_pub = self._output(
            PoseWithCovarianceStamped, "pose_with_covariance", qos.POSE_QOS
        )
        self._markers_pub = self._output(MarkerArray, "anchors", qos.LATCHED_QOS)
        self._info_pub = self._output(LocalizationInfo, "localization_info", qos.POSE_QOS)
        self._diag_pub = self._output(DiagnosticArray, "/diagnostics", 10)
        self._base_pose_pubs = base_pose.create_publishers(self) if s.base_frame else None
        self._outputs += self._base_pose_pubs or ()

    def _output(self, msg_type: Any, topic: str, profile: Any) -> Any:
        publisher = self.create_publisher(msg_type, topic, profile)
        self._outputs.append(publisher)
        return publisher

    def _activate(self, s: NodeSettings) -> None:
        self._activated_at = time.monotonic()  # before the diagnostics timer reads it
        self.stats.resume()  # the time without a fix counts from now; frames missed while
        # inactive are not a loss
        self._mailbox: Mailbox[Frame] = Mailbox()
        self._worker = Worker(self._mailbox, self._process, self._on_worker_error, "localize")
        self._subscribe_inputs(s)
        self._setup_tf(s)
        self._calls.open()
        for srv_type, name, handler in (
            (AddAnchor, "add_anchor", self._srv_add_anchor),
            (RemoveAnchor, "remove_anchor", self._srv_remove_anchor),
            (Trigger, "clear_anchors", self._srv_clear_anchors),
            (SaveAnchors, "save_anchors", self._srv_save_anchors),
            (LoadAnchors, "load_anchors", self._srv_load_anchors),
            (Localize, "localize", self._srv_localize),
        ):
            service = self.create_service(
                srv_type,
                name,
                self._guarded(name, handler),
                qos_profile=qos.SERVICE_QOS,
                callback_group=self._service_group,
            )
            self._calls.watch(service, name)
            self._live.append(service)
        for period, callback in (
            (DIAGNOSTICS_PERIOD_S, self._publish_diagnostics),
            (MARKERS_PERIOD_S, self._publish_markers),
        ):
            # wall time: with use_sim_time a paused or absent /clock must not silence the
            # health report (seconds_since_fix, lost) or leave the markers stale
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            timer = self.create_timer(period, callback, self._timer_group, clock=steady)
            self._live.append(timer)
        self._collections.install()
        self._publish_markers(force=True)
        self._settle_heap("activated")
        self._settled_after_fix = False
        self._worker.start()
        # last: a lifecycle manager takes the bond for "activated and running"
        self._bond = BondHeartbeat(self, MutuallyExclusiveCallbackGroup())
        self._live += self._bond.entities
        self._log.info(
            f"active: {len(self.localizer.buffer)} anchors in '{s.map_frame}', model "
            f"{s.resolved_model_path()}, listening on {self._image_topic}"
            + (f" and {self._compressed_topic()}" if s.use_compressed else "")
            + (f", depth on {self._depth_topic}" if self._depth_topic else "")
            + f"; geometry.mode {s.geometry.mode} ({s.geometry.features} features)"
        )

    def _settle_heap(self, after: str) -> None:
        """Collect and freeze the long-lived objects (``heap.settle``): full collections then
        visit only what changed since, not the model, the ROS types and every anchor."""
        frozen, seconds = settle()
        ms = seconds * 1e3
        self._log.debug(f"heap settled ({after}): {frozen} objects frozen in {ms:.0f} ms")

    def _subscribe_inputs(self, s: NodeSettings) -> None:
        self._sensor_qos = qos.sensor_qos(s.image_reliability)
        self._qos_problems: dict[str, str] = {}
        self._image_topic = self.resolve_topic_name("image")
        # before any subscription: camera_info and the services read it
        self._images = distortion_mode(s.image_distortion, self._image_topic)
        how = (
            f"auto, from the topic name {self._image_topic}" if s.image_distortion == "auto" else ""
        )
        self._log.info(f"images: {self._images}" + (f" ({how})" if how else ""))
        self._subscribe_sensor(Image, "image", self._on_image)
        if s.use_compressed:
            self._subscribe_sensor(CompressedImage, self._compressed_topic(), self._on_compressed)
        self._subscribe_sensor(CameraInfo, "camera_info", self._on_camera_info)
        for msg_type, topic, callback in (
            (PoseStamped, "anchor_pose", self._on_anchor_pose),
            (PoseWithCovarianceStamped, "initialpose", self._on_initial_pose),
        ):
            self._live.append(
                self.create_subscription(
                    msg_type, topic, callback, qos.POSE_QOS, callback_group=self._input_group
                )
            )
        self._depth_topic = ""
        if s.depth_topic:
            self._subscribe_sensor(Image, s.depth_topic, self._on_depth)
            self._depth_topic = self.resolve_topic_name(s.depth_topic)

    def _compressed_topic(self) -> str:
        """Where compressed frames come from: ``image/compressed`` when it is remapped itself,
        else the image topic's ``/compressed``, as image_transport names it (so that
        ``-r image:=/camera/image_raw`` takes ``/camera/image_raw/compressed``)."""
        remapped = self.resolve_topic_name("image/compressed")
        if remapped != self.resolve_topic_name("image/compressed", only_expand=True):
            return remapped
        return f"{self._image_topic}/compressed"

    def _deactivate(self) -> None:
        """The running service calls answered, then inputs, services and timers gone and the
        localize thread stopped: nothing more is published or changed. One at a time (a signal
        during a manager's deactivation); nothing to do when inactive."""
        with self._deactivating:
            if self._worker is not None or self._live:
                self._stop_everything()

    def _stop_everything(self) -> None:
        if self._bond is not None:  # first, as nav2's servers: the node leaves the bond
            self._bond.break_bond()
            self._bond = None
        running = self._calls.close(SERVICE_DRAIN_S)
        if running:
            self._log.warning(
                f"deactivating with {', '.join(running)} still running after "
                f"{SERVICE_DRAIN_S:.0f} s: a change it makes after now may miss the shutdown save"
            )
        # the services go last: a call that just returned may still be sending its response
        services = [e for e in self._live if isinstance(e, Service)]
        for entity in reversed(self._live):
            if not isinstance(entity, Service):
                destroy_entity(self, entity)
        self._collections.close()
        if self._map_odom is not None:  # kept for the next activation, as AMCL keeps it
            self._kept_correction = self._map_odom.correction()
        if self._base_pose is not None:  # its publishers (and their latched pose) stay
            self._kept_base_state = self._base_pose.state()
        self._map_odom = self._base_pose = None
        if self._worker is not None and not self._worker.stop(timeout=10.0):
            self._log.warning(
                "the localize thread did not stop within 10 s: a keyframe it adds after now "
                "may miss the shutdown save"
            )
        self._worker = None
        self._keyframe_waiting.clear()  # stopped: a frame of before the pause is not added after
        for service in services:
            destroy_entity(self, service)
        self._live.clear()

    def _release(self) -> None:
        for publisher in self._outputs:
            self.destroy_publisher(publisher)
        self._outputs.clear()
        self.localizer = None
        self._kept_correction = None  # cleanup: the next configure starts without map -> odom
        self._kept_base_state = ""  # and without a latched base pose
        release()  # the model and the anchors go: nothing of theirs stays frozen

    def _setup_tf(self, s: NodeSettings) -> None:
        """The TF side: a listener when anything needs the tree, the base pose, map -> odom."""
        self._map_odom: MapOdomBroadcaster | None = None
        self._base_pose: base_pose.BasePosePublisher | None = None
        if not (s.publish_tf or s.base_frame):
            return
        tf = TfListener(
            self,
            MutuallyExclusiveCallbackGroup(),
            self._warn_input,
            ignore=((s.map_frame, s.odom_frame),),
        )
        self._live += tf.entities
        if self._base_pose_pubs is not None:
            self._base_pose = base_pose.BasePosePublisher(
                self._base_pose_pubs,
                tf.buffer,
                s.base_frame,
                self._warn_input,
                state=self._kept_base_state,
            )
        if s.publish_tf:
            self._map_odom = MapOdomBroadcaster(
                self,
                tf.buffer,
                s.map_frame,
                s.odom_frame,
                s.tf_broadcast_rate_hz,
                lambda: self.settings.transform_tolerance_s,
                lambda: self.settings.tf_max_sigma_m,
                lambda: self.settings.tf_two_d,
                self._timer_group,
                self._warn_input,
            )
            tf.on_ignored = self._map_odom.heard
            self._live += self._map_odom.entities
            if self._kept_correction is not None:
                self._map_odom.resume(self._kept_correction)

    def _subscribe_sensor(self, msg_type: Any, topic: str, callback: Callable) -> None:
        """A sensor input with the image_reliability QoS; a publisher it cannot match (a best
        effort one when reliable is asked for) is logged and named in /diagnostics."""
        name = self.resolve_topic_name(topic)

        def incompatible(info: QoSRequestedIncompatibleQoSInfo) -> None:
            policy = qos_policy_name_from_kind(info.last_policy_kind)
            problem = (
                f"a publisher on {name} offers QoS incompatible with image_reliability "
                f"'{self.settings.image_reliability}' (the {policy} policy; "
                f"{info.total_count} such offers so far): it sends this node nothing"
            )
            with self._frame_lock:
                self._qos_problems[name] = problem
            self._warn_input(problem)

        subscription = self.create_subscription(
            msg_type,
            topic,
            callback,
            self._sensor_qos,
            callback_group=self._input_group,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=incompatible),
        )
        self._live.append(subscription)

    # -- start-up and shutdown ---------------------------------------------------------------
    @property
    def settings(self) -> NodeSettings:
        assert self._settings is not None
        return self._settings

    def _load_model(self, s: NodeSettings) -> Localizer:
        path = s.resolved_model_path()
        try:
            loc = Localizer.from_checkpoint(path, s.localizer_config())
        except Exception as e:  # any unreadable checkpoint: say which file and why
            raise StartupError(f"cannot load the model {path}: {e}", 1) from e
        fusion = loc.cfg.fusion
        source = "calibrated" if loc.calibration is not None else "not calibrated, configured"
        self._inference = loc.engine.describe()
        self._log.info(
            f"model {path} (fingerprint {loc.model_fingerprint[:12]}), inference "
            f"{self._inference} (requested backend {s.inference_backend}"
            f"{', symmetric' if loc.cfg.symmetric else ''}); model error "
            f"{fusion.model_position_sigma_m:.2f} m / {fusion.model_rotation_sigma_deg:.1f} deg "
            f"per axis ({source})"
            + (
                f"; translation shrink {shrink.scale} / (1 + (d / {shrink.disagreement_m} m)^2)"
                if (shrink := loc.translation_shrink) is not None
                else ""
            )
            + f"; CPU {this_cpu().describe()}"
        )
        return loc

    def _load_anchor_file_at_start(self, s: NodeSettings) -> None:
        path = s.anchor_file_path()
        stale = remove_stale_temp_files_in(s.anchor_store())
        if path is not None:
            stale += remove_stale_temp_files(path)
        for name in sorted({p.name for p in stale}):
            self._log.info(f"removed {name}, left by a save that was killed")
        if path is None:
            return
        if s.save_on_shutdown:
            self._check_writable(path)
        try:
            exists = path.exists()
        except OSError as e:
            raise StartupError(
                f"anchor_file {path} cannot be checked: {e.strerror or e}", 2
            ) from None
        if not exists:
            self._log.info(f"anchor_file {path} does not exist yet; starting with no anchors")
            return
        try:
            n = self.localizer.load(path)
        except AnchorFileError as e:
            # refusing to start beats running without the map and maybe saving over the file
            raise StartupError(
                f"anchor_file cannot be loaded: {e}; move the file away or set anchor_file to "
                "another path",
                2,
            ) from None
        self._log.info(f"loaded {n} anchors from {path}")

    def _check_writable(self, path: pathlib.Path) -> None:
        """StartupError (exit 2) unless a shutdown save of ``path`` could be written."""
        why = unwritable_reason(path)
        if why:
            raise StartupError(
                f"save_on_shutdown is true but anchor_file {path} cannot be written: {why}", 2
            )

    def close(self) -> bool:
        """Deactivate (if active) and, when configured with save_on_shutdown, save the anchors;
        False when that save failed. Safe to call more than once (the first call's result)."""
        with self._closing:
            if self._closed is None:
                self._deactivate()
                self._closed = self._save_on_shutdown()
            return self._closed

    def _save_on_shutdown(self) -> bool:
        """Save to anchor_file when save_on_shutdown is set (and the node is configured); False
        when that save failed."""
        s = self.settings
        path = s.anchor_file_path()
        if self.localizer is None or not (s.save_on_shutdown and path is not None):
            return True
        try:
            self._ensure_store_for(path)
            _, saved = self.localizer.save_snapshot(path)
        except AnchorFileError as e:
            self._log.error(f"could not save the anchors on shutdown: {e}")
            return False
        self._log.info(f"saved {saved} anchors to {path}")
        return True

    # -- parameters --------------------------------------------------------------------------
    def _on_set_parameters(self, params: Sequence[Any]) -> SetParametersResult:
        # rclpy's own parameters (use_sim_time, ...) are not ours to judge
        changes = {p.name: p.value for p in params if p.name in SPECS_BY_NAME}
        if self._settings is None:  # being declared: each value alone (combination checked after)
            reason = next((r for n, v in changes.items() if (r := check_value(n, v))), None)
        else:
            reason = check_change(changes, self._settings.values())
            path = self._settings.anchor_file_path()
            if not reason and changes.get("save_on_shutdown") is True and path is not None:
                why = unwritable_reason(path)
                reason = why and f"save_on_shutdown: anchor_file {path} cannot be written: {why}"
        if reason:
            if self._settings is not None:
                self._log.warning(f"parameter change refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, params: Sequence[Any]) -> None:
        values = {**self.settings.values(), **{p.name: p.value for p in params}}
        self._settings = NodeSettings.from_values(values)
        # the Localizer reads its config once per call, so swapping it is atomic for a frame
        if self.localizer is not None:
            self.localizer.cfg = self._settings.localizer_config()
        self._log.info("parameters changed: " + ", ".join(f"{p.name}={p.value!r}" for p in params))

    # -- the worker thread -------------------------------------------------------------------
    def _process(self, frame: Frame) -> None:
        try:
            rgb = frame.pinhole_rgb
            with self._localize_lock:
                result = self.localizer.localize(rgb, frame.intrinsics, frame.stamp_ns)
        except ImageError as e:
            self._reject("image", str(e))
            return
        if isinstance(result, Localized):
            if self._publish_pose(result):
                self._publish_tf_outputs(result, frame.frame_id)
            latency_ms = (time.monotonic() - frame.received) * 1e3
            inference = result.timings_ms.get("total")
            self.stats.on_processed(
                True,
                "",
                latency_ms,
                inference,
                method=result.method,
                inliers=result.num_inliers,
                matches=result.num_matches,
                geometric_reason=result.geometric_reason,
            )
        else:
            laps = result.timings_ms  # no "total" when it ended at retrieval
            inference = laps.get("total", sum(laps.values())) if laps else None
            self.stats.on_processed(False, result.reason, 0.0, inference)
        self._publish_info(result, inference)
        if self.settings.auto_keyframe:
            self._maybe_add_keyframe(frame)
        else:
            self._keyframe_waiting.clear()  # turned off: none of them is added later
        if isinstance(result, Localized) and not self._settled_after_fix:
            # what the first localized frame loaded on first use stays too
            self._settled_after_fix = True
            self._settle_heap("first localized frame")

    def _publish_pose(self, result: Localized) -> bool:
        """Publish the pose and its covariance; False when they could not be."""
        frame_id, stamp = result.frame_id, conversions.ns_to_time(result.stamp_ns)
        try:
            pose = conversions.matrix_to_pose_stamped(result.world_from_cam, frame_id, stamp)
            cov = conversions.matrix_to_pose_with_covariance(
                result.world_from_cam, result.covariance, frame_id, stamp
            )
        except ConversionError as e:  # a degenerate fused pose: better nothing than garbage
            self._warn_input(f"pose not published: {e}")
            return False
        self._pose_pub.publish(pose)
        self._pose_cov_pub.publish(cov)
        return True

    def _publish_tf_outputs(self, result: Localized, camera_frame: str) -> None:
        """What the TF tree makes of a published fix: map -> odom and the base's pose."""
        if self._map_odom is not None:
            self._map_odom.on_fix(
                result.world_from_cam, result.covariance, camera_frame, result.stamp_ns
            )
        if self._base_pose is not None:
            self._base_pose.on_fix(
                result.world_from_cam,
                result.covariance,
                camera_frame,
                result.stamp_ns,
                result.frame_id,
            )

    def _publish_info(self, result: Localized | NotLocalized, inference_ms: float | None) -> None:
        msg = LocalizationInfo(localized=result.localized)
        msg.header.frame_id = self.settings.map_frame
        msg.header.stamp = conversions.ns_to_time(result.stamp_ns)
        if isinstance(result, Localized):
            msg.method, msg.reason = result.method, result.geometric_reason
            msg.num_inliers, msg.num_matches = result.num_inliers, result.num_matches
        else:
            msg.reason = result.reason
        msg.anchor_ids = [int(i) for i in result.anchor_ids]
        msg.similarities = [float(v) for v in result.similarities]
        msg.inference_ms = float(inference_ms or 0.0)
        self._info_pub.publish(msg)

    def _on_worker_error(self, error: BaseException) -> None:
        self.stats.on_failed(f"internal error: {error}")
        self._log.error(f"localizing a frame failed: {error!r}")

    # -- outputs -----------------------------------------------------------------------------
    def _publish_markers(self, force: bool = False) -> None:
        """Publish the latched array if the anchors changed since the last one and it is due
        (``MARKERS_PERIOD_S``, ``MARKERS_DUTY``), or at once with ``force``; only the markers of
        new anchors are built."""
        # one at a time: two threads publishing out of order could leave a stale latched array
        with self._markers_lock:
            start = time.monotonic()
            if not force and start < self._markers_due:
                return
            anchors = [(a.id, a.world_from_cam) for a in self.localizer.anchors()]
            if self._markers.sync(anchors, self.settings.map_frame) or force:
                self._markers_pub.publish(self._markers.array())
                if not force:  # the first publish also loads the type support: not counted
                    wait = max(MARKERS_PERIOD_S, (time.monotonic() - start) / MARKERS_DUTY)
                    self._markers_due = start + min(wait, MARKERS_MAX_PERIOD_S)

    def _silent_publisher(self, seconds_since_input: float | None) -> str:
        """Why frames may not come although a publisher of them is matched, once none has
        come for ``SILENT_PUBLISHER_S``: a large frame over best effort is lost whole when the
        publisher's Fast DDS has no large-data transport (docs/node.md), or "" ."""
        waited = seconds_since_input
        if waited is None:
            waited = time.monotonic() - self._activated_at
        if waited < SILENT_PUBLISHER_S:  # frames come: no graph query
            return ""
        topics = [self._image_topic]
        if self.settings.use_compressed:
            topics.append(self._compressed_topic())
        publishers = sum(self.count_publishers(t) for t in topics)
        if publishers == 0:
            return ""
        text = f"{publishers} publisher(s) of {' / '.join(topics)} matched but no frame for "
        text += f"{waited:.0f} s"
        if self.settings.image_reliability != "best_effort":
            return text
        return text + (
            ": if it sends large frames best effort, they are lost without the Fast DDS "
            "large-images profile in its own process (docs/node.md, Large images over best "
            "effort), or both sides reliable"
        )

    def _publish_diagnostics(self) -> None:
        with self._frame_lock:
            intrinsics = describe_camera(self._intrinsics, self._undistortion, self._images)
            counts = dict(self._depth_counts)
            qos_problem = "; ".join(self._qos_problems.values())
        snapshot = self.stats.snapshot()
        qos_problem = qos_problem or self._silent_publisher(snapshot.seconds_since_input)
        depth = "off"
        if self._depth_topic:
            depth = (
                f"{self._depth_topic}: {counts['received']} images received, "
                f"{counts['keyframes']} keyframes with depth"
            )
        status = diagnostic_status(
            snapshot,
            name=f"{self.get_fully_qualified_name().lstrip('/')}: localization",
            hardware_id=self.get_fully_qualified_name(),
            num_anchors=len(self.localizer.buffer),
            image_topic=self._image_topic,
            intrinsics=intrinsics,
            depth=depth,
            inference=self._inference,
            prior=self.localizer.prior_state(),
            tf="off" if self._map_odom is None else self._map_odom.describe(),
            base_pose="off" if self._base_pose is None else self._base_pose.describe(),
            bond="" if self._bond is None else self._bond.describe(),
            tf_missing="" if self._map_odom is None else self._map_odom.missing(),
            tf_conflict="" if self._map_odom is None else self._map_odom.conflict(),
            lost_timeout_s=self.settings.lost_timeout_s,
            lost_error_s=self.settings.lost_error_s,
            input_qos=self.settings.image_reliability,
            qos_problem=qos_problem,
            gc=self._collections.describe(),
            map_failures=self.localizer.map_failures,
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    # -- services ----------------------------------------------------------------------------
    def _guarded(self, name: str, handler: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
        """Wrap a service handler: an unexpected exception becomes a failed response. A
        response's ``num_anchors`` is the count the handler returns (a save's or a load's file),
        else the node's count as the response is sent."""

        @functools.wraps(handler)
        def call(request: Any, response: Any) -> Any:
            accepted = self._calls.begin(name)  # counted until rclpy has sent the response
            try:
                count = None
                if accepted:
                    count = self._run_handler(name, handler, request, response)
                else:  # a deactivation began: its save must not miss this call's change
                    response.success = False
                    response.message = "the node is deactivating or shutting down"
                if hasattr(response, "num_anchors") and self.localizer is not None:
                    live = count is None or not response.success
                    response.num_anchors = len(self.localizer.buffer) if live else count
                if not response.success and not response.message.startswith("not localized"):
                    # (a frame that does not localize is an answer, not a refusal: a client
                    # polling while the robot is lost would fill the log)
                    self._log.warning(f"{name} refused: {response.message}")
            except BaseException:
                self._calls.answered(name)  # rclpy sends no response after a raise
                raise
            return response

        return call

    def _run_handler(
        self, name: str, handler: Callable[[Any, Any], Any], request: Any, response: Any
    ) -> int | None:
        try:
            return handler(request, response)
        except Exception as e:  # a bug must not take the executor thread down
            self._log.error(f"{name}: internal error: {e!r}")
            response.success, response.message = False, f"internal error: {e!r}"
            return None
