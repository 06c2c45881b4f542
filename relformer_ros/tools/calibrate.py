"""relformer-calibrate: measure a checkpoint's single-pair error on held-out scenes and store it.

The localizer (and the node) read it from the checkpoint for the covariance they report:
spread of the fused candidates + this error + a floor. Use scenes the model was not trained on
(its validation scenes), never the test scenes you report on.
"""

from __future__ import annotations

import argparse
import sys

from relformer_ros.tools.flags import add_max_queries
from relformer_ros.tools.logging_setup import setup_logging


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="relformer-calibrate", description=__doc__)
    p.add_argument("checkpoint", help="the checkpoint to calibrate (rewritten atomically)")
    p.add_argument("--root", required=True, nargs="+",
                   help="held-out scenes (7-Scenes format); several pool their pairs")  # fmt: skip
    p.add_argument("--scenes", nargs="*", help="scene names (default: all under --root)")
    p.add_argument("--query-split", default="test", help="queries: this split of each scene")
    p.add_argument("--database-split", default="train", help="references: this split")
    p.add_argument("--references", choices=["retrieval", "overlap"], default="overlap",
                   help="how references are chosen (see EvalConfig)")  # fmt: skip
    add_max_queries(p, 100, "queries per scene (0: all)")
    p.add_argument(
        "--forward-only",
        action="store_true",
        help="measure the forward pass alone (for a localizer with symmetric inference off); "
        "default: symmetric predictions, as the localizer makes them",
    )
    p.add_argument(
        "--shrink-root",
        nargs="+",
        help="also fit the translation shrink on these held-out scenes' pairs (symmetric only; "
        "at least 50 pairs; may repeat --root): how far the localizer trusts a predicted "
        "translation by how much the two pair orders disagree",
    )
    p.add_argument("--output", help="write the calibrated checkpoint here instead")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--log-level", default="INFO")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    import torch

    from relformer_ros.atomic import output_problem
    from relformer_ros.data.datasets import DatasetConfig
    from relformer_ros.evaluation.calibrate import calibrate, write_calibration
    from relformer_ros.evaluation.evaluate import EvalConfig
    from relformer_ros.model.checkpoint import CheckpointError, load_checkpoint

    if args.threads > 0:
        torch.set_num_threads(args.threads)

    def config(root: str) -> EvalConfig:
        return EvalConfig(
            data=DatasetConfig(root=root, scenes=tuple(args.scenes or ())),
            models={},
            query_split=args.query_split,
            database_split=args.database_split,
            references=args.references,
            max_queries_per_scene=args.max_queries,
        )

    try:
        if problem := output_problem(args.output or args.checkpoint, folder=False):
            raise ValueError(f"cannot write the calibrated checkpoint: {problem}")
        model, _, _ = load_checkpoint(args.checkpoint)
        cal = calibrate(
            model,
            [config(r) for r in args.root],
            symmetric=not args.forward_only,
            shrink_on=[config(r) for r in args.shrink_root or ()],
        )
        path = write_calibration(args.checkpoint, cal, args.output)
    except (CheckpointError, ValueError, OSError) as e:
        print(f"relformer-calibrate: error: {e}", file=sys.stderr)
        return 1
    print(
        f"{path}: {'forward' if args.forward_only else 'symmetric'} predictions, 1σ per axis "
        f"{cal.position_sigma_m:.3f} m / {cal.rotation_sigma_deg:.2f}° "
        f"from {cal.pairs} pairs of {len(cal.scenes)} scenes under {cal.root} (medians "
        f"{cal.median_position_m:.3f} m / {cal.median_rotation_deg:.2f}°)"
    )
    if cal.translation_shrink is not None:
        shrink = cal.translation_shrink
        print(
            f"translation shrink: scale {shrink.scale}, disagreement {shrink.disagreement_m} m "
            f"(fitted on {shrink.pairs} pairs under {shrink.root})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
