"""relformer-train: train a Relformer model from a YAML config (thin CLI over ``train``)."""

from __future__ import annotations

import argparse
import logging
import pathlib
import sys

import torch

from relformer_ros.tools.logging_setup import setup_logging
from relformer_ros.tools.user_errors import USER_ERRORS, run_reporting
from relformer_ros.training.config import load_train_config
from relformer_ros.training.trainer import train


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="relformer-train", description=__doc__)
    p.add_argument("config", help="training YAML (see config/train/)")
    p.add_argument("--output-dir", help="override output_dir")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a nested key (YAML value), e.g. --set model.variant=conv; repeatable",
    )
    p.add_argument("--epochs", type=int, help="override epochs")
    p.add_argument(
        "--max-steps",
        type=int,
        help="override max_steps: stop once the run (resumes included) has trained "
        "this many steps (0: all epochs)",
    )
    p.add_argument("--seed", type=int, help="override seed")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], help="override device")
    p.add_argument(
        "--resume", action="store_true", help="continue from output_dir/last.pt and last.state.pt"
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="start afresh in an output_dir that holds a run, removing its checkpoints first",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--log-level", default="INFO")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    run: dict[str, pathlib.Path] = {}  # the run's output folder, once its config is read
    return run_reporting(
        "relformer-train", lambda: _run(args, run), USER_ERRORS, lambda: _interrupted(run)
    )


def _interrupted(run: dict[str, pathlib.Path]) -> str:
    """What an interrupt leaves: the last finished epoch to resume from, or nothing yet."""
    out = run.get("output_dir")
    if out is not None and (out / "last.pt").is_file() and (out / "last.state.pt").is_file():
        last = out / "last.pt"
        return f"interrupted: the last finished epoch is in {last}; --resume continues from it"
    where = f" in {out}" if out is not None else ""
    return f"interrupted before an epoch finished: nothing to resume{where}"


def _run(args: argparse.Namespace, run: dict[str, pathlib.Path]) -> int:
    cfg = load_train_config(
        args.config,
        args.set,
        output_dir=args.output_dir,
        epochs=args.epochs,
        max_steps=args.max_steps,
        seed=args.seed,
        device=args.device,
    )
    run["output_dir"] = pathlib.Path(cfg.output_dir)
    try:
        result = train(
            cfg, resume=args.resume, progress=not args.no_progress, overwrite=args.overwrite
        )
    finally:
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()
    last = result.history[-1] if result.history else {}
    logging.getLogger("relformer_ros").info(
        "done: %d steps, %d epochs; last checkpoint %s; best %s; last record %s",
        result.steps, result.epochs, result.last_checkpoint, result.best_checkpoint, last,
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
