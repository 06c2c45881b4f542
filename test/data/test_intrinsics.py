"""``same_view``: which image sizes are one camera's view rescaled (the node's intake, its
add_anchor, the localizer's warp and the depth alignment all ask it)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from relformer_ros.data.intrinsics import same_view

SIDES = st.integers(16, 4096)
PROPERTY = settings(max_examples=300, derandomize=True, database=None, deadline=None)


@PROPERTY
@given(SIDES, SIDES, st.floats(0.05, 4.0), st.sampled_from([round, math.floor, math.ceil]))
def test_a_rescaled_size_is_the_same_view_however_its_sides_were_rounded(ow, oh, scale, whole):
    w, h = max(1, whole(ow * scale)), max(1, whole(oh * scale))
    assert same_view((w, h), (ow, oh)), (w, h)
    assert same_view((ow, oh), (w, h)), (w, h)


@PROPERTY
@given(SIDES, SIDES, st.data())
def test_a_crop_or_a_padding_of_more_than_the_rounding_is_another_view(ow, oh, data):
    # at one scale, a side off by k pixels is off by more than a pixel of rounding once
    # k > 1 + the longer of the two heights / the width
    k = data.draw(st.integers(2, oh))
    for h in (oh - k, oh + k):
        if h >= 1 and k > 1 + max(h, oh) / ow:
            assert not same_view((ow, h), (ow, oh)), (ow, h)
            assert not same_view((ow, oh), (ow, h)), (ow, h)


def test_the_examples_the_node_meets():
    assert same_view((640, 427), (1536, 1024)) and same_view((640, 426), (1536, 1024))
    assert same_view((1280, 720), (1920, 1080)) and same_view((1920, 1080), (640, 360))
    assert not same_view((640, 476), (640, 480)) and not same_view((1920, 1088), (1920, 1080))
    assert not same_view((480, 640), (640, 480)) and not same_view((64, 64), (640, 480))
