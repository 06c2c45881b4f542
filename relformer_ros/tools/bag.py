"""``relformer-bag``: record synthetic scenes into rosbag2 bags, replay them, evaluate poses.

Subcommands (thin wrappers over ``relformer_ros.bags`` and ``relformer_ros.ros.bag_player``):

* ``record-synthetic OUT``: render a synthetic scene, then convert it into a bag (or two).
* ``from-7scenes SRC OUT``: convert a 7-Scenes-format scene or ``seq-XX`` folder into a bag.
* ``from-posed SET OUT``: convert a posed-image set (poses.csv, intrinsics.csv) into a bag.
* ``play BAG``: publish the bag's raw messages through rclpy at the recorded rate.
* ``eval BAG``: compare an estimated pose topic with ground truth (``--live``: replay the bag and
  record the node's poses meanwhile); writes TUM files, metrics.json and a PNG.
* ``info BAG``: topics, message counts and mapping/query segments.
"""

from __future__ import annotations

import argparse
import logging
import math
import pathlib
import shutil
import signal
import sys
from collections.abc import Sequence

from relformer_ros.bags import layout
from relformer_ros.tools.flags import add_render_size

MAX_RATE_HZ = 1e6
"""Highest stamp rate of a written bag: above it nanosecond stamps would collapse."""
MAX_GAP_S = 1e6
"""Longest silence between a written bag's sequences (11 days): the stamps stay in int64."""
STOPPED_EXIT = 130
"""Exit status of a command stopped by SIGINT or SIGTERM before its end (``eval --live``: before
the end of the bag)."""

logger = logging.getLogger("relformer_ros.tools.bag")


def _positive_float(text: str) -> float:
    value = float(text)
    if not 0 < value < math.inf:  # also NaN
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not 0 <= value < math.inf:  # also NaN
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def _gap_s(text: str) -> float:
    value = _non_negative_float(text)
    if value > MAX_GAP_S:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_GAP_S:g} s, got {text}")
    return value


def _stamp_rate(text: str) -> float:
    value = _positive_float(text)
    if value > MAX_RATE_HZ:
        raise argparse.ArgumentTypeError(
            f"must be at most {MAX_RATE_HZ:g} Hz (frames 1 µs apart), got {text}"
        )
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _stamp_ns(text: str) -> int:
    value = _positive_int(text)
    if value >= 2**63 // 2:  # int64 nanoseconds, with room for the bag's own span
        raise argparse.ArgumentTypeError(f"must be below 2^62 ns (year 2116), got {text}")
    return value


def _lens(text: str):
    from relformer_ros.data.synthetic.lens import Lens

    try:
        return Lens.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _add_stamp_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    p.add_argument("--rate-hz", type=_stamp_rate, default=layout.RATE_HZ, help="stamp rate")
    p.add_argument(
        "--start-ns",
        type=_stamp_ns,  # the node refuses frames stamped 0
        default=layout.DEFAULT_START_NS,
        help="header stamp of the first frame (default 2026-01-01T00:00:00Z)",
    )
    p.add_argument("--gap-s", type=_gap_s, default=1.0, help="time between sequences")
    p.add_argument("--stride", type=_positive_int, default=1, help="keep every n-th frame")
    p.add_argument(
        "--max-frames",
        type=_positive_int,
        default=None,
        help="at most this many per sequence (from-posed: of the set)",
    )
    p.add_argument(
        "--odometry",
        action="store_true",
        help="also write drifting odometry (odom -> base_link on /tf) and the camera extrinsic "
        "(base_link -> camera on /tf_static)",
    )
    p.add_argument(
        "--separate-bags",
        action="store_true",
        help="write OUT/mapping and OUT/query instead of one bag with both time ranges",
    )
    p.add_argument(
        "--lens",
        type=_lens,
        default=None,
        metavar="MODEL:D",
        help="write the raw images of a camera with this lens and its calibration in "
        "camera_info, e.g. plumb_bob:-0.25,0.06,0,0,0 (models plumb_bob, rational_polynomial, "
        "equidistant), for testing the node's undistortion",
    )


def _convert_options(args: argparse.Namespace):
    from relformer_ros.bags.from_seven_scenes import ConvertOptions

    return ConvertOptions(
        storage=args.storage,
        start_ns=args.start_ns,
        rate_hz=args.rate_hz,
        gap_s=args.gap_s,
        stride=args.stride,
        max_frames=args.max_frames,
        progress=True,
        odometry=args.odometry,
        lens=args.lens,
    )


