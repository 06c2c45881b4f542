"""CPU latency and parameter counts of every model preset/variant, split by stage.

Run: ``.venv/bin/python benchmarks/bench_model.py [--repeats 10] [--threads 2]``
(``--sweep`` also times candidate sizes for the ``cpu`` preset's branches; their accuracy comes
from training them with the shipped recipe: ``experiments/scripts/cpu_preset_sweep.sh``,
docs/model.md "How the cpu preset was chosen").

Per pair, fp32, batch 1, ``torch.inference_mode``, median of ``--repeats`` runs after warm-up:
``backbone`` is one image (the query; the reference's features are cached per anchor by the
localizer), ``trans``/``rot`` the paired aggregation of each branch (1×1 projection of both
halves + aggregator), ``heads`` both MLP heads and rotation decoding. ``pair`` = 2 backbone passes
+ branches + heads (two fresh images); ``vs anchor`` = 1 backbone pass + query-half projection +
aggregators + heads against a precomputed ``project_reference``.
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable

import torch
from timing import time_calls

from relformer_ros.config import replace, to_dict
from relformer_ros.model import ModelConfig, build_model, preset
from relformer_ros.model.config import PRESETS, branch_map_size
from relformer_ros.model.rotation_params import finalize_params, params_to_matrix

VARIANTS = ("baseline", "conv", "transformer")


STAT = {"median": statistics.median, "min": min}


def time_ms(fn: Callable[[], object], repeats: int, stat: str = "median", warmup: int = 2) -> float:
    """Median (or min) wall time of ``fn()`` in milliseconds."""
    return STAT[stat](time_calls(fn, repeats, warmup))


def count(module: torch.nn.Module | None) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def bench(cfg: ModelConfig, repeats: int, stat: str = "median") -> dict[str, float]:
    """Parameter counts (millions) and per-pair latencies (ms) of one config."""
    torch.manual_seed(0)
    model = build_model(cfg).eval()

    def median_ms(fn: Callable[[], object], repeats: int) -> float:
        return time_ms(fn, repeats, stat)

    h, w = cfg.input_size
    q_img, r_img = torch.randn(1, 3, h, w), torch.randn(1, 3, h, w)
    row: dict[str, float] = {}
    with torch.inference_mode():
        fq, fr = model.extract(q_img), model.extract(r_img)
        row["backbone"] = median_ms(lambda: model.extract(q_img), repeats)
        latents = {}
        for name in ("trans", "rot"):
            branch = getattr(model, name)
            if cfg.variant == "baseline":
                z = torch.cat([fq.global_desc, fr.global_desc], dim=1)
                row[name] = median_ms(
                    lambda fq=fq, fr=fr: torch.cat([fq.global_desc, fr.global_desc], dim=1), repeats
                )
            else:
                q, r = getattr(fq, name), getattr(fr, name)

                def agg(branch=branch, q=q, r=r):
                    return branch.agg(branch.proj(q, r))

                z = agg()
                row[name] = median_ms(agg, repeats)
            latents[name] = z

        def heads():
            rot = finalize_params(model.rot.head(latents["rot"]), cfg.rotation_repr)
            return model.trans.head(latents["trans"]), params_to_matrix(rot, cfg.rotation_repr)

        row["heads"] = median_ms(heads, repeats)
        proj = model.project_reference(fr)
        row["vs_anchor"] = median_ms(
            lambda: model.relative_pose(model.extract(q_img), proj), repeats
        )
        row["pair"] = median_ms(lambda: model({"query": q_img, "reference": r_img}), repeats)
    used = sum(p.numel() for n, p in model.backbone.named_parameters() if not _unused(n, cfg))
    row["p_backbone"] = used / 1e6
    for name in ("trans", "rot"):
        b = getattr(model, name)
        row[f"p_{name}"] = (count(b.proj) + count(b.agg)) / 1e6
    row["p_heads"] = (count(model.trans.head) + count(model.rot.head)) / 1e6
    return row


def _unused(param_name: str, cfg: ModelConfig) -> bool:
    # Blocks 11.. and the head conv only run for the 7×7 endpoints / the global descriptor.
    if cfg.variant == "baseline" or "reduction_5" in (cfg.trans.endpoint, cfg.rot.endpoint):
        return False
    late = (*(f"net._blocks.{i}." for i in range(11, 16)), "net._conv_head.", "net._bn1.")
    return param_name.startswith(late)


def tokens(cfg: ModelConfig) -> str:
    if cfg.variant == "baseline":
        return "-"
    t, r = (branch_map_size(cfg, b) for b in ("trans", "rot"))
    return f"{t[0] * t[1] + 1}/{r[0] * r[1] + 1}"


HEADER = (
    f"{'preset':<7} {'variant':<12} {'tokens t/r':>10} | {'params M: bb':>12} {'trans':>6} "
    f"{'rot':>6} {'heads':>6} | {'ms: bb/img':>10} {'trans':>7} {'rot':>7} {'heads':>6} "
    f"{'pair':>7} {'vs anchor':>9}"
)


def fmt(name: str, variant: str, cfg: ModelConfig, r: dict[str, float]) -> str:
    return (
        f"{name:<7} {variant:<12} {tokens(cfg):>10} | {r['p_backbone']:>12.2f} "
        f"{r['p_trans']:>6.2f} {r['p_rot']:>6.2f} {r['p_heads']:>6.2f} | "
        f"{r['backbone']:>10.1f} {r['trans']:>7.1f} {r['rot']:>7.1f} {r['heads']:>6.2f} "
        f"{r['pair']:>7.1f} {r['vs_anchor']:>9.1f}"
    )


def sweep_configs() -> list[tuple[str, ModelConfig]]:
    """Candidate branch sizes for the cpu preset (transformer variant): its 7×7 maps with the 3×3
    pair projection at several widths and depths, and the first cpu preset's 14×14 maps."""
    base = preset("cpu")
    out = []
    for d, layers, heads, ff in (
        (128, 2, 4, 256),
        (256, 2, 4, 512),
        (256, 4, 4, 512),
        (512, 2, 8, 1024),
        (512, 6, 8, 2048),
    ):
        tr = {"d_model": d, "layers": layers, "heads": heads, "ff": ff, "dropout": 0.1}
        cfg = replace(
            base,
            trans={**to_dict(base.trans), "transformer": tr},
            rot={**to_dict(base.rot), "transformer": tr},
        )
        out.append((f"d{d} L{layers} ff{ff} 7x7 k3", cfg))
    tr = to_dict(base.trans.transformer)
    first = replace(
        base,
        trans={"endpoint": "reduction_4", "pool": 1, "pair_kernel": 1, "transformer": tr},
        rot={"endpoint": "reduction_3", "pool": 2, "pair_kernel": 1, "transformer": tr},
    )
    out.append(("d256 L2 ff512 14x14 k1 (first cpu)", first))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--presets", nargs="*", default=list(PRESETS), choices=list(PRESETS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--stat", choices=sorted(STAT), default="median")
    parser.add_argument("--sweep", action="store_true", help="also time cpu-preset candidates")
    parser.add_argument("--only", nargs="*", help="candidate labels for --sweep")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, fp32, batch 1, "
        f"{args.stat} of {args.repeats}"
    )
    print(HEADER)
    for name in args.presets:
        for variant in args.variants:
            cfg = replace(preset(name), variant=variant)
            print(fmt(name, variant, cfg, bench(cfg, args.repeats, args.stat)), flush=True)
    candidates = [(lb, c) for lb, c in sweep_configs() if not args.only or lb in args.only]
    if args.sweep:
        print("\ncpu-preset candidates (transformer variant):")
        print(HEADER)
        for label, cfg in candidates:
            r = bench(cfg, args.repeats, args.stat)
            print(fmt("cand", "transformer", cfg, r), " ", label, flush=True)


if __name__ == "__main__":
    main()
