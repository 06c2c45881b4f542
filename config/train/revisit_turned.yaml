# Experiment: the revisit-pairs recipe (config/train/revisit_pairs.yaml) with turned views
# (data/view_rotation.py): each image gets two train-time copies seen by the camera turned about
# its centre by a random small rotation (exact homography, labels from the turned poses), so a
# pair's rotation target cannot be read off either image's look of the room. Same data, model,
# schedule and seed as revisit_pairs.yaml otherwise.
#   relformer-train config/train/revisit_turned.yaml
model:
  preset: cpu
  backbone: {freeze: true}
  # 14x14 -> 7x7 translation map, 28x28 -> 7x7 rotation map: 4x shorter sequences, and a
  # rotation of ~6 degrees moves the content by one cell, within the 3x3 pair projection's reach.
  trans: {pool: 2, pair_kernel: 3}
  rot: {pool: 4, pair_kernel: 3}
train_data:
  root: data_cache/benchmark_revisit/train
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
  root: data_cache/benchmark_revisit/val
  split: all
optim: {lr: 1.0e-3, batch_size: 32, warmup_steps: 200, step_epochs: 4, gamma: 0.5}
epochs: 12
pairs_per_epoch: 24000
val_pairs: 256
# copy 0: the test-time view; copies 1-2: turned (yaw up to 10 deg, pitch and roll up to 2.5,
# redrawn until the model's centre crop stays inside the image: the crop leaves ~55 px left and
# right but only 15 px above and below at 320x240)
feature_copies: 3
view_rotation: {max_yaw_deg: 10.0, max_pitch_deg: 2.5, max_roll_deg: 2.5}
feature_dtype: float16
precision: bf16
threads: 2
seed: 0
output_dir: runs/revisit_turned
checkpoint_every_epochs: 4
