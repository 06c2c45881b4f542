# Experiment (2026-12-15): the shipped recipe (config/train/turned.yaml) with both maps reduced
# to 7x7 by space to depth (ModelConfig BranchConfig.pool_mode: unshuffle) instead of average
# pooling: the sequences stay 49 tokens long, and where a feature lies inside its 2x2 (translation)
# or 4x4 (rotation) block is kept as channels (448 and 640 of them). Question: is the translation
# direction (65 degrees median error, docs/lab/notebook.md item 11) lost in the averaging?
#   relformer-train experiments/train/turned_unshuffle.yaml
# Result (docs/lab/notebook.md item 13): no. Stopped after epoch 5: translation training loss 0.727
# (shipped run 0.711), validation score 1.657 (1.467), worse at 4 of the 5 epochs.
base: ../../config/train/turned.yaml
model:
  trans: {pool_mode: unshuffle}
  rot: {pool_mode: unshuffle}
output_dir: runs/turned_unshuffle
