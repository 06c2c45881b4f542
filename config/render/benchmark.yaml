# The synthetic benchmark: 7-Scenes-like camera at 320x240 (focal 292.5), four hand-held
# sequences per scene (the last is the test split), sampled at 10 Hz so consecutive frames
# are less redundant than at 30 Hz. The test sequence walks again the path of one of the
# three mapping sequences (up to 0.6 m sideways, gaze turned by up to ~25 degrees), a query pass
# over a mapped area as in 7-Scenes; the mapping sequences explore on their own. Used for the
# default model's training scenes (seeds 1000-1039) and its held-out test scenes
# (seeds 2000-2007): see docs/results.md.
width: 320
height: 240
num_sequences: 4
frames_per_sequence: 100
test_sequences: 1
revisit: test
trajectory:
  fps: 10.0
