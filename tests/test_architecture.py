"""The import graph the README draws: every arrow points down, and a process imports what it runs.

Read from the source (``ast``), not from ``sys.modules``, so an import inside a function counts too.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("common", "sim", "vehicle", "gcs", "lab", "fleet")

#: unit -> the units (and third-party roots) it must never import.
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "common": ("sim", "vehicle", "gcs", "lab", "fleet"),
    "common.mavlink": ("sim", "vehicle", "gcs", "lab", "fleet", "zenoh"),
    "sim": ("vehicle", "gcs", "lab", "fleet", "pymavlink"),
    "gcs": ("vehicle", "sim", "lab", "fleet", "zenoh"),
    # guidance reads what navigation knows (the route guide plans on the sonar map), never the reverse
    "vehicle.guidance": ("vehicle.operator", "vehicle.mavlink", "vehicle.process",
                         "pymavlink", "zenoh", "common.mavlink", "sim", "gcs", "lab", "fleet"),
    "vehicle.navigation": ("vehicle.guidance", "vehicle.operator", "vehicle.mavlink", "vehicle.process",
                           "pymavlink", "zenoh", "common.mavlink", "sim", "gcs", "lab", "fleet"),
    "vehicle.operator": ("vehicle.mavlink", "vehicle.process", "zenoh", "sim", "gcs", "lab", "fleet"),
    "vehicle.mavlink": ("vehicle.process", "vehicle.navigation", "zenoh", "sim", "gcs", "lab", "fleet"),
    "vehicle.process": ("sim", "gcs", "lab", "fleet"),
    "lab": ("vehicle.operator", "vehicle.mavlink", "vehicle.process", "gcs", "fleet", "zenoh"),
}


def _unit(module: str) -> str:
    parts = module.split(".")
    if parts[0] in ("vehicle", "common") and len(parts) > 1 and parts[1] in (
            "guidance", "navigation", "operator", "mavlink", "process"):
        return ".".join(parts[:2])
    return parts[0]


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
    return out


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            unit = _unit(".".join(path.relative_to(ROOT).with_suffix("").parts))
            graph.setdefault(unit, set()).update(_imports(path))
    return graph


def _hits(imported: set[str], forbidden: str) -> list[str]:
    return sorted(m for m in imported if m == forbidden or m.startswith(forbidden + "."))


@pytest.mark.parametrize("unit", sorted(FORBIDDEN))
def test_no_arrow_points_up(unit: str) -> None:
    imported = _graph()[unit]
    wrong = {f: _hits(imported, f) for f in FORBIDDEN[unit] if _hits(imported, f)}
    assert not wrong, f"{unit} imports {wrong}"


def test_the_graph_has_no_circle() -> None:
    units = {_unit(".".join(p.relative_to(ROOT).with_suffix("").parts))
             for package in PACKAGES for p in (ROOT / package).rglob("*.py")}
    graph = {u: {_unit(m) for m in ms if _unit(m) in units} - {u} for u, ms in _graph().items()}
    done: set[str] = set()

    def visit(u: str, path: tuple[str, ...]) -> None:
        assert u not in path, f"import circle: {' -> '.join((*path, u))}"
        if u in done:
            return
        for v in sorted(graph.get(u, ())):
            visit(v, (*path, u))
        done.add(u)

    for u in sorted(graph):
        visit(u, ())


def test_a_vehicle_process_loads_no_plotting_lab_or_simulator() -> None:
    code = ("import json, sys, vehicle.process.node, vehicle.process.cli; "
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=ROOT, timeout=120).stdout
    loaded = set(json.loads(out))
    assert not loaded & {"matplotlib", "lab", "sim", "gcs", "fleet", "distributed", "dask", "rich"}, loaded
