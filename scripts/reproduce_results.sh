#!/usr/bin/env bash
# Reproduce docs/results.md: render the synthetic benchmark, train the shipped model and the
# ablation variants, evaluate them under the seen and unseen protocols.
# About 2.5 h on a 2-core CPU with native bf16 (rendering ~15 min, features ~30 min, training
# ~90 min, eval ~15 min). On one without it training runs in fp32 at ~4.7 min per epoch of 750
# steps (measured 2026-12-17, an AVX2-only AMD EPYC, family not recorded): ~3 h for the six trainings, ~4.5 h in all (estimated).
# Every step is skipped when its output exists, so an interrupted run picks up where it stopped
# (training resumes from its last epoch).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# shellcheck disable=SC1091
. .venv/bin/activate

render() {  # render DIR NUM SEED CONFIG
  [ -d "$1" ] || relformer-render "$1" --num-scenes "$2" --seed "$3" --config "$4"
}
# Training and test scenes: three independent mapping passes and a query pass that revisits
# one of them (training uses the mapping passes only; the seen protocol queries the revisiting
# pass); validation scenes: four independent passes (docs/results.md).
render data_cache/benchmark/train 40 1000 config/render/benchmark.yaml
render data_cache/benchmark/val 4 3000 config/render/benchmark_val.yaml
render data_cache/benchmark/test 8 2000 config/render/benchmark.yaml
# The 4 validation rooms again, with sequences that revisit each other: with the validation
# scenes above, the pairs the shipped model's translation shrink is fitted on.
render data_cache/benchmark_revisit/val 4 3000 config/render/benchmark_revisit_all.yaml

train() {  # train OUTPUT_DIR [relformer-train args...]; a finished run resumes to a no-op
  local out=$1
  shift
  local resume=()
  if [ -f "$out/last.state.pt" ]; then resume=(--resume); fi
  relformer-train config/train/default.yaml --output-dir "$out" \
    --set feature_cache_dir=runs/default/cache "${resume[@]}" "$@"
}
# The base recipe (the model shipped until 2026-12-15, a4f0646e4bef), whose runs the ablations
# below share their cached features and schedule with.
train runs/default
relformer-calibrate runs/default/best.pt --root data_cache/benchmark/val --threads 2
# The shipped model (relformer_ros/weights/default.pt is runs/turned/best.pt): the base recipe
# with turned views (data/view_rotation.py; its features of 3 views per image take ~20 min).
# Its calibration (since 2026-12-17) fits the translation shrink on both kinds of validation
# pairs and measures the covariance's error on the base validation pairs, the shrink applied.
turned_resume=()
if [ -f runs/turned/last.state.pt ]; then turned_resume=(--resume); fi
relformer-train config/train/turned.yaml "${turned_resume[@]}"
relformer-calibrate runs/turned/best.pt --root data_cache/benchmark/val \
  --shrink-root data_cache/benchmark/val data_cache/benchmark_revisit/val --threads 2
# Ablations at a third of the budget (4 of the 12 epochs, the same schedule): the full model's
# own 4-epoch checkpoint is runs/default/epoch-004.pt.
train runs/variant-conv --epochs 4 --set model.variant=conv
train runs/variant-baseline --epochs 4 --set model.variant=baseline
train runs/variant-quat --epochs 4 --set model.rotation_repr=quat
train runs/variant-9d --epochs 4 --set model.rotation_repr=9d

# The 4-epoch transformer is epoch-004.pt of the default run, which was also the best of its
# first 4 epochs by the validation score (each variant's best.pt is its best of 4).
models=(
  --model default=runs/turned/best.pt
  --model "base recipe (no turned views)=runs/default/best.pt"
  --model "transformer 6d, 4 ep=runs/default/epoch-004.pt"
  --model "transformer quat, 4 ep=runs/variant-quat/best.pt"
  --model "transformer 9d, 4 ep=runs/variant-9d/best.pt"
  --model "conv, 4 ep=runs/variant-conv/best.pt"
  --model "baseline, 4 ep=runs/variant-baseline/best.pt"
)
# the rows drawn in the trajectory plots (more than four are unreadable)
traj=(--trajectory-methods "default" "default, symmetric" "base recipe (no turned views), symmetric"
  "baseline, 4 ep, symmetric")
# Experiments (not shipped; docs/results.md): the same model trained on revisiting rooms with
# pairs shaped like the evaluation's, on 40 and on 80 rooms, and on the 40 rooms with turned
# views (data/view_rotation.py). REPRODUCE_EXPERIMENTS=1 adds them (about 2.5 h more: 84 more
# scenes to render, three trainings; the turned views' features alone take ~20 min).
if [ "${REPRODUCE_EXPERIMENTS:-0}" = 1 ]; then
  render data_cache/benchmark_revisit/train 80 1000 config/render/benchmark_revisit_all.yaml
  for exp in revisit_pairs revisit80 revisit_turned; do
    resume=()
    if [ -f "runs/$exp/last.state.pt" ]; then resume=(--resume); fi
    relformer-train "experiments/train/$exp.yaml" "${resume[@]}"
  done
  models+=(
    --model "experiment: revisit pairs=runs/revisit_pairs/best.pt"
    --model "experiment: revisit pairs, 80 rooms=runs/revisit80/best.pt"
    --model "experiment: revisit pairs, turned views=runs/revisit_turned/best.pt"
  )
  traj=(--trajectory-methods "default, symmetric" "base recipe (no turned views), symmetric"
    "experiment: revisit pairs, symmetric" "experiment: revisit pairs, turned views, symmetric")
fi
# Every model is reported twice: as trained (forward) and symmetric (both pair orders averaged,
# how the localizer runs it by default): relformer-eval's --pair-orders both.
# Unseen: test scenes never used in training or model selection.
relformer-eval --root data_cache/benchmark/test "${models[@]}" --references overlap \
  --max-queries-per-scene 100 --threads 2 --protocol unseen --output-dir runs/eval_unseen \
  "${traj[@]}"
# Seen: the held-out test sequence of eight training scenes, against their training sequences.
relformer-eval --root data_cache/benchmark/train \
  --scenes synth-1000 synth-1001 synth-1002 synth-1003 synth-1004 synth-1005 synth-1006 synth-1007 \
  "${models[@]}" --references overlap --max-queries-per-scene 100 --threads 2 --protocol seen \
  --output-dir runs/eval_seen "${traj[@]}"
echo "tables: runs/eval_unseen/results.md runs/eval_seen/results.md"
