"""Hybrid localizer accuracy and stage times beside Relformer only, geometric only and baselines.

Run: ``.venv/bin/python benchmarks/bench_hybrid.py [--seeds 2000 ... 2007] [--features orb sift]
[--depth-anchors] [--realdata ../shared/realdata-dev [--realdata-features orb sift]] [--threads N]
[--stamped] [--anchor-error M DEG] [--inference-precision fp32] [--out DIR]``;
``--replay DIR/bench_hybrid.json``
prints the tables of a saved run again. ``--inference-precision`` (default ``auto``: bf16_full
on a CPU with native bf16, fp32 on an AVX2-only one) fixes the network's precision, so fp32's
figures can be had on any CPU; the header line says which ran. ``--stamped``: the synthetic
queries carry their capture times (0.4 s apart), so the localizer's tracking applies (the
method column then says how many frames were tracked); without it every frame is localized on
its own.

Per scene, side by side, every query localized by:

- ``Relformer only`` (``GeometryConfig.mode = "relformer"``), ``geometric (<features>)``
  (``"geometric"``: a frame whose geometric pose does not verify is not localized) and
  ``hybrid (<features>)`` (``"hybrid"``, the default: the verified geometric pose, else the
  Relformer one), one localizer per (scene, feature backend) whose mode is switched between runs;
  with depth anchors (``--depth-anchors`` on the synthetic scenes; always for sets with
  ``depth/``) a second localizer whose anchors carry their depth image, geometric and hybrid;
- ``nearest anchor``: the pose of the top anchor of ``Localizer.retrieve``;
- ``SIFT 5-point``: the plain reference of ``sift_reference.py`` to the top 2 retrieved anchors.

Scenes: the synthetic benchmark's held-out test scenes (``--seeds``, rendered with
``config/render/benchmark.yaml`` into ``data_cache/bench_hybrid/``, reused when present): anchors
every 3rd frame of seq-01..03, queries every 4th frame of seq-04; and every set under
``--realdata`` (skipped with a message when the folder is absent): anchors ``[0::2]``, queries
``[1::2]`` in name order.

Errors: position = distance of the camera centres, rotation = angle of ``R_estᵀ R_true``;
medians over the localized queries, shares within a bound over all queries. Coverage: the share
of poses whose truth lies in the stated 95 % ellipsoid (chi-square, 6 dof, of the 6×6
covariance: δp = c_true − c_est in the world, δr = log(R_true R_estᵀ) about the world axes, as
``localizer.fusion`` and ``geometry.pose_covariance`` define it). Stage times: the median of
each of the localizer's ``timings_ms`` (for the baselines: ``retrieval`` is the whole
``Localizer.retrieve`` call, the SIFT reference's ``local_features`` the query's SIFT and its
``geometric_pose`` matching, 5-point RANSAC and ray intersection; anchors' SIFT is precomputed).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import hashlib
import json
import pathlib
import shutil
import subprocess
import time
import zlib

import cv2
import numpy as np
import torch
import yaml
from bench_localizer import ROOT, cpu_model, load_average
from scipy.stats import chi2
from sift_reference import SiftReference, SiftView
from tqdm import tqdm

from relformer_ros.config import from_dict, load_yaml, to_dict
from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.image_io import read_depth, read_rgb
from relformer_ros.data.posed_images import find_posed_image_sets, read_posed_images
from relformer_ros.data.seven_scenes import read_seven_scenes
from relformer_ros.data.synthetic.generate import SCENE_INFO_FILE, RenderConfig, render_scene
from relformer_ros.geometry.errors import position_error, rotation_error_deg
from relformer_ros.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from relformer_ros.localizer.geometric.config import GeometryConfig
from relformer_ros.localizer.localizer import Localizer, LocalizerConfig
from relformer_ros.model.inference import PRECISIONS, resolve_precision
from relformer_ros.weights import default_model_path

STAGES = (
    "preprocess",
    "backbone",
    "retrieval",
    "relative_pose",
    "fusion",
    "local_features",
    "matching",
    "geometric_pose",
    "total",
)
BOUNDS = ((0.05, 1.0), (0.25, 2.0), (0.5, 5.0))
WRONG = (0.5, 5.0)  # a geometric pose further off than this (either) is counted as wrong
METHODS = ("absolute", "relative", "relformer")
CHI2_95_6DOF = float(chi2.ppf(0.95, 6))
RELFORMER, NEAREST, SIFT = "Relformer only", "nearest anchor", "SIFT 5-point"
SYNTHETIC_CONFIG = ROOT / "config" / "render" / "benchmark.yaml"
CACHE = ROOT / "data_cache" / "bench_hybrid"
TEST_SEEDS = list(range(2000, 2008))
QUERY_STEP = 4  # every 4th frame of the test sequence is a query


# -- scenes ------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Case:
    """One scene: its anchors and queries, and whether its anchors also run with depth."""

    name: str
    group: str  # "synthetic" or "realdata"
    anchors: list[PosedFrame]
    queries: list[PosedFrame]
    depth: bool
    stamps_ns: tuple[int, ...] = ()  # the queries' capture times (synthetic scenes), 0: none


def synthetic_scene(seed: int, cache: pathlib.Path = CACHE) -> pathlib.Path:
    """The benchmark scene of ``seed``, rendered into ``cache`` once per (seed, render config)."""
    data = load_yaml(SYNTHETIC_CONFIG)
    cfg = from_dict(RenderConfig, data)
    key = hashlib.sha1(json.dumps(to_dict(cfg), sort_keys=True).encode()).hexdigest()[:10]
    scene = cache / f"synth-{seed}-{key}"
    if (scene / SCENE_INFO_FILE).is_file():
        return scene
    partial = cache / f".partial-{scene.name}"
    shutil.rmtree(partial, ignore_errors=True)
    render_scene(cfg, partial, seed)  # writes SCENE_INFO_FILE last
    partial.rename(scene)
    return scene


def synthetic_case(seed: int, depth: bool) -> Case:
    frames = read_seven_scenes(synthetic_scene(seed), "all")
    by_seq: dict[str, list[PosedFrame]] = {}
    for f in frames:
        by_seq.setdefault(f.sequence, []).append(f)
    anchors = [f for s in ("seq-01", "seq-02", "seq-03") for f in by_seq[s][::3]]
    queries = by_seq["seq-04"][::QUERY_STEP]
    fps = from_dict(RenderConfig, load_yaml(SYNTHETIC_CONFIG)).trajectory.fps
    stamps = tuple(round((1 + QUERY_STEP * j) * 1e9 / fps) for j in range(len(queries)))
    return Case(f"synth-{seed}", "synthetic", anchors, queries, depth, stamps)


def realdata_cases(root: pathlib.Path) -> list[Case]:
    cases = []
    for set_dir in find_posed_image_sets(root):
        frames = read_posed_images(set_dir)
        depth = all(f.depth_path is not None for f in frames[0::2])
        cases.append(Case(set_dir.name, "realdata", frames[0::2], frames[1::2], depth))
    return cases


# -- one query ---------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Outcome:
    """One query under one method (errors NaN and method "" when not localized)."""

    localized: bool
    position_m: float = float("nan")
    rotation_deg: float = float("nan")
    method: str = ""
    inside95: bool | None = None
    timings_ms: dict[str, float] = dataclasses.field(default_factory=dict)
    reason: str = ""


def pose_errors(est: np.ndarray, true: np.ndarray) -> tuple[float, float]:
    return (
        float(position_error(est[:3, 3], true[:3, 3])),
        float(rotation_error_deg(est[:3, :3], true[:3, :3])),
    )


def inside_ellipsoid(est: np.ndarray, cov: np.ndarray, true: np.ndarray) -> bool:
    """Whether ``true`` lies in the 95 % ellipsoid of ``cov`` around ``est`` (an infinite or
    singular covariance covers everything)."""
    dp = true[:3, 3] - est[:3, 3]
    dr = np.asarray(matrix_to_axis_angle(true[:3, :3] @ est[:3, :3].T), dtype=np.float64)
    e = np.concatenate([dp, dr])
    if not np.all(np.isfinite(cov)):
        return True
    try:
        d2 = float(e @ np.linalg.solve(cov, e))
    except np.linalg.LinAlgError:
        return True
    return d2 <= CHI2_95_6DOF


def outcome(result, true: np.ndarray) -> Outcome:
    """The ``Outcome`` of a ``Localized`` / ``NotLocalized``."""
    if not result.localized:
        return Outcome(False, timings_ms=dict(result.timings_ms), reason=result.reason)
    pos, rot = pose_errors(result.world_from_cam, true)
    inside = inside_ellipsoid(result.world_from_cam, result.covariance, true)
    return Outcome(True, pos, rot, result.method, inside, dict(result.timings_ms))


# -- one scene ---------------------------------------------------------------------------------
# GeometryConfig fields set by --geometry KEY=VALUE (the same for every scene and backend)
GEOMETRY_OVERRIDES: dict[str, object] = {}
# --inference-precision: auto runs bf16_full on a CPU with native bf16, fp32 elsewhere
PRECISION = "auto"


def make_localizer(backend: str, threads: int) -> Localizer:
    geometry = from_dict(GeometryConfig, {**GEOMETRY_OVERRIDES, "features": backend})
    cfg = LocalizerConfig(threads=threads, geometry=geometry, inference_precision=PRECISION)
    return Localizer.from_checkpoint(default_model_path(), cfg)


# --anchor-error M DEG: each anchor's pose given moved M metres and turned DEG degrees (random
# direction and axis, the same for every run of a scene), as poses from SLAM or a survey are
ANCHOR_ERROR = (0.0, 0.0)


def given_pose(f: PosedFrame, rng: np.random.Generator) -> np.ndarray:
    """The pose an anchor is added with: the truth, off by ``ANCHOR_ERROR``."""
    pos_m, rot_deg = ANCHOR_ERROR
    if not (pos_m or rot_deg):
        return f.world_from_cam
    shift, axis = rng.normal(size=3), rng.normal(size=3)
    pose = f.world_from_cam.copy()
    turn = axis_angle_to_matrix(axis * np.radians(rot_deg) / np.linalg.norm(axis))
    pose[:3, :3] = np.asarray(turn, dtype=np.float64) @ pose[:3, :3]
    pose[:3, 3] += shift * pos_m / np.linalg.norm(shift)
    return pose


def add_anchors(loc: Localizer, case: Case, depth: bool, label: str) -> dict[int, PosedFrame]:
    """Every anchor of ``case`` into ``loc`` (with its depth image when ``depth``; its pose off
    by ``ANCHOR_ERROR``); id -> frame."""
    ids = {}
    rng = np.random.default_rng(zlib.crc32(case.name.encode()))
    for f in tqdm(case.anchors, desc=f"{case.name} anchors ({label})", leave=False):
        d = read_depth(f.depth_path) if depth else None
        anchor, _ = loc.add_anchor(
            read_rgb(f.image_path), given_pose(f, rng), intrinsics=f.intrinsics, depth=d
        )
        ids[anchor.id] = f
    return ids


def set_mode(loc: Localizer, mode: str) -> None:
    loc.cfg = dataclasses.replace(
        loc.cfg, geometry=dataclasses.replace(loc.cfg.geometry, mode=mode)
    )


# --stamped: the synthetic queries carry their capture times, so tracking applies
STAMPED = False


def run_mode(loc: Localizer, mode: str, case: Case, images: list[np.ndarray], label: str):
    set_mode(loc, mode)
    stamps = case.stamps_ns if STAMPED and case.stamps_ns else (0,) * len(images)
    out = []
    for f, image, stamp in tqdm(
        list(zip(case.queries, images, stamps, strict=True)),
        desc=f"{case.name} {label}",
        leave=False,
    ):
        out.append(outcome(loc.localize(image, f.intrinsics, stamp), f.world_from_cam))
    return out


def run_baselines(
    loc: Localizer, anchors: dict[int, PosedFrame], case: Case, images: list[np.ndarray]
) -> dict[str, list[Outcome]]:
    """Nearest anchor and the SIFT reference, both to the anchors ``loc`` retrieves."""
    sift = SiftReference()
    views: dict[int, SiftView] = {}
    nearest, reference = [], []
    for f, image in tqdm(
        list(zip(case.queries, images, strict=True)), desc=f"{case.name} baselines", leave=False
    ):
        t0 = time.perf_counter()
        ids, _ = loc.retrieve(image, f.intrinsics)
        t_retrieval = (time.perf_counter() - t0) * 1e3
        if not ids:
            nearest.append(Outcome(False, reason="no anchor retrieved"))
            reference.append(Outcome(False, reason="no anchor retrieved"))
            continue
        top = anchors[ids[0]]
        pos, rot = pose_errors(top.world_from_cam, f.world_from_cam)
        times = {"retrieval": t_retrieval, "total": t_retrieval}
        nearest.append(Outcome(True, pos, rot, "", None, times))
        for i in ids[:2]:
            if i not in views:
                views[i] = sift.view(read_rgb(anchors[i].image_path), anchors[i].intrinsics)
        t0 = time.perf_counter()
        query = sift.view(image, f.intrinsics)
        t1 = time.perf_counter()
        pose = sift.pose(query, [(views[i], anchors[i].world_from_cam) for i in ids[:2]])
        t2 = time.perf_counter()
        times = {
            "retrieval": t_retrieval,
            "local_features": (t1 - t0) * 1e3,
            "geometric_pose": (t2 - t1) * 1e3,
        }
        times["total"] = sum(times.values())
        if isinstance(pose, str):
            reference.append(Outcome(False, timings_ms=times, reason=pose))
        else:
            pos, rot = pose_errors(pose, f.world_from_cam)
            reference.append(Outcome(True, pos, rot, "", None, times))
    return {NEAREST: nearest, SIFT: reference}


def run_case(case: Case, backends: list[str], threads: int) -> dict[str, list[Outcome]]:
    """Every method's outcomes on one scene, rows in table order."""
    images = [read_rgb(f.image_path) for f in case.queries]
    rows: dict[str, list[Outcome]] = {}
    for i, backend in enumerate(backends):
        loc = make_localizer(backend, threads)
        anchors = add_anchors(loc, case, False, backend)
        if i == 0:  # Relformer only and the baselines do not depend on the feature backend
            rows[RELFORMER] = run_mode(loc, "relformer", case, images, RELFORMER)
            rows.update(run_baselines(loc, anchors, case, images))
        for mode in ("geometric", "hybrid"):
            label = f"{mode} ({backend})"
            rows[label] = run_mode(loc, mode, case, images, label)
        if case.depth:
            loc = make_localizer(backend, threads)
            add_anchors(loc, case, True, f"{backend}, depth")
            for mode in ("geometric", "hybrid"):
                label = f"{mode} ({backend}, depth anchors)"
                rows[label] = run_mode(loc, mode, case, images, label)
    return rows


