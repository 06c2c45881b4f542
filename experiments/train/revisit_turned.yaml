# Experiment: the revisit-pairs recipe (experiments/train/revisit_pairs.yaml) with turned views
# (data/view_rotation.py): each image gets two train-time copies seen by the camera turned about
# its centre by a random small rotation (exact homography, labels from the turned poses), so a
# pair's rotation target cannot be read off either image's look of the room. Same data, model,
# schedule and seed as revisit_pairs.yaml otherwise.
#   relformer-train experiments/train/revisit_turned.yaml
base: revisit_pairs.yaml
feature_copies: 3
view_rotation: {max_yaw_deg: 10.0, max_pitch_deg: 2.5, max_roll_deg: 2.5}
output_dir: runs/revisit_turned
