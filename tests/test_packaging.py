"""``pip install`` of the wheel into a fresh venv outside the checkout: the console scripts find the
shipped scenarios and run from any directory, on the installed code only.

The venv is built once for the module (a wheel from a copy of the sources, installed with its
dependencies from the configured index); every command runs from a test's own tmp directory with an
environment that names nothing of the checkout (no ``PYTHONPATH``, no ``VIRTUAL_ENV``), so a module
the wheel forgot fails the import instead of being found in the checkout. Every wait is on a process
with a timeout; no fixed sleeps.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from common.scenario import load_scenario, shipped_scenarios
from sim.truthlog import read_truth
from vehicle.process.node import read_nav

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ["paper", "paper_acoustic", "traps/deep_cup", "traps/dense_field", "traps/gate_half", "traps/line",
           "traps/narrow_gap", "traps/neighbour_path", "traps/u_shape", "traps/wall_opening"]
#: Environment variables that would make an installed command see the checkout, or that the test
#: process (conftest) set and a user's shell does not have.
_NOT_PASSED = ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV", "NUMBA_DISABLE_JIT", "MAVLINK20")
FLEET_TIMEOUT_S = 480.0  # wall s for shoal-fleet: a first compile of every kernel, then 30 s of sim time

# The first test also waits for the venv (pip installs numpy, scipy, numba, ... into it: half a
# minute alone, minutes on a loaded 2-core machine); every step has a timeout of its own, and the
# test's timeout is above their sum: the venv's 240 + 120 + 600 + 60 s and a test's own (at most
# FLEET_TIMEOUT_S and its stops). One worker builds the venv and runs all of the module's tests
# (make test: --dist loadgroup).
pytestmark = [pytest.mark.slow, pytest.mark.timeout(1600), pytest.mark.xdist_group("packaging")]


@dataclass(frozen=True)
class Venv:
    root: Path
    purelib: Path  # its site-packages, where the wheel went

    @property
    def python(self) -> Path:
        return self.root / "bin" / "python"

    def script(self, name: str) -> str:
        return str(self.root / "bin" / name)


def _env(venv: Venv, *, jit: bool = True) -> dict[str, str]:
    """The caller's environment less :data:`_NOT_PASSED`, with the venv's ``bin`` first on PATH and
    nothing of the checkout (its ``.venv/bin``) on it."""
    env = {k: v for k, v in os.environ.items() if k not in _NOT_PASSED}
    path = [p for p in env.get("PATH", "").split(os.pathsep)
            if p and not Path(p).resolve().is_relative_to(ROOT)]
    env["PATH"] = os.pathsep.join([str(venv.root / "bin"), *path])
    if not jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    return env


def _ok(proc: subprocess.CompletedProcess[str]) -> subprocess.CompletedProcess[str]:
    assert proc.returncode == 0, f"{proc.args} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    return proc


def _run(cmd: list[str], *, cwd: Path, timeout: float, env: dict[str, str] | None = None
         ) -> subprocess.CompletedProcess[str]:
    """``cmd``'s completed process, which must have succeeded."""
    return _ok(subprocess.run(cmd, check=False, cwd=cwd, env=env, capture_output=True, text=True,
                              timeout=timeout))


