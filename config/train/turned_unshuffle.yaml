# Experiment (2026-12-15): the shipped recipe (config/train/turned.yaml) with both maps reduced
# to 7x7 by space to depth (ModelConfig BranchConfig.pool_mode: unshuffle) instead of average
# pooling: the sequences stay 49 tokens long, and where a feature lies inside its 2x2 (translation)
# or 4x4 (rotation) block is kept as channels (448 and 640 of them). Question: is the translation
# direction (65 degrees median error, docs/results.md item 11) lost in the averaging?
#   relformer-train config/train/turned_unshuffle.yaml
# Result (docs/results.md item 13): no. Stopped after epoch 5: translation training loss 0.727
# (shipped run 0.711), validation score 1.657 (1.467), worse at 4 of the 5 epochs.
model:
  preset: cpu
  backbone: {freeze: true}
  trans: {pool: 2, pool_mode: unshuffle, pair_kernel: 3}
  rot: {pool: 4, pool_mode: unshuffle, pair_kernel: 3}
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
output_dir: runs/turned_unshuffle
checkpoint_every_epochs: 4
