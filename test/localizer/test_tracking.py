"""Tracking: a verified geometric pose is the prior of the next stamped frames, which then run
no network (their local features matched to the anchors the fix saw) and are as accurate as
untracked frames; a frame the track does not carry, an initial pose and a new anchor file go
the untracked way (shipped model, rendered room of ``hybrid_room``)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hybrid_room import ADD_S, LOCALIZE_S, pose_errors, render_room, shipped, time_limit

from relformer_ros.geometry.errors import rotation_error_deg
from relformer_ros.localizer.localizer import LocalizerConfig
from relformer_ros.localizer.prior import PosePrior
from relformer_ros.localizer.tracking import (
    Fix,
    TrackingConfig,
    tracked_candidates,
    tracked_prior,
)

ANCHOR_FRAMES = range(0, 100, 5)
TRACK = (40, 41, 42, 43, 44)  # consecutive frames of the query pass (10 Hz)
STEP_NS = 100_000_000
RELFORMER = "relative_pose"  # the lap of Relformer's branches
DEFAULT = TrackingConfig()


@pytest.fixture(scope="module")
def room():
    return render_room()


@pytest.fixture(scope="module")
def loc(room):
    loc = shipped(LocalizerConfig(threads=2, parallel_geometry=False))
    for i in ANCHOR_FRAMES:
        with time_limit(ADD_S):
            loc.add_anchor(room.frame(0, i)[0], room.sequences[0][i], intrinsics=room.camera)
    return loc


_clock = itertools.count(1)


def _run(loc, room, frames, stamped=True, tracking=DEFAULT, after=None):
    """Results of ``frames`` of the query pass, stamped 0.1 s apart (``stamped``) starting 10 s
    after any earlier run (an old fix carries nothing), or right after ``after``'s last frame."""
    loc.cfg = dataclasses.replace(loc.cfg, tracking=tracking)
    start = after[-1].stamp_ns + STEP_NS if after else next(_clock) * 10 * 10**9
    out = []
    for k, i in enumerate(frames):
        stamp = start + k * STEP_NS if stamped else 0
        with time_limit(LOCALIZE_S):
            out.append(loc.localize(room.frame(1, i)[0], room.camera, stamp))
    return out


def test_the_prior_of_a_fix_grows_with_its_age_and_holds_only_after_it():
    cfg = TrackingConfig(max_age_s=0.5, speed_m_s=2.0, turn_rate_deg_s=40.0)
    fix = Fix(np.eye(4), 10**9, 0.01, 0.1)
    prior = tracked_prior(fix, 10**9 + 250_000_000, cfg)
    assert prior.position_sigma_m == pytest.approx(0.01 + 0.5)
    assert prior.rotation_sigma_deg == pytest.approx(0.1 + 10.0)
    for stamp in (0, 10**9, 10**9 - 1, 10**9 + 500_000_001):
        assert tracked_prior(fix, stamp, cfg) is None
    assert tracked_prior(None, 2 * 10**9, cfg) is None
    assert tracked_prior(fix, 10**9 + 1, TrackingConfig(max_age_s=0.0)) is None


