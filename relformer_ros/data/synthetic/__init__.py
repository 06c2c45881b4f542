"""Synthetic posed indoor scenes: procedural rooms, CPU ray casting, 7-Scenes-format output."""
