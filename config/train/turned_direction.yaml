# Experiment: the shipped recipe (config/train/turned.yaml) with a loss term on the translation
# direction (LossConfig.direction_weight, relformer_ros/model/losses.py): on validation pairs
# the shipped model's Δx has a median direction error of 65° while its length hedges short
# (docs/results.md item 11). Same data, features (the shipped run's cache), model, schedule and
# seed otherwise.
# Measured (docs/results.md item 12): the translation did not gain; stopped after 7 epochs.
#   relformer-train config/train/turned_direction.yaml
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
# copy 0: the test-time view; copies 1-2 turned (yaw <= 10 deg, pitch and roll <= 2.5 deg, kept
# inside the image where the model's crop looks)
feature_copies: 3
view_rotation: {max_yaw_deg: 10.0, max_pitch_deg: 2.5, max_roll_deg: 2.5}
feature_dtype: float16
precision: bf16
threads: 2
seed: 0
loss: {direction_weight: 1.0}
output_dir: runs/turned_direction
feature_cache_dir: runs/turned/cache
checkpoint_every_epochs: 4
