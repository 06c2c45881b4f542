# Scenes for the revisit-pairs experiment (experiments/train/revisit_pairs.yaml; not the shipped
# model): the camera and sequences of benchmark.yaml, but every sequence after the first walks
# again the path of an earlier one (up to 0.6 m sideways, gaze turned by up to ~25 degrees), so
# every frame has a frame of another pass over its area and cross-sequence training pairs look
# like a mapping pass and a later query pass. See docs/results.md.
width: 320
height: 240
num_sequences: 4
frames_per_sequence: 100
test_sequences: 1
revisit: all
trajectory:
  fps: 10.0
