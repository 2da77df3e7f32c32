"""Launch a whole process-stack run: one ``shoal-sim`` and N ``shoal-vehicle`` processes on loopback.

The launcher picks a free TCP port on 127.0.0.1 for the simulator, starts every child with
``sys.executable -m ...`` (logs in ``RUN/logs/``), follows the sim clock with its own Zenoh session
for the progress display, waits for the simulator to end, then stops the vehicles and evaluates the
run from ground truth: ``RUN/summary.json`` (:func:`lab.metrics.summarize`) and the paper's plots.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

from rich.table import Table

from common import wire
from common.scenario import ClockMode, ControllerKind, Scenario, load_scenario
from common.zenoh_config import ZenohSettings
from lab.metrics import nav_error_rms, summarize
from lab.report import write_figures
from sim.engine import warm_up as warm_sim
from sim.truthlog import read_contacts, read_truth, read_world
from vehicle.node import read_nav
from vehicle.node import warm_up as warm_vehicle

log = logging.getLogger("shoal.fleet")

_VEHICLE_GRACE_S = 5.0  # s for vehicles to see the clock stop and exit by themselves
_TERM_GRACE_S = 5.0  # s between SIGTERM and SIGKILL


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (the OS picks it; a race with other programs is possible)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class FleetOptions:
    """What ``shoal-fleet`` was asked to run."""

    scenario: str  # name or path, passed on to every child
    run_dir: Path
    controller: ControllerKind | None = None
    seed: int | None = None
    clock: ClockMode | None = None
    speed: float | None = None
    duration: float | None = None
    prefix: str = wire.DEFAULT_PREFIX
    start_timeout: float = 30.0
    extra_sim_args: tuple[str, ...] = ()
    extra_vehicle_args: tuple[str, ...] = ()


@dataclass
class FleetResult:
    run_dir: Path
    summary: dict[str, object]
    exit_codes: dict[str, int | None]
    crashed: list[str] = field(default_factory=list)
    interrupted: bool = False

    @property
    def ok(self) -> bool:
        return not self.crashed and not self.interrupted


def effective_scenario(opts: FleetOptions) -> Scenario:
    """The scenario as the children run it (same overrides as their command lines)."""
    sc = load_scenario(opts.scenario)
    if opts.seed is not None:
        sc = sc.with_seed(opts.seed)
    if opts.duration is not None:
        sc = replace(sc, sim=replace(sc.sim, duration=opts.duration))
    if opts.controller is not None:
        sc = replace(sc, controller=replace(sc.controller, kind=opts.controller))
    return sc


def sim_command(opts: FleetOptions, endpoint: str) -> list[str]:
    cmd = [sys.executable, "-m", "sim.cli", "--scenario", opts.scenario, "--listen", endpoint,
           "--run-dir", str(opts.run_dir), "--prefix", opts.prefix,
           "--start-timeout", str(opts.start_timeout)]
    if opts.seed is not None:
        cmd += ["--seed", str(opts.seed)]
    if opts.clock is not None:
        cmd += ["--clock", opts.clock.value]
    if opts.speed is not None:
        cmd += ["--speed", str(opts.speed)]
    if opts.duration is not None:
        cmd += ["--duration", str(opts.duration)]
    return cmd + list(opts.extra_sim_args)


def vehicle_command(opts: FleetOptions, vid: int, endpoint: str) -> list[str]:
    cmd = [sys.executable, "-m", "vehicle.cli", "--scenario", opts.scenario, "--id", str(vid),
           "--connect", endpoint, "--run-dir", str(opts.run_dir), "--prefix", opts.prefix]
    if opts.seed is not None:
        cmd += ["--seed", str(opts.seed)]
    if opts.controller is not None:
        cmd += ["--controller", opts.controller.value]
    return cmd + list(opts.extra_vehicle_args)


class _Child:
    """A subprocess with its log file."""

    def __init__(self, name: str, cmd: list[str], log_path: Path) -> None:
        self.name = name
        self._log: IO[bytes] = open(log_path, "wb")  # noqa: SIM115 -- closed in wait()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env,
                                     stdin=subprocess.DEVNULL)

    def poll(self) -> int | None:
        return self.proc.poll()

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def wait(self, timeout: float) -> int | None:
        try:
            return self.proc.wait(timeout=max(timeout, 0.0))
        except subprocess.TimeoutExpired:
            return None

    def stop(self, grace: float = _TERM_GRACE_S) -> int:
        """SIGTERM, then SIGKILL after ``grace`` s; returns the exit code and closes the log."""
        if self.proc.poll() is None:
            self.proc.terminate()
            if self.wait(grace) is None:
                self.proc.kill()
        code = self.proc.wait()
        self._log.close()
        return code


class _ClockWatch:
    """The latest sim clock, from a Zenoh session of the launcher's own (progress display only)."""

    def __init__(self, endpoint: str, prefix: str) -> None:
        self._q: queue.Queue[bytes] = queue.Queue()
        self.t = 0.0
        self.step = 0
        self._session: Any = None
        self._sub: Any = None
        try:
            self._session = ZenohSettings(connect=(endpoint,)).open()
            self._sub = self._session.declare_subscriber(
                wire.key_clock(prefix), lambda s: self._q.put(s.payload.to_bytes()))
        except Exception as exc:  # progress is optional; zenoh raises its own ZError
            log.warning("no progress display: %s", exc)

    def poll(self) -> None:
        while True:
            try:
                raw = self._q.get_nowait()
            except queue.Empty:
                return
            try:
                msg = wire.decode(raw)
            except wire.WireError:
                continue
            if isinstance(msg, wire.Clock):
                self.t, self.step = msg.t, msg.step

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
        if self._session is not None:
            self._session.close()


