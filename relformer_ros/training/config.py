"""Training configuration: frozen dataclasses loaded from YAML (unknown keys rejected).

The model section names a preset and overrides some of its fields::

    model: {preset: cpu, variant: conv}

is the ``cpu`` preset with ``variant: conv``; nested sections (``trans.transformer.layers``)
merge key by key. The paper's optimiser settings are the defaults (Adam, β 0.9/0.999,
ε 1e-10, lr 1e-4, weight decay 1e-4, batch 8).
"""

from __future__ import annotations

import copy
import dataclasses
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import yaml

from relformer_ros.config import ConfigError, from_dict, load_recipe, to_dict
from relformer_ros.data.datasets import DatasetConfig
from relformer_ros.data.view_rotation import ViewRotationConfig
from relformer_ros.model.config import ModelConfig, preset
from relformer_ros.model.losses import LossConfig


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Adam as in the paper, with a step schedule (lr × gamma every ``step_epochs``) and an
    optional linear warm-up over the first ``warmup_steps`` optimiser steps."""

    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-10
    weight_decay: float = 1e-4
    batch_size: int = 8
    step_epochs: int = 10
    gamma: float = 0.5
    grad_clip: float = 0.0  # max gradient norm; 0 disables
    warmup_steps: int = 0

    def __post_init__(self) -> None:
        b1, b2 = self.betas
        _refuse_any(
            ("optim.lr", self.lr, self.lr >= 0, ">= 0 (0: the weights stay as they start)"),
            ("optim.betas", self.betas, 0 <= b1 < 1 and 0 <= b2 < 1, "each in [0, 1)"),
            ("optim.eps", self.eps, self.eps > 0, "> 0"),
            ("optim.weight_decay", self.weight_decay, self.weight_decay >= 0, ">= 0"),
            ("optim.batch_size", self.batch_size, self.batch_size >= 1, ">= 1"),
            ("optim.step_epochs", self.step_epochs, self.step_epochs >= 1, ">= 1"),
            ("optim.gamma", self.gamma, self.gamma > 0, "> 0"),
            ("optim.grad_clip", self.grad_clip, self.grad_clip >= 0, ">= 0 (0: off)"),
            ("optim.warmup_steps", self.warmup_steps, self.warmup_steps >= 0, ">= 0"),
        )


def _refuse_any(*rules: tuple[str, Any, bool, str]) -> None:
    """ConfigError naming every (key, value, holds, rule) whose rule does not hold: checked
    when the recipe is read, before any work (torch or numpy would fail on some only after the
    feature pass, without naming the key, and accept others: a negative lr, a gamma < 0)."""
    broken = [f"{key} must be {rule}, got {value!r}" for key, value, ok, rule in rules if not ok]
    if broken:
        raise ConfigError("; ".join(broken))


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run.

    The frozen backbone runs once per image (``feature_copies`` augmented views each, the first
    the plain test-time view) and the branches train on the stored maps, which makes CPU
    training practical; so ``model.backbone.freeze`` must be true (end-to-end training of the
    backbone is not implemented).

    extra_train_data: more training datasets after ``train_data``, each mined with its own
        ``mining`` (pairs never join two datasets); an epoch draws its queries from all of them
        alike. Each has its own feature cache file, so a mix reuses the caches of its parts.
    feature_dtype: storage precision of precomputed maps.
    view_rotation: turn every train-time copy (``feature_copies`` > 1) by a random rotation
        about the camera centre, the labels following (``data.view_rotation``; off by default).
    crop_shift: how far (pixels of the resized image, per axis) the train-time copies' crop
        may move from the centre: 0 (default) keeps it centred, ``null`` is the paper's random
        crop anywhere. Centred because independent random crops of the two pair images turn
        them by up to ±10° that the relative-pose target does not contain (docs/data.md).
    feature_cache_dir: where precomputed features are cached (None: ``output_dir``/cache); runs
        that share a backbone and data can share one (the file name is a hash of both).
    pairs_per_epoch: pairs drawn per epoch from the pools (0: one per query with a pool).
    val_pairs: validation queries, drawn once, fixed; each gets the most similar frame of
        another sequence within ``val_overlap`` (metres, degrees) of its pose, as a mapping pass
        would provide (pure retrieval mixes retrieval failures into the model's score).
    val_symmetric: score validation (and so choose ``best.pt``) on symmetric predictions, both
        pair orders averaged, as the localizer makes them (``relformer_ros.model.symmetric``).
    checkpoint_every_epochs: also keep ``epoch-NNN.pt`` every this many epochs (0: only
        ``last.pt`` and ``best.pt``).
    init_checkpoint: start from this checkpoint's weights (fine-tuning; its model config must
        equal ``model``); the optimiser, schedule and loss weights start fresh. Ignored on
        ``resume``, which restores everything from ``output_dir``.
    max_steps: stop after this many optimiser steps (0: run all epochs); for smoke tests.
    device: ``auto`` takes CUDA when present.
    precision: ``bf16`` runs the branches under bfloat16 autocast (fast on CPUs with AMX and on
        GPUs); the loss, optimiser and stored weights stay float32. On a CPU without native
        bf16 it falls back to fp32 with a warning (``trainer.bf16_autocast``).
    """

    model: ModelConfig = dataclasses.field(default_factory=lambda: preset("cpu"))
    loss: LossConfig = LossConfig()
    optim: OptimConfig = OptimConfig()
    train_data: DatasetConfig = DatasetConfig()
    extra_train_data: tuple[DatasetConfig, ...] = ()
    val_data: DatasetConfig | None = None
    epochs: int = 30
    pairs_per_epoch: int = 0
    val_pairs: int = 256
    val_overlap: tuple[float, float] = (1.0, 30.0)
    val_symmetric: bool = False
    val_every_epochs: int = 1
    seed: int = 0
    output_dir: str = "runs/train"
    feature_copies: int = 2
    view_rotation: ViewRotationConfig = ViewRotationConfig()
    crop_shift: int | None = 0  # = input_transform.DEFAULT_CROP_SHIFT (not in the cache key)
    feature_dtype: Literal["float16", "float32"] = "float16"
    feature_cache_dir: str | None = None
    num_workers: int = 0  # unused (the branches train on precomputed maps); older recipes set it
    checkpoint_every_epochs: int = 0
    init_checkpoint: str | None = None
    max_steps: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    precision: Literal["fp32", "bf16"] = "fp32"
    threads: int = 0  # torch intra-op threads on CPU; 0 keeps torch's default

    def __post_init__(self) -> None:
        if not self.model.backbone.freeze:
            raise ConfigError(
                "model.backbone.freeze must be true: the branches train on precomputed backbone "
                "features (end-to-end training is not implemented)"
            )
        if self.feature_copies < 1:
            raise ConfigError(f"feature_copies must be >= 1, got {self.feature_copies}")
        if self.crop_shift is not None and self.crop_shift < 0:
            raise ConfigError(f"crop_shift must be >= 0 or null, got {self.crop_shift}")
        if self.view_rotation.enabled and self.feature_copies < 2:
            raise ConfigError("view_rotation turns the train-time copies: set feature_copies >= 2")
        if self.epochs < 1 or self.optim.batch_size < 1:
            raise ConfigError("epochs and optim.batch_size must be positive")
        if self.max_steps < 0:
            raise ConfigError(f"max_steps must be >= 0 (0: all epochs), got {self.max_steps}")
        distance, angle = self.val_overlap
        every, workers = self.checkpoint_every_epochs, self.num_workers
        _refuse_any(
            ("seed", self.seed, self.seed >= 0, ">= 0"),
            ("pairs_per_epoch", self.pairs_per_epoch, self.pairs_per_epoch >= 0, ">= 0"),
            ("val_pairs", self.val_pairs, self.val_pairs >= 1 or self.val_data is None, ">= 1"),
            ("val_overlap", self.val_overlap, distance > 0 and angle > 0, "(m, deg), both > 0"),
            ("val_every_epochs", self.val_every_epochs, self.val_every_epochs >= 1, ">= 1"),
            ("checkpoint_every_epochs", every, every >= 0, ">= 0 (0: off)"),
            ("threads", self.threads, self.threads >= 0, ">= 0 (0: torch's default)"),
            ("num_workers", workers, workers >= 0, ">= 0"),
        )
        if self.model.input_size[0] != self.model.input_size[1]:
            raise ConfigError(f"training uses square crops; input_size {self.model.input_size}")


