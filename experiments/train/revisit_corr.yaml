# Experiment: the revisit-pairs recipe (experiments/train/revisit_pairs.yaml) with the local
# correlation extension (model/correlation.py, not in the paper): the cosine-similarity volume of
# the 14x14 reduction_4 maps within +-5 cells (+-80 px, about +-14 degrees at this focal) is
# projected into both branches' tokens. Same data, schedule and seed as revisit_pairs.yaml.
#   relformer-train experiments/train/revisit_corr.yaml
base: revisit_pairs.yaml
model:
  # the extension: 121 displacement channels per cell, pooled to each branch's 7x7 map
  correlation: {radius: 5, endpoint: reduction_4}
output_dir: runs/revisit_corr
