"""The layout holds: small modules and functions, imports only downward, one home per concept.

The layers, low to high. A module may import its own layer and those below; an import used
only for type hints (under ``if TYPE_CHECKING:``) is not an arrow at run time and is allowed.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "needlesteer"

MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80

# the longest matching prefix decides a module's layer
LAYERS: dict[str, int] = {
    "needlesteer.se3": 0,
    "needlesteer.errors": 0,
    "needlesteer.output": 0,
    "needlesteer.progress": 0,
    "needlesteer.json_values": 0,
    "needlesteer.segment": 1,
    "needlesteer.kinematics": 1,
    "needlesteer.inverse_kinematics": 1,
    "needlesteer.duty_cycle": 1,
    "needlesteer.reachability": 2,
    "needlesteer.cost": 2,
    "needlesteer.clearance": 2,
    "needlesteer.entry_scan": 2,
    "needlesteer.anatomy": 2,
    "needlesteer.tissue": 3,
    "needlesteer.scenario": 4,
    "needlesteer.parameters": 5,
    "needlesteer.uncertainty": 5,
    "needlesteer.world": 5,
    "needlesteer.draws": 5,
    "needlesteer.observations": 5,
    "needlesteer.observation_tracks": 5,
    "needlesteer.planning": 6,
    "needlesteer.simulate": 7,
    "needlesteer.execute": 8,
    "needlesteer.closed_loop": 8,
    "needlesteer.calibration": 8,
    "needlesteer.analysis": 8,
    "needlesteer.success": 8,
    "needlesteer.robust": 8,
    "needlesteer.recording": 8,
    "needlesteer.io": 9,
    "needlesteer.reproduce": 10,
    "needlesteer.study": 10,
    "needlesteer.plot": 11,
    "needlesteer.cli": 12,
    "needlesteer": 13,  # the package's __init__: the public API
    "needlesteer.__version__": 0,  # a constant the package sets before any import
}

# the planners see the predictor protocol; only these adapters know the tissue model
TISSUE_ADAPTERS = {"needlesteer.planning.tissue_predictor", "needlesteer.planning.rolling"}


def _modules() -> list[tuple[str, Path]]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(SRC).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out.append((name, path))
    return out


MODULES = _modules()


def layer(module: str) -> int:
    return LAYERS[_home(module)]


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def runtime_imports(tree: ast.AST, module: str, is_package: bool) -> list[tuple[int, str]]:
    """``(line, imported module)`` of every needlesteer import outside TYPE_CHECKING blocks."""
    found: list[tuple[int, str]] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = module.split(".")
                keep = len(parts) - node.level + (1 if is_package else 0)
                base = ".".join([*parts[:keep], *([base] if base else [])])
            # `from needlesteer import se3` imports needlesteer.se3; a name that is not a
            # module ranks as the module it comes from (the longest known prefix)
            found.extend((node.lineno, f"{base}.{a.name}") for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return [(line, m) for line, m in found if m == "needlesteer" or m.startswith("needlesteer.")]


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def _home(module: str) -> str:
    return max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len)


def test_every_module_has_a_layer():
    """A new module is placed in the table on purpose, not ranked as the public API."""
    homeless = [
        name for name, _ in MODULES if name != "needlesteer" and _home(name) == "needlesteer"
    ]
    assert not homeless, f"add to LAYERS: {homeless}"


@pytest.mark.parametrize(("name", "path"), MODULES, ids=[m for m, _ in MODULES])
def test_module_is_small(name, path):
    n = len(path.read_text().splitlines())
    assert n <= MAX_MODULE_LINES, f"{name}: {n} lines (at most {MAX_MODULE_LINES})"


@pytest.mark.parametrize(("name", "path"), MODULES, ids=[m for m, _ in MODULES])
def test_functions_are_short(name, path):
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines, line {node.lineno})"
        for node in ast.walk(_tree(path))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"{name}: over {MAX_FUNCTION_LINES} lines: {', '.join(long)}"


@pytest.mark.parametrize(("name", "path"), MODULES, ids=[m for m, _ in MODULES])
def test_imports_go_only_downward(name, path):
    own = layer(name)
    up = [
        f"line {line}: {target} (layer {layer(target)} > {own})"
        for line, target in runtime_imports(_tree(path), name, path.name == "__init__.py")
        if layer(target) > own and not (name == "needlesteer" and target.startswith(name))
    ]
    assert not up, f"{name} (layer {own}) imports upward: " + "; ".join(up)


def test_planners_do_not_know_the_tissue_model():
    for name, path in MODULES:
        if not name.startswith("needlesteer.planning") or name in TISSUE_ADAPTERS:
            continue
        tissue = [
            t
            for _, t in runtime_imports(_tree(path), name, path.name == "__init__.py")
            if t.startswith("needlesteer.tissue")
        ]
        assert not tissue, f"{name} imports {tissue}: planners see only the predictor protocol"


def test_only_the_plot_package_imports_matplotlib():
    for name, path in MODULES:
        if name.startswith("needlesteer.plot"):
            continue
        for node in ast.walk(_tree(path)):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            assert not any(n.startswith("matplotlib") for n in names), f"{name} imports matplotlib"


def test_the_checks_find_a_violation():
    """The import walk sees through nesting and skips TYPE_CHECKING; the layer table ranks."""
    tree = ast.parse(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from needlesteer.cli import main\n"
        "def f():\n    from needlesteer.plot import plan_figure\n"
        "from .fe import ElasticModel\n"
    )
    found = runtime_imports(tree, "needlesteer.tissue.model", False)
    assert found == [(5, "needlesteer.plot.plan_figure"), (6, "needlesteer.tissue.fe.ElasticModel")]
    assert layer("needlesteer.plot.plan") > layer("needlesteer.tissue.model")
    assert layer("needlesteer.json_values") < layer("needlesteer.io.plan_file")
