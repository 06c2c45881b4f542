"""Synthetic scenes rendered into bags, and the cache that reuses them while the settings match."""

from __future__ import annotations

import dataclasses
import json

from relformer_ros.bags.from_seven_scenes import ConvertOptions
from relformer_ros.bags.synthetic import STAMP_FILE, bags_stamp, cached_synthetic_bags
from relformer_ros.bags.trajectory import read_segments, read_trajectory
from relformer_ros.data.synthetic.generate import RenderConfig
from relformer_ros.data.synthetic.scene import SceneConfig

CFG = RenderConfig(
    width=16,
    height=12,
    num_sequences=2,
    frames_per_sequence=3,
    test_sequences=1,
    write_depth=False,
    scene=SceneConfig(texture_size=32),
)


def test_the_cache_renders_once_and_again_only_when_a_setting_changes(tmp_path):
    cache = tmp_path / "scene"
    options = ConvertOptions(rate_hz=10.0)
    first = cached_synthetic_bags(CFG, 7, cache, options)
    assert not first.reused
    assert [s.role for s in read_segments(first.mapping)] == ["mapping"]
    (query,) = read_segments(first.query)
    assert query.role == "query" and query.count == 3
    assert query.end_ns - query.start_ns == 2 * 100_000_000  # stamped at 10 Hz
    assert len(read_trajectory(first.query, "/ground_truth/pose")) == 3

    again = cached_synthetic_bags(CFG, 7, cache, options)
    assert again.reused and again.segments == first.segments

    for changed in (
        (dataclasses.replace(CFG, width=20), 7, options),  # render config
        (CFG, 8, options),  # seed
        (CFG, 7, ConvertOptions(rate_hz=30.0)),  # bag stamps
    ):
        assert not cached_synthetic_bags(*changed[:2], cache, changed[2]).reused
        assert cached_synthetic_bags(*changed[:2], cache, changed[2]).reused


def test_a_damaged_cache_is_rendered_again(tmp_path):
    cache = tmp_path / "scene"
    cached_synthetic_bags(CFG, 7, cache)
    stamp = json.loads((cache / STAMP_FILE).read_text())
    assert stamp["seed"] == 7 and stamp["render"]["width"] == 16
    (cache / STAMP_FILE).write_text("{truncated")
    assert not cached_synthetic_bags(CFG, 7, cache).reused
    (cache / "query" / "metadata.yaml").unlink()  # e.g. a render stopped half-way
    rebuilt = cached_synthetic_bags(CFG, 7, cache)
    assert not rebuilt.reused and (rebuilt.query / "metadata.yaml").is_file()


def test_unset_camera_overrides_leave_older_stamps_valid():
    """RenderConfig's fx/fy/cx/cy (None: the 7-Scenes camera) are not in the stamp unless set,
    so bags rendered before the fields existed are still reused."""
    options = ConvertOptions(progress=False)
    plain = bags_stamp(RenderConfig(), 1, options)
    assert not {"fx", "fy", "cx", "cy"} & set(plain["render"])
    given = bags_stamp(RenderConfig(fx=200.0, fy=200.0, cx=160.0, cy=120.0), 1, options)
    assert given["render"]["fx"] == 200.0 and given != plain
    # a non-4:3 size records its camera (its default changed: square pixels since 2026-12-17)
    square = bags_stamp(RenderConfig(width=64, height=64), 1, options)
    assert square["render"]["camera"] == RenderConfig(width=64, height=64).intrinsics().to_line()
    assert "camera" not in plain["render"]
