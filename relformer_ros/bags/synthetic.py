"""Render a synthetic scene straight into rosbag2 bags, or reuse bags made with the same settings.

``record_synthetic`` renders into a temporary 7-Scenes folder and converts it (train split:
``mapping``, test split: ``query``). ``cached_synthetic_bags`` keeps the two bags in a cache
folder next to a stamp of everything they were made from (render config, seed, bag options),
so a second run with the same settings skips rendering, and any change renders them again.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import pathlib
import shutil
import tempfile
from collections.abc import Callable

from relformer_ros.atomic import atomic_write_text
from relformer_ros.bags import layout
from relformer_ros.bags.from_seven_scenes import ConvertOptions, convert_scene
from relformer_ros.bags.writer import check_can_create
from relformer_ros.data.synthetic.generate import RenderConfig, render_scene

logger = logging.getLogger(__name__)

DEFAULT_OPTIONS = ConvertOptions()
STAMP_FILE = "bags_stamp.json"
STAMP_VERSION = 2
"""Bumped whenever what a cache folder holds changes meaning (new topics, a new layout, the
stamps of separate bags in version 2...)."""


@dataclasses.dataclass(frozen=True)
class SyntheticBags:
    """The mapping and query bags of one rendered scene (``reused``: taken from the cache)."""

    mapping: pathlib.Path
    query: pathlib.Path
    segments: tuple[layout.Segment, ...]
    reused: bool


def record_synthetic(
    cfg: RenderConfig,
    seed: int,
    out: str | pathlib.Path,
    *,
    separate_bags: bool = False,
    options: ConvertOptions = DEFAULT_OPTIONS,
    render_dir: str | pathlib.Path | None = None,
    on_frame: Callable[[], None] | None = None,
) -> dict[pathlib.Path, list[layout.Segment]]:
    """Render scene ``seed`` with ``cfg`` and write it as bag(s) at ``out`` (see ``convert_scene``).

    Args:
        render_dir: render the 7-Scenes folder here and keep it (default: a temporary folder).
        on_frame: called after each rendered frame (progress).
    """
    out = pathlib.Path(out)
    check_can_create(out / "mapping" if separate_bags else out)  # before minutes of rendering
    if separate_bags:
        check_can_create(out / "query")
    with tempfile.TemporaryDirectory(prefix="relformer-render-") as tmp:
        scene_dir = pathlib.Path(render_dir) if render_dir else pathlib.Path(tmp)
        render_scene(cfg, scene_dir, seed, on_frame=on_frame)
        return convert_scene(scene_dir, out, separate_bags=separate_bags, options=options)


def bags_stamp(cfg: RenderConfig, seed: int, options: ConvertOptions) -> dict:
    """The JSON-ready record of everything the cached bags depend on."""
    bag_options = {k: v for k, v in dataclasses.asdict(options).items() if k != "progress"}
    for key in ("odometry", "lens"):  # bags cached before the option existed stay valid
        if not bag_options.get(key):
            bag_options.pop(key, None)
    render = dataclasses.asdict(cfg)
    # Explicit camera overrides left unset are not part of the record (stamps written before
    # RenderConfig had them stay valid).
    for key in ("fx", "fy", "cx", "cy"):
        if render.get(key) is None:
            render.pop(key, None)
    if cfg.width * 3 != cfg.height * 4:
        # The default camera of non-4:3 sizes changed on 2026-12-17 (square pixels): such bags
        # record the camera itself, so ones rendered with the old camera are not reused.
        render["camera"] = cfg.intrinsics().to_line()
    stamp = {
        "version": STAMP_VERSION,
        "seed": int(seed),
        "render": render,
        "bags": bag_options,
    }
    return json.loads(json.dumps(stamp))  # tuples -> lists, as read back from the file


def _read_stamp(path: pathlib.Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def cached_synthetic_bags(
    cfg: RenderConfig,
    seed: int,
    cache_dir: str | pathlib.Path,
    options: ConvertOptions = DEFAULT_OPTIONS,
    on_frame: Callable[[], None] | None = None,
) -> SyntheticBags:
    """``cache_dir/mapping`` and ``cache_dir/query`` of scene ``seed`` rendered with ``cfg``.

    Reused when the stamp in ``cache_dir`` equals ``bags_stamp(cfg, seed, options)`` and both
    bags are there; otherwise both are deleted and rendered again. The stamp is written last, so
    an interrupted render is never taken for a complete one.
    """
    from relformer_ros.bags.trajectory import read_segments

    cache = pathlib.Path(cache_dir)
    stamp_path = cache / STAMP_FILE
    mapping, query = cache / "mapping", cache / "query"
    wanted = bags_stamp(cfg, seed, options)
    complete = all((bag / "metadata.yaml").is_file() for bag in (mapping, query))
    if complete and _read_stamp(stamp_path) == wanted:
        segments = (*read_segments(mapping), *read_segments(query))
        logger.info("reusing the bags in %s (same render settings)", cache)
        return SyntheticBags(mapping, query, segments, reused=True)
    if stamp_path.exists() or mapping.exists() or query.exists():
        logger.info("%s was made with other settings (or is incomplete): rendering again", cache)
    stamp_path.unlink(missing_ok=True)
    for bag in (mapping, query):
        shutil.rmtree(bag, ignore_errors=True)
    cache.mkdir(parents=True, exist_ok=True)
    written = record_synthetic(
        cfg, seed, cache, separate_bags=True, options=options, on_frame=on_frame
    )
    if set(written) != {mapping, query}:
        raise ValueError(
            f"scene {seed} needs a mapping and a query pass; got {sorted(map(str, written))} "
            f"(num_sequences {cfg.num_sequences}, test_sequences {cfg.test_sequences})"
        )
    atomic_write_text(stamp_path, json.dumps(wanted, indent=2) + "\n")
    segments = (*written[mapping], *written[query])
    return SyntheticBags(mapping, query, segments, reused=False)