@pytest.fixture(scope="module")
def venv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Venv]:
    """A fresh venv (no system site-packages) holding the project's wheel and its dependencies;
    removed afterwards (about 700 MB; the tests' run directories stay)."""
    base = tmp_path_factory.mktemp("packaging")
    assert not base.is_relative_to(ROOT)
    # Build from a copy: pip builds in the source tree, and this one is shared (build/, *.egg-info).
    src = base / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    no_caches = shutil.ignore_patterns("__pycache__")
    for pkg in ROOT.iterdir():
        if (pkg / "__init__.py").is_file():
            shutil.copytree(pkg, src / pkg.name, ignore=no_caches)
    # Build isolation, pip's default: the build needs setuptools >= 77 (pyproject's PEP 639 licence),
    # newer than the one a fresh venv carries.
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "--wheel-dir", str(base / "dist"),
          str(src)], cwd=base, timeout=240)
    (wheel,) = (base / "dist").glob("shoal-*.whl")
    root = base / "venv"
    _run([sys.executable, "-m", "venv", str(root)], cwd=base, timeout=120)
    probe = Venv(root, root)
    # The user's `pip install .`: the wheel and whatever its metadata asks for, nothing else. Without
    # byte-compiling every installed module (scipy's, pymavlink's dialects, ...: most of the install's
    # time on two cores): Python compiles what the tests import, as it would the user's.
    _run([str(probe.python), "-m", "pip", "install", "--quiet", "--no-compile", str(wheel)], cwd=base,
         env=_env(probe), timeout=600)
    purelib = _run([str(probe.python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                   cwd=base, env=_env(probe), timeout=60)
    yield Venv(root, Path(purelib.stdout.strip()).resolve())
    shutil.rmtree(root, ignore_errors=True)


def _installed(venv: Venv, script: str, *args: str, cwd: Path, jit: bool = True,
               timeout: float = 240) -> subprocess.CompletedProcess[str]:
    """Run one of the venv's console scripts from ``cwd`` (not the checkout)."""
    assert not cwd.resolve().is_relative_to(ROOT)
    return subprocess.run([venv.script(script), *args], check=False, cwd=cwd, env=_env(venv, jit=jit),
                          capture_output=True, text=True, timeout=timeout)


def _processes_of(venv: Venv) -> list[int]:
    """Pids of the live processes whose command line runs something of ``venv`` (its Python, its
    scripts): the launcher and every child it started."""
    prefix = os.fsencode(venv.root)
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:  # gone meanwhile
            continue
        if any(arg.startswith(prefix) for arg in argv):
            pids.append(int(entry.name))
    return pids


def _wait_gone(pids: list[int], timeout: float) -> list[int]:
    """Wait (on each process's pidfd, with one deadline) until ``pids`` have ended; those still
    running then."""
    deadline = time.monotonic() + timeout
    left = []
    for pid in pids:
        try:
            fd = os.pidfd_open(pid)
        except ProcessLookupError:
            continue
        try:
            ready, _, _ = select.select([fd], [], [], max(deadline - time.monotonic(), 0.0))
            if not ready:
                left.append(pid)
        finally:
            os.close(fd)
    return left


@contextlib.contextmanager
def _no_process_left(venv: Venv, grace: float = 20.0) -> Iterator[None]:
    """Fail the test if a process of ``venv`` is still running ``grace`` s after the block; those
    (all started by this test) are killed, so a failure leaves none behind either."""
    assert _processes_of(venv) == [], "a process of the installed copy was already running"
    try:
        yield
    finally:
        left = _wait_gone(_processes_of(venv), grace)
        for pid in left:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        assert left == [], f"processes of the installed copy left running: {left}"


def test_installed_copy_lists_and_loads_the_shipped_scenarios(venv: Venv, tmp_path: Path) -> None:
    # Loading every listed scenario fails the process (a ScenarioError) if one is missing or unreadable.
    code = ("import json, sys, common.scenario as s, fleet.cli, gcs.cli, lab.cli, sim.cli, "
            "vehicle.process.cli; "
            "names = s.shipped_scenarios(); [s.load_scenario(n) for n in names]; "
            "ours = [m.__file__ for k, m in sys.modules.items() "
            "        if k.split('.')[0] in ('common', 'fleet', 'gcs', 'lab', 'sim', 'vehicle')]; "
            "print(json.dumps([ours, sys.path, names]))")
    proc = _run([str(venv.python), "-c", code], cwd=tmp_path, env=_env(venv), timeout=120)
    module_files, path, names = json.loads(proc.stdout)
    assert len(module_files) > 20
    assert all(Path(f).resolve().is_relative_to(venv.purelib) for f in module_files), module_files
    assert not any(p and Path(p).resolve().is_relative_to(ROOT) for p in path), path  # the checkout unseen
    assert names == SHIPPED
    assert names == shipped_scenarios()  # the wheel holds every scenario of the checkout


def test_installed_fleet_cli_lists_the_shipped_scenarios(venv: Venv, tmp_path: Path) -> None:
    proc = _ok(_installed(venv, "shoal-fleet", "--list-scenarios", cwd=tmp_path))
    assert proc.stdout.splitlines() == SHIPPED


def test_installed_lab_cli_runs_a_shipped_scenario(venv: Venv, tmp_path: Path) -> None:
    # Without the JIT: a fresh install compiles every kernel into its own __pycache__ (~35 s), and this
    # test is about what the wheel ships, not about the compiled code.
    proc = _ok(_installed(venv, "shoal-lab", "run", "--scenario", "traps/line", "--run-dir", "out",
                          "--no-plots", "--set", "sim.duration=5", cwd=tmp_path, jit=False))
    assert "preparing the compiled kernels" in proc.stderr  # the first run says why it takes a while
    world = json.loads((tmp_path / "out" / "world.json").read_text())
    assert Path(world["scenario"]) == venv.purelib / "common" / "scenarios" / "traps" / "line.toml"
    assert (tmp_path / "out" / "summary.json").is_file()


def test_installed_fleet_cli_runs_the_paper_as_processes(venv: Venv, tmp_path: Path) -> None:
    """``shoal-fleet run --scenario paper`` for 30 s of sim time: the simulator and four vehicle
    processes of the installed copy, readied through MAVLink, fly towards the goal and end cleanly.
    With the JIT (the fleet's kernels are compiled, as a user's first run compiles them)."""
    duration = 30.0
    out = tmp_path / "out"
    stdout, stderr = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    with _no_process_left(venv), open(stdout, "w") as fo, open(stderr, "w") as fe:
        # Any free MAVLink ports and no telemetry to :14550: other stacks may run on this machine.
        launcher = subprocess.Popen([venv.script("shoal-fleet"), "run", "--scenario", "paper",
                                     "--duration", str(duration), "--run-dir", "out",
                                     "--mavlink-port-base", "0", "--no-mavlink-out"],
                                    cwd=tmp_path, env=_env(venv), stdin=subprocess.DEVNULL, stdout=fo,
                                    stderr=fe)
        try:
            code = launcher.wait(timeout=FLEET_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            launcher.send_signal(signal.SIGINT)  # the launcher stops its children in order
            try:
                launcher.wait(timeout=30)
            except subprocess.TimeoutExpired:
                launcher.kill()  # its children get SIGTERM from the kernel (PR_SET_PDEATHSIG)
                launcher.wait()
            pytest.fail(f"shoal-fleet still running after {FLEET_TIMEOUT_S:.0f} s:\n{stderr.read_text()}")
    logs = "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')}"
                     for p in sorted((out / "logs").glob("*.log")))
    assert code == 0, f"{stderr.read_text()}\n{logs}"
    assert "4 vehicles armed, mission started" in stderr.read_text()  # the launcher, as a GCS over MAVLink
    # A fresh install has no compiled kernels: the launcher compiled them once, before its children
    # (each of which warms up before it announces itself, else the simulator declares every vehicle
    # dead at step 1 -- it did, once), said so, and stamped the installed cache.
    assert "compiled kernels" in stderr.read_text()
    assert any((venv.purelib / "common" / "__pycache__").glob("*.nbi"))
    assert (venv.purelib / "common" / "__pycache__" / "shoal-kernels.stamp").is_file()

    # The processes were the installed ones: the manifest's commands, and the scenario the sim loaded.
    manifest = json.loads((out / "fleet.json").read_text())
    for entry in [manifest["sim"], *manifest["vehicles"]]:
        assert entry["cmd"][:3] in ([str(venv.python), "-m", "sim.cli"],
                                    [str(venv.python), "-m", "vehicle.process.cli"]), entry["cmd"]
    assert [v["sysid"] for v in manifest["vehicles"]] == [1, 2, 3, 4]
    world = json.loads((out / "world.json").read_text())
    assert Path(world["scenario"]) == venv.purelib / "common" / "scenarios" / "paper.toml"

    summary = json.loads((out / "summary.json").read_text())
    fleet = summary["fleet"]
    assert fleet["exit_codes"] == {"sim": 0, "vehicle1": 0, "vehicle2": 0, "vehicle3": 0, "vehicle4": 0}
    assert (fleet["crashed"], fleet["interrupted"], fleet["restarts"]) == ([], False, {})
    steps = round(duration * load_scenario("paper").sim.control_rate)
    assert summary["sim"] == {"ended_by": "duration", "dead_vehicles": [], "dropped_payloads": 0,
                              "steps": steps}
    assert summary["collisions"] == 0
    assert summary["sim_time_s"] == pytest.approx(duration)
    assert (out / "paths.png").is_file()  # the figures, drawn by the installed matplotlib headless

    # Every vehicle flew towards the waypoint under its own control, and estimated where it was.
    truth = read_truth(out)
    assert truth["t"].shape == (steps + 1,)
    goal = np.array(load_scenario("paper").mission.waypoints[0][:2])
    start, end = truth["eta"][0, :, :2], truth["eta"][-1, :, :2]
    closer = np.linalg.norm(start - goal, axis=1) - np.linalg.norm(end - goal, axis=1)
    assert np.all(closer > 10.0), closer  # about 19 to 51 m in 30 s from rest
    for i in range(1, 5):
        nav = read_nav(out / f"nav_{i}.bin")
        assert nav.shape[0] >= steps - 1
        assert np.linalg.norm(nav[-1, 1:3] - end[i - 1]) < 3.0  # its estimate, near the truth

    # The next run finds them compiled: the launcher starts its children at once, leaving the
    # kernels to them (it loads none itself).
    with _no_process_left(venv):
        again = _installed(venv, "shoal-fleet", "run", "--scenario", "paper", "--duration", "3",
                           "--run-dir", "again", "--mavlink-port-base", "0", "--no-mavlink-out",
                           "--no-plots", cwd=tmp_path)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "compiled kernels" not in again.stderr
    assert json.loads((tmp_path / "again" / "summary.json").read_text())["sim"]["dead_vehicles"] == []
