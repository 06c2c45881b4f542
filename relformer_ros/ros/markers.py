"""RViz markers of the anchor buffer: one arrow along each anchor camera's viewing axis, and its id.

The array starts with a DELETEALL marker, so a republished (latched) array replaces the old
one in RViz and removed anchors disappear. ``AnchorMarkers`` keeps each anchor's two markers
from one array to the next, so a change builds only the markers of the anchors it added.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from relformer_ros.data.message_edge import poses_to_xyzw
from relformer_ros.ros.conversions import pose_to_matrix

ARROW_NS = "anchors"
LABEL_NS = "anchor_ids"
ARROW_LENGTH_M = 0.3

# An ARROW marker points along its own +x; an optical camera looks along +z (REP 103), so the
# marker pose is the camera pose turned by -90° about y (x -> z).
_CAM_FROM_ARROW = np.array(
    [[0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


def anchor_markers(anchors: Iterable[tuple[int, np.ndarray]], frame_id: str) -> MarkerArray:
    """MarkerArray of (anchor id, (4, 4) world_from_cam) pairs in ``frame_id``."""
    header = Header(frame_id=frame_id)  # stamp 0: "the latest", markers are not a stream
    markers = [Marker(header=header, action=Marker.DELETEALL)]
    for pair in _pairs(list(anchors), header):
        markers += pair
    return MarkerArray(markers=markers)


def _pairs(anchors: Sequence[tuple[int, np.ndarray]], header: Header) -> list[list[Marker]]:
    """The arrow and the id label of each anchor (the quaternions of all in one batch: one
    conversion per marker costs ~1 ms, 2 s for 1,000 anchors)."""
    if not anchors:
        return []
    world_from_cam = np.stack([np.asarray(pose, np.float64) for _, pose in anchors])
    arrows = _ros_poses(world_from_cam @ _CAM_FROM_ARROW)
    labels = _ros_poses(world_from_cam)
    out = []
    for (anchor_id, _), arrow_pose, label_pose in zip(anchors, arrows, labels, strict=True):
        arrow = Marker(header=header, ns=ARROW_NS, id=int(anchor_id), type=Marker.ARROW)
        arrow.action = Marker.ADD
        arrow.pose = arrow_pose
        arrow.scale = Vector3(x=ARROW_LENGTH_M, y=0.03, z=0.03)
        arrow.color = ColorRGBA(r=0.1, g=0.6, b=1.0, a=0.9)
        label = Marker(header=header, ns=LABEL_NS, id=int(anchor_id))
        label.type, label.action = Marker.TEXT_VIEW_FACING, Marker.ADD
        label.pose = label_pose
        label.pose.position.z += 0.1
        label.scale.z = 0.08
        label.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=0.9)
        label.text = str(anchor_id)
        out.append([arrow, label])
    return out


def _ros_poses(matrices: np.ndarray) -> list[Pose]:
    """geometry_msgs Poses of (N, 4, 4) rigid poses (quaternion sign as ``matrix_to_pose``)."""
    t, q_xyzw = poses_to_xyzw(matrices)
    return [
        Pose(
            position=Point(x=p[0], y=p[1], z=p[2]),
            orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        for q, p in zip(q_xyzw.tolist(), t.tolist(), strict=True)
    ]


class AnchorMarkers:
    """The markers of an anchor set, kept per anchor between arrays (not thread-safe)."""

    def __init__(self) -> None:
        self._frame_id = ""
        self._by_id: dict[int, tuple[np.ndarray, list[Marker]]] = {}

    def sync(self, anchors: Sequence[tuple[int, np.ndarray]], frame_id: str) -> bool:
        """Follow ``anchors`` ((id, world_from_cam) pairs): build the markers of anchors not
        seen before (or whose pose is another), drop those gone; True when anything changed."""
        if frame_id != self._frame_id:
            self._frame_id, self._by_id = frame_id, {}
        old, self._by_id = self._by_id, {}
        new = []
        for anchor_id, pose in anchors:
            kept = old.pop(int(anchor_id), None)
            if kept is None or not (kept[0] is pose or np.array_equal(kept[0], pose)):
                new.append((int(anchor_id), pose))
                kept = (pose, [])
            self._by_id[int(anchor_id)] = kept
        for (anchor_id, pose), pair in zip(
            new, _pairs(new, Header(frame_id=frame_id)), strict=True
        ):
            self._by_id[anchor_id] = (pose, pair)
        return bool(new) or bool(old)

    def array(self) -> MarkerArray:
        """The whole latched array: DELETEALL, then each anchor's arrow and label."""
        markers = [Marker(header=Header(frame_id=self._frame_id), action=Marker.DELETEALL)]
        for _, pair in self._by_id.values():
            markers += pair
        return MarkerArray(markers=markers)


def arrow_to_world_from_cam(marker: Marker) -> np.ndarray:
    """The anchor pose an arrow marker shows (the inverse of ``anchor_markers``)."""
    return pose_to_matrix(marker.pose) @ np.linalg.inv(_CAM_FROM_ARROW)
