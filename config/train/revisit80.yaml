# The revisit-pairs recipe (config/train/revisit_pairs.yaml) on 80 training rooms instead of 40:
# with 40 the validation score stopped improving from epoch 3 while the training loss kept
# falling (docs/results.md). Render seeds 1000-1079 (the first 40 are revisit_pairs' rooms):
#   relformer-render data_cache/benchmark_revisit/train --num-scenes 80 --seed 1000 \
#     --config config/render/benchmark_revisit_all.yaml
#   relformer-render data_cache/benchmark_revisit/val --num-scenes 4 --seed 3000 \
#     --config config/render/benchmark_revisit_all.yaml
#   relformer-train config/train/revisit80.yaml
model:
  preset: cpu
  backbone: {freeze: true}
  # 14x14 -> 7x7 translation map, 28x28 -> 7x7 rotation map: 4x shorter sequences, and a
  # rotation of ~6 degrees moves the content by one cell, within the 3x3 pair projection's reach.
  trans: {pool: 2, pair_kernel: 3}
  rot: {pool: 4, pair_kernel: 3}
train_data:
  root: data_cache/benchmark_revisit/train
  split: train
  # Pairs like the evaluation's: a frame of another pass over the same area within 1 m and
  # 30 degrees, among the 120 most similar frames by descriptor.
  mining:
    num_neighbors: 120
    max_distance: 1.0
    min_distance: 0.05
    max_angle_deg: 30.0
    exclude_same_sequence: true
val_data:
  root: data_cache/benchmark_revisit/val
  split: all
optim: {lr: 1.0e-3, batch_size: 32, warmup_steps: 200, step_epochs: 4, gamma: 0.5}
epochs: 12
pairs_per_epoch: 24000
val_pairs: 256
# best.pt is chosen on symmetric predictions, as the localizer makes them
val_symmetric: true
feature_copies: 1
feature_dtype: float16
precision: bf16
threads: 2
seed: 0
output_dir: runs/revisit80
checkpoint_every_epochs: 4
