"""Named QoS profiles of the node's topics and the bag player, each with the reason for it."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def keep_last(depth: int, reliable: bool = True, latched: bool = False) -> QoSProfile:
    """The last ``depth`` samples, reliable or best effort, transient local (``latched``) or
    volatile: every profile below is one of these."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def best_effort(depth: int) -> QoSProfile:
    """Best effort, volatile, the last ``depth`` samples: what camera drivers publish."""
    return keep_last(depth, reliable=False)


# Images and camera info: only the newest frame matters; a late frame is worth less than none,
# so never block or retransmit. Best effort also accepts reliable publishers (cameras, bag play).
SENSOR_QOS = best_effort(1)

# The sensor inputs' reliabilities (the node's image_reliability parameter).
SENSOR_RELIABILITIES = ("best_effort", "reliable")


def reliable(profile: QoSProfile) -> QoSProfile:
    """``profile`` (keep last) with reliable delivery (depth and durability kept)."""
    return keep_last(profile.depth, latched=profile.durability == DurabilityPolicy.TRANSIENT_LOCAL)


def sensor_qos(reliability: str) -> QoSProfile:
    """The sensor inputs' profile: ``SENSOR_QOS``, or with ``"reliable"`` the same keep-last-1
    history delivered reliably. Reliable lets a reliable publisher resend the lost fragments of
    a large frame (no Fast DDS profile needed), but it matches only reliable publishers: a
    best-effort camera driver is then refused by DDS (incompatible QoS) and sends nothing."""
    if reliability not in SENSOR_RELIABILITIES:
        raise ValueError(
            f"reliability {reliability!r} is not one of {', '.join(SENSOR_RELIABILITIES)}"
        )
    return SENSOR_QOS if reliability == "best_effort" else reliable(SENSOR_QOS)


# Pose outputs and anchor_pose inputs: low rate and each one counts (evaluators, fusion), so
# deliver reliably with a short queue that absorbs a slow subscriber without unbounded memory.
POSE_QOS = keep_last(10)

# The bag player's recording of a node's poses (eval --live): the reliability its publishers
# offer (as ros2 bag record), a deep queue so that a burst is never dropped on our side.
RECORD_QOS = keep_last(100)
RECORD_BEST_EFFORT_QOS = keep_last(100, reliable=False)

# The robot base's pose, as AMCL's amcl_pose: transient local, depth 1, so that a subscriber that
# starts later (nav2_simple_commander's waitUntilNav2Active, a transient-local subscription,
# matches no volatile publisher) gets the latest; volatile subscribers match it too.
BASE_POSE_QOS = keep_last(1, latched=True)

# The node's services: reliable, volatile, as ROS 2's services default, but a deeper request
# queue than its 10 (requests past the queue are dropped by DDS unanswered: operators' scripts
# and several clients at once send more). The queue holds requests, images included, so it is
# bounded too.
SERVICE_QUEUE = 32
SERVICE_QOS = keep_last(SERVICE_QUEUE)

# Anchor markers: state, not a stream. Transient local hands the latest MarkerArray to an RViz
# that starts later (a latched topic), depth 1 because only the current set is meaningful.
LATCHED_QOS = keep_last(1, latched=True)

# Bag replay: reliable, so every subscriber (best effort or reliable) matches, and a queue deep
# enough for bursts at high rate factors; transient local only where the bag recorded it.
PLAYBACK_QOS = keep_last(100)
PLAYBACK_LATCHED_QOS = keep_last(1, latched=True)

# TF, as tf2 uses it: /tf reliable and volatile with a deep queue (bursts of transforms from
# several broadcasters); /tf_static transient local, so a late listener gets every static edge.
TF_QOS = keep_last(100)
TF_STATIC_QOS = keep_last(100, latched=True)

# /clock from the bag player: reliable keep-last-1 matches rclpy's best-effort time source and
# reliable listeners alike; only the newest time matters.
CLOCK_QOS = keep_last(1)