def _print_written(written: dict) -> None:
    for path, segments in written.items():
        print(f"{path}:")
        for s in segments:
            span = (s.end_ns - s.start_ns) / 1e9
            print(f"  {s.role:8s} {s.name:10s} {s.count:6d} frames  {s.start_ns} +{span:.3f} s")


def _warn_if_ros1_name(out: str) -> None:
    """A ``NAME.bag`` folder is taken for a ROS 1 bag by rosbags' AnyReader (and evo)."""
    if pathlib.Path(out).suffix == ".bag":
        logger.warning(
            "%s: a rosbag2 bag named *.bag is taken for a ROS 1 file by rosbags' AnyReader "
            "and evo; a name without .bag is safer",
            out,
        )


def cmd_record_synthetic(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    _warn_if_ros1_name(args.out)

    from relformer_ros.bags.synthetic import record_synthetic
    from relformer_ros.data.synthetic.generate import RenderConfig

    cfg = RenderConfig(
        width=args.width,
        height=args.height,
        num_sequences=args.sequences,
        frames_per_sequence=args.frames,
        test_sequences=args.test_sequences,
        revisit=args.revisit,
        write_depth=False,
    )
    bar = tqdm(total=cfg.num_sequences * cfg.frames_per_sequence, desc="render", unit="frame")

    def rendered() -> None:
        bar.update(1)
        if bar.n >= bar.total:
            bar.close()  # before the conversion's own bars

    try:
        written = record_synthetic(
            cfg,
            args.seed,
            args.out,
            separate_bags=args.separate_bags,
            options=_convert_options(args),
            render_dir=args.keep_render,
            on_frame=rendered,
        )
    finally:
        bar.close()
    _print_written(written)
    return 0


def cmd_from_posed(args: argparse.Namespace) -> int:
    from relformer_ros.bags.from_posed_images import convert_posed_images

    _warn_if_ros1_name(args.out)
    written = convert_posed_images(
        args.src,
        args.out,
        mapping_every=args.mapping_every,
        separate_bags=args.separate_bags,
        options=_convert_options(args),
    )
    _print_written(written)
    return 0


def cmd_from_7scenes(args: argparse.Namespace) -> int:
    from relformer_ros.bags.from_seven_scenes import convert_scene, convert_sequence
    from relformer_ros.data.seven_scenes import SPLIT_FILES

    src = pathlib.Path(args.src)
    options = _convert_options(args)
    _warn_if_ros1_name(args.out)
    if (src / SPLIT_FILES["train"]).is_file():
        written = convert_scene(src, args.out, separate_bags=args.separate_bags, options=options)
    elif src.is_dir() and any(src.glob("frame-*.color.png")):
        if args.separate_bags:
            print(f"error: {src} is one sequence: --separate-bags needs a scene", file=sys.stderr)
            return 2
        written = {pathlib.Path(args.out): convert_sequence(src, args.out, args.role, options)}
    else:
        print(
            f"error: {src} is neither a scene folder (TrainSplit.txt) nor a seq-XX folder",
            file=sys.stderr,
        )
        return 2
    _print_written(written)
    return 0


def _segment_range(bag: str, role: str) -> tuple[float, float]:
    """(start offset, duration) in seconds covering the bag's segments of ``role``."""
    from relformer_ros.bags.trajectory import bag_reader, read_segments

    chosen = [s for s in read_segments(bag) if s.role == role]
    if not chosen:
        raise ValueError(f"{bag} has no {role} segment in its metadata")
    with bag_reader(bag) as reader:
        bag_start = reader.start_time
    first, last = min(s.start_ns for s in chosen), max(s.end_ns for s in chosen)
    return (first - bag_start) / 1e9, (last - first) / 1e9


def _play_options(args: argparse.Namespace, record_topic: str | None = None, record_type: str = ""):
    from relformer_ros.ros.bag_player import PlayOptions, parse_remaps

    offset, duration = args.start_offset, args.duration
    if args.segment is not None:
        seg_offset, seg_duration = _segment_range(args.bag, args.segment)
        offset += seg_offset
        duration = seg_duration if duration is None else min(duration, seg_duration)
    return PlayOptions(
        rate=args.rate,
        loop=getattr(args, "loop", False),
        start_offset_s=offset,
        duration_s=duration,
        remaps=parse_remaps(args.remap),
        topics=tuple(args.topics),
        wait_for_subscribers_s=args.wait_for_subscribers,
        delay_s=args.delay,
        record_topic=record_topic,
        record_type=record_type,
        clock_hz=args.clock,
    )


def cmd_play(args: argparse.Namespace) -> int:
    from relformer_ros.ros.bag_player import play_bag

    report = play_bag(args.bag, _play_options(args))
    for topic, count in sorted(report.counts.items()):
        print(f"{topic:40s} {count:8d}")
    state = "stopped" if report.stopped else "done"
    print(f"{state}: {report.total} messages in {report.wall_s:.2f} s ({report.loops} pass(es))")
    if report.missing:
        print(
            f"{report.missing} message(s) its metadata lists were not in {args.bag}'s storage: "
            "the file is damaged or truncated",
            file=sys.stderr,
        )
    if report.late:
        print(
            f"{report.late} message(s) published late (up to {report.max_late_s:.3f} s): the "
            "replay could not keep the bag's rate",
            file=sys.stderr,
        )
    # a loop has no end: Ctrl-C is how it ends (exit 0, as ros2 bag play's)
    return STOPPED_EXIT if report.stopped and not args.loop else 0


def _print_metrics(report) -> None:
    m = report.metrics
    rows = [
        ("scored", report.scored),
        ("frames localized", f"{m.num_matched}/{m.num_ground_truth} ({m.localized_fraction:.1%})"),
    ]
    for name, stats, unit in (
        ("position error", m.position_m, "m"),
        ("rotation error", m.rotation_deg, "deg"),
        ("latency", m.latency_ms, "ms"),
    ):
        if stats is not None:
            rows.append(
                (
                    name,
                    f"median {stats.median:.4g} {unit}, mean {stats.mean:.4g}, "
                    f"p95 {stats.p95:.4g}, max {stats.max:.4g}",
                )
            )
    if m.rate_hz is not None:
        rows.append(("output rate", f"{m.rate_hz:.2f} Hz"))
    for key, value in m.within.items():
        rows.append((f"within {key}", f"{value:.1%}"))
    for name, u in (report.uncertainty or {}).items():
        rows.append((f"uncertainty ({name})", u.line()))
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"{key:{width}s}  {value}")
    for path in report.files:
        print(f"wrote {path}")


