"""relformer-render: render synthetic posed scenes in the 7-Scenes format."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import pathlib

from tqdm import tqdm

from relformer_ros.config import from_dict, load_yaml
from relformer_ros.data.synthetic.generate import RenderConfig, check_counts, render_dataset
from relformer_ros.tools.flags import add_render_size
from relformer_ros.tools.user_errors import USER_ERRORS, run_reporting

logger = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="relformer-render",
        description="Render procedural indoor scenes (colour, depth, poses) in the 7-Scenes "
        "on-disk format: OUT/synth-XXX/seq-YY/frame-ZZZZZZ.{color.png,depth.png,pose.txt}.",
    )
    p.add_argument("out", type=pathlib.Path, help="output root folder")
    p.add_argument("--num-scenes", type=int, default=1, help="scenes to render (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first scene (default 0)")
    p.add_argument("--config", type=pathlib.Path, help="YAML RenderConfig (keys as its fields)")
    p.add_argument("--width", type=int, help="image width (overrides the config)")
    p.add_argument("--height", type=int, help="image height")
    p.add_argument(
        "--focal", type=float, help="focal length in pixels, both axes (default: 585 * width/640)"
    )
    p.add_argument(
        "--intrinsics",
        type=float,
        nargs=4,
        metavar=("FX", "FY", "CX", "CY"),
        help="the whole pinhole camera in pixels (overrides --focal)",
    )
    add_render_size(p)
    p.add_argument("--test-sequences", type=int, help="sequences in TestSplit.txt")
    p.add_argument("--no-depth", action="store_true", help="do not write depth images")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def config_from_args(args: argparse.Namespace) -> RenderConfig:
    """The RenderConfig of the YAML file (if any) with the command-line overrides applied."""
    data = load_yaml(args.config) if args.config else {}
    cfg = from_dict(RenderConfig, data, where=str(args.config or "defaults"))
    overrides = {
        "width": args.width,
        "height": args.height,
        "num_sequences": args.sequences,
        "frames_per_sequence": args.frames,
        "test_sequences": args.test_sequences,
        "write_depth": False if args.no_depth else None,
        # callers with their own parsers (the demo) may not have the camera options
        "focal": getattr(args, "focal", None),
    }
    intrinsics = getattr(args, "intrinsics", None)
    if intrinsics is not None:
        overrides.update(zip(("fx", "fy", "cx", "cy"), intrinsics, strict=True))
    elif overrides["focal"] is not None:
        # --focal sets both focal lengths, also over fx/fy the YAML file may give
        cfg = dataclasses.replace(cfg, fx=None, fy=None)
    return dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO)
    return run_reporting("relformer-render", lambda: _run(args), USER_ERRORS)


def _run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    check_counts(args.out, args.num_scenes, args.seed)  # before the progress bar
    total = args.num_scenes * cfg.num_sequences * cfg.frames_per_sequence
    with tqdm(total=total, unit="frame", disable=args.quiet) as bar:
        scenes = render_dataset(cfg, args.out, args.num_scenes, args.seed, lambda: bar.update())
    logger.info("wrote %d scene(s) under %s", len(scenes), args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