def run_fleet(opts: FleetOptions, *, stop: threading.Event | None = None,
              progress: Callable[[float, float], None] | None = None,
              status: Callable[[str], None] | None = None,
              plots: bool = True) -> FleetResult:
    """Run the simulator and every vehicle as processes, then evaluate the run.

    Parameters
    ----------
    opts : FleetOptions
    stop : threading.Event, optional
        Set it (a signal handler does) to stop every child early; the run is still evaluated.
    progress : callable, optional
        Called about twice a second with ``(sim time, duration)``.
    status : callable, optional
        Called with a line of text before each slow step of the start-up.
    plots : bool
        Write the PNG figures.

    Raises
    ------
    ScenarioError
        If the scenario does not load (checked before anything is started).
    """
    stop = stop or threading.Event()
    scenario = effective_scenario(opts)
    run_dir = Path(opts.run_dir)
    logs = run_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    # Compile (first run after an install) or load the numba kernels once here, so that the children
    # find them in the cache instead of all compiling at once on two cores.
    message = "preparing the compiled kernels (the first run after an install compiles them, ~15 s)"
    log.info(message)
    if status is not None:
        status(message)
    warm_sim(scenario)
    warm_vehicle(scenario, 1)  # every vehicle runs the same kernels on the same array types
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    wall0 = time.monotonic()
    sim = _Child("sim", sim_command(opts, endpoint), logs / "sim.log")
    vehicles = [_Child(f"vehicle{i}", vehicle_command(opts, i, endpoint), logs / f"vehicle{i}.log")
                for i in range(1, scenario.n_vehicles + 1)]
    watch = _ClockWatch(endpoint, opts.prefix)
    codes: dict[str, int | None] = {}
    interrupted = False
    try:
        last = 0.0
        while sim.wait(0.1) is None:
            if stop.is_set() and not interrupted:
                interrupted = True
                sim.signal(signal.SIGTERM)  # the sim writes its stats and stops the clock
            watch.poll()
            now = time.monotonic()
            if progress is not None and now - last >= 0.5:
                last = now
                progress(watch.t, scenario.sim.duration)
        watch.poll()
        if progress is not None:
            progress(watch.t, scenario.sim.duration)
        # Vehicles exit by themselves on Clock(running=False); stop the ones that do not.
        deadline = time.monotonic() + _VEHICLE_GRACE_S
        for v in vehicles:
            v.wait(deadline - time.monotonic())
    finally:
        watch.close()
        codes["sim"] = sim.stop()
        for v in vehicles:
            already = v.poll()
            code = v.stop()
            # A vehicle we had to terminate did not crash; one that died by itself with an error did.
            codes[v.name] = code if already is not None else 0
    wall = time.monotonic() - wall0
    crashed = [name for name, c in codes.items() if c not in (0, None)]
    summary = evaluate(scenario, run_dir, wall, plots=plots)
    summary["fleet"] = {"exit_codes": codes, "crashed": crashed, "interrupted": interrupted,
                        "launcher_wall_time_s": wall}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return FleetResult(run_dir, summary, codes, crashed, interrupted)


def evaluate(scenario: Scenario, run_dir: Path, wall_time_s: float, *, plots: bool = True
             ) -> dict[str, object]:
    """``summary.json`` contents (and, if asked, the PNGs) from a run directory's truth log."""
    if not (run_dir / "truth" / "schema.json").exists():
        return {"success": False, "error": "no truth log (the simulator did not start)"}
    truth = read_truth(run_dir)
    t = truth["t"].astype(float)
    eta = truth["eta"].astype(float)
    nu = truth["nu"].astype(float)
    obstacles, hull = read_world(run_dir)
    contacts = len(read_contacts(run_dir))
    navs = {i: read_nav(p) for i in range(1, scenario.n_vehicles + 1)
            if (p := run_dir / f"nav_{i}.bin").exists()}
    nav_err = nav_error_rms(t, eta[:, :, :3], navs, scenario.sim.control_rate) if t.size else None
    stats_path = run_dir / "sim_stats.json"
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    wall = float(stats.get("wall_time_s", wall_time_s))
    summary = summarize(scenario, obstacles, hull, t, eta, nu, contacts, wall, nav_err)
    summary["sim"] = {k: stats.get(k) for k in ("ended_by", "dead_vehicles", "dropped_payloads", "steps")}
    if plots and t.size > 1:
        write_figures(run_dir, scenario, obstacles, hull, t, eta, nu)
    return summary


def summary_table(summary: dict[str, object], title: str = "run summary") -> Any:
    """A rich table of the headline numbers of ``summary``."""
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key in ("success", "collisions", "min_separation_m", "min_obstacle_clearance_m",
                "final_formation_error_m", "time_to_target_s", "sim_time_s", "wall_time_s",
                "real_time_factor", "nav_error_rms_m", "arrived", "stuck"):
        if key in summary:
            table.add_row(key, _fmt(summary[key]))
    sim = summary.get("sim")
    if isinstance(sim, dict):
        for key, value in sim.items():
            table.add_row(f"sim.{key}", _fmt(value))
    return table


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.3f}"
    return "-" if value is None else str(value)
