"""The geometric stage of one frame: match the retrieved anchors, solve, verify, covariance.

query features -> matches to each candidate anchor -> 2D–3D correspondences through the
anchors' points -> absolute pose (PoseLib LO-RANSAC + refinement, Relformer's pose as a
hypothesis) -> verification; where too few 3D points are seen, the generalized relative pose
over the anchors' 2D–2D matches instead. The result says which solver made it.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from relformer_ros.geometry.pose_covariance import absolute_pose_covariance
from relformer_ros.geometry.triangulation import (
    project,
    projection_matrix,
    triangulate_dlt,
    triangulation_angle_deg,
)
from relformer_ros.localizer.geometric.anchor_map import AnchorMap
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.geometric.features import LocalFeatures
from relformer_ros.localizer.geometric.matching import match_many
from relformer_ros.localizer.geometric.solvers import (
    RansacBounds,
    absolute_pose,
    generalized_relative_pose,
    rival_inliers,
)
from relformer_ros.localizer.geometric.verification import Evidence, Prior, rejection


@dataclasses.dataclass(frozen=True)
class GeometricPose:
    """A verified geometric pose (covariance in ROS order, rotations about the map axes)."""

    world_from_cam: np.ndarray
    covariance: np.ndarray
    method: str  # "absolute" or "relative"
    num_inliers: int
    num_matches: int
    rms_px: float
    anchor_ids: tuple[int, ...]


@dataclasses.dataclass(frozen=True)
class GeometricFailure:
    """Why no geometric pose verified (and how many matches there were).

    conflicting_pose: (4, 4) a pose that verified on its own evidence (inliers, residuals,
    spread, σ) and failed only the agreement with Relformer's prior; None otherwise.
    """

    reason: str
    num_inliers: int = 0
    num_matches: int = 0
    conflicting_pose: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class _Correspondences:
    rows: np.ndarray  # (n,) query keypoint rows
    X: np.ndarray  # (n, 3) world points
    sigma: np.ndarray  # (n,) their 1σ, m
    anchor_ids: np.ndarray  # (n,) the anchor each point came from


@dataclasses.dataclass(frozen=True)
class _Fit:
    """The inliers a pose rests on: query pixels, world points and the points' σ."""

    uv: np.ndarray
    X: np.ndarray
    sigma: np.ndarray


@dataclasses.dataclass(frozen=True)
class Matches:
    """A query's matches to the candidate anchors, the anchors with most map points first."""

    anchor_ids: list[int]
    pairs: list[np.ndarray]  # per anchor (M, 2): query row, anchor row
    searched: tuple[int, ...] = ()  # the candidates with local features, in retrieval order


