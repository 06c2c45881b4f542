#!/usr/bin/env bash
# Accuracy half of the cpu preset's size study (docs/model.md, "How the cpu preset was
# chosen"): one epoch (750 steps of 32 pairs) of the shipped recipe, config/train/turned.yaml,
# for each branch width, same data, pairs, schedule and seed; the validation errors are in each
# run's history.json. The latency half is `benchmarks/bench_model.py --sweep`.
#   bash experiments/scripts/cpu_preset_sweep.sh [FEATURE_CACHE_DIR]
# Needs data_cache/benchmark (scripts/reproduce_results.sh renders it); the feature bank is
# computed once (~30 min) into FEATURE_CACHE_DIR (default runs/turned/cache) and reused.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
cache="${1:-runs/turned/cache}"
for spec in "128 4 256" "256 4 512"; do
  read -r width heads ff <<<"$spec"
  args=()
  for branch in trans rot; do
    args+=(--set "model.$branch.transformer.d_model=$width")
    args+=(--set "model.$branch.transformer.heads=$heads")
    args+=(--set "model.$branch.transformer.ff=$ff")
  done
  .venv/bin/relformer-train config/train/turned.yaml --output-dir "runs/cpu_sweep/ch$width" \
    --epochs 1 --set "feature_cache_dir=$cache" --set precision=fp32 --set threads=1 "${args[@]}"
done