def test_the_candidates_of_a_tracked_frame_are_the_fixs_anchors_that_see_most(loc, room):
    anchor_map = loc.anchor_map
    first = anchor_map.ids[len(anchor_map) // 2]
    pose = anchor_map.view(first).world_from_cam
    named = (first, *anchor_map.neighbours(first)[:4], -5)  # -5: removed since the fix
    assert len(named) == 6
    fix = Fix(pose, 1, 0.01, 0.1, named, room.camera)
    everything = tracked_candidates(fix, anchor_map, 10)
    assert first in everything and set(everything) <= set(named[:-1])
    assert tracked_candidates(fix, anchor_map, 3) == everything[:3]
    away = pose @ np.diag([-1.0, 1.0, -1.0, 1.0])  # turned 180° about the camera's y axis
    assert tracked_candidates(Fix(away, 1, 0.01, 0.1, named, room.camera), anchor_map, 3) == []
    assert tracked_candidates(Fix(pose, 1, 0.01, 0.1, named), anchor_map, 3) == []  # no camera
    assert tracked_candidates(Fix(pose, 1, 0.01, 0.1, (-5,), room.camera), anchor_map, 3) == []


def test_tracked_frames_skip_the_network_and_are_as_accurate_as_untracked_ones(loc, room):
    """The first frame runs the network, the next four run only the geometric stage against
    the anchors the previous fix saw. Their poses are as close to the truth as the untracked
    ones (measured: errors 1.0–5.2 mm / 0.13–0.31 deg against the untracked 1.1–9.8 mm /
    0.06–0.57 deg; bounds: at most 5 mm / 0.3 deg worse)."""
    untracked = _run(loc, room, TRACK, stamped=False)  # no stamps: never tracked
    tracked = _run(loc, room, TRACK)
    assert all(RELFORMER in r.timings_ms for r in untracked)
    assert all(r.method == "absolute" for r in untracked + tracked), [r.method for r in tracked]
    assert RELFORMER in tracked[0].timings_ms and "backbone" in tracked[0].timings_ms
    for r in tracked[1:]:
        assert RELFORMER not in r.timings_ms and "backbone" not in r.timings_ms, r.timings_ms
        assert np.isnan(r.similarities).all() and r.anchor_ids  # no retrieval ran
    for i, a, b in zip(TRACK, untracked, tracked, strict=True):
        true = room.sequences[1][i]
        (pa, ra), (pb, rb) = (
            pose_errors(a.world_from_cam, true),
            pose_errors(b.world_from_cam, true),
        )
        print(
            f"frame {i}: untracked {pa * 1e3:.1f} mm {ra:.3f} deg, "
            f"tracked {pb * 1e3:.1f} mm {rb:.3f} deg"
        )
        assert pb < pa + 0.005 and rb < ra + 0.3
        # the stated σ holds the difference to the untracked pose
        dp, _ = pose_errors(b.world_from_cam, a.world_from_cam)
        assert dp < 3 * np.sqrt(np.trace(b.covariance[:3, :3]))


def test_a_frame_the_track_does_not_carry_runs_relformer(loc, room):
    """The frame of the query pass that faces furthest from frame 40, stamped 0.1 s after it,
    with the turn rate set to 0 and the speed to 0 (the gate allows only the fixes' own σ):
    geometry against the track is refused, Relformer runs, and the pose is the untracked one."""
    poses = room.sequences[1]

    def turn(i: int) -> float:
        return float(rotation_error_deg(poses[i][:3, :3], poses[40][:3, :3]))

    far = max((i for i in range(len(poses)) if i % 5 == 2), key=turn)
    (alone,) = _run(loc, room, (far,), stamped=False)
    assert alone.method == "absolute", alone.reason
    still = TrackingConfig(speed_m_s=0.0, turn_rate_deg_s=0.0)
    first, second = _run(loc, room, (40, far), tracking=still)
    print(f"frame {far}: {turn(far):.1f} deg from frame 40")
    assert first.method == "absolute" and second.method == "absolute"
    assert RELFORMER in second.timings_ms
    dp, dr = pose_errors(second.world_from_cam, alone.world_from_cam)
    assert dp < 0.002 and dr < 0.05


def test_an_initial_pose_or_a_loaded_file_ends_the_track(loc, room, tmp_path):
    done = _run(loc, room, TRACK[:2])
    assert [r.method for r in done] == ["absolute", "absolute"]
    assert RELFORMER not in done[1].timings_ms
    here = done[1].world_from_cam[:3, 3]
    loc.set_prior(PosePrior(here, np.eye(3) * 0.01, radius_m=3.0, gate_sigmas=3.0))
    done += _run(loc, room, TRACK[2:3], after=done)
    assert RELFORMER in done[-1].timings_ms  # the initial pose ended the track
    done += _run(loc, room, TRACK[3:4], after=done)
    assert RELFORMER not in done[-1].timings_ms  # its fix started a new one
    with time_limit(ADD_S):
        loc.load(loc.save(tmp_path / "same.pt"))
    done += _run(loc, room, TRACK[4:5], after=done)
    assert RELFORMER in done[-1].timings_ms


def test_a_replay_that_starts_over_tracks_again(loc, room):
    """Stamps that jump back by more than max_age_s (a looping bag, a clock reset) start a new
    track; a frame stamped just before the fix (a late one) leaves the fix alone."""
    done = _run(loc, room, TRACK[:2])
    assert RELFORMER not in done[1].timings_ms
    loc.cfg = dataclasses.replace(loc.cfg, tracking=DEFAULT)
    with time_limit(LOCALIZE_S):
        late = loc.localize(room.frame(1, 80)[0], room.camera, done[1].stamp_ns - STEP_NS // 2)
    assert RELFORMER in late.timings_ms  # not after the fix: untracked
    again = _run(loc, room, TRACK[2:3], after=done)
    assert RELFORMER not in again[0].timings_ms  # the fix stood
    start = STEP_NS  # seconds before the fix: the replay starts over
    with time_limit(LOCALIZE_S):
        first = loc.localize(room.frame(1, TRACK[0])[0], room.camera, start)
        second = loc.localize(room.frame(1, TRACK[1])[0], room.camera, start + STEP_NS)
    assert RELFORMER in first.timings_ms and RELFORMER not in second.timings_ms