def _merge(base: dict[str, Any], overrides: Mapping[str, Any], where: str) -> dict[str, Any]:
    out = dict(base)
    for key, value in overrides.items():
        if key not in out:
            raise ConfigError(f"{where}: unknown key {key!r}; valid keys: {sorted(out)}")
        if isinstance(out[key], dict) and isinstance(value, Mapping):
            out[key] = _merge(out[key], value, f"{where}.{key}")
        else:
            out[key] = value
    return out


def resolve_model(section: Mapping[str, Any] | None) -> dict[str, Any]:
    """A full model config dict: the named preset (default ``cpu``) with overrides merged."""
    section = dict(section or {})
    name = section.pop("preset", "cpu")
    if not isinstance(name, str):
        raise ConfigError(f"model.preset must be a preset name, got {name!r}")
    return _merge(to_dict(preset(name)), section, "model")


def train_config_from_dict(data: Mapping[str, Any], where: str = "") -> TrainConfig:
    """TrainConfig from a mapping whose ``model`` section is preset + overrides."""
    data = dict(data)
    data["model"] = resolve_model(data.get("model"))
    return from_dict(TrainConfig, data, where=where)


def set_dotted(data: dict[str, Any], assignment: str) -> dict[str, Any]:
    """Apply ``"a.b.c=value"`` to a nested mapping (value parsed as YAML) and return it.

    Only the path is created here; whether the key exists is checked when the config is built,
    so a typo fails with the valid keys listed.
    """
    key, sep, raw = assignment.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override {assignment!r}: expected KEY=VALUE, e.g. model.variant=conv")
    parts = key.strip().split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif not isinstance(child, dict):
            where = ".".join(parts[: i + 1])
            raise ConfigError(f"override {assignment!r}: {where} is not a section")
        node = child
    node[parts[-1]] = _parse_value(raw)
    return data


def _parse_value(raw: str) -> Any:
    # YAML 1.1 reads "2e-3" (no dot) as a string; a command line means the number
    try:
        return int(raw)
    except ValueError:
        pass
    try:
        return float(raw)
    except ValueError:
        return yaml.safe_load(raw) if raw.strip() else None


def load_train_config(
    path: str | pathlib.Path, sets: Sequence[str] = (), **overrides: Any
) -> TrainConfig:
    """Load a training recipe (YAML, which may build on a ``base:`` file: ``load_recipe``);
    ``overrides`` replace top-level keys (e.g. ``output_dir``), then each ``sets`` item
    (``"model.variant=conv"``) replaces one nested key."""
    data = load_recipe(path)
    data.update({k: v for k, v in overrides.items() if v is not None})
    recipe = copy.deepcopy(data)
    for assignment in sets:
        set_dotted(data, assignment)
    try:
        return train_config_from_dict(data, where=str(path))
    except ConfigError:
        if not sets or not _builds(recipe):
            raise
    # the recipe alone is fine: the mistake is an override's, named as the command line's
    return train_config_from_dict(data, where="--set")


def _builds(data: dict[str, Any]) -> bool:
    try:
        train_config_from_dict(data)
    except ConfigError:
        return False
    return True
