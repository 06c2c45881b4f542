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
#   relformer-train experiments/train/revisit_pairs.yaml
base: ../../config/train/default.yaml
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
output_dir: runs/revisit_pairs
