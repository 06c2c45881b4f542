"""Imports inside the package run one way, floor by floor; none runs back up.

geometry -> data -> model -> training | localizer -> evaluation -> bags -> ros -> tools. The
top-level modules (``config``, ``atomic``, ``cpu``, ``resources``, ``fastdds_profile``) and the
shipped weights (``weights``) form the ground floor. A module imports only from its own subpackage
and from floors below it; ``training`` and ``localizer`` share a floor and import neither each
other. Imports inside functions count too (a lazy import that runs back up is still a cycle).
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "relformer_ros"
FLOORS = {
    "": 0,  # the top-level modules and the weights package
    "geometry": 1,
    "data": 2,
    "model": 3,
    "training": 4,
    "localizer": 4,
    "evaluation": 5,
    "bags": 6,
    "ros": 7,
    "tools": 8,
}
GROUND = {"config", "atomic", "cpu", "resources", "fastdds_profile", "weights"}


def subpackage(module: str) -> str:
    """The floor key of a ``relformer_ros`` module name (``""`` for the ground floor)."""
    parts = module.split(".")
    if len(parts) == 1 or parts[1] in GROUND:
        return ""
    if parts[1] not in FLOORS:
        raise AssertionError(f"{module}: subpackage {parts[1]!r} has no floor in test_layers.py")
    return parts[1]


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(tree: ast.AST, module: str) -> list[tuple[str, int]]:
    """(``relformer_ros`` module, line) of every import in ``tree``, relative ones resolved."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")[: -node.level]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((name, node.lineno))
    ours = [(n, line) for n, line in found if n.split(".")[0] == "relformer_ros"]
    return ours


def upward(importer: str, target: str) -> bool:
    a, b = subpackage(importer), subpackage(target)
    return a != b and FLOORS[b] >= FLOORS[a]


def violations() -> list[str]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        me = module_name(path)
        for target, line in imported(ast.parse(path.read_text()), me):
            if upward(me, target):
                out.append(f"{path.relative_to(PACKAGE.parent)}:{line}: {me} imports {target}")
    return out


def test_no_import_runs_back_up_a_floor():
    found = violations()
    assert not found, "imports against the layer order:\n" + "\n".join(found)


@pytest.mark.parametrize(
    ("importer", "target", "expected"),
    [
        ("relformer_ros.ros.node", "relformer_ros.localizer.localizer", False),
        ("relformer_ros.geometry.poses", "relformer_ros.data.intrinsics", True),
        ("relformer_ros.localizer.preprocess", "relformer_ros.training.feature_bank", True),
        ("relformer_ros.training.trainer", "relformer_ros.localizer.fusion", True),
        ("relformer_ros.training.trainer", "relformer_ros.training.config", False),
        ("relformer_ros.atomic", "relformer_ros.geometry.poses", True),
        ("relformer_ros.tools.demo", "relformer_ros.config", False),
    ],
)
def test_the_rule_flags_what_runs_up_or_sideways(importer, target, expected):
    assert upward(importer, target) is expected


def test_relative_and_lazy_imports_are_seen():
    tree = ast.parse("def f():\n    from ..bags import messages\n")
    assert imported(tree, "relformer_ros.geometry.poses") == [("relformer_ros.bags", 2)]


def test_an_unknown_subpackage_must_be_given_a_floor():
    with pytest.raises(AssertionError, match="has no floor"):
        subpackage("relformer_ros.newthing.module")