def cmd_eval(args: argparse.Namespace) -> int:
    from relformer_ros.bags.evaluation import check_out_dir

    out = pathlib.Path(args.out)
    try:  # before a live run removes an earlier run's results
        check_out_dir(out, (args.ground_truth_tum,))
    except ValueError as e:
        print(f"error: --out: {e}", file=sys.stderr)
        return 2
    estimate_bag = args.bag
    if args.live:
        estimate_bag, code = _record_live(args, out)
        if code is not None:
            return code
    return _score(args, estimate_bag, out)


def _record_live(args: argparse.Namespace, out: pathlib.Path) -> tuple[pathlib.Path, int | None]:
    """``eval --live``: replay the bag to the running node and record its estimates into
    OUT/estimate_bag; (that bag, the exit code when the run must end here, else None)."""
    from relformer_ros.bags.evaluation import remove_results
    from relformer_ros.ros.bag_player import play_and_record

    out.mkdir(parents=True, exist_ok=True)
    estimate_bag = out / "estimate_bag"
    if estimate_bag.exists() and not _earlier_live_record(estimate_bag):
        print(
            f"error: {estimate_bag} exists and is no estimate bag of an earlier eval --live; "
            "choose another --out",
            file=sys.stderr,
        )
        return estimate_bag, 2
    for path in remove_results(out):  # a run stopped on the way leaves none of another's
        print(f"removed {path} (an earlier run's)")
    if estimate_bag.exists():
        shutil.rmtree(estimate_bag)
        print(f"removed {estimate_bag} (an earlier run's)")
    record_type = "" if args.estimate_type == "auto" else f"geometry_msgs/msg/{args.estimate_type}"
    options = _play_options(args, args.estimate_topic, record_type)
    report, n = play_and_record(args.bag, options, estimate_bag)
    print(f"replayed {report.total} messages, recorded {n} poses into {estimate_bag}")
    if report.unpaired:
        print(
            f"{report.unpaired} of the poses carry a stamp no replayed message had: their "
            "latency is measured on the bag's clock (log times, scaled by the rate)",
            file=sys.stderr,
        )
    if report.stopped:
        print(
            f"stopped before the end of {args.bag}: not scored; the poses recorded so far "
            f"are in {estimate_bag}",
            file=sys.stderr,
        )
        return estimate_bag, STOPPED_EXIT
    return estimate_bag, None


def _earlier_live_record(path: pathlib.Path) -> bool:
    """Whether ``path`` is an estimate bag ``eval --live`` recorded (its metadata says so)."""
    from relformer_ros.bags.trajectory import read_live_record

    try:
        return read_live_record(path) is not None
    except (OSError, ValueError):  # not a bag at all
        return False