class GeometricStage:
    """Runs the geometric stage against an ``AnchorMap`` (the caller holds its lock)."""

    def __init__(self, cfg: GeometryConfig, anchor_map: AnchorMap) -> None:
        self.cfg = cfg
        self.map = anchor_map

    def bounds(self, key_error: float) -> RansacBounds:
        c = self.cfg
        return RansacBounds(key_error, c.ransac_min_iterations, c.ransac_max_iterations)

    def estimate(
        self,
        query: LocalFeatures,
        candidates: list[int],
        prior: Prior | None,
        timings: dict[str, float] | None = None,
    ) -> GeometricPose | GeometricFailure:
        """The verified pose of ``query`` against the ``candidates`` (anchor ids, best first)."""
        timings = {} if timings is None else timings
        start = time.perf_counter()
        matches = self.match(query, candidates)
        timings["matching"] = (time.perf_counter() - start) * 1e3
        return self.solve(query, matches, prior, timings)

    def match(self, query: LocalFeatures, candidates: list[int]) -> Matches:
        """Matches of ``query`` to the map points of the candidates that have local features
        (the part of the stage that needs no prior: it may run beside the network)."""
        ids = [i for i in candidates if i in self.map]
        return dataclasses.replace(
            self._match(query, ids, with_points_only=True), searched=tuple(ids)
        )

    def solve(
        self,
        query: LocalFeatures,
        matches: Matches,
        prior: Prior | None,
        timings: dict[str, float] | None = None,
    ) -> GeometricPose | GeometricFailure:
        """The verified pose from ``match``'s matches: absolute pose, else relative pose."""
        timings = {} if timings is None else timings
        if not matches.anchor_ids:
            return GeometricFailure("no retrieved anchor has local features")
        start = time.perf_counter()
        c = self._correspondences(matches)
        absolute = GeometricFailure(f"{len(c.rows)} 2D-3D matches < {self.cfg.min_inliers}")
        if len(c.rows) >= self.cfg.min_inliers:
            absolute = self._absolute(query, c, prior)
        timings["geometric_pose"] = (time.perf_counter() - start) * 1e3
        if isinstance(absolute, GeometricPose):
            return absolute
        if absolute.num_inliers >= self.cfg.min_inliers:
            # enough map points were matched and the pose still did not verify: the relative
            # pose would rest on the same matches
            return GeometricFailure(
                f"absolute: {absolute.reason}",
                absolute.num_inliers,
                absolute.num_matches,
                absolute.conflicting_pose,
            )
        if not self.cfg.relative_pose:
            return GeometricFailure(
                f"absolute: {absolute.reason}; relative: off (geometry.relative_pose)",
                absolute.num_inliers,
                absolute.num_matches,
                absolute.conflicting_pose,
            )
        if prior is None:
            # the generalized relative pose has wrong solutions that fit as many matches as the
            # right one (two anchors seeing the same points); only the prior tells them apart
            reason = "relative: no Relformer prior to check a relative pose against"
            return GeometricFailure(
                f"absolute: {absolute.reason}; {reason}", absolute.num_inliers, absolute.num_matches
            )
        start = time.perf_counter()
        all_matches = self._match(query, list(matches.searched), with_points_only=False)
        relative = self._relative(query, all_matches, prior)
        timings["relative_geometry"] = (time.perf_counter() - start) * 1e3
        if isinstance(relative, GeometricPose):
            return relative
        conflicting = absolute.conflicting_pose
        return GeometricFailure(
            f"absolute: {absolute.reason}; relative: {relative.reason}",
            max(absolute.num_inliers, relative.num_inliers),
            max(absolute.num_matches, relative.num_matches),
            relative.conflicting_pose if conflicting is None else conflicting,
        )

    def _match(self, query: LocalFeatures, ids: list[int], with_points_only: bool) -> Matches:
        """Matches to each anchor (only to keypoints with a map point when asked), re-ranked:
        the anchors with the most matches to map points first."""
        feats = [self.map.view(i).features for i in ids]
        has_point = [np.isfinite(self.map.points(i)[:, 0]) for i in ids]
        rows = [np.nonzero(h)[0] for h in has_point] if with_points_only else None
        pairs = match_many(query, feats, self.cfg.ratio_test, rows)
        n3d = [int(h[p[:, 1]].sum()) for h, p in zip(has_point, pairs, strict=True)]
        order = np.argsort(-np.asarray(n3d), kind="stable")
        return Matches([ids[k] for k in order], [pairs[k] for k in order])

    def _correspondences(self, m: Matches) -> _Correspondences:
        """One world point per matched query keypoint (from the best-ranked anchor that has
        one)."""
        parts = []
        for anchor_id, pairs in zip(m.anchor_ids, m.pairs, strict=True):
            X = self.map.points(anchor_id)[pairs[:, 1]]
            ok = np.isfinite(X[:, 0])
            sigma = self.map.sigmas(anchor_id)[pairs[ok, 1]]
            parts.append((pairs[ok, 0], X[ok], sigma, np.full(int(ok.sum()), anchor_id)))
        rows, X, sigma, ids = (np.concatenate(c) for c in zip(*parts, strict=True))
        _, first = np.unique(rows, return_index=True)
        first = np.sort(first)
        return _Correspondences(rows[first], X[first], sigma[first], ids[first])

    def _absolute(self, query, c: _Correspondences, prior) -> GeometricPose | GeometricFailure:
        uv = query.keypoints[c.rows].astype(np.float64)
        hypothesis = None if prior is None else prior.world_from_cam
        bounds = self.bounds(self.cfg.ransac_max_error_px)
        est = absolute_pose(uv, c.X, query.camera, bounds, hypothesis)
        if est is None:
            return GeometricFailure("absolute pose RANSAC found no pose", 0, len(c.rows))
        inl = est.inliers
        ids = tuple(int(i) for i in dict.fromkeys(c.anchor_ids[inl].tolist()))
        fit = _Fit(uv[inl], c.X[inl], c.sigma[inl])
        rival = 0
        if self.cfg.max_rival_share > 0:  # a second pose among the matches this one leaves
            needed = int(np.ceil(self.cfg.max_rival_share * inl.sum()))
            rival = rival_inliers(uv[~inl], c.X[~inl], query.camera, bounds, needed)
        pose = est.world_from_cam
        return self._verified(query, pose, fit, len(c.rows), prior, "absolute", ids, rival)

    def _relative(self, query, m: Matches, prior) -> GeometricPose | GeometricFailure:
        sets = [(i, p) for i, p in zip(m.anchor_ids, m.pairs, strict=True) if len(p) >= 5]
        total = sum(len(p) for _, p in sets)
        if len(sets) < 2:
            return GeometricFailure("fewer than 2 anchors with 5 matches", 0, total)
        views = [self.map.view(i) for i, _ in sets]
        est = generalized_relative_pose(
            [v.world_from_cam for v in views],
            [v.features.camera for v in views],
            [v.features.keypoints[p[:, 1]] for v, (_, p) in zip(views, sets, strict=True)],
            [query.keypoints[p[:, 0]] for _, p in sets],
            query.camera,
            self.bounds(self.cfg.ransac_epipolar_error_px),
            None if prior is None else prior.world_from_cam,
        )
        if est is None:
            return GeometricFailure("generalized relative pose found no pose", 0, total)
        fit, ids = self._two_view_points(query, est.world_from_cam, views, sets, est.inliers)
        if len(fit.uv) < 4:
            return GeometricFailure(f"{len(fit.uv)} relative inliers triangulate", 0, total)
        return self._verified(query, est.world_from_cam, fit, total, prior, "relative", ids)

    def _two_view_points(self, query, world_from_cam, views, sets, inliers):
        """Query pixels and world points of the relative inliers, each triangulated from the
        query (at the estimated pose) and its anchor; only points in front of both."""
        P_q = projection_matrix(query.camera.K, world_from_cam)
        uv_all, X_all, sigma_all, ids, start = [], [], [], [], 0
        for v, (anchor_id, p) in zip(views, sets, strict=True):
            mask = inliers[start : start + len(p)]
            start += len(p)
            p = p[mask]
            if len(p) == 0:
                continue
            P_a = projection_matrix(v.features.camera.K, v.world_from_cam)
            uv_q = query.keypoints[p[:, 0]].astype(np.float64)
            uv_a = v.features.keypoints[p[:, 1]].astype(np.float64)
            P = np.broadcast_to(np.stack([P_q, P_a]), (len(p), 2, 3, 4))
            X = triangulate_dlt(P, np.stack([uv_q, uv_a], axis=1))
            _, dq = project(P_q, X)
            _, da = project(P_a, X)
            ok = np.isfinite(X[:, 0]) & (dq > 0) & (da > 0)
            centres = np.stack([world_from_cam[:3, 3], v.world_from_cam[:3, 3]])
            angle = triangulation_angle_deg(np.broadcast_to(centres, (len(p), 2, 3)), X)
            sigma = self.map.ray_sigma(v, X) / np.sin(np.radians(np.maximum(angle, 1e-3)))
            uv_all.append(uv_q[ok])
            X_all.append(X[ok])
            sigma_all.append(sigma[ok])
            ids.append(anchor_id)
        if not uv_all:
            return _Fit(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0)), ()
        fit = _Fit(np.concatenate(uv_all), np.concatenate(X_all), np.concatenate(sigma_all))
        return fit, tuple(ids)

    def _verified(self, query, pose, fit: _Fit, num_matches, prior, method, ids, rival=0):
        cov, rms = absolute_pose_covariance(
            query.camera.K,
            pose,
            fit.uv,
            fit.X,
            self.cfg.min_pixel_sigma_px,
            fit.sigma,
            self.cfg.max_point_leverage,
        )
        cov = self._stated(cov, len(fit.uv))
        depth = float(np.median((fit.X - pose[:3, 3]) @ pose[:3, 2]))
        diagonal = float(np.hypot(query.camera.width, query.camera.height))
        ev = Evidence(
            pose,
            len(fit.uv),
            num_matches,
            rms,
            fit.uv,
            diagonal,
            depth,
            cov,
            rival,
        )
        why = rejection(ev, prior, self.cfg, strict_prior=method == "relative")
        if why is not None:
            # verified but for the prior: geometry and Relformer contradict each other
            alone = prior is not None and rejection(ev, None, self.cfg) is None
            return GeometricFailure(why, len(fit.uv), num_matches, pose if alone else None)
        cov = self._with_focal_sigma(cov, pose, depth)
        return GeometricPose(pose, cov, method, len(fit.uv), num_matches, rms, ids)

    def _with_focal_sigma(self, cov: np.ndarray, world_from_cam: np.ndarray, depth_m: float):
        """``cov`` with the focal length's uncertainty along the camera's optical axis
        (``focal_sigma_ratio`` of the inliers' median depth: a focal length off by δ moves the
        solved camera along its axis by about δ times the depth). Added after the
        verification, whose σ gate judges the geometry, not the calibration."""
        if self.cfg.focal_sigma_ratio <= 0:
            return cov
        axis = world_from_cam[:3, 2]
        cov = cov.copy()
        cov[:3, :3] += (self.cfg.focal_sigma_ratio * depth_m) ** 2 * np.outer(axis, axis)
        return cov

    def _stated(self, cov: np.ndarray, num_inliers: int) -> np.ndarray:
        """The covariance a pose is verified on: the Gauss–Newton one scaled, widened past
        ``covariance_inlier_cap`` inliers, plus the floor (``_with_focal_sigma`` adds the
        calibration's share to the one it states)."""
        cov = cov * self.cfg.covariance_scale
        cap = self.cfg.covariance_inlier_cap
        if cap > 0 and num_inliers > cap:
            cov = cov * (num_inliers / cap)
        floor = [self.cfg.floor_position_m] * 3 + [np.radians(self.cfg.floor_rotation_deg)] * 3
        return cov + np.diag(np.square(floor))
