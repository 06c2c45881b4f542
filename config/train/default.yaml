# The shipped default model: cpu preset, frozen ImageNet Lite0 backbone (features computed once,
# two augmented views per image), branches trained on pairs mined from 40 synthetic training
# scenes (seeds 1000-1039), validated on 4 other scenes (seeds 3000-3003). The paper's optimiser
# (Adam 0.9/0.999, eps 1e-10, lr 1e-4, weight decay 1e-4, batch 8); bf16 autocast on CPU.
# Reproduce: see docs/results.md (render, then `relformer-train config/train/default.yaml`).
model:
  preset: cpu
  backbone: {freeze: true}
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
optim: {lr: 1.0e-4, batch_size: 8, step_epochs: 4, gamma: 0.5}
epochs: 6
val_pairs: 256
feature_copies: 2
feature_dtype: float16
precision: bf16
threads: 2
seed: 0
output_dir: runs/default
