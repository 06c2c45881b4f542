# Experiment (2026-12-15): the shipped recipe (config/train/turned.yaml) trained on both pair
# sets at once: its own pairs (independently exploring sequences of the 40 training rooms, mined
# up to 2 m / 45 degrees) and the revisit-pairs recipe's (config/train/revisit_turned.yaml: the
# same 40 room seeds rendered with sequences that revisit each other, pairs across passes within
# 1 m / 30 degrees), turned views on both. Same model, schedule, pairs per epoch and seed.
# Question: on validation, the average of the two models' predictions is 0.03 m better in
# position than either (docs/results.md item 13); does one model trained on both pair sets get it?
#   relformer-train config/train/turned_mixed.yaml
# Result (docs/results.md item 15): epoch 12 is the best unseen model so far, symmetric 0.383 m /
# 6.89 deg on the v2 test scenes (nearest anchor 0.369 m / 10.27; shipped 0.41 m / 7.56), but
# its validation on this config's val_data chose epoch 7 (score 1.419 vs the shipped run's
# 1.357) and epoch 12 misses the fusion test's covariance bar (79 % vs 80 %): not shipped.
# Retrained in fp32 on a CPU without native bf16 (item 17, 2026-12-17; add
# --set precision=fp32 to get the same run on a CPU that has it): epoch 12 with its own
# translation shrink 0.382 m / 7.14 deg on the test scenes (shipped 0.380 m / 7.56 deg), worse
# than the shipped model in position on the seen sequences and in the fresh room: not shipped.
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
extra_train_data:
  - root: data_cache/benchmark_revisit/train
    # the first 40 rooms (seeds 1000-1039): the folder also holds revisit80.yaml's 80
    scenes: [
      synth-1000, synth-1001, synth-1002, synth-1003, synth-1004, synth-1005, synth-1006, synth-1007,
      synth-1008, synth-1009, synth-1010, synth-1011, synth-1012, synth-1013, synth-1014, synth-1015,
      synth-1016, synth-1017, synth-1018, synth-1019, synth-1020, synth-1021, synth-1022, synth-1023,
      synth-1024, synth-1025, synth-1026, synth-1027, synth-1028, synth-1029, synth-1030, synth-1031,
      synth-1032, synth-1033, synth-1034, synth-1035, synth-1036, synth-1037, synth-1038, synth-1039
    ]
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
output_dir: runs/turned_mixed
checkpoint_every_epochs: 4
