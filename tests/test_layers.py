"""The package's import graph: every import points down the layer table, and there is no circle.

Reads every module of ``rmpdata/`` with ``ast`` (imports inside functions and under ``TYPE_CHECKING`` count
too: a late import is still a dependency). The layer table below is the architecture of
``docs/architecture.md``; a new package or top-level module must be added to it, in its layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parent.parent / "rmpdata"

#: Layer of each top-level room of the package, lowest first. A module may import its own layer or lower.
LAYERS: dict[str, int] = {
    "rmpdata.version": 0,
    "rmpdata.errors": 0,
    "rmpdata.arrays": 0,
    "rmpdata.geometry": 0,
    "rmpdata.kinematics": 0,
    "rmpdata.extensions": 0,
    "rmpdata.storage": 0,
    "rmpdata.dataset": 1,
    "rmpdata.engine": 2,
    "rmpdata.converters": 3,
    "rmpdata.synthetic": 3,
    "rmpdata.features": 3,
    "rmpdata.subsets": 3,
    "rmpdata.masking": 4,
    "rmpdata.metrics": 4,
    "rmpdata.stats": 5,
    "rmpdata.baselines": 6,
    "rmpdata.train": 6,
    "rmpdata.robustness": 6,
    "rmpdata.show": 6,
    "rmpdata.testing": 7,
    "rmpdata.demo": 8,
    "rmpdata.cli": 9,
}
#: The package's front door (``rmpdata.open``) may import anything; nothing inside imports it.
FRONT_DOOR = "rmpdata"
#: Third-party modules that only some rooms may import.
RESTRICTED = {"argparse": ("rmpdata.cli",), "torch": ("rmpdata.train",), "ray": ("rmpdata.engine",)}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE_DIR.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE_DIR.rglob("*.py"))}


MODULES = _modules()


def _resolve(name: str) -> str:
    """The module a dotted name refers to (``rmpdata.dataset.open_dataset`` -> ``rmpdata.dataset``).

    A name inside a room of :data:`LAYERS` that this checkout does not have (an optional room such as
    ``rmpdata.train`` before it lands) resolves to that room, not to the front door."""
    wanted = name
    while name not in MODULES and "." in name:
        name = name.rsplit(".", 1)[0]
    if name == FRONT_DOOR and wanted != FRONT_DOOR:
        parts = wanted.split(".")
        rooms = [".".join(parts[:n]) for n in range(len(parts), 1, -1) if ".".join(parts[:n]) in LAYERS]
        if rooms:
            return rooms[0]
    return name


def _imports(module: str, path: Path) -> list[tuple[str, int]]:
    """``(imported module, line)`` for every import in ``path`` (relative imports resolved)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found: list[tuple[str, int]] = []
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((alias.name, node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for (
                alias
            ) in node.names:  # "from rmpdata.x import y" imports the module rmpdata.x.y when it is one
                candidate = f"{base}.{alias.name}"
                found.append((candidate if candidate in MODULES else base, node.lineno))
    return found


def _room(module: str) -> str:
    """The entry of :data:`LAYERS` that holds ``module``."""
    parts = module.split(".")
    for n in range(len(parts), 1, -1):
        if ".".join(parts[:n]) in LAYERS:
            return ".".join(parts[:n])
    raise AssertionError(f"{module} is in no layer: add its room to LAYERS in tests/test_layers.py")


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for module, path in MODULES.items():
        graph[module] = {
            _resolve(name) for name, _ in _imports(module, path) if name.split(".")[0] == "rmpdata"
        } - {module}
    return graph


def test_every_module_is_in_a_layer():
    rooms = {_room(m) for m in MODULES if m != FRONT_DOOR}
    assert rooms <= set(LAYERS)
    assert len(MODULES) > 50  # the scan found the package, not an empty folder


def test_imports_point_down_the_layers():
    upward = []
    for module, path in MODULES.items():
        if module == FRONT_DOOR:
            continue
        layer = LAYERS[_room(module)]
        for name, line in _imports(module, path):
            if name.split(".")[0] != "rmpdata":
                continue
            target = _resolve(name)
            if target == FRONT_DOOR:
                upward.append(f"{module}:{line} imports the package front door {name!r}")
            elif LAYERS[_room(target)] > layer:
                upward.append(
                    f"{module}:{line} (layer {layer}) imports {target} (layer {LAYERS[_room(target)]})"
                )
    assert upward == []


def test_there_is_no_import_circle():
    graph = _graph()
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    circles: list[list[str]] = []

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph.get(module, ())):
            if state.get(target) == 1:
                circles.append(path[path.index(target) :] + [target] if target in path else [module, target])
            elif target not in state:
                visit(target, path + [target])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert circles == []


@pytest.mark.parametrize("restricted", sorted(RESTRICTED))
def test_restricted_imports_stay_in_their_rooms(restricted):
    allowed = RESTRICTED[restricted]
    offenders = [
        f"{module}:{line}"
        for module, path in MODULES.items()
        for name, line in _imports(module, path)
        if name.split(".")[0] == restricted and not module.startswith(allowed)
    ]
    assert offenders == []


def test_the_circle_check_finds_a_circle(monkeypatch):
    """The check itself: a made-up two-module circle is reported."""
    graph = {"rmpdata.a": {"rmpdata.b"}, "rmpdata.b": {"rmpdata.a"}}
    monkeypatch.setattr(f"{__name__}._graph", lambda: graph)
    with pytest.raises(AssertionError):
        test_there_is_no_import_circle()
