# Experiment (not the shipped model; docs/results.md): the default recipe trained on pairs
# shaped like the evaluation's. Training and validation scenes rendered with
# config/render/benchmark_revisit_all.yaml (every sequence after the first walks again an
# earlier one's path), so each frame has a frame of another pass within 1 m / 30 degrees; pairs
# are mined across sequences only. Render (40 rooms; or the 80 of revisit80.yaml, whose first
# 40 these are: each room depends on its seed only), then train:
#   relformer-render data_cache/benchmark_revisit/train --num-scenes 40 --seed 1000 \
#     --config config/render/benchmark_revisit_all.yaml
#   relformer-render data_cache/benchmark_revisit/val --num-scenes 4 --seed 3000 \
#     --config config/render/benchmark_revisit_all.yaml
#   relformer-train config/train/revisit_pairs.yaml
# The default recipe (config/train/default.yaml): cpu preset, 7x7 maps, 3x3 pair projections, frozen ImageNet
# Lite0 backbone (features computed once, the centred view of each image), branches trained on
# pairs mined from 40 synthetic training scenes (seeds 1000-1039), validated on 4 other scenes
# (seeds 3000-3003). Adam as in the paper (0.9/0.999, eps 1e-10, weight decay 1e-4) but lr 1e-3
# with warm-up and batch 32: at the paper's lr 1e-4 / batch 8 no run learned rotation within the
# CPU budget (docs/results.md). bf16 autocast on CPU.
# Reproduce: see docs/results.md (render, then `relformer-train config/train/default.yaml`).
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
feature_copies: 1
feature_dtype: float16
precision: bf16
threads: 2
seed: 0
output_dir: runs/revisit_pairs
checkpoint_every_epochs: 4