# -- summaries ---------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Summary:
    """The figures of one method on a set of queries."""

    queries: int
    localized: int
    median_position_m: float
    median_rotation_deg: float
    within: tuple[int, ...]  # per BOUNDS
    methods: dict[str, int]
    covered: dict[str, tuple[int, int]]  # method -> (inside the 95 % ellipsoid, poses)
    wrong_geometric: dict[str, int]  # absolute / relative -> poses > WRONG off
    geometric: int
    stage_ms: dict[str, float]
    tracked: int = 0  # localized without the network (tracking)


def summarize(outcomes: list[Outcome]) -> Summary:
    done = [o for o in outcomes if o.localized]
    pos = np.array([o.position_m for o in done])
    rot = np.array([o.rotation_deg for o in done])
    within = tuple(int(np.sum((pos <= p) & (rot <= r))) for p, r in BOUNDS)
    methods = {m: sum(o.method == m for o in done) for m in METHODS}
    covered = {
        m: (sum(bool(o.inside95) for o in done if o.method == m), methods[m])
        for m in METHODS
        if any(o.inside95 is not None for o in done if o.method == m)
    }
    geo = [o for o in done if o.method in ("absolute", "relative")]
    wrong = {
        m: sum(o.position_m > WRONG[0] or o.rotation_deg > WRONG[1] for o in geo if o.method == m)
        for m in ("absolute", "relative")
    }
    keys = dict.fromkeys(k for o in outcomes for k in o.timings_ms)
    stage_ms = {
        k: float(np.median([o.timings_ms[k] for o in outcomes if k in o.timings_ms])) for k in keys
    }
    return Summary(
        queries=len(outcomes),
        localized=len(done),
        median_position_m=float(np.median(pos)) if done else float("nan"),
        median_rotation_deg=float(np.median(rot)) if done else float("nan"),
        within=within,
        methods=methods,
        covered=covered,
        wrong_geometric=wrong,
        geometric=len(geo),
        stage_ms=stage_ms,
        tracked=sum("backbone" not in o.timings_ms for o in done if o.method),
    )


