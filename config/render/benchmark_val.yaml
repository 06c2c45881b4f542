# The synthetic benchmark's validation scenes (seeds 3000-3003): the camera and sequences of
# benchmark.yaml with four independent sequences (no revisiting pass), as the shipped model
# was selected on them. The trainer validates on cross-sequence pairs within 1 m / 30 degrees
# of all four sequences (split: all). See docs/results.md.
width: 320
height: 240
num_sequences: 4
frames_per_sequence: 100
test_sequences: 1
revisit: none
trajectory:
  fps: 10.0
