"""Frozen-dataclass configs loaded from YAML or dicts; unknown keys are rejected by name."""

from __future__ import annotations

import dataclasses
import pathlib
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A config file or mapping does not match its dataclass (unknown key, wrong type)."""


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that rejects a key given twice in one mapping (PyYAML keeps the last)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def load_yaml(path: str | pathlib.Path) -> dict[str, Any]:
    """Read a YAML file that holds one mapping (an empty file gives ``{}``).

    A key given twice in a mapping is an error (a typo'd override must not pass silently).
    """
    path = pathlib.Path(path)
    try:
        with path.open() as f:
            data = yaml.load(f, Loader=_UniqueKeyLoader)  # a SafeLoader
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return dict(data)


BASE_KEY = "base"
MAX_BASES = 8


def load_recipe(path: str | pathlib.Path) -> dict[str, Any]:
    """A YAML mapping that may build on another: ``base: default.yaml`` (a path relative to the
    file that names it) loads that file first, and this file's keys are merged into it (a
    mapping key by key, recursively; any other value, a list too, replaces the base's). The base
    may name a base of its own, up to ``MAX_BASES`` deep; a cycle is an error.
    """
    chain: list[pathlib.Path] = []

    def load_one(file: pathlib.Path) -> dict[str, Any]:
        file = file.resolve()
        if file in chain:
            names = " -> ".join(str(f) for f in [*chain, file])
            raise ConfigError(f"{chain[0]}: its bases form a cycle: {names}")
        if len(chain) > MAX_BASES:
            raise ConfigError(f"{chain[0]}: more than {MAX_BASES} bases deep")
        chain.append(file)
        data = load_yaml(file)
        base = data.pop(BASE_KEY, None)
        if base is None:
            return data
        if not isinstance(base, str) or not base.strip():
            raise ConfigError(f"{file}: base must name a YAML file, got {base!r}")
        if not (file.parent / base).is_file():
            raise ConfigError(f"{file}: its base {base!r} is not a file ({file.parent / base})")
        return merge_config(load_one(file.parent / base), data)

    return load_one(pathlib.Path(path))


def merge_config(base: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``changes`` merged in: mappings key by key (recursively), anything else
    replaced."""
    out = dict(base)
    for key, value in changes.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_config(out[key], value)
        else:
            out[key] = value
    return out


def from_dict(cls: type[T], data: Mapping[str, Any] | None, where: str = "") -> T:
    """Build the frozen dataclass ``cls`` from ``data``, recursing into nested dataclasses.

    Missing keys take the dataclass defaults; unknown keys and values of the wrong type raise
    ``ConfigError`` naming the dotted key path, after ``where`` (the source, e.g. a file name:
    ``recipe.yaml: optim.lr: expected a number, got 'abc'``).
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    try:
        return _build(cls, data, "")
    except ConfigError as e:
        if not where:
            raise
        raise ConfigError(f"{where}: {e}") from None


def _build(cls: type[T], data: Mapping[str, Any] | None, key: str) -> T:
    """``from_dict`` at the dotted ``key`` ("": the top level)."""
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{key or cls.__name__}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        prefix = f"{key}: " if key else ""
        raise ConfigError(
            f"{prefix}unknown key(s) {unknown} for {cls.__name__}; valid keys: {sorted(fields)}"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = _coerce(hints[name], value, f"{key}.{name}" if key else name)
    return cls(**kwargs)


def load(cls: type[T], path: str | pathlib.Path) -> T:
    """Load ``cls`` from a YAML file (see ``from_dict``)."""
    return from_dict(cls, load_yaml(path), where=str(path))


def to_dict(obj: Any) -> dict[str, Any]:
    """Plain nested dict of a dataclass (tuples become lists), YAML/JSON serialisable."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(obj)


def replace(obj: T, **changes: Any) -> T:
    """A copy of the frozen dataclass ``obj`` with ``changes`` (validated like ``from_dict``)."""
    data = to_dict(obj)
    data.update(changes)
    return from_dict(type(obj), data)


def _coerce(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value, key)
            except ConfigError:
                continue
        raise ConfigError(f"{key}: {value!r} matches none of {tp}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{key}: {value!r} is not one of {list(args)}")
        return value
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, key)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{key}: expected {len(args)} items, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_coerce(a, v, f"{key}[{i}]") for i, (a, v) in pairs)
    if origin in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a mapping, got {type(value).__name__}")
        value_type = args[1] if args else Any
        return {str(k): _coerce(value_type, v, f"{key}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    return value
