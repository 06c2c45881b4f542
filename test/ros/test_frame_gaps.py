"""Frames missing by their stamps (FrameGaps) and how /diagnostics reports them (no ROS graph)."""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostics_status import status_of as _status

from relformer_ros.ros.diagnostics import FrameStats
from relformer_ros.ros.frame_gaps import LARGE_FRAME_BYTES, PAUSE_S, WINDOW, FrameGaps

PERIOD_NS = 33_333_333  # 30 Hz
VGA = 640 * 480 * 3


def _feed(gaps: FrameGaps, indices, nbytes: int = VGA, jitter_ns: int = 0, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for i in indices:
        gaps.add(int(i) * PERIOD_NS + int(rng.integers(-jitter_ns, jitter_ns + 1)), nbytes)


def test_a_steady_stream_with_jitter_misses_nothing():
    gaps = FrameGaps()
    _feed(gaps, range(1, 301), jitter_ns=3_000_000)
    report = gaps.report()
    assert report.missing == 0 and not report.warn
    assert abs(report.period_s - PERIOD_NS / 1e9) < 0.004
    assert report.frame_bytes == VGA and report.large_frames


def test_half_the_frames_lost_at_random_is_estimated_within_ten_percent():
    rng = np.random.default_rng(1)
    kept = [i for i in range(1, 1001) if i == 1 or rng.random() < 0.45]
    gaps = FrameGaps()
    _feed(gaps, kept, jitter_ns=2_000_000)
    lost = kept[-1] - len(kept)
    report = gaps.report()
    # the first intervals only learn the period, so a few early gaps go uncounted
    assert 0.9 * lost <= report.missing <= 1.05 * lost
    assert report.warn and 0.45 < report.recent_share < 0.65
    assert abs(report.period_s - PERIOD_NS / 1e9) < 0.004


def test_four_of_five_frames_lost_at_random_are_still_counted():
    rng = np.random.default_rng(4)
    kept = [i for i in range(1, 3001) if i == 1 or rng.random() < 0.2]
    gaps = FrameGaps()
    _feed(gaps, kept, jitter_ns=2_000_000)
    lost = kept[-1] - len(kept)
    assert 0.85 * lost <= gaps.report().missing <= 1.05 * lost


def test_a_single_gap_counts_the_frames_it_spans():
    gaps = FrameGaps()
    _feed(gaps, [*range(1, 21), *range(25, 41)])
    report = gaps.report()
    assert report.missing == 4  # frames 21-24
    assert report.recent_missing == 4 and report.recent_expected == 39


def test_restart_pause_and_repeats_are_not_losses():
    gaps = FrameGaps()
    _feed(gaps, range(1, 31))
    _feed(gaps, range(1, 31))  # a bag replayed again: stamps jump back
    pause = round(PAUSE_S * 1e9 / PERIOD_NS) + 10
    _feed(gaps, range(30 + pause, 60 + pause))  # paused longer than PAUSE_S
    _feed(gaps, [59 + pause])  # a repeated / older stamp
    assert gaps.report().missing == 0


def test_a_new_stream_forgets_the_old_frame_size():
    gaps = FrameGaps()
    _feed(gaps, range(1, 101), nbytes=VGA)
    _feed(gaps, range(1, 4), nbytes=1280 * 720 * 3)  # stamps start over: another stream
    assert gaps.report().frame_bytes == 1280 * 720 * 3


def test_regular_losses_look_like_a_slower_camera():
    """Every third frame kept, for good: from the stamps alone, a 10 Hz camera. Its intervals are
    counted as gaps only until they fill most of the window and the period follows (the limit of
    an estimate from stamps; random losses, what transports cause, are counted, above)."""
    gaps = FrameGaps()
    _feed(gaps, [*range(1, 31), *range(33, 1000, 3)])
    report = gaps.report()
    assert report.missing <= 2 * WINDOW and report.recent_missing == 0
    assert abs(report.period_s - 3 * PERIOD_NS / 1e9) < 0.001 and not report.warn


def test_a_camera_whose_rate_changes_loses_nothing():
    """60 Hz, then 1 Hz, then 30 Hz, every frame there: the period is learnt again at each
    change. Before, the 1 Hz frames counted ~59 lost each until they filled the window (150 s),
    a WARN of "~580 of 730 recent frames missing" for a stream that lost none."""
    gaps, t = FrameGaps(), 0
    for period_ns, count in ((16_666_667, 180), (1_000_000_000, 20), (PERIOD_NS, 90)):
        for _ in range(count):
            t += period_ns
            gaps.add(t, VGA)
        report = gaps.report()
        assert report.recent_missing == 0 and not report.warn, (period_ns, report)
        assert abs(report.period_s - period_ns / 1e9) < 0.1 * period_ns / 1e9, report
    assert gaps.report().missing == 0
    # a frame delivered twice (image and image/compressed) is no interval: the period stays
    gaps.add(t, VGA)
    gaps.add(t + PERIOD_NS, VGA)
    assert gaps.report().period_s is not None and gaps.report().missing == 0


def test_nothing_is_counted_before_the_period_is_known():
    gaps = FrameGaps()
    _feed(gaps, [1, 2, 10, 11, 30])
    report = gaps.report()
    assert report.missing == 0 and report.period_s is None and not report.warn


def _stream(stats: FrameStats, indices, nbytes: int) -> None:
    for i in indices:
        stats.on_received(i * PERIOD_NS / 1e9)
        stats.on_stamp(i * PERIOD_NS, nbytes)
    stats.on_processed(True, "", 10.0, 5.0, now=indices[-1] * PERIOD_NS / 1e9, method="absolute")


def test_diagnostics_warn_and_name_the_profile_when_large_frames_go_missing():
    stats = FrameStats()
    rng = np.random.default_rng(2)
    kept = [i for i in range(1, 301) if i < 20 or rng.random() < 0.45]  # as measured at VGA
    _stream(stats, kept, VGA)
    status, values = _status(stats, kept[-1] * PERIOD_NS / 1e9 + 0.1)
    assert status.level == DiagnosticStatus.WARN
    assert "missing" in status.message and "fastdds_large_images.xml" in status.message
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" in status.message
    lost = kept[-1] - len(kept)
    assert 0.9 * lost <= int(values["frames_missing_estimate"]) <= 1.05 * lost
    assert 0.45 < float(values["frames_missing_share_recent"]) < 0.65
    assert abs(float(values["frame_period_ms"]) - 33.3) < 0.5
    assert values["frame_bytes"] == str(VGA)


def test_small_frames_missing_warn_without_the_profile_and_a_full_stream_stays_ok():
    stats = FrameStats()
    rng = np.random.default_rng(3)
    kept = [i for i in range(1, 301) if i < 20 or rng.random() < 0.6]
    _stream(stats, kept, LARGE_FRAME_BYTES - 1)
    status, _ = _status(stats, kept[-1] * PERIOD_NS / 1e9 + 0.1)
    assert status.level == DiagnosticStatus.WARN and "missing" in status.message
    assert "fastdds_large_images" not in status.message

    stats = FrameStats()
    _stream(stats, list(range(1, 301)), VGA)
    status, values = _status(stats, 300 * PERIOD_NS / 1e9 + 0.1)
    assert status.level == DiagnosticStatus.OK and status.message == "localized (absolute)"
    assert values["frames_missing_estimate"] == "0"


def test_over_reliable_inputs_missing_frames_are_blamed_on_a_history_not_the_transport():
    stats = FrameStats()
    rng = np.random.default_rng(4)
    kept = [i for i in range(1, 301) if i < 20 or rng.random() < 0.5]
    _stream(stats, kept, VGA)
    now = kept[-1] * PERIOD_NS / 1e9 + 0.1
    status, values = _status(stats, now, input_qos="reliable")
    assert status.level == DiagnosticStatus.WARN and "missing" in status.message
    assert "over reliable QoS" in status.message and "fastdds_large_images" not in status.message
    assert values["input_qos"] == "reliable" and values["qos_problem"] == ""


def test_a_publisher_the_inputs_cannot_match_is_named_while_no_image_arrives():
    problem = "a publisher on /image offers QoS incompatible with image_reliability 'reliable'"
    status, values = _status(FrameStats(), 1.0, input_qos="reliable", qos_problem=problem)
    assert status.level == DiagnosticStatus.WARN
    assert status.message == f"no image received yet on /image; {problem}"
    assert values["qos_problem"] == problem


def test_no_fix_for_long_turns_warn_then_error_and_a_fix_clears_it():
    stats = FrameStats()
    stats.on_received(0.0)
    stats.on_processed(True, "", 10.0, 5.0, now=0.0, method="absolute")
    levels = {}
    for t in np.arange(0.5, 40.0, 0.5):  # frames keep coming, none localized
        stats.on_received(t)
        stats.on_processed(False, "geometry: 3 inliers", 0.0, 5.0, now=t)
        if t in (4.0, 10.0, 39.5):
            levels[t] = _status(stats, t + 0.1, lost_timeout_s=5.0, lost_error_s=30.0)
    status, _ = levels[4.0]
    assert status.level == DiagnosticStatus.WARN and "no fix for" not in status.message
    status, values = levels[10.0]
    assert status.level == DiagnosticStatus.WARN and status.message.endswith("no fix for 10.1 s")
    assert values["seconds_since_fix"] == "10.1"
    status, _ = levels[39.5]
    assert status.level == DiagnosticStatus.ERROR
    assert status.message.startswith("lost: no fix for 39.6 s (lost_error_s 30); not localized")
    stats.on_received(40.0)
    stats.on_processed(True, "", 10.0, 5.0, now=40.0, method="relformer")
    status, values = _status(stats, 40.1, lost_timeout_s=5.0, lost_error_s=30.0)
    assert status.level == DiagnosticStatus.OK and values["seconds_since_fix"] == "0.1"


def test_a_camera_gone_quiet_after_a_fix_turns_warn_then_error():
    """The last frame was localized, then no image comes: map -> odom goes on from odometry
    alone, so the status must not stay a mere "no image" WARN."""
    stats = FrameStats()
    stats.on_received(0.0)
    stats.on_processed(True, "", 10.0, 5.0, now=0.0, method="absolute")
    status, _ = _status(stats, 3.0, lost_timeout_s=5.0, lost_error_s=30.0)
    assert status.level == DiagnosticStatus.WARN
    assert status.message == "no image on /image for 3.0 s"
    status, _ = _status(stats, 10.0, lost_timeout_s=5.0, lost_error_s=30.0)
    assert status.level == DiagnosticStatus.WARN and status.message.endswith("no fix for 10.0 s")
    status, _ = _status(stats, 31.0, lost_timeout_s=5.0, lost_error_s=30.0)
    assert status.level == DiagnosticStatus.ERROR
    assert status.message == (
        "lost: no fix for 31.0 s (lost_error_s 30); no image on /image for 31.0 s"
    )


def test_frames_that_arrive_but_are_never_processed_after_a_fix_turn_warn_then_error():
    """All rejected (or dropped, or a stuck worker) after a fix: it said OK "localized" for
    ever (seconds_since_fix 59)."""
    stats = FrameStats()
    stats.on_received(0.0)
    stats.on_processed(True, "", 10.0, 5.0, now=0.1, method="absolute")
    for t in range(1, 60):
        stats.on_received(float(t))
        stats.on_rejected("image: 40x30 is not of the calibrated camera 80x60")
    status, _ = _status(stats, 3.0, lost_timeout_s=5.0, lost_error_s=30.0)
    assert status.level == DiagnosticStatus.OK
    status, _ = _status(stats, 10.1, lost_timeout_s=5.0, lost_error_s=30.0)
    assert status.level == DiagnosticStatus.WARN
    assert status.message == (
        "no frame processed since the fix (absolute): image: 40x30 is not of the calibrated "
        "camera 80x60; no fix for 10.0 s"
    )
    status, _ = _status(stats, 59.4, lost_timeout_s=5.0, lost_error_s=30.0)
    assert status.level == DiagnosticStatus.ERROR
    assert status.message.startswith("lost: no fix for 59.3 s (lost_error_s 30); no frame")


def test_a_camera_that_never_sends_turns_warn_then_error_from_the_activation():
    """Before: the time without a fix counted only from the first processed frame, so a camera
    that never sent (or a misconfigured one) stayed a "no image received yet" WARN for ever."""
    stats = FrameStats()
    stats.resume(now=0.0)  # activation
    status, values = _status(stats, 3.0, lost_timeout_s=5.0, lost_error_s=30.0)
    assert status.level == DiagnosticStatus.WARN
    assert status.message == "no image received yet on /image"
    status, _ = _status(stats, 10.0, lost_timeout_s=5.0, lost_error_s=30.0)
    assert status.level == DiagnosticStatus.WARN
    assert status.message == "no image received yet on /image; no fix for 10.0 s"
    status, values = _status(stats, 31.0, lost_timeout_s=5.0, lost_error_s=30.0)
    assert status.level == DiagnosticStatus.ERROR
    assert status.message == (
        "lost: no fix for 31.0 s (lost_error_s 30); no image received yet on /image"
    )
    assert values["seconds_since_fix"] == "31.0"


def test_frames_rejected_from_the_start_turn_error_too():
    stats = FrameStats()
    stats.resume(now=0.0)
    for t in range(1, 40):
        stats.on_received(float(t))
        stats.on_rejected("image: unsupported image encoding '32FC1'")
    status, _ = _status(stats, 39.5, lost_timeout_s=5.0, lost_error_s=30.0)
    assert status.level == DiagnosticStatus.ERROR
    assert status.message == (
        "lost: no fix for 39.5 s (lost_error_s 30); no frame processed yet "
        "(image: unsupported image encoding '32FC1')"
    )
