"""The anchors' RViz markers: each anchor's arrow shows its pose, the cached set follows adds,
removals and replaced poses while building only the new anchors' markers, and its array is the
one built afresh."""

import numpy as np
from visualization_msgs.msg import Marker

from relformer_ros.geometry.rotations import axis_angle_to_matrix
from relformer_ros.ros.markers import (
    ARROW_NS,
    LABEL_NS,
    AnchorMarkers,
    anchor_markers,
    arrow_to_world_from_cam,
)


def _poses(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        pose = np.eye(4)
        pose[:3, :3] = axis_angle_to_matrix(rng.normal(size=3))
        pose[:3, 3] = rng.uniform(-5, 5, 3)
        out.append((i + 1, pose))
    return out


def _shown(array):
    return {m.id: arrow_to_world_from_cam(m) for m in array.markers if m.ns == ARROW_NS}


def test_arrows_show_the_anchor_poses_after_deleteall():
    anchors = _poses(5)
    array = anchor_markers(anchors, "map")
    assert array.markers[0].action == Marker.DELETEALL
    assert sorted(m.id for m in array.markers if m.ns == LABEL_NS) == [1, 2, 3, 4, 5]
    for anchor_id, pose in anchors:
        np.testing.assert_allclose(_shown(array)[anchor_id], pose, atol=1e-9)


def test_the_cached_set_follows_changes_and_equals_a_fresh_build():
    anchors = _poses(30)
    cache = AnchorMarkers()
    assert cache.sync(anchors, "map")
    before = {m.id: m for m in cache.array().markers if m.ns == ARROW_NS}
    assert not cache.sync(anchors, "map")  # nothing changed: nothing to publish
    moved = anchors[4][1].copy()
    moved[:3, 3] += 1.0
    changed = [a for a in anchors if a[0] not in (2, 9)] + [(31, np.eye(4))]
    changed[3] = (changed[3][0], moved)  # anchor 5, another pose (e.g. another file loaded)
    assert cache.sync(changed, "map")
    after = {m.id: m for m in cache.array().markers if m.ns == ARROW_NS}
    assert 2 not in after and 9 not in after and 31 in after
    assert after[1] is before[1]  # kept, not rebuilt
    fresh = anchor_markers(changed, "map")
    assert [(m.ns, m.id) for m in cache.array().markers] == [(m.ns, m.id) for m in fresh.markers]
    for anchor_id, pose in _shown(fresh).items():
        np.testing.assert_allclose(_shown(cache.array())[anchor_id], pose, atol=1e-12)
    assert cache.sync(changed, "odom")  # another frame: all rebuilt in it
    assert {m.header.frame_id for m in cache.array().markers} == {"odom"}
    assert cache.sync([], "odom") and len(cache.array().markers) == 1
