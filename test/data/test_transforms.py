"""Train/test image transforms: sizes, crops, jitter ranges, normalisation, seeding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from relformer_ros.data.transforms import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    TransformConfig,
    build_transform,
    center_crop,
    color_jitter,
    random_crop,
    resize_shorter,
)


@pytest.fixture
def image():
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(480, 640, 3), dtype=np.uint8)


def test_resize_shorter_edge(image):
    assert resize_shorter(image, 256).shape == (256, 341, 3)
    assert resize_shorter(image.transpose(1, 0, 2), 256).shape == (341, 256, 3)
    assert resize_shorter(image, 480) is image


def test_crops(image):
    c = center_crop(image, 100)
    np.testing.assert_array_equal(c, image[190:290, 270:370])
    r = random_crop(image, 100, np.random.default_rng(1))
    assert r.shape == (100, 100, 3)
    with pytest.raises(ValueError, match="smaller than the crop"):
        center_crop(image[:50], 100)


def test_max_shift_bounds_the_crop_offset_from_the_centre(image):
    coords = np.stack(np.mgrid[0:480, 0:640], axis=-1)  # each pixel holds its (y, x)
    rng = np.random.default_rng(0)
    starts = {tuple(random_crop(coords, 100, rng, max_shift=3)[0, 0]) for _ in range(300)}
    # the centred 100-px window of 480x640 starts at (190, 270); all 7x7 offsets occur
    assert starts == {(y, x) for y in range(187, 194) for x in range(267, 274)}
    np.testing.assert_array_equal(
        random_crop(image, 100, rng, max_shift=0), center_crop(image, 100)
    )
    with pytest.raises(ValueError, match="max_shift"):
        random_crop(image, 100, rng, max_shift=-1)


def test_paper_sizes_and_imagenet_normalisation(image):
    cfg = TransformConfig()
    assert (cfg.resize, cfg.crop) == (256, 224)
    for train in (True, False):
        out = build_transform(cfg, train)(image, np.random.default_rng(0))
        assert out.shape == (3, 224, 224) and out.dtype == torch.float32
    grey = np.full((300, 400, 3), 128, np.uint8)
    out = build_transform(cfg, train=False)(grey)
    expected = (128 / 255 - np.array(IMAGENET_MEAN)) / np.array(IMAGENET_STD)
    np.testing.assert_allclose(out[:, 0, 0].numpy(), expected, rtol=1e-5)


def test_test_time_is_deterministic_centre_crop(image):
    cfg = TransformConfig(resize=64, crop=48)
    t = build_transform(cfg, train=False)
    a = t(image)
    torch.testing.assert_close(a, t(image, np.random.default_rng(5)))
    small = resize_shorter(image, 64)
    expected = center_crop(small, 48).astype(np.float32) / 255
    expected = (expected - np.array(IMAGENET_MEAN, np.float32)) / np.array(IMAGENET_STD, np.float32)
    np.testing.assert_allclose(a.numpy(), expected.transpose(2, 0, 1), atol=1e-6)


def test_train_time_is_random_but_seeded(image):
    t = build_transform(TransformConfig(resize=64, crop=48), train=True)
    a = t(image, np.random.default_rng(1))
    torch.testing.assert_close(a, t(image, np.random.default_rng(1)))
    assert not torch.equal(a, t(image, np.random.default_rng(2)))
    with pytest.raises(ValueError, match="rng"):
        t(image)


def test_color_jitter_ranges():
    img = np.random.default_rng(0).uniform(0.2, 0.6, (8, 8, 3)).astype(np.float32)
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(color_jitter(img, 0, 0, 0, rng), img)
    for s in range(20):
        out = color_jitter(img, 0.5, 0.0, 0.0, np.random.default_rng(s))
        ratio = out / img
        assert np.allclose(ratio, ratio.flat[0], atol=1e-5)  # brightness: one factor
        assert 0.5 - 1e-6 <= ratio.flat[0] <= 1.5 + 1e-6
        grey = color_jitter(img, 0.0, 0.0, 1.0, np.random.default_rng(s))
        assert grey.min() >= 0 and grey.max() <= 1
    # Saturation 0 (factor drawn near 0) makes the image nearly grey.
    desat = color_jitter(img, 0.0, 0.0, 1.0, np.random.default_rng(123))
    assert desat.dtype == np.float32


def test_bad_inputs(image):
    with pytest.raises(ValueError, match="exceeds"):
        build_transform(TransformConfig(resize=64, crop=100), train=False)
    with pytest.raises(ValueError, match="uint8"):
        build_transform(TransformConfig(), train=False)(image.astype(np.float32))
