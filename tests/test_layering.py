"""Dependencies point down: a module imports only its own package and the layers below it.

The layers, bottom first, and why each sits where it is (the order is the one the code has; a new
package must be placed here, or this test says it is missing):

- `errors`: the exception root (`MissiondError`, `ConfigError`); every layer raises it, so it imports
  nothing.
- `options`: the one `option()` way to declare a table; every package's options derive from it.
- foundations: small stand-alone modules any layer may use: the version (`missiond/__init__.py`), the
  clocks, logging's options, lazy package exports, free ports, Rover's MAVLink numbers, systemd notify.
- `launcher`: the one child-process launcher (spawn, logging set up again in the child, die with the
  parent) for the GP worker, the planner pool and the SITL; it configures the child's logging (`logs`).
- `geo`: frames, CRSs and geodata files, the coordinates every domain package speaks.
- `field`: the mapped fields; a raster is placed in a `geo` frame.
- the domain packages, independent of each other: `planning` (over a field's workspace), `gp`, `bus`
  (zenoh; its client writes `geo` map files), `vehicle` (MAVLink; the virtual sensor samples a field),
  `sitl` (the simulated boat), `recording` (MCAP and the live Foxglove view, from plain numbers). Each
  declares its own options table.
- `config`: composes every package's table into one `MissionConfig`, so it lies above all of them and
  below whoever reads a config.
- `mission`: the daemon, wiring the domain packages from a config.
- `bench`: drives the mission's components in lockstep; its grids run here or on Dask (`bench.cluster`).
- `replay`: relearns a finished mission's samples with the mission's regressor and writers, its grids on
  the bench's cluster runner (so it sits above `bench`, below the command line).
- `cli`: the command line; `__main__` above it runs it for `python -m missiond`.

Imports between two packages of one layer are refused too: they say the layers are not yet split.
Every import counts, at the top, in a function or under `TYPE_CHECKING`: each is a dependency.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

import missiond


@dataclass(frozen=True)
class Layer:
    """Packages (or top-level modules) of the package root that may import only layers below them."""

    name: str
    units: frozenset[str]


def _layer(name: str, *units: str) -> Layer:
    return Layer(name, frozenset(units))


LAYERS = (
    _layer("errors", "errors"),
    _layer("options", "options"),
    _layer("foundations", "__init__", "clock", "logs", "lazy", "ports", "rover", "systemd"),
    _layer("launcher", "launcher"),
    _layer("geo", "geo"),
    _layer("field", "field"),
    _layer("domain", "planning", "gp", "bus", "vehicle", "sitl", "recording"),
    _layer("config", "config"),
    _layer("mission", "mission"),
    _layer("bench", "bench"),
    _layer("replay", "replay"),
    _layer("cli", "cli"),
    _layer("entry", "__main__"),
)


@dataclass(frozen=True)
class Import:
    """One import statement: the importing module, the line, the imported module."""

    module: str
    line: int
    target: str


def _module_name(root: Path, path: Path) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(root: Path) -> Iterator[Import]:
    """Every import of the package at `root` of a module of that same package."""
    package = root.name
    for path in sorted(root.rglob("*.py")):
        module = _module_name(root, path)
        # The package a relative import is resolved against: the module's own, or itself for __init__.
        here = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = here[: len(here) - node.level + 1] if node.level else []
                targets = [".".join([*base, *([node.module] if node.module else [])])]
            else:
                continue
            for target in targets:
                if target == package or target.startswith(package + "."):
                    yield Import(module, node.lineno, target)


def _unit(module: str) -> str:
    """The first name below the package root (`missiond.gp.svgp` -> `gp`); the root itself is `__init__`."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def layering_violations(root: Path, layers: Sequence[Layer]) -> list[str]:
    """One line per import of the package at `root` that does not point down `layers` (bottom first)."""
    rank = {unit: index for index, layer in enumerate(layers) for unit in layer.units}
    problems = []
    for item in _imports(root):
        source, target = _unit(item.module), _unit(item.target)
        where = f"{item.module}:{item.line} imports {item.target}"
        if source not in rank or target not in rank:
            missing = source if source not in rank else target
            problems.append(f"{where}: {missing!r} is in no layer")
        elif source != target and rank[source] <= rank[target]:
            kind = "an upward" if rank[source] < rank[target] else "a same-layer"
            problems.append(
                f"{where}: {kind} import ({layers[rank[source]].name} -> {layers[rank[target]].name})"
            )
    return sorted(set(problems))


def test_missiond_imports_point_down() -> None:
    """No module of missiond imports a package of its own layer or of a layer above it."""
    root = Path(missiond.__file__).parent
    assert layering_violations(root, LAYERS) == []


def test_every_unit_of_the_package_is_in_a_layer() -> None:
    """Each package and top-level module of missiond has its place in the order (a new one must get one)."""
    root = Path(missiond.__file__).parent
    units = {path.stem for path in root.glob("*.py")} | {
        path.parent.name for path in root.glob("*/__init__.py")
    }
    placed = {unit for layer in LAYERS for unit in layer.units}
    assert units - placed == set()


def _write(root: Path, files: dict[str, str]) -> Path:
    """A package `pkg` under `root` from {relative path: source}."""
    for name, source in files.items():
        path = root / "pkg" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(source)
    return root / "pkg"


SYNTHETIC = (_layer("options", "options"), _layer("config", "config"), _layer("mission", "mission", "bench"))


def test_checker_accepts_imports_that_point_down(tmp_path: Path) -> None:
    """Downward, in-package and relative imports pass."""
    root = _write(
        tmp_path,
        {
            "__init__.py": "",
            "options.py": "import json\n",
            "config/__init__.py": "from pkg.options import x\nfrom . import loader\n",
            "config/loader.py": "from .schema import y\n",
            "mission/__init__.py": "import pkg.config\nfrom ..options import z\n",
        },
    )
    assert layering_violations(root, (_layer("root", "__init__"), *SYNTHETIC)) == []


@pytest.mark.parametrize(
    ("files", "expected"),
    [
        (
            {"config/__init__.py": "from pkg.mission.options import MissionOptions\n"},
            "pkg.config:1 imports pkg.mission.options: an upward import (config -> mission)",
        ),
        (
            {"config/schema.py": "def f():\n    from ..mission import runner\n"},
            "pkg.config.schema:2 imports pkg.mission: an upward import (config -> mission)",
        ),
        (
            {"config/a.py": "import typing\nif typing.TYPE_CHECKING:\n    import pkg.mission.b\n"},
            "pkg.config.a:3 imports pkg.mission.b: an upward import (config -> mission)",
        ),
        (
            {"bench/x.py": "from pkg.mission import y\n"},
            "pkg.bench.x:1 imports pkg.mission: a same-layer import (mission -> mission)",
        ),
        (
            {"config/c.py": "import pkg.extra\n"},
            "pkg.config.c:1 imports pkg.extra: 'extra' is in no layer",
        ),
    ],
    ids=["upward", "upward-in-a-function-relative", "upward-type-checking", "same-layer", "unplaced"],
)
def test_checker_refuses_imports_that_do_not_point_down(
    tmp_path: Path, files: dict[str, str], expected: str
) -> None:
    """An upward, same-layer or unplaced import is reported with its module, line and layers."""
    root = _write(tmp_path, {"__init__.py": "", "options.py": "", **files})
    assert layering_violations(root, SYNTHETIC) == [expected]
