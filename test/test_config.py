"""Config loading: frozen dataclasses from YAML, defaults, nested types, unknown keys rejected."""

import dataclasses
import pathlib
from typing import Literal

import pytest

from relformer_ros.config import (
    ConfigError,
    from_dict,
    load,
    load_recipe,
    load_yaml,
    replace,
    to_dict,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True)
class Inner:
    layers: int = 2
    dropout: float = 0.1


@dataclasses.dataclass(frozen=True)
class Outer:
    name: str = "cpu"
    mode: Literal["a", "b"] = "a"
    size: tuple[int, int] = (224, 224)
    inner: Inner = Inner()
    path: str | None = None
    mean: tuple[float, ...] = (0.5, 0.5, 0.5)


def test_defaults_and_nested_values(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("name: paper\nsize: [256, 192]\ninner:\n  layers: 6\nmean: [1, 2, 3]\n")
    cfg = load(Outer, f)
    assert cfg == Outer(name="paper", size=(256, 192), inner=Inner(layers=6), mean=(1.0, 2.0, 3.0))
    assert isinstance(cfg.mean[0], float)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.name = "x"


def test_empty_file_gives_defaults(tmp_path):
    f = tmp_path / "empty.yaml"
    f.write_text("")
    assert load(Outer, f) == Outer()


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"nmae": "x"}, "unknown key(s) ['nmae']"),
        ({"inner": {"layer": 3}}, "inner: unknown key(s) ['layer']"),
        ({"mode": "c"}, "mode: 'c' is not one of"),
        ({"size": [1, 2, 3]}, "size: expected 2 items"),
        ({"inner": {"layers": 2.5}}, "inner.layers: expected an integer"),
        ({"inner": {"dropout": "high"}}, "inner.dropout: expected a number"),
        ({"name": 3}, "name: expected a string"),
        ({"inner": 5}, "inner: expected a mapping"),
    ],
)
def test_bad_values_are_rejected_with_the_key_named(data, needle):
    with pytest.raises(ConfigError) as e:
        from_dict(Outer, data)
    assert needle in str(e.value)


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load(Outer, tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml"):
        load(Outer, bad)
    lst = tmp_path / "list.yaml"
    lst.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load(Outer, lst)
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("bogus: 1\n")
    with pytest.raises(ConfigError, match=r"unknown.yaml: unknown key"):
        load(Outer, unknown)


def test_a_key_given_twice_is_rejected_at_any_depth(tmp_path):
    top = tmp_path / "top.yaml"
    top.write_text("name: a\nname: b\n")
    with pytest.raises(ConfigError, match=r"top\.yaml.*duplicate key 'name'"):
        load(Outer, top)
    nested = tmp_path / "nested.yaml"
    nested.write_text("inner:\n  layers: 2\n  layers: 3\n")
    with pytest.raises(ConfigError, match="duplicate key 'layers'"):
        load(Outer, nested)


def test_every_shipped_config_loads_without_duplicate_keys():
    root = pathlib.Path(__file__).resolve().parents[1] / "config"
    files = sorted(root.rglob("*.yaml"))
    assert len(files) >= 8
    for f in files:
        assert isinstance(load_yaml(f), dict), f


def test_round_trip_and_replace_copy_never_mutate():
    base = Outer(inner=Inner(layers=4))
    assert from_dict(Outer, to_dict(base)) == base
    changed = replace(base, name="tiny")
    assert changed.name == "tiny" and base.name == "cpu"
    with pytest.raises(ConfigError):
        replace(base, nope=1)


def test_a_recipe_merges_its_chain_of_bases_key_by_key(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "base.yaml").write_text("a: 1\nm: {x: 1, y: [1, 2]}\nlist: [1, 2]\n")
    (tmp_path / "sub" / "mid.yaml").write_text("base: ../base.yaml\nm: {y: [3]}\nb: 2\n")
    (tmp_path / "top.yaml").write_text("base: sub/mid.yaml\nm: {z: 3}\nlist: [9]\na: 5\n")
    assert load_recipe(tmp_path / "top.yaml") == {
        "a": 5,
        "b": 2,
        "m": {"x": 1, "y": [3], "z": 3},  # mappings merge; a list replaces the base's
        "list": [9],
    }
    assert load_recipe(tmp_path / "base.yaml") == load_yaml(tmp_path / "base.yaml")


@pytest.mark.parametrize(
    ("files", "expected"),
    [
        ({"top.yaml": "base: top.yaml\n"}, "its bases form a cycle"),
        ({"top.yaml": "base: b.yaml\n", "b.yaml": "base: top.yaml\n"}, "its bases form a cycle"),
        ({"top.yaml": "base: nowhere.yaml\n"}, "its base 'nowhere.yaml' is not a file"),
        ({"top.yaml": "base: [a.yaml]\n"}, "base must name a YAML file"),
        ({"top.yaml": "base: b.yaml\n", "b.yaml": "a: [1\n"}, "b.yaml: not valid YAML"),
    ],
)
def test_a_bad_base_is_refused_naming_the_file(tmp_path, files, expected):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(ConfigError, match=expected) as err:
        load_recipe(tmp_path / "top.yaml")
    assert "top.yaml" in str(err.value) or "b.yaml" in str(err.value)


def test_every_training_recipe_loads_and_holds_only_what_it_changes():
    from relformer_ros.training.config import load_train_config

    recipes = sorted(ROOT.glob("config/train/*.yaml")) + sorted(
        ROOT.glob("experiments/train/*.yaml")
    )
    assert {p.name for p in recipes} >= {"default.yaml", "turned.yaml", "revisit_pairs.yaml"}
    for path in recipes:
        load_train_config(path)  # raises on an unknown key or a bad base
        if path.name != "default.yaml":
            assert "base" in load_yaml(path), f"{path} repeats its base instead of naming it"
    assert {p.name for p in ROOT.glob("config/train/*.yaml")} == {"default.yaml", "turned.yaml"}
