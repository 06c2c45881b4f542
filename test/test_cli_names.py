"""A command-line flag that sets a config field is named after it (one name per setting), and
the earlier short spelling still works."""

from __future__ import annotations

import pytest

from relformer_ros.tools import bag, calibrate, demo, evaluate, protocol, render

CASES = [
    (render.build_parser, ["out"], "--num-sequences", "--sequences", "sequences"),
    (render.build_parser, ["out"], "--frames-per-sequence", "--frames", "frames"),
    (demo.build_parser, [], "--num-sequences", "--sequences", "sequences"),
    (demo.build_parser, [], "--frames-per-sequence", "--frames", "frames"),
    (bag.build_parser, ["record-synthetic", "b"], "--num-sequences", "--sequences", "sequences"),
    (bag.build_parser, ["record-synthetic", "b"], "--frames-per-sequence", "--frames", "frames"),
    (evaluate.build_parser, [], "--max-queries-per-scene", "--max-queries", "max_queries"),
    (calibrate.build_parser, ["ckpt", "--root", "r"], "--max-queries-per-scene", "--max-queries",
     "max_queries"),
    (protocol.build_parser, ["seen", "--train-config", "t"], "--max-queries-per-scene",
     "--max-queries", "max_queries"),
]  # fmt: skip


@pytest.mark.parametrize(("parser", "base", "field_flag", "short_flag", "dest"), CASES)
def test_the_field_named_flag_and_its_short_spelling_set_the_same_value(
    parser, base, field_flag, short_flag, dest
):
    by_field = parser().parse_args([*base, field_flag, "7"])
    by_short = parser().parse_args([*base, short_flag, "7"])
    assert getattr(by_field, dest) == getattr(by_short, dest) == 7
