"""A non-editable install ships the scenarios: ``shoal-lab`` finds them outside the checkout."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from common.scenario import shipped_scenarios

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project installed with ``pip install --target``, as a user's ``pip install .`` lays it out."""
    base = tmp_path_factory.mktemp("packaging")
    # Build from a copy: pip builds in the source tree, and this one is shared (build/, *.egg-info).
    src = base / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    no_caches = shutil.ignore_patterns("__pycache__")
    for pkg in ROOT.iterdir():
        if (pkg / "__init__.py").is_file():
            shutil.copytree(pkg, src / pkg.name, ignore=no_caches)
    target = base / "site"
    # Build isolation, pip's default: the build needs setuptools >= 77 (pyproject's PEP 639 licence),
    # newer than the one a fresh venv carries.
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target", str(target),
                    str(src)], check=True, capture_output=True, timeout=240)
    return target


def _installed(site: Path, *args: str, cwd: Path, jit: bool = True) -> subprocess.CompletedProcess[str]:
    """Run the venv's Python on the installed copy only, from ``cwd`` (not the checkout)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NUMBA_DISABLE_JIT")}
    env["PYTHONPATH"] = str(site)
    if not jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    return subprocess.run([sys.executable, *args], check=False, cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=240)


@pytest.mark.slow
def test_installed_copy_lists_and_loads_the_shipped_scenarios(site: Path, tmp_path: Path) -> None:
    # Loading every listed scenario fails the process (a ScenarioError) if one is missing or unreadable.
    code = ("import json, common.scenario as s; names = s.shipped_scenarios(); "
            "[s.load_scenario(n) for n in names]; print(json.dumps([s.__file__, names]))")
    proc = _installed(site, "-c", code, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    module_file, names = json.loads(proc.stdout)
    assert Path(module_file).is_relative_to(site.resolve())
    assert names == ["paper", "traps/line", "traps/narrow_gap", "traps/neighbour_path", "traps/u_shape"]
    assert names == shipped_scenarios()  # the wheel holds every scenario of the checkout


@pytest.mark.slow
def test_installed_lab_cli_runs_a_shipped_scenario(site: Path, tmp_path: Path) -> None:
    # Without the JIT: a fresh install compiles every kernel into its own __pycache__ (~35 s), and this
    # test is about what the wheel ships, not about the compiled code.
    proc = _installed(site, "-m", "lab.cli", "run", "--scenario", "traps/line", "--run-dir", "out",
                      "--no-plots", "--set", "sim.duration=5", cwd=tmp_path, jit=False)
    assert proc.returncode == 0, proc.stderr
    assert "preparing the compiled kernels" in proc.stderr  # the first run says why it takes a while
    world = json.loads((tmp_path / "out" / "world.json").read_text())
    assert Path(world["scenario"]) == site.resolve() / "common" / "scenarios" / "traps" / "line.toml"
    assert (tmp_path / "out" / "summary.json").is_file()
