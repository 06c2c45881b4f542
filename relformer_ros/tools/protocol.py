"""relformer-protocol: the seen and unseen (leave-one-scene-out) evaluation protocols."""

from __future__ import annotations

import argparse
import sys

from relformer_ros.config import ConfigError, from_dict, load_yaml
from relformer_ros.evaluation.evaluate import UNITS, EvalConfig
from relformer_ros.evaluation.protocols import (
    leave_one_scene_out,
    loso_scenes,
    model_name,
    seen,
    seen_config,
)
from relformer_ros.tools.flags import add_max_queries
from relformer_ros.tools.logging_setup import setup_logging
from relformer_ros.tools.user_errors import USER_ERRORS, run_reporting
from relformer_ros.training.config import load_train_config


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--train-config", required=True, help="training YAML (see config/train/)")
    p.add_argument("--eval-config",
                   help="evaluation YAML (EvalConfig; its output_dir and protocol are unused); "
                   "flags override it")  # fmt: skip
    p.add_argument("--output-dir", help="where the protocol's results go")
    add_max_queries(p, None, "queries per scene (evenly spaced; 0: all)")
    p.add_argument("--references", choices=["retrieval", "overlap"],
                   help="how references are chosen (see EvalConfig)")  # fmt: skip
    p.add_argument("--threads", type=int, help="torch CPU threads for training and evaluation")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--log-level", default="INFO")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="relformer-protocol", description=__doc__)
    sub = p.add_subparsers(dest="protocol", required=True)
    loso = sub.add_parser(
        "loso", help="unseen: per scene, train on all the others and evaluate on it"
    )
    _common(loso)
    loso.add_argument("--scenes", nargs="+", help="scenes to hold out (default: all)")
    loso.add_argument("--name", help="the model's name in the tables (default: relformer)")
    loso.add_argument("--epochs", type=int, help="override the training config's epochs")
    loso.add_argument("--max-steps", type=int, help="override max_steps (0: all epochs)")
    loso.add_argument("--no-resume", action="store_true", help="redo every fold from scratch")
    s = sub.add_parser("seen", help="a trained model on the test sequences of its training scenes")
    _common(s)
    s.add_argument("--model", action="append", default=[], metavar="NAME=PATH",
                   help="a checkpoint to evaluate (default: the run's best.pt)")  # fmt: skip
    return p


def _eval_config(args: argparse.Namespace, models: dict[str, str]) -> EvalConfig:
    data = load_yaml(args.eval_config) if args.eval_config else {}
    data.setdefault("data", {})
    data["models"] = {**data.get("models", {}), **models}
    for key, value in (
        ("max_queries_per_scene", args.max_queries),
        ("threads", args.threads),
        ("references", args.references),
    ):
        if value is not None:
            data[key] = value
    return from_dict(EvalConfig, data, where=args.eval_config or "arguments")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    return run_reporting("relformer-protocol", lambda: _run(args), USER_ERRORS)


def _run(args: argparse.Namespace) -> int:
    progress = not args.no_progress
    overrides = {"threads": args.threads}
    if args.protocol == "loso":
        overrides.update(epochs=args.epochs, max_steps=args.max_steps)
    train_cfg = load_train_config(args.train_config, **overrides)
    if args.protocol == "loso":
        eval_cfg = _eval_config(args, {args.name: ""} if args.name else {})
        scenes = loso_scenes(train_cfg, args.scenes)
        model_name(eval_cfg)
        report = leave_one_scene_out(
            train_cfg,
            eval_cfg,
            scenes,
            output_dir=args.output_dir or "runs/loso",
            resume=not args.no_resume,
            progress=progress,
        )
    else:
        models = {}
        for item in args.model:
            name, sep, path = item.partition("=")
            if not sep or not name:
                raise ConfigError(f"--model expects NAME=PATH, got {item!r}")
            models[name] = path
        eval_cfg = _eval_config(args, models)
        seen_config(train_cfg, eval_cfg)
        report = seen(train_cfg, eval_cfg, output_dir=args.output_dir or "runs/seen")
    print(f"{UNITS}\n")  # the table's cells are m/deg
    print(report.markdown())
    for name, path in report.files.items():
        print(f"{name}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
