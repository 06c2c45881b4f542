"""The node freezes its heap with the anchors in it (``relformer_ros.ros.heap.settle``): a
reference cycle anywhere in an anchor or the anchor map would then keep every anchor removed
or replaced alive for good. Here the shipped model's localizer, anchors of the hybrid room
linked in its map, a removal and a reload after the heap was settled."""

from __future__ import annotations

import gc
import weakref

import pytest
from hybrid_room import ADD_S, LOAD_S, render_room, shipped, time_limit

from relformer_ros.ros.heap import settle


@pytest.fixture
def unfrozen():
    yield
    gc.unfreeze()  # what the test froze goes back to the collector for the rest of the session


def test_a_settled_localizer_frees_the_anchors_it_removes_or_replaces(tmp_path, unfrozen):
    room = render_room()
    loc = shipped()
    with time_limit(8 * ADD_S):
        for i in range(0, 16, 2):
            loc.add_anchor(room.frame(0, i)[0], room.sequences[0][i], intrinsics=room.camera)
    assert loc.anchor_map is not None and loc.anchor_map.edges  # anchors linked by matches
    path = loc.save(tmp_path / "anchors.pt")
    settle()
    frozen = gc.get_freeze_count()
    removed = weakref.ref(loc.remove_anchor(list(loc.anchors())[3].id))
    assert removed() is None
    replaced = [weakref.ref(a) for a in loc.anchors()]
    with time_limit(LOAD_S):
        assert loc.load(path) == 8
    assert not any(r() for r in replaced)
    settle()
    # the loaded anchors are frozen now; the old ones were freed, not frozen beside them
    assert gc.get_freeze_count() - frozen < 8 * 100
