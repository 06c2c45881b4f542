# The shipped default model (relformer_ros/weights/default.pt, since 2026-12-15): the base recipe
# config/train/default.yaml with turned views (data/view_rotation.py), as
# experiments/train/revisit_turned.yaml does for the revisit-pairs recipe: two extra train-time
# copies of each image seen by the camera turned about its centre, labels from the turned
# poses. Same data, model, pairs, schedule and seed as default.yaml otherwise.
#   relformer-train config/train/turned.yaml   (then relformer-calibrate, docs/results.md)
base: default.yaml
# copy 0: the test-time view; copies 1-2 turned (yaw <= 10 deg, pitch and roll <= 2.5 deg, kept
# inside the image where the model's crop looks)
feature_copies: 3
view_rotation: {max_yaw_deg: 10.0, max_pitch_deg: 2.5, max_roll_deg: 2.5}
output_dir: runs/turned
