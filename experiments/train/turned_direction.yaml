# Experiment: the shipped recipe (config/train/turned.yaml) with a loss term on the translation
# direction (LossConfig.direction_weight, relformer_ros/model/losses.py): on validation pairs
# the shipped model's Δx has a median direction error of 65° while its length hedges short
# (docs/lab/notebook.md item 11). Same data, features (the shipped run's cache), model, schedule and
# seed otherwise.
# Measured (docs/lab/notebook.md item 12): the translation did not gain; stopped after 7 epochs.
#   relformer-train experiments/train/turned_direction.yaml
base: ../../config/train/turned.yaml
loss: {direction_weight: 1.0}
output_dir: runs/turned_direction
feature_cache_dir: runs/turned/cache