def _score(args: argparse.Namespace, estimate_bag: str | pathlib.Path, out: pathlib.Path) -> int:
    """Score ``estimate_bag`` against the ground truth into ``out``; the exit code."""
    from relformer_ros.bags.evaluation import evaluate_bag
    from relformer_ros.bags.trajectory import read_live_record

    record = read_live_record(estimate_bag)
    if record is not None and record.get("complete") is False:
        print(
            f"warning: {estimate_bag} records a replay of {record.get('replayed')} that was "
            "stopped before its end: the frames it never replayed count as not localized",
            file=sys.stderr,
        )

    report = evaluate_bag(
        estimate_bag,
        out,
        ground_truth_bag=args.ground_truth_bag
        or (args.bag if args.live and not args.ground_truth_tum else None),
        ground_truth_tum=args.ground_truth_tum,
        estimate_topic=args.estimate_topic,
        ground_truth_topic=args.ground_truth_topic,
        tolerance_ns=round(args.tolerance_ms * 1e6),
        role=None if args.role == "all" else args.role,
        plane=args.plane,
    )
    _print_metrics(report)
    nothing = report.nothing_scored()
    if nothing:
        print(f"error: {nothing}", file=sys.stderr)
        return 1
    m = report.metrics
    if not args.tolerance_ms and m.num_matched < 0.5 * m.num_estimates:
        print(
            f"only {m.num_matched} of {m.num_estimates} estimates' stamps equal a ground-truth "
            "stamp: if the estimates (or a TUM file's rounded times) carry stamps of their own, "
            "match them within a tolerance (--tolerance-ms)",
            file=sys.stderr,
        )
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from relformer_ros.bags.trajectory import bag_reader, read_segments

    with bag_reader(args.bag) as reader:
        print(f"{args.bag}: {reader.message_count} messages, {reader.duration / 1e9:.3f} s")
        topics = sorted(reader.topics.items())
        width = [
            max([len(t) for t, _ in topics] + [1]),
            max([len(i.msgtype) for _, i in topics] + [1]),
        ]
        for topic, info in topics:
            print(f"  {topic:{width[0]}s}  {info.msgtype:{width[1]}s}  {info.msgcount:8d}")
    for s in read_segments(args.bag):
        print(f"  segment {s.role:8s} {s.name:10s} {s.count:6d} frames from {s.start_ns}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``relformer-bag`` argument parser."""
    parser = argparse.ArgumentParser(prog="relformer-bag", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_record_synthetic(sub)
    _add_from_7scenes(sub)
    _add_from_posed(sub)
    _add_play(sub)
    _add_eval(sub)
    _add_info(sub)
    return parser


def _add_record_synthetic(sub) -> None:
    """``record-synthetic``: render a synthetic scene into a bag."""
    p = sub.add_parser("record-synthetic", help="render a synthetic scene into a bag")
    p.add_argument("out", help="bag to create (a folder with --separate-bags)")
    p.add_argument("--seed", type=_non_negative_int, default=0)
    add_render_size(p, _positive_int, "sequences", defaults=(2, 300))
    p.add_argument("--test-sequences", type=int, default=1, help="the last n are query")
    p.add_argument(
        "--revisit",
        choices=("test", "all", "none"),
        default="test",
        help="which sequences walk an earlier one's path again (default test: each query "
        "sequence revisits a mapping one, so it sees what the anchors saw; none: each explores "
        "on its own, and a query pass may never see a mapped place)",
    )
    p.add_argument("--width", type=_positive_int, default=320)
    p.add_argument("--height", type=_positive_int, default=240)
    p.add_argument("--keep-render", help="render into this folder and keep it")
    _add_stamp_options(p)
    p.set_defaults(func=cmd_record_synthetic)


def _add_from_7scenes(sub) -> None:
    """``from-7scenes``: convert a 7-Scenes-format scene or sequence."""
    p = sub.add_parser("from-7scenes", help="convert a 7-Scenes-format scene or sequence")
    p.add_argument("src", help="scene folder (with TrainSplit.txt) or one seq-XX folder")
    p.add_argument("out", help="bag to create (a folder with --separate-bags)")
    p.add_argument("--role", choices=layout.ROLES, default="query", help="for a seq-XX folder")
    _add_stamp_options(p)
    p.set_defaults(func=cmd_from_7scenes)


def _add_from_posed(sub) -> None:
    """``from-posed``: convert a posed-image set."""
    p = sub.add_parser(
        "from-posed", help="convert a posed-image set (poses.csv, intrinsics.csv) into a bag"
    )
    p.add_argument("src", help="the set folder: images/, poses.csv, intrinsics.csv")
    p.add_argument("out", help="bag to create (a folder with --separate-bags)")
    p.add_argument(
        "--mapping-every",
        type=_positive_int,
        default=2,
        help="images [0::N] (in name order) are the mapping segment, the rest the query "
        "segment (default 2; 1: all mapping)",
    )
    _add_stamp_options(p)
    p.set_defaults(func=cmd_from_posed)


def _add_play_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag")
    p.add_argument("--rate", type=_positive_float, default=1.0, help="speed factor")
    p.add_argument(
        "--start-offset", type=_non_negative_float, default=0.0, help="seconds into the bag"
    )
    p.add_argument("--duration", type=_non_negative_float, default=None, help="bag seconds to play")
    p.add_argument(
        "--segment",
        choices=layout.ROLES,
        help="play only the mapping or query time range recorded in the bag metadata",
    )
    p.add_argument("--remap", action="append", default=[], metavar="FROM:=TO")
    p.add_argument("--topics", nargs="+", default=[], help="only these bag topics")
    p.add_argument(
        "--wait-for-subscribers",
        type=_non_negative_float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds for a subscriber on every topic",
    )
    p.add_argument(
        "--delay", type=_non_negative_float, default=0.0, help="seconds before the first message"
    )
    p.add_argument(
        "--clock",
        type=_positive_float,  # given, a rate; not given: no /clock
        nargs="?",
        const=100.0,
        default=0.0,
        metavar="HZ",
        help="publish the bag time on /clock (default 100 Hz) for nodes with use_sim_time",
    )


def _add_play(sub) -> None:
    """``play``: publish a bag through rclpy."""
    p = sub.add_parser("play", help="publish a bag through rclpy (like ros2 bag play)")
    _add_play_options(p)
    p.add_argument("--loop", action="store_true")
    p.set_defaults(func=cmd_play)


def _add_eval(sub) -> None:
    """``eval``: estimated poses against ground truth."""
    p = sub.add_parser("eval", help="estimated poses vs ground truth: TUM, JSON, PNG")
    _add_play_options(p)
    p.add_argument("--live", action="store_true", help="replay BAG and record the estimates")
    p.add_argument("--ground-truth-bag", help="ground truth from this bag (default: BAG)")
    p.add_argument(
        "--ground-truth-tum",
        help="ground truth from this TUM file (timestamp tx ty tz qx qy qz qw)",
    )
    p.add_argument("--estimate-topic", default=layout.ESTIMATE_TOPIC)
    p.add_argument(
        "--estimate-type",
        choices=("auto", "PoseStamped", "PoseWithCovarianceStamped"),
        default="auto",
        help="--live: the estimate topic's type (auto: the one its publisher offers)",
    )
    p.add_argument("--ground-truth-topic", default=layout.GROUND_TRUTH_TOPIC)
    p.add_argument(
        "--tolerance-ms", type=_non_negative_float, default=0.0, help="stamp matching tolerance"
    )
    p.add_argument(
        "--role",
        choices=(*layout.ROLES, "all", "auto"),
        default="auto",
        help="score the poses in the ground-truth bag's segments of this role; auto (default): "
        "the query segments if its metadata has any, else all poses",
    )
    p.add_argument("--plane", choices=("xy", "xz", "yz"), default="xy", help="top-down plane")
    p.add_argument("--out", default="eval", help="output folder")
    p.set_defaults(func=cmd_eval)


def _add_info(sub) -> None:
    """``info``: topics, counts and segments of a bag."""
    p = sub.add_parser("info", help="topics, counts and segments of a bag")
    p.add_argument("bag")
    p.set_defaults(func=cmd_info)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``relformer-bag``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="[%(levelname)s] %(name)s: %(message)s",
    )
    from rosbags.rosbag2 import ReaderError, WriterError  # plain Exception subclasses

    # SIGTERM unwinds like Ctrl-C: a render's temporary folder and a half-written bag are
    # removed on the way out (play and eval --live stop their replay cleanly instead)
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        return int(args.func(args) or 0)
    except (ValueError, RuntimeError, OSError, ReaderError, WriterError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted: stopped before the end; no bag was left half-written", file=sys.stderr)
        return STOPPED_EXIT
    finally:
        signal.signal(signal.SIGTERM, previous)


def _interrupt(signum: int, frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


if __name__ == "__main__":
    sys.exit(main())
