"""Shipped model files (package data) and where to find them."""

from __future__ import annotations

import pathlib

DEFAULT_MODEL = "default.pt"


def default_model_path() -> pathlib.Path:
    """Path of the shipped default checkpoint (``relformer_ros/weights/default.pt``)."""
    return pathlib.Path(__file__).with_name(DEFAULT_MODEL)
