# The synthetic benchmark: 7-Scenes-like camera at 320x240 (focal 292.5), four hand-held
# sequences per scene (the last is the test split), sampled at 10 Hz so consecutive frames
# are less redundant than at 30 Hz. Used for the default model's training scenes
# (seeds 1000-1039) and its held-out test scenes (seeds 2000-2007): see docs/results.md.
width: 320
height: 240
num_sequences: 4
frames_per_sequence: 100
test_sequences: 1
trajectory:
  fps: 10.0