def pooled(results: dict[str, dict[str, list[Outcome]]], names: list[str]):
    """Row label -> the outcomes of the scenes ``names`` together (labels in first-seen order)."""
    rows: dict[str, list[Outcome]] = {}
    for name in names:
        for label, outcomes in results[name].items():
            rows.setdefault(label, []).extend(outcomes)
    return rows


# -- tables ------------------------------------------------------------------------------------
def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.0f} %" if n else "–"


def _error(s: Summary) -> str:
    if not s.localized:
        return "–"
    return f"{s.median_position_m:.3f} m / {s.median_rotation_deg:.2f}°"


def accuracy_table(rows: dict[str, list[Outcome]]) -> str:
    bounds = " | ".join(f"≤ {p:g} m, {r:g}°" for p, r in BOUNDS)
    head = (
        f"| method | localized | median error | {bounds} | absolute / relative / relformer | "
        "in 95 % ellipsoid: absolute / relative / relformer | "
        "geometric > 0.5 m or 5° (absolute / relative) |"
    )
    lines = [head, "|" + "---|" * (6 + len(BOUNDS))]
    for label, outcomes in rows.items():
        s = summarize(outcomes)
        n = s.queries
        within = " | ".join(_pct(k, n) for k in s.within)
        if label in (NEAREST, SIFT):
            methods = coverage = wrong = "–"
        else:
            methods = " / ".join(_pct(s.methods[m], s.localized) for m in METHODS)
            if s.tracked:
                methods += f" ({_pct(s.tracked, s.localized)} tracked)"
            coverage = " / ".join(
                f"{_pct(*s.covered[m])} of {s.covered[m][1]}"
                if m in s.covered and s.covered[m][1]
                else "–"
                for m in METHODS
            )
            w = s.wrong_geometric
            wrong = (
                f"{sum(w.values())} of {s.geometric} ({w['absolute']} / {w['relative']})"
                if s.geometric
                else "–"
            )
        lines.append(
            f"| {label} | {s.localized}/{n} ({_pct(s.localized, n)}) | {_error(s)} | {within} | "
            f"{methods} | {coverage} | {wrong} |"
        )
    return "\n".join(lines)


