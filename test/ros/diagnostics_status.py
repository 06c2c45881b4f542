"""The node's DiagnosticStatus of a ``FrameStats`` snapshot, as the tests read it (no ROS graph)."""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus

from relformer_ros.ros.diagnostics import FrameStats, diagnostic_status


def status_of(
    stats: FrameStats, now: float, **extra: str
) -> tuple[DiagnosticStatus, dict[str, str]]:
    """(the status, its values by key) of ``stats`` at time ``now`` (``extra``: further
    keyword arguments of ``diagnostic_status``)."""
    status = diagnostic_status(
        stats.snapshot(now),
        name="relformer_localizer: localization",
        hardware_id="/relformer_localizer",
        num_anchors=3,
        image_topic="/image",
        intrinsics="none",
        **extra,
    )
    return status, {kv.key: kv.value for kv in status.values}
