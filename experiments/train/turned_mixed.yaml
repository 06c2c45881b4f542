# Experiment (2026-12-15): the shipped recipe (config/train/turned.yaml) trained on both pair
# sets at once: its own pairs (independently exploring sequences of the 40 training rooms, mined
# up to 2 m / 45 degrees) and the revisit-pairs recipe's (experiments/train/revisit_turned.yaml: the
# same 40 room seeds rendered with sequences that revisit each other, pairs across passes within
# 1 m / 30 degrees), turned views on both. Same model, schedule, pairs per epoch and seed.
# Question: on validation, the average of the two models' predictions is 0.03 m better in
# position than either (docs/lab/notebook.md item 13); does one model trained on both pair sets get it?
#   relformer-train experiments/train/turned_mixed.yaml
# Result (docs/lab/notebook.md item 15): epoch 12 is the best unseen model so far, symmetric 0.383 m /
# 6.89 deg on the v2 test scenes (nearest anchor 0.369 m / 10.27; shipped 0.41 m / 7.56), but
# its validation on this config's val_data chose epoch 7 (score 1.419 vs the shipped run's
# 1.357) and epoch 12 misses the fusion test's covariance bar (79 % vs 80 %): not shipped.
# Retrained in fp32 on a CPU without native bf16 (item 17, 2026-12-17; add
# --set precision=fp32 to get the same run on a CPU that has it): epoch 12 with its own
# translation shrink 0.382 m / 7.14 deg on the test scenes (shipped 0.380 m / 7.56 deg), worse
# than the shipped model in position on the seen sequences and in the fresh room: not shipped.
base: ../../config/train/turned.yaml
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
output_dir: runs/turned_mixed
