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


def imported(tree: ast.AST, module: str, package: bool = False) -> list[tuple[str, int]]:
    """(``relformer_ros`` module, line) of every import in ``tree`` of ``module`` (an
    ``__init__`` with ``package``), relative ones resolved; ``from X import name`` also gives
    ``X.name`` (a name may be a module: ``from relformer_ros import ros``)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # "." is the package itself in an __init__, else the module's
                parts = module.split(".")
                base = parts[: len(parts) - node.level + (1 if package else 0)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((name, node.lineno))
            found += [(f"{name}.{a.name}", node.lineno) for a in node.names if a.name != "*"]
    ours = [(n, line) for n, line in found if n.split(".")[0] == "relformer_ros"]
    return ours


def upward(importer: str, target: str) -> bool:
    a, b = subpackage(importer), subpackage(target)
    return a != b and FLOORS[b] >= FLOORS[a]


def violations() -> list[str]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        me, package = module_name(path), path.name == "__init__.py"
        for target, line in imported(ast.parse(path.read_text()), me, package):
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
    assert imported(tree, "relformer_ros.geometry.poses") == [
        ("relformer_ros.bags", 2),
        ("relformer_ros.bags.messages", 2),
    ]


def test_imported_names_and_an_init_s_relative_imports_are_resolved():
    """``from relformer_ros import ros`` runs up from geometry; in ``geometry/__init__.py``,
    ``from . import poses`` is ``relformer_ros.geometry.poses`` (not a floor above)."""
    up = imported(ast.parse("from relformer_ros import ros\n"), "relformer_ros.geometry.poses")
    assert any(upward("relformer_ros.geometry.poses", t) for t, _ in up), up
    init = imported(ast.parse("from . import poses\n"), "relformer_ros.geometry", package=True)
    assert ("relformer_ros.geometry.poses", 1) in init
    assert not any(upward("relformer_ros.geometry", t) for t, _ in init)


def test_an_unknown_subpackage_must_be_given_a_floor():
    with pytest.raises(AssertionError, match="has no floor"):
        subpackage("relformer_ros.newthing.module")
