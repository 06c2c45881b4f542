"""Geometric refinement against the anchors: local features, the anchor map, PoseLib poses."""
