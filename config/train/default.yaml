# The base recipe (the shipped model until 2026-12-15; config/train/turned.yaml, the shipped
# one now, adds turned views to it; the ablations use it as it is): cpu preset with 7x7 maps
# and 3x3 pair projections, frozen ImageNet Lite0 backbone (features computed once, the
# centred view of each image), branches trained on pairs mined from 40 synthetic training
# scenes (seeds 1000-1039), validated on 4 other scenes (seeds 3000-3003). Adam as in the paper
# (0.9/0.999, eps 1e-10, weight decay 1e-4) but lr 1e-3 with warm-up and batch 32: at the
# paper's lr 1e-4 / batch 8 no run learned rotation within the CPU budget (docs/results.md).
# bf16 autocast on CPU.
# Reproduce: see docs/results.md (render, then `relformer-train config/train/default.yaml`).
model:
  preset: cpu
  backbone: {freeze: true}
  # 14x14 -> 7x7 translation map, 28x28 -> 7x7 rotation map: 4x shorter sequences, and a
  # rotation of ~6 degrees moves the content by one cell, within the 3x3 pair projection's reach.
  trans: {pool: 2, pair_kernel: 3}
  rot: {pool: 4, pair_kernel: 3}
train_data:
  root: data_cache/benchmark/train
  split: train
  # 120 descriptor neighbours within the pose bounds: with the paper's 40, 92% of the pool were
  # frames of the same sequence (median 0.35 m / 6°), far smaller motions than between a
  # mapping and a query pass.
  mining: {num_neighbors: 120, max_distance: 2.0, min_distance: 0.1, max_angle_deg: 45.0}
val_data:
  root: data_cache/benchmark/val
  split: all
optim: {lr: 1.0e-3, batch_size: 32, warmup_steps: 200, step_epochs: 4, gamma: 0.5}
epochs: 12
pairs_per_epoch: 24000
val_pairs: 256
feature_copies: 1
feature_dtype: float16
precision: bf16
threads: 2
seed: 0
output_dir: runs/default
checkpoint_every_epochs: 4