def timing_table(rows: dict[str, list[Outcome]]) -> str:
    """Median ms per stage: ``STAGES``, then any other key the localizer reports, then total."""
    medians = {label: summarize(outcomes).stage_ms for label, outcomes in rows.items()}
    extra = dict.fromkeys(k for ms in medians.values() for k in ms if k not in STAGES)
    cols = [*STAGES[:-1], *extra, STAGES[-1]]
    lines = ["| method | " + " | ".join(cols) + " |", "|" + "---|" * (len(cols) + 1)]
    for label, ms in medians.items():
        cells = [f"{ms[c]:.1f}" if c in ms else "–" for c in cols]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def medians_table(results: dict[str, dict[str, list[Outcome]]], names: list[str]) -> str:
    labels = list(pooled(results, names))
    lines = ["| scene | " + " | ".join(labels) + " |", "|" + "---|" * (len(labels) + 1)]
    for name in names:
        cells = [
            _error(summarize(results[name][lb])) if lb in results[name] else "–" for lb in labels
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def machine_header(threads: int) -> str:
    return (
        f"{datetime.datetime.now().astimezone():%Y-%m-%d %H:%M %Z}; {cpu_model()}; "
        f"inference {PRECISION} -> {resolve_precision(PRECISION)}; "
        f"torch {torch.__version__} with {threads} "
        f"threads, OpenCV {cv2.__version__}; load average {load_average()}"
        + (
            f"; anchor poses off by {ANCHOR_ERROR[0]} m / {ANCHOR_ERROR[1]}°"
            if any(ANCHOR_ERROR)
            else ""
        )
    )


def code_version() -> str:
    """The commit, and whether the localizer's files differ from it (``git``; else unknown)."""
    git = ["git", "-C", str(ROOT)]
    try:
        commit = subprocess.run(
            [*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            [*git, "status", "--porcelain", "--", "relformer_ros/localizer"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"commit {commit}" + (" with local changes to the localizer" if dirty else "")


def report_group(title: str, results, names: list[str], machine: str, pool: bool) -> None:
    print(f"\n## {title}\n")
    print("Median position / rotation error over the localized queries, per scene:\n")
    print(medians_table(results, names))
    for name in names:
        case_rows = results[name]
        n = len(next(iter(case_rows.values())))
        print(f"\n### {name} ({n} queries)\n")
        print(accuracy_table(case_rows))
        if not pool:
            print(f"\nMedian milliseconds per stage; {machine}\n")
            print(timing_table(case_rows))
    if pool:
        rows = pooled(results, names)
        n = len(next(iter(rows.values())))
        print(f"\n### All {len(names)} scenes together ({n} queries)\n")
        print(accuracy_table(rows))
        print(f"\nMedian milliseconds per stage; {machine}\n")
        print(timing_table(rows))


def report(results, groups: dict[str, list[str]], machine: str, code: str, seeds, realdata):
    """Print every table: the synthetic scenes (and all of them pooled), then the real sets."""
    print(f"# bench_hybrid: {machine}; code: {code}")
    if groups["synthetic"]:
        title = f"Synthetic test scenes (seeds {', '.join(map(str, seeds))})"
        report_group(title, results, groups["synthetic"], machine, pool=True)
    if groups["realdata"]:
        title = f"Real posed images ({realdata})"
        report_group(title, results, groups["realdata"], machine, pool=False)


def replay(path: pathlib.Path) -> None:
    """Print the tables of a run saved with ``--out`` (its machine line and code, not today's)."""
    saved = json.loads(path.read_text())
    results: dict[str, dict[str, list[Outcome]]] = {}
    groups: dict[str, list[str]] = {"synthetic": [], "realdata": []}
    for name, scene in saved["scenes"].items():
        groups[scene["group"]].append(name)
        results[name] = {
            label: [_outcome_from_json(q) for q in m["queries"]]
            for label, m in scene["methods"].items()
        }
    a = saved["arguments"]
    report(results, groups, saved["machine"], saved["code"], a["seeds"], a["realdata"])


def _outcome_from_json(q: dict) -> Outcome:
    nan = float("nan")
    fields = {**q, "position_m": q["position_m"] if q["position_m"] is not None else nan}
    fields["rotation_deg"] = q["rotation_deg"] if q["rotation_deg"] is not None else nan
    return Outcome(**fields)


# -- output files ------------------------------------------------------------------------------
def write_outputs(out: pathlib.Path, results, cases: list[Case], argv: dict, machine: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    payload = {
        "arguments": {k: v for k, v in argv.items() if k not in ("code", "replay")},
        "machine": machine,
        "code": argv["code"],
        "scenes": {
            c.name: {
                "group": c.group,
                "anchors": [str(f.image_path) for f in c.anchors],
                "queries": [str(f.image_path) for f in c.queries],
                "methods": {
                    label: {
                        "summary": dataclasses.asdict(summarize(outcomes)),
                        "queries": [dataclasses.asdict(o) for o in outcomes],
                    }
                    for label, outcomes in results[c.name].items()
                },
            }
            for c in cases
        },
    }
    text = json.dumps(_finite(payload), indent=1, default=str, allow_nan=False)
    (out / "bench_hybrid.json").write_text(text + "\n")
    plot(out / "bench_hybrid.png", results, [c.name for c in cases])


def _finite(x):
    """``x`` with NaN floats as None (strict JSON)."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def plot(path: pathlib.Path, results, names: list[str]) -> None:
    """Per-scene median position and rotation errors per method, log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(pooled(results, names))
    fig, axes = plt.subplots(2, 1, figsize=(max(8, 0.9 * len(names) + 4) + 3, 8), sharex=True)
    x = np.arange(len(names))
    markers = "os^vD<>pPX*h"
    for j, label in enumerate(labels):
        s = [summarize(results[n][label]) if label in results[n] else None for n in names]
        pos = [v.median_position_m if v and v.localized else np.nan for v in s]
        rot = [v.median_rotation_deg if v and v.localized else np.nan for v in s]
        dx = (j - (len(labels) - 1) / 2) * 0.06
        style = dict(marker=markers[j % len(markers)], color=plt.cm.tab20(j % 20), ls="none")
        axes[0].plot(x + dx, pos, label=label, **style)
        axes[1].plot(x + dx, rot, label=label, **style)
    axes[0].set_ylabel("median position error (m)")
    axes[1].set_ylabel("median rotation error (°)")
    for ax in axes:
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    axes[1].set_xticks(x, names, rotation=30, ha="right")
    axes[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# -- driver ------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="*", default=TEST_SEEDS, help="synthetic scenes")
    p.add_argument("--features", nargs="+", choices=("orb", "sift"), default=["orb"])
    p.add_argument("--depth-anchors", action="store_true", help="synthetic: a depth-anchor row")
    p.add_argument("--realdata", type=pathlib.Path, default=None, help="posed-image sets root")
    p.add_argument(
        "--realdata-features",
        nargs="+",
        choices=("orb", "sift"),
        default=None,
        help="feature backends of the real sets (default: --features)",
    )
    p.add_argument("--threads", type=int, default=LocalizerConfig().threads)
    p.add_argument(
        "--inference-precision",
        choices=PRECISIONS,
        default="auto",
        help="the network's precision (auto: bf16_full where the CPU has native bf16, else fp32;"
        " fp32 gives an AVX2-only CPU's figures on any CPU)",
    )
    p.add_argument(
        "--geometry",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="GeometryConfig overrides, e.g. working_size=1024 max_keypoints=4000",
    )
    p.add_argument(
        "--stamped",
        action="store_true",
        help="stamp the synthetic queries with their capture times (tracking applies)",
    )
    p.add_argument(
        "--anchor-error",
        type=float,
        nargs=2,
        default=(0.0, 0.0),
        metavar=("M", "DEG"),
        help="give each anchor its pose moved M metres and turned DEG degrees (random, seeded "
        "by the scene): anchors from SLAM or a survey; set geometry floor_position_m and "
        "floor_rotation_deg to say it",
    )
    p.add_argument("--out", type=pathlib.Path, default=None, help="write JSON + PNG here")
    p.add_argument(
        "--replay", type=pathlib.Path, default=None, help="print the tables of a saved JSON"
    )
    args = p.parse_args(argv)
    for item in args.geometry:
        key, _, value = item.partition("=")
        GEOMETRY_OVERRIDES[key] = yaml.safe_load(value)
    if args.replay is not None:
        replay(args.replay)
        return
    global STAMPED, PRECISION, ANCHOR_ERROR
    STAMPED, PRECISION = args.stamped, args.inference_precision
    ANCHOR_ERROR = tuple(args.anchor_error)

    started = time.perf_counter()
    version = code_version()  # the code the run imported, before any edits during it
    cases = [synthetic_case(s, args.depth_anchors) for s in tqdm(args.seeds, desc="scenes")]
    real: list[Case] = []
    if args.realdata is not None:
        if args.realdata.is_dir():
            real = realdata_cases(args.realdata)
        else:
            print(f"{args.realdata}: not found, the real-data sets are skipped")
    results = {}
    for case in tqdm(cases + real, desc="benchmark"):
        backends = args.features if case.group == "synthetic" else args.realdata_features
        results[case.name] = run_case(case, backends or args.features, args.threads)

    machine = machine_header(args.threads)
    groups = {"synthetic": [c.name for c in cases], "realdata": [c.name for c in real]}
    report(results, groups, machine, version, args.seeds, args.realdata)
    if args.out is not None:
        argv = {**vars(args), "code": version}
        write_outputs(args.out, results, cases + real, argv, machine)
    print(f"\n{time.perf_counter() - started:.0f} s in all")


if __name__ == "__main__":
    main()
