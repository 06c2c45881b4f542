"""relformer-eval: median errors of models vs the nearest-anchor baseline, tables and plots."""

from __future__ import annotations

import argparse
import sys

from relformer_ros.config import from_dict, load_yaml
from relformer_ros.evaluation.evaluate import UNITS, EvalConfig, evaluate
from relformer_ros.tools.flags import add_max_queries
from relformer_ros.tools.logging_setup import setup_logging
from relformer_ros.tools.user_errors import USER_ERRORS, run_reporting


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="relformer-eval", description=__doc__)
    p.add_argument("--config", help="evaluation YAML (EvalConfig); flags below override it")
    p.add_argument("--root", help="dataset root (scene folders in 7-Scenes format)")
    p.add_argument("--format", choices=["seven_scenes", "cambridge"], default=None,
                   help="dataset layout (default: the config's, else seven_scenes)")  # fmt: skip
    p.add_argument("--scenes", nargs="*", help="scene names (default: all under --root)")
    p.add_argument("--pair-file", help="Relformer pair CSV instead of retrieval")
    p.add_argument(
        "--model", action="append", default=[], metavar="NAME=PATH", help="a checkpoint to compare"
    )
    p.add_argument("--output-dir", help="results.md, results.json and the plots (default: "
                   "the config's, else runs/eval)")  # fmt: skip
    p.add_argument("--protocol", choices=["seen", "unseen"],
                   help="label for the report (default: the config's, else unseen)")  # fmt: skip
    add_max_queries(
        p, None, "queries per scene (evenly spaced; 0, the default without a config: all)"
    )
    p.add_argument("--references", choices=["retrieval", "overlap"],
                   help="how references are chosen (default: config's, or retrieval)")  # fmt: skip
    p.add_argument("--pair-orders", choices=["forward", "symmetric", "both"],
                   help="run each model forward, symmetric (both orders averaged) or both "
                   "(one row each; default)")  # fmt: skip
    p.add_argument("--trajectory-methods", nargs="+", metavar="ROW",
                   help="report rows to draw in the trajectory plots (default: up to 4 models, "
                   "the symmetric rows when there are more)")  # fmt: skip
    p.add_argument("--threads", type=int)
    p.add_argument("--log-level", default="INFO")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    return run_reporting("relformer-eval", lambda: _run(args), USER_ERRORS)


def _run(args: argparse.Namespace) -> int:
    data = load_yaml(args.config) if args.config else {}
    section = dict(data.get("data", {}))
    for key, value in (("root", args.root), ("format", args.format), ("pair_file", args.pair_file)):
        if value is not None:
            section[key] = value
    if args.scenes:
        section["scenes"] = args.scenes
    data["data"] = section
    models = dict(data.get("models", {}))
    named: set[str] = set()
    for item in args.model:
        name, sep, path = item.partition("=")
        if not sep:
            raise ValueError(f"--model expects NAME=PATH, got {item!r}")
        if name in named:  # one row per name: the second replaced the first without a word
            raise ValueError(f"--model {name!r} given twice; give each model its own name")
        named.add(name)
        models[name] = path
    data["models"] = models
    for key, value in (
        ("output_dir", args.output_dir),
        ("protocol", args.protocol),
        ("max_queries_per_scene", args.max_queries),
        ("threads", args.threads),
        ("references", args.references),
        ("pair_orders", args.pair_orders),
        ("trajectory_methods", args.trajectory_methods),
    ):
        if value is not None:
            data[key] = value
    cfg = from_dict(EvalConfig, data, where=args.config or "arguments")
    report = evaluate(cfg)
    print(f"{cfg.protocol} scenes: {UNITS}\n")  # the table's cells are m/deg
    print(report.markdown())
    for name, path in report.files.items():
        print(f"{name}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
