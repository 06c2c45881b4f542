# The revisit-pairs recipe (experiments/train/revisit_pairs.yaml) on 80 training rooms instead of 40:
# with 40 the validation score stopped improving from epoch 3 while the training loss kept
# falling (docs/results.md). Render seeds 1000-1079 (the first 40 are revisit_pairs' rooms):
#   relformer-render data_cache/benchmark_revisit/train --num-scenes 80 --seed 1000 \
#     --config config/render/benchmark_revisit_all.yaml
#   relformer-render data_cache/benchmark_revisit/val --num-scenes 4 --seed 3000 \
#     --config config/render/benchmark_revisit_all.yaml
#   relformer-train experiments/train/revisit80.yaml
base: revisit_pairs.yaml
train_data:
  scenes: []  # all 80 rooms of the folder
val_symmetric: true
output_dir: runs/revisit80
