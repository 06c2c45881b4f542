"""Self-describing checkpoints: one file with config, weights, format version and fingerprint.

Layout (plain dicts, tensors and strings only, so ``torch.load(weights_only=True)`` reads it)::

    {"format": "relformer_ros.model", "format_version": 1,
     "config": to_dict(ModelConfig), "state_dict": {name: Tensor},
     "fingerprint": sha256 hex of (config, weights), "extra": {...} (caller's, plain data)}

The fingerprint covers the canonical JSON of the config and every tensor's name, dtype, shape and
bytes, so it is the same for every save of the same weights and any bit flip is detected.
Loading rebuilds the model from the stored config without touching backbone weight files (the
checkpoint holds all weights) and loads the state dict strictly; anything that does not fit
raises ``CheckpointError`` naming the problem: a wrong format version (an int), a config that
is not a mapping or has an empty section, weights of another name set, shape or dtype.

``extra`` (calibration, training provenance) is deliberately outside the fingerprint: tools such
as ``relformer-calibrate`` update it in place (atomically), and the fingerprint keeps naming the
weights and architecture it was computed for (anchor files record it).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import pathlib
import zipfile
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from relformer_ros.atomic import atomic_torch_save
from relformer_ros.config import ConfigError, from_dict, replace, to_dict
from relformer_ros.model.config import ModelConfig
from relformer_ros.model.relformer import Relformer, build_model

logger = logging.getLogger(__name__)

FORMAT = "relformer_ros.model"
FORMAT_VERSION = 1
_KEYS = {"format", "format_version", "config", "state_dict", "fingerprint", "extra"}


class CheckpointError(RuntimeError):
    """A checkpoint file is unreadable, corrupt, of another format/version or does not fit."""


def fingerprint(cfg_dict: Mapping[str, Any], state_dict: Mapping[str, Tensor]) -> str:
    """sha256 hex digest of a config dict and a state dict (order-independent, device-free)."""
    h = hashlib.sha256()
    h.update(json.dumps(cfg_dict, sort_keys=True, separators=(",", ":")).encode())
    for name in sorted(state_dict):
        t = state_dict[name].detach().cpu().contiguous()
        h.update(f"\n{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def save_checkpoint(
    path: str | os.PathLike,
    model: Relformer,
    cfg: ModelConfig | None = None,
    extra: Mapping[str, Any] | None = None,
) -> str:
    """Write ``model`` atomically to ``path`` (temp file in the same folder, fsync, rename).

    cfg defaults to ``model.cfg`` and must equal it. extra: plain data (numbers, strings, lists,
    dicts, tensors), e.g. training step or metrics. Returns the fingerprint.
    """
    cfg = model.cfg if cfg is None else cfg
    if cfg != model.cfg:
        raise CheckpointError("cfg differs from the config the model was built with")
    _check_plain(extra or {}, "extra")
    cfg_dict = to_dict(cfg)
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    fp = fingerprint(cfg_dict, state)
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": cfg_dict,
        "state_dict": state,
        "fingerprint": fp,
        "extra": dict(extra or {}),
    }
    path = pathlib.Path(path)
    atomic_torch_save(payload, path)
    logger.info("saved checkpoint %s (fingerprint %s)", path, fp[:12])
    return fp


def _load_failure(path: pathlib.Path, e: Exception) -> str:
    """torch.load's reason in a line (its safe loader's advice to load unsafely left out); a
    file that is no zip archive (what torch.save writes) is said so, not by the byte that
    tripped the legacy reader (``KeyError: '101'``)."""
    if not zipfile.is_zipfile(path):
        return "not a complete zip archive (torch.save writes one)"
    text = str(e).strip()
    if text.startswith("Weights only load failed"):
        return "not a file of tensors"
    return text.splitlines()[0] if text else type(e).__name__


def _read_payload(path: pathlib.Path) -> dict[str, Any]:
    """The raw checkpoint dict, checked for format, version, fields and fingerprint."""
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, random bytes, pickled objects...
        raise CheckpointError(
            f"{path}: unreadable (truncated or not a checkpoint): {_load_failure(path, e)}"
        ) from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint")
    version = payload.get("format_version")
    if type(version) is not int or version != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: format version {version!r}, this code reads version {FORMAT_VERSION}"
        )
    missing = _KEYS - set(payload)
    if missing:
        raise CheckpointError(f"{path}: missing fields {sorted(missing)}")
    state = payload["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        raise CheckpointError(f"{path}: state_dict is not a mapping of tensors")
    fp = fingerprint(payload["config"], state)
    if fp != payload["fingerprint"]:
        raise CheckpointError(
            f"{path}: fingerprint mismatch (stored {str(payload['fingerprint'])[:12]}, computed "
            f"{fp[:12]}): the file is corrupt or was edited"
        )
    return payload


def _empty_sections(cls: type, data: Mapping[str, Any], where: str = "") -> list[str]:
    """Dotted names of nested config sections stored as None (from_dict would default them)."""
    found = []
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else None
        if not dataclasses.is_dataclass(default) or f.name not in data:
            continue
        value = data[f.name]
        if not isinstance(value, Mapping):
            found.append(f"{where}{f.name}")
        else:
            found += _empty_sections(type(default), value, f"{where}{f.name}.")
    return found


def _stored_config(path: pathlib.Path, payload: Mapping[str, Any]) -> ModelConfig:
    data = payload["config"]
    if not isinstance(data, Mapping):
        raise CheckpointError(f"{path}: stored config is not a mapping: {type(data).__name__}")
    empty = _empty_sections(ModelConfig, data)
    if empty:
        raise CheckpointError(f"{path}: stored config has sections that are not mappings: {empty}")
    try:
        return from_dict(ModelConfig, data)
    except (ConfigError, TypeError) as e:
        raise CheckpointError(f"{path}: stored config is invalid: {e}") from e


def load_checkpoint(
    path: str | os.PathLike,
    map_location: str | torch.device = "cpu",
    expected: ModelConfig | None = None,
) -> tuple[Relformer, ModelConfig, dict[str, Any]]:
    """Rebuild the exact model stored at a local ``path``.

    expected: if given, the stored config must equal it (backbone.pretrained/weights_path
        aside, which only matter when training starts).
    Returns (model in train mode on ``map_location``, its config, meta) where meta holds
    'fingerprint', 'format_version' and 'extra'.
    """
    path = pathlib.Path(path)
    payload = _read_payload(path)
    version = payload["format_version"]
    state = payload["state_dict"]
    cfg = _stored_config(path, payload)
    fp = payload["fingerprint"]
    if expected is not None:
        diff = _config_diff(_structural(expected), _structural(cfg))
        if diff:
            raise CheckpointError(f"{path}: config does not match the expected one: {diff}")

    # Weights come from the checkpoint, so never look for pretrained backbone files here.
    model = build_model(_structural(cfg))
    model.cfg = cfg
    own = model.state_dict()
    missing_keys = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing_keys or unexpected:
        raise CheckpointError(
            f"{path}: weights do not fit the stored config: missing {missing_keys[:5]}"
            f"{'...' if len(missing_keys) > 5 else ''} ({len(missing_keys)}), unexpected "
            f"{unexpected[:5]}{'...' if len(unexpected) > 5 else ''} ({len(unexpected)})"
        )
    # Shapes, then dtypes: load_state_dict would cast silently (float16 weights into float32).
    for what, of in (("shape", lambda t: tuple(t.shape)), ("dtype", lambda t: t.dtype)):
        bad = [
            f"{k}: stored {of(state[k])} vs model {of(own[k])}"
            for k in own
            if of(state[k]) != of(own[k])
        ]
        if bad:
            raise CheckpointError(f"{path}: {what} mismatch: {'; '.join(bad[:5])}")
    model.load_state_dict(state, strict=True)
    model.to(map_location)
    meta = {"fingerprint": fp, "format_version": version, "extra": payload["extra"]}
    logger.info("loaded checkpoint %s (%s, fingerprint %s)", path, cfg.preset, fp[:12])
    return model, cfg, meta


def update_extra(
    path: str | os.PathLike,
    updates: Mapping[str, Any],
    output: str | os.PathLike | None = None,
) -> str:
    """Merge ``updates`` into a checkpoint's ``extra`` and write it atomically (in place unless
    ``output``); returns the (unchanged) fingerprint.

    The stored config, weights and fingerprint are copied as they are, not re-serialised: a
    checkpoint written before a config field existed keeps its fingerprint (re-serialising
    would add the field's default and change it), so anchor files made with it stay valid. The
    file is verified first (format, version, fingerprint); nothing is written when it fails.
    """
    path = pathlib.Path(path)
    payload = _read_payload(path)
    _stored_config(path, payload)  # a file whose config no longer parses is not rewritten
    _check_plain(dict(updates), "extra")
    payload["extra"] = {**payload["extra"], **updates}
    out = pathlib.Path(output or path)
    atomic_torch_save(payload, out)
    fp = str(payload["fingerprint"])
    logger.info("updated extra %s of %s (fingerprint %s)", sorted(updates), out, fp[:12])
    return fp


def _structural(cfg: ModelConfig) -> ModelConfig:
    backbone = {**to_dict(cfg.backbone), "pretrained": False, "weights_path": None}
    return replace(cfg, backbone=backbone)


def _config_diff(a: ModelConfig, b: ModelConfig) -> list[str]:
    def flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            if isinstance(v, Mapping):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    fa, fb = flat(to_dict(a)), flat(to_dict(b))
    keys = sorted(set(fa) | set(fb))
    return [
        f"{k}: expected {fa.get(k)!r}, stored {fb.get(k)!r}" for k in keys if fa.get(k) != fb.get(k)
    ]


def _check_plain(value: Any, where: str) -> None:
    # Anything else would make the file unreadable with weights_only=True.
    if value is None or isinstance(value, bool | int | float | str | Tensor):
        return
    if isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
        return
    if isinstance(value, Mapping):
        for k, v in value.items():
            if not isinstance(k, str):
                raise CheckpointError(f"{where}: keys must be strings, got {k!r}")
            _check_plain(v, f"{where}.{k}")
        return
    raise CheckpointError(f"{where}: {type(value).__name__} is not plain data")
