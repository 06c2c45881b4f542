"""The Localizer facade: anchors in, camera frames in, poses (or a reason) out. No rclpy.

The data path of one frame: preprocess -> backbone once -> retrieve top-k anchors by descriptor
-> one batched relative-pose pass against their stored, pre-projected features -> candidates ->
fusion with covariance (the Relformer prior) -> local features -> matches to the retrieved
anchors -> absolute / relative pose RANSAC + refinement -> verification: the geometric pose when
it verifies, else the prior (``GeometryConfig.mode``), with both pair orders where symmetric
inference is on. A frame stamped shortly after a verified geometric pose takes that pose as its
prior instead of Relformer's (``tracking``) and runs the relative-pose pass only if its
geometric pose does not verify against it. The local features and their matching run on a worker
thread beside the network (OpenCV, NumPy and ONNX Runtime release the GIL), so a frame uses two
cores. Everything per anchor (features, the reference half of the pair projection, descriptor,
local features, its map points) is computed when the anchor is added.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Literal

import numpy as np
import torch

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.localizer.anchor_checks import AnchorLayout
from relformer_ros.localizer.anchor_editing import AnchorEditing
from relformer_ros.localizer.anchor_file_io import AnchorFileIO
from relformer_ros.localizer.anchors import AnchorBuffer, BufferConfig
from relformer_ros.localizer.background import background_executor
from relformer_ros.localizer.fallback import fallback_covariance
from relformer_ros.localizer.fusion import FusedPose, FusionConfig, FusionError, fuse
from relformer_ros.localizer.geometric.anchor_map import (
    AnchorMap,
    Pending,
)
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.geometric.features import FeatureExtractor
from relformer_ros.localizer.geometric.stage import (
    GeometricFailure,
    GeometricPose,
    GeometricStage,
)
from relformer_ros.localizer.geometric.verification import Prior
from relformer_ros.localizer.preprocess import Preprocessor, check_image
from relformer_ros.localizer.prior import PosePrior
from relformer_ros.localizer.retrieval import top_k
from relformer_ros.localizer.tracking import (
    Fix,
    TrackingConfig,
    tracked_candidates,
    tracked_prior,
)
from relformer_ros.model.calibration import Calibration, TranslationShrink, read_calibration
from relformer_ros.model.checkpoint import load_checkpoint
from relformer_ros.model.inference import InferenceBackend, InferenceModel, InferencePrecision
from relformer_ros.model.relformer import Features, Relformer

logger = logging.getLogger(__name__)


GEOMETRIC_METHODS = ("absolute", "relative")
"""The methods of ``Localized`` whose pose the geometric stage verified (else ``relformer``)."""


@dataclasses.dataclass(frozen=True)
class LocalizerConfig:
    """Localizer settings. The node exposes each as a parameter of the same name, except those
    it keeps at these defaults: ``keep_images``, ``thumbnail_size``, ``use_model_calibration``,
    ``buffer.evict`` / ``dedup*`` and the ``fusion`` constants (a model's calibration replaces
    its ``model_*_sigma*``). Two of its defaults differ, measured under a camera stream
    (``relformer_ros.ros.parameters``, ``NODE_THREADS`` / ``NODE_PARALLEL_GEOMETRY``): the node
    runs ``threads`` 1 and ``parallel_geometry`` false, these defaults being for a process
    that only localizes (the benchmarks, the evaluation).

    map_frame: the frame of every anchor pose and every output pose.
    top_k / min_similarity: retrieval (cosine similarity of unit global descriptors).
    threads: torch intra-op threads (0: leave torch's setting).
    inference_precision: compute precision of the network (``auto``: ``bf16_full``, backbone
        and branches in bf16, where the CPU has native bf16, else fp32; ``bf16``: the branches
        only; see ``relformer_ros.model.inference``).
    inference_backend: what runs the backbone: ``auto`` (ONNX Runtime unless the precision is
        ``bf16_full`` or it cannot), ``torch`` or ``onnxruntime`` (``model.inference``).
    model_cache_dir: where the exported ONNX backbone is cached ("": the user cache,
        ``$XDG_CACHE_HOME/relformer_ros/onnx``).
    symmetric: run each (frame, anchor) pair in both orders and average the two estimates
        (``relformer_ros.model.symmetric``) where Relformer's pose is the answer: always with
        ``geometry.mode: relformer``, else only for frames the geometric stage did not verify
        (twice the branch cost on those, the backbone once).
    parallel_geometry: extract and match the local features on the localizer's worker thread
        beside the network (a frame uses two cores); false: the calling thread does it all, in
        turn (one core per frame, the other left to whatever else runs, e.g. image transport).
    feature_dtype: storage precision of anchor features.
    keep_images: store each anchor's model-input image (PNG) so that anchors can be re-encoded
        by another model.
    keyframe_distance_m / keyframe_angle_deg: automatic keyframing thresholds.
    use_model_calibration: take the model's single-prediction error for the covariance from
        its checkpoint's calibration (``relformer-calibrate``) instead of ``fusion``'s
        ``model_position_sigma_m`` / ``model_rotation_sigma_deg`` (which stay the fallback),
        and with symmetric inference its translation shrink, if it has one
        (``model.calibration.TranslationShrink``).
    geometry: the geometric stage (``localizer.geometric.config.GeometryConfig``).
    tracking: when the previous frame's geometric fix is the prior and Relformer's relative
        poses are skipped (``localizer.tracking.TrackingConfig``; hybrid mode, stamped frames).
    """

    map_frame: str = "map"
    top_k: int = 3
    min_similarity: float = 0.0
    threads: int = 2
    inference_precision: InferencePrecision = "auto"
    inference_backend: InferenceBackend = "auto"
    model_cache_dir: str = ""
    symmetric: bool = True
    parallel_geometry: bool = True
    feature_dtype: Literal["float16", "float32"] = "float16"
    keep_images: bool = True
    thumbnail_size: tuple[int, int] = (64, 48)
    keyframe_distance_m: float = 0.5
    keyframe_angle_deg: float = 15.0
    use_model_calibration: bool = True
    buffer: BufferConfig = BufferConfig()
    fusion: FusionConfig = FusionConfig()
    geometry: GeometryConfig = GeometryConfig()
    tracking: TrackingConfig = TrackingConfig()


@dataclasses.dataclass(frozen=True)
class Localized:
    """The pose of one frame (covariance in ROS order x, y, z, rot_x, rot_y, rot_z).

    method: what made the pose: ``absolute`` (2D–3D against the anchors' points), ``relative``
        (generalized relative pose to several anchors) or ``relformer`` (the fused Relformer
        candidates). num_inliers / num_matches: the geometric pose's (0 for ``relformer``);
        geometric_reason: why the geometric stage did not verify (empty when it did or did not
        run). candidates / inliers / position_method / ray_condition describe the Relformer
        fusion (empty candidates when it did not run or failed).
    """

    world_from_cam: np.ndarray
    covariance: np.ndarray
    frame_id: str
    stamp_ns: int
    anchor_ids: tuple[int, ...]
    similarities: tuple[float, ...]
    candidates: np.ndarray
    inliers: np.ndarray
    position_method: str
    ray_condition: float | None
    timings_ms: dict[str, float]
    method: str = "relformer"
    num_inliers: int = 0
    num_matches: int = 0
    geometric_reason: str = ""

    localized = True


@dataclasses.dataclass(frozen=True)
class NotLocalized:
    """Why a frame got no pose: no anchors, similarity too low, or candidates disagree."""

    reason: str
    stamp_ns: int
    anchor_ids: tuple[int, ...] = ()
    similarities: tuple[float, ...] = ()
    timings_ms: dict[str, float] = dataclasses.field(default_factory=dict)

    localized = False


class Localizer(AnchorEditing, AnchorFileIO):
    """Relocalizes camera frames against a buffer of posed anchors (thread-safe).

    Args:
        model: a Relformer model (moved to CPU eval mode here).
        cfg: settings.
        model_fingerprint: identifies the model in anchor files.
    """

    def __init__(
        self,
        model: Relformer,
        cfg: LocalizerConfig | None = None,
        model_fingerprint: str = "",
        calibration: Calibration | None = None,
    ) -> None:
        cfg = cfg or LocalizerConfig()
        self.calibration = calibration if cfg.use_model_calibration else None
        if self.calibration is None and cfg.use_model_calibration:
            logger.warning(
                "the model has no calibration: the covariance uses the configured model error "
                "%.2f m / %.1f deg (relformer-calibrate measures it)",
                cfg.fusion.model_position_sigma_m,
                cfg.fusion.model_rotation_sigma_deg,
            )
        self.cfg = cfg
        if self.cfg.threads > 0:
            torch.set_num_threads(self.cfg.threads)
        self.model = model.eval()
        self.engine = InferenceModel(
            self.model,
            self.cfg.inference_precision,
            backend=self.cfg.inference_backend,
            threads=self.cfg.threads,
            cache_dir=self.cfg.model_cache_dir or None,
        )
        self.model_fingerprint = model_fingerprint
        self.preprocess = Preprocessor(model.cfg)
        self.buffer = AnchorBuffer(self.cfg.map_frame, self.cfg.buffer)
        self.extractor = FeatureExtractor(self.cfg.geometry)
        self.anchor_map = AnchorMap(self.cfg.geometry)
        self.geometric = GeometricStage(self.cfg.geometry, self.anchor_map)
        self._dtype = torch.float16 if self.cfg.feature_dtype == "float16" else torch.float32
        self._lock = threading.RLock()
        # changes to the anchors run one at a time: each commits under ``_lock`` and then
        # recomputes the map points it left pending without it (taken before ``_lock``)
        self._map_writer = threading.Lock()
        self._save_lock = threading.Lock()
        self._layout: AnchorLayout | None = None
        self._prior: PosePrior | None = None
        self._fix: Fix | None = None  # the last verified geometric pose (tracking)
        self._prior_note = "none"
        # local features and matching of a frame run here, beside the network
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="relformer-geometric")
        # anchor files are written here, at a lower CPU priority than the frames
        self._saver = background_executor("relformer-save")
        # a change made with wait=False is matched and its map points recomputed here, at a
        # lower CPU priority than the frames too (the next change waits for them)
        self._mapper = background_executor("relformer-map")
        # what a failed recompute left undone (its map, the points), for the next change to do
        self._owed: tuple[AnchorMap, Pending] | None = None
        self.map_failures = 0  # recomputes that raised (the node's /diagnostics)

    @property
    def cfg(self) -> LocalizerConfig:
        """The settings; the model's calibrated error stands in for the configured one."""
        return self._settings[0]

    @cfg.setter
    def cfg(self, cfg: LocalizerConfig) -> None:
        # Every assignment (the node's parameter changes too) goes through the calibration, so
        # the covariance never falls back to the configured model error of a calibrated model.
        # One attribute holds both settings and shrink: a frame reads them together.
        cal = self.calibration
        if cal is not None:
            fusion = dataclasses.replace(
                cfg.fusion,
                model_position_sigma_m=cal.position_sigma_m,
                model_rotation_sigma_deg=cal.rotation_sigma_deg,
            )
            cfg = dataclasses.replace(cfg, fusion=fusion)
            if cal.symmetric != cfg.symmetric:
                logger.warning(
                    "the model's calibration measured %s predictions, but symmetric is %s: "
                    "recalibrate with relformer-calibrate%s for a matching covariance",
                    "symmetric" if cal.symmetric else "forward",
                    cfg.symmetric,
                    "" if cfg.symmetric else " --forward-only",
                )
        # the calibrated translation shrink (symmetric calibrations only) applies with the
        # calibration: the reported covariance was measured on the shrunk predictions
        shrink = cal.translation_shrink if cal is not None and cfg.symmetric else None
        self._settings = (cfg, shrink)
        if hasattr(self, "geometric"):
            # thresholds apply at once; the feature backend and budget stay those the anchors
            # were extracted with (the node makes them read-only)
            self.anchor_map.cfg = self.geometric.cfg = cfg.geometry

    @property
    def translation_shrink(self) -> TranslationShrink | None:
        """The calibrated translation shrink in use (symmetric inference only), or None."""
        return self._settings[1]

    @classmethod
    def from_checkpoint(
        cls, path: str | os.PathLike, cfg: LocalizerConfig | None = None
    ) -> Localizer:
        """Load the model from a local checkpoint file."""
        model, _, meta = load_checkpoint(path, map_location="cpu")
        return cls(model, cfg, meta["fingerprint"], read_calibration(meta["extra"]))

    # -- localizing --------------------------------------------------------------------------
    def _query_features(self, x: torch.Tensor) -> tuple[Features, np.ndarray]:
        """Backbone features of one model input (3, H, W) and its unit (D,) float64 descriptor."""
        feats = self.engine.extract(x[None], with_global=True)
        desc = feats.global_desc[0].double().numpy()
        return feats, desc / max(np.linalg.norm(desc), 1e-12)

    @torch.no_grad()
    def retrieve(
        self, image: np.ndarray, intrinsics: Intrinsics | None = None
    ) -> tuple[tuple[int, ...], tuple[float, ...]]:
        """(anchor ids, similarities) that ``localize`` would fuse for ``image``, best first.

        Only the backbone and the retrieval run (no relative pose): the pose of the first id is
        the nearest-anchor baseline. Empty when no anchor passes ``min_similarity``.
        """
        _, desc = self._query_features(self.preprocess(image, intrinsics))
        with self._lock:
            rows, sims = top_k(
                desc, self.buffer.descriptors, self.cfg.top_k, self.cfg.min_similarity
            )
            ids = tuple(int(i) for i in self.buffer.stacked_ids[rows])
        return ids, tuple(float(s) for s in sims)

    @torch.no_grad()
    def localize(
        self,
        image: np.ndarray,
        intrinsics: Intrinsics | None = None,
        stamp_ns: int = 0,
        *,
        stream: bool = True,
    ) -> Localized | NotLocalized:
        """Localize one frame (ImageError for unusable images).

        ``stream``: the frame is the camera stream's next; its verified geometric pose is the
        next frames' tracking prior and releases a pose prior (``set_prior``). False: a query
        on the side (the node's ``localize`` service) that neither uses nor changes that state
        (a pose prior still restricts its retrieval).

        Two threads share a frame: this one runs the network (backbone, retrieval, Relformer's
        relative poses and their fusion) and the pose solvers; the localizer's worker extracts
        the local features and matches them to the retrieved anchors meanwhile
        (``parallel_geometry``; off, this thread does it in turn). With symmetric
        inference the swapped pass runs only where Relformer's pose is the answer (geometry
        off, or the geometric stage did not verify); the geometric stage's prior is the forward
        pass's fused pose.
        """
        clock = _Laps()
        if len(self.buffer) == 0:
            return NotLocalized("no anchors", stamp_ns)
        cfg, shrink = self._settings
        local = None
        track = self._tracked(stamp_ns, cfg) if stream else None
        if track is not None:
            result, query = self._localize_tracked(image, intrinsics, track, stamp_ns, cfg, clock)
            if result is not None:
                return result
            local = Future()
            local.set_result((query, 0.0))  # extracted once, booked by the tracked try
        x = self.preprocess(image, intrinsics)
        clock.lap("preprocess")
        if cfg.geometry.mode != "relformer" and local is None:
            local = self._submit(cfg, self._local_features, image, intrinsics)
            clock.skip()  # on this thread (parallel_geometry off) it is booked as local_features
        try:
            return self._localize(x, local, stamp_ns, (cfg, shrink, stream), clock)
        finally:
            if local is not None:
                local.cancel()  # a frame that ended early does not hold the next one up

    def _localize(self, x, local, stamp_ns, settings, clock) -> Localized | NotLocalized:
        cfg, shrink, stream = settings
        geo = cfg.geometry
        feats, desc = self._query_features(x)
        clock.lap("backbone")
        with self._lock:
            retrieved = self._retrieve(desc, cfg)
            if not isinstance(retrieved, str) and local is not None:
                candidates = list(retrieved[0][: geo.candidate_anchors])
                # the candidates' views and points; matching and RANSAC run without the lock
                stage = GeometricStage(geo, self.anchor_map.subset(candidates))
        clock.lap("retrieval")
        if isinstance(retrieved, str):
            return NotLocalized(retrieved, stamp_ns, timings_ms=clock.laps)
        ids, sims, prior_inputs = retrieved
        matched = None if local is None else self._submit(cfg, _matched, stage, local, candidates)
        clock.skip()  # booked as matching
        relformer = (feats, prior_inputs, sims, shrink, cfg, clock)
        fused: FusedPose | str = "not run (geometry.mode: geometric)"
        forward = None
        if geo.mode != "geometric":
            both = cfg.symmetric and geo.mode == "relformer"
            fused, forward = self._relformer(*relformer, both)
        if matched is None:
            return self._result(fused, None, ids, sims, stamp_ns, clock, cfg)
        query, matches, worker_laps = matched.result()
        clock.lap("geometric_wait")
        for name, ms in worker_laps.items():  # added to a tracked try's
            clock.laps[name] = clock.laps.get(name, 0.0) + ms
        geometric = self._solve(stage, query, matches, _prior_of(fused), clock)
        verified = not isinstance(geometric, GeometricFailure)
        if not verified and forward is not None and cfg.symmetric:
            fused, _ = self._relformer(*relformer, True, forward)
        result = self._result(fused, geometric, ids, sims, stamp_ns, clock, cfg)
        if not stream:
            return result
        self._track(result, geometric, query, stamp_ns, cfg)
        if isinstance(result, Localized) and result.method in GEOMETRIC_METHODS:
            self._release_prior(result)
        return result

    def _localize_tracked(self, image, intrinsics, track, stamp_ns, cfg, clock):
        """(the pose of a tracked frame, or None when it does not verify; its local features).

        No network runs: the frame's local features are matched to the anchors the previous
        fix saw and solved against the fix's prior."""
        prior, fix = track
        query = self.extractor(check_image(image), self._camera(image, intrinsics))
        clock.lap("local_features")
        with self._lock:
            candidates = tracked_candidates(fix, self.anchor_map, cfg.geometry.candidate_anchors)
            stage = GeometricStage(cfg.geometry, self.anchor_map.subset(candidates))
        matches = stage.match(query, candidates)
        clock.lap("matching")
        geometric = self._solve(stage, query, matches, prior, clock)
        if isinstance(geometric, GeometricFailure):
            return None, query
        ids = tuple(candidates)
        no_retrieval = (float("nan"),) * len(ids)  # the candidates come from the track
        fused = "not run (tracking: the previous fix is the prior)"
        result = self._result(fused, geometric, ids, no_retrieval, stamp_ns, clock, cfg)
        self._track(result, geometric, query, stamp_ns, cfg)
        return result, query

    def _solve(self, stage, query, matches, prior, clock) -> GeometricPose | GeometricFailure:
        """The geometric stage's pose against ``prior`` (its laps added to the frame's)."""
        laps: dict[str, float] = {}
        geometric = stage.solve(query, matches, prior, laps)
        for name, ms in laps.items():
            clock.laps[name] = clock.laps.get(name, 0.0) + ms
        clock.skip()
        return geometric

    def _tracked(self, stamp_ns: int, cfg: LocalizerConfig) -> tuple[Prior, Fix] | None:
        """(the previous fix as this frame's prior, the fix) in hybrid mode, or None."""
        if cfg.geometry.mode != "hybrid":
            return None
        with self._lock:
            fix = self._fix
        prior = tracked_prior(fix, stamp_ns, cfg.tracking)
        return None if prior is None else (prior, fix)

    def _track(self, result, geometric, query, stamp_ns: int, cfg: LocalizerConfig) -> None:
        """Keep a verified geometric pose (with its anchors and ``query``'s camera) as the next
        frames' prior; any other answer ends the track. A frame stamped shortly before the fix
        (a late one) leaves it alone; one stamped long before it (a replay that loops, a clock
        reset) starts over."""
        late_ns = round(cfg.tracking.max_age_s * 1e9)
        with self._lock:
            if self._fix is not None and 0 < self._fix.stamp_ns - stamp_ns <= late_ns:
                return
            verified = isinstance(result, Localized) and result.method in GEOMETRIC_METHODS
            self._fix = (
                Fix.of(
                    result.world_from_cam,
                    result.covariance,
                    stamp_ns,
                    geometric.anchor_ids,
                    query.camera,
                )
                if verified and stamp_ns > 0
                else None
            )

    def _submit(self, cfg: LocalizerConfig, fn, *args) -> Future:
        """``fn(*args)`` on the worker (``parallel_geometry``) or now, on this thread."""
        if cfg.parallel_geometry:
            return self._worker.submit(fn, *args)
        done: Future = Future()
        try:
            done.set_result(fn(*args))
        except Exception as e:  # raised where the result is taken, as from the worker
            done.set_exception(e)
        return done

    def _local_features(self, image: np.ndarray, intrinsics: Intrinsics | None):
        """(local features of ``image``, milliseconds) on the worker."""
        start = time.perf_counter()
        features = self.extractor(image, self._camera(image, intrinsics))
        return features, (time.perf_counter() - start) * 1e3

    # -- the pose prior ----------------------------------------------------------------------
    def set_prior(self, prior: PosePrior | None) -> None:
        """Restrict retrieval to anchors consistent with ``prior`` until a geometric fix (None:
        lift it)."""
        with self._lock:
            self._prior = prior
            self._prior_note = "none (cleared)" if prior is None else "set"
            if prior is not None:
                self._fix = None  # the robot is where the prior says: no longer tracked

    def prior_state(self) -> str:
        """For diagnostics: the prior and how many anchors it admits, or what ended it."""
        with self._lock:
            prior, note = self._prior, self._prior_note
            if prior is None:
                return note
            inside = 0
            if len(self.buffer):
                inside = int(prior.consistent(self.buffer.world_from_anchor[:, :3, 3]).sum())
            return (
                f"active (stamp {prior.stamp_ns}): {inside} of {len(self.buffer)} anchors within it"
            )

    def _release_prior(self, result: Localized) -> None:
        with self._lock:
            prior = self._prior
            if prior is None:
                return
            gate = float(prior.distances(result.world_from_cam[:3, 3])[0])
            self._prior = None
            self._prior_note = (
                f"released by the {result.method} fix at {result.stamp_ns} "
                f"({gate:.1f} gate units from it)"
            )

    def _retrieve(self, desc: np.ndarray, cfg: LocalizerConfig):
        """(ids, similarities, (rows, projected, features, poses) of the top_k) or a reason
        (lock held)."""
        if len(self.buffer) == 0:
            return "no anchors"
        n = (
            cfg.top_k
            if cfg.geometry.mode == "relformer"
            else max(cfg.top_k, cfg.geometry.candidate_anchors)
        )
        searched = self._searched_rows()
        if isinstance(searched, str):
            return searched
        database = self.buffer.descriptors[searched]
        sub, sims = top_k(desc, database, n, cfg.min_similarity)
        if len(sub) == 0:
            best = float(np.max(database @ desc))
            return f"best similarity {best:.3f} is below {cfg.min_similarity}"
        rows = searched[sub]
        ids = tuple(int(i) for i in self.buffer.stacked_ids[rows])
        k_rows = rows[: cfg.top_k]
        ref = self.buffer.projected_rows(k_rows)
        ref_feats = self.buffer.feature_rows(k_rows) if cfg.symmetric else None
        world_from_anchor = self.buffer.world_from_anchor[k_rows]
        return ids, tuple(float(s) for s in sims), (ref, ref_feats, world_from_anchor)

    def _searched_rows(self) -> np.ndarray | str:
        """Rows of the anchors retrieval may pick (those within the prior, if one is set), or
        why none (lock held)."""
        every = np.arange(len(self.buffer))
        if self._prior is None:
            return every
        distances = self._prior.distances(self.buffer.world_from_anchor[:, :3, 3])
        inside = every[distances <= self._prior.gate_sigmas]
        if len(inside) == 0:
            return (
                f"no anchor within the initial pose prior (of {len(every)}, the nearest is "
                f"{float(distances.min()):.1f} gate units away, the gate "
                f"{self._prior.gate_sigmas})"
            )
        return inside

    def _relformer(self, feats, prior_inputs, sims, shrink, cfg, clock, symmetric, forward=None):
        """(Relformer's fused pose of the top_k anchors or why they do not fuse, the forward
        pass's outputs). symmetric: average both pair orders (``forward``: reuse that pass)."""
        ref, ref_feats, poses = prior_inputs
        query = dataclasses.replace(feats, global_desc=None)
        if forward is None:
            forward = self.engine.relative_pose(query, ref)
        out = forward
        if symmetric:
            out = self.engine.symmetric_relative_pose(query, ref_feats, ref, shrink, forward)
        R, t = out["R"].double().numpy(), out["t"].double().numpy()
        clock.lap("relative_pose")
        frame = self.model.cfg.translation_frame
        weights = np.asarray(sims[: len(poses)])
        try:
            fused = fuse(poses, R, t, frame, weights=weights, cfg=cfg.fusion, similarities=weights)
        except FusionError as e:
            fused = str(e)
        clock.lap("fusion")
        return fused, forward

    def _result(self, fused, geometric, ids, sims, stamp_ns, clock, cfg):
        """The published answer: a verified geometric pose, else the prior (hybrid), else why
        not."""
        geo_ok = geometric is not None and not isinstance(geometric, GeometricFailure)
        reason = geometric.reason if isinstance(geometric, GeometricFailure) else ""
        covariance = None
        if not geo_ok and not isinstance(fused, str) and cfg.geometry.mode == "hybrid":
            covariance = fallback_covariance(fused, geometric, cfg.geometry)
            if isinstance(covariance, str):  # the gross-error gate
                return NotLocalized(covariance, stamp_ns, ids, sims, clock.total())
        if not geo_ok and (isinstance(fused, str) or cfg.geometry.mode == "geometric"):
            parts = [] if geometric is None else [f"geometry: {reason}"]
            if cfg.geometry.mode != "geometric":
                parts.append(f"relformer: {fused}")
            return NotLocalized("; ".join(parts), stamp_ns, ids, sims, clock.total())
        common = dict(frame_id=cfg.map_frame, stamp_ns=stamp_ns, anchor_ids=ids, similarities=sims)
        relformer = (
            {}
            if isinstance(fused, str)
            else dict(
                candidates=fused.candidates,
                inliers=fused.inliers,
                position_method=fused.position_method,
                ray_condition=fused.ray_condition,
            )
        )
        relformer = relformer or dict(
            candidates=np.zeros((0, 4, 4)),
            inliers=np.zeros(0, bool),
            position_method="none",
            ray_condition=None,
        )
        if geo_ok:
            return Localized(
                world_from_cam=geometric.world_from_cam,
                covariance=geometric.covariance,
                timings_ms=clock.total(),
                method=geometric.method,
                num_inliers=geometric.num_inliers,
                num_matches=geometric.num_matches,
                **common,
                **relformer,
            )
        return Localized(
            world_from_cam=fused.world_from_cam,
            covariance=fused.covariance if covariance is None else covariance,
            timings_ms=clock.total(),
            method="relformer",
            num_inliers=0 if geometric is None else geometric.num_inliers,
            num_matches=0 if geometric is None else geometric.num_matches,
            geometric_reason=reason,
            **common,
            **relformer,
        )


def _prior_of(fused: FusedPose | str) -> Prior | None:
    """Relformer's fused pose as the geometric stage's prior (None when it did not fuse)."""
    if isinstance(fused, str):
        return None
    return Prior.from_covariance(fused.world_from_cam, fused.gate_covariance)


def _matched(stage: GeometricStage, local: Future, candidates: list[int]):
    """(the frame's local features, their matches to the candidates, milliseconds per step):
    the worker's part of a frame."""
    query, extraction_ms = local.result()
    start = time.perf_counter()
    matches = stage.match(query, candidates)
    laps = {"local_features": extraction_ms, "matching": (time.perf_counter() - start) * 1e3}
    return query, matches, laps


class _Laps:
    """Milliseconds per named stage, and their total."""

    def __init__(self) -> None:
        self.laps: dict[str, float] = {}
        self._start = self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        """Book the time since the last lap to ``name`` (added to what it already has)."""
        now = time.perf_counter()
        self.laps[name] = self.laps.get(name, 0.0) + (now - self._last) * 1e3
        self._last = now

    def skip(self) -> None:
        """Start the next lap now (time already booked by named stages)."""
        self._last = time.perf_counter()

    def total(self) -> dict[str, float]:
        return {**self.laps, "total": (self._last - self._start) * 1e3}
