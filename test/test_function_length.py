"""No function in the package is longer than a reader can take in at once (the house style)."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "relformer_ros"
MAX_LINES = 80  # a function's lines, its signature and docstring included


def long_functions(max_lines: int = MAX_LINES) -> list[str]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > max_lines:
                    where = path.relative_to(PACKAGE.parent)
                    out.append(f"{where}:{node.lineno} {node.name}: {lines} lines")
    return out


def test_no_function_is_longer_than_80_lines():
    found = long_functions()
    assert not found, f"functions over {MAX_LINES} lines (split them):\n" + "\n".join(found)


def test_the_check_sees_a_long_function():
    assert long_functions(max_lines=20), "some function of the package has more than 20 lines"
