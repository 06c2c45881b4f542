"""RViz markers of the anchor buffer: one arrow along each anchor camera's viewing axis, and its id.

The array starts with a DELETEALL marker, so a republished (latched) array replaces the old
one in RViz and removed anchors disappear. ``AnchorMarkers`` keeps each anchor's two markers
from one array to the next, so a change builds only the markers of the anchors it added.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from geometry_msgs.msg import Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from relformer_ros.ros.conversions import matrix_to_pose, pose_to_matrix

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
    for anchor_id, world_from_cam in anchors:
        markers += _pair(int(anchor_id), world_from_cam, header)
    return MarkerArray(markers=markers)


def _pair(anchor_id: int, world_from_cam: np.ndarray, header: Header) -> list[Marker]:
    """The arrow and the id label of one anchor."""
    arrow = Marker(header=header, ns=ARROW_NS, id=anchor_id, type=Marker.ARROW)
    arrow.action = Marker.ADD
    arrow.pose = matrix_to_pose(np.asarray(world_from_cam) @ _CAM_FROM_ARROW)
    arrow.scale = Vector3(x=ARROW_LENGTH_M, y=0.03, z=0.03)
    arrow.color = ColorRGBA(r=0.1, g=0.6, b=1.0, a=0.9)
    label = Marker(header=header, ns=LABEL_NS, id=anchor_id)
    label.type, label.action = Marker.TEXT_VIEW_FACING, Marker.ADD
    label.pose = matrix_to_pose(world_from_cam)
    label.pose.position.z += 0.1
    label.scale.z = 0.08
    label.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=0.9)
    label.text = str(anchor_id)
    return [arrow, label]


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
        header = Header(frame_id=frame_id)
        old, self._by_id = self._by_id, {}
        changed = False
        for anchor_id, pose in anchors:
            kept = old.pop(int(anchor_id), None)
            if kept is None or not (kept[0] is pose or np.array_equal(kept[0], pose)):
                kept, changed = (pose, _pair(int(anchor_id), pose, header)), True
            self._by_id[int(anchor_id)] = kept
        return changed or bool(old)

    def array(self) -> MarkerArray:
        """The whole latched array: DELETEALL, then each anchor's arrow and label."""
        markers = [Marker(header=Header(frame_id=self._frame_id), action=Marker.DELETEALL)]
        for _, pair in self._by_id.values():
            markers += pair
        return MarkerArray(markers=markers)


def arrow_to_world_from_cam(marker: Marker) -> np.ndarray:
    """The anchor pose an arrow marker shows (the inverse of ``anchor_markers``)."""
    return pose_to_matrix(marker.pose) @ np.linalg.inv(_CAM_FROM_ARROW)
