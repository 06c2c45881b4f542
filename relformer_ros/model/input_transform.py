"""The image transform of a model's input: the paper's resize + crop scaled to the model's size.

One definition for every place an image becomes model input: the localizer's preprocessing
(test-time view) and the training feature bank (test-time and augmented train-time views).
"""

from __future__ import annotations

from relformer_ros.data.transforms import TransformConfig
from relformer_ros.model.config import ModelConfig

DEFAULT_CROP_SHIFT = 0
"""Train-time crop offset of the bank's copies, px: centred (``TrainConfig.crop_shift``)."""


def transform_config(
    cfg: ModelConfig, jitter: float = 0.5, max_shift: int | None = DEFAULT_CROP_SHIFT
) -> TransformConfig:
    """The paper's transform scaled to the model's input: resize to 256/224 of the crop.

    Train-time views keep the centred crop by default (``max_shift`` 0): an independent random
    crop of each pair image is a rotation the target does not contain (see data/transforms.py).
    ``max_shift=None`` is the paper's random crop (anywhere in the resized image).
    """
    crop = cfg.input_size[0]
    return TransformConfig(
        resize=round(crop * 256 / 224),
        crop=crop,
        brightness=jitter,
        contrast=jitter,
        saturation=jitter,
        max_shift=max_shift,
        mean=cfg.normalization_mean,
        std=cfg.normalization_std,
    )
