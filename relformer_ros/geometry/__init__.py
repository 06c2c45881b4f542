"""Rotations, poses, error metrics and averaging (numpy and torch, batched)."""
