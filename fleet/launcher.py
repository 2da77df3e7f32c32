"""Launch a fleet: one ``shoal-sim`` and N ``shoal-vehicle`` processes on loopback, supervised.

Two ways to run it (``shoal-fleet run`` and ``shoal-fleet up``):

* :func:`run_fleet` flies a scenario to its end -- the simulator's duration or every vehicle
  arrived -- then stops the vehicles and evaluates the run from ground truth: ``RUN/summary.json``
  (:func:`lab.metrics.summarize`) and the paper's plots;
* :func:`serve_fleet` keeps the fleet standing (the simulator with ``--serve``) until it is stopped
  or ``--duration`` runs out, reporting every event, then evaluates what was flown.

Both pick a free TCP port on 127.0.0.1 for the simulator, start every child with
``sys.executable -m ...`` (logs in ``RUN/logs/``), write ``RUN/fleet.json`` (:mod:`fleet.manifest`)
once every child is up and on every change, and follow the fleet with a Zenoh session of their own
(:class:`fleet.watch.FleetWatch`). A child that dies is reported at once; with ``restart`` it is
started again with its manifest command (a restarted simulator resumes its truth log). The run
directory belongs to the run: what an earlier run left there is replaced.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import shutil
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rich.table import Table

from common import wire
from common.cli_args import UsageError
from common.kernel import kernels_compiled, mark_kernels_compiled
from common.mavlink.signing import key_from_passphrase_file
from common.scenario import ClockMode, ControllerKind, Scenario, load_scenario, resolve_scenario_path
from common.zenoh_config import DEFAULT_SIM_ENDPOINT
from fleet.manifest import Manifest, ProcessEntry, ProcessState, VehicleEntry
from fleet.operator import PreparationError, prepare_fleet
from fleet.process import EXIT_UNKNOWN, Adopted, Child, command_line, describe_exit, last_line, stop_all
from fleet.watch import FleetEvent, FleetWatch

log = logging.getLogger("shoal.fleet")

#: The manifest states of a process that runs (and so has a vehicle state to show).
_LIVE = (ProcessState.RUNNING, ProcessState.RESTARTED)

_VEHICLE_GRACE_S = 5.0  # s for vehicles to see the clock stop and exit by themselves
_RESTART_BACKOFF_S = (1.0, 30.0)  # s: first and largest wait before starting a crashed child again
#: What a run leaves in its directory; a new run there removes these first.
_RUN_ARTIFACTS = ("truth", "logs", "world.json", "sim_stats.json", "summary.json", "fleet.json",
                  "report.md", "paths.png", "positions.png", "velocities.png", "attitude.png",
                  "formation.png")
_VEHICLE_ARTIFACTS = ("nav_*.bin", "state-*.json", "params-*.json", "vehicle-*.tlog")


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
    vehicles: int | None = None  # fleet size (default: the scenario's)
    prefix: str = wire.DEFAULT_PREFIX
    start_timeout: float = 30.0
    restart: bool = False  # start a child that dies again
    mavlink_port_base: int = 14560  # vehicle i's MAVLink port is base + i; 0: any free port
    mavlink_out: tuple[str, ...] | None = None  # HOST:PORT telemetry targets (None: the vehicles' default)
    signing_key_file: Path | None = None
    arm_on_start: bool = False  # the vehicles arm and fly the mission by themselves
    extra_sim_args: tuple[str, ...] = ()
    extra_vehicle_args: tuple[str, ...] = ()


@dataclass
class FleetResult:
    """How a fleet ended. ``crashed``: the processes that failed the run (``run``: any that ended
    with an error; ``up``: any that did not stop cleanly when the service stopped). ``died``: those
    that ended with an error during the run and were not started again."""

    run_dir: Path
    summary: dict[str, object]
    exit_codes: dict[str, int | None]
    crashed: list[str] = field(default_factory=list)
    interrupted: bool = False  # stopped (a signal) before its end
    serve: bool = False  # ``up``: stopping is how a service ends, not a failure
    died: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.crashed and (self.serve or not self.interrupted)


def effective_scenario(opts: FleetOptions) -> Scenario:
    """The scenario as the children run it (same overrides as their command lines)."""
    return load_scenario(opts.scenario).with_overrides(vehicles=opts.vehicles, seed=opts.seed,
                                                       controller=opts.controller, duration=opts.duration)


def _scenario_arg(scenario: str) -> str:
    """A scenario file as an absolute path (a manifest command must work from any directory);
    a shipped scenario's name as it is."""
    path = resolve_scenario_path(scenario)
    return str(path.resolve()) if Path(scenario).suffix == ".toml" or Path(scenario).exists() else scenario


def _common_args(opts: FleetOptions) -> list[str]:
    cmd = ["--scenario", _scenario_arg(opts.scenario), "--run-dir", str(Path(opts.run_dir).resolve()),
           "--prefix", opts.prefix]
    if opts.vehicles is not None:
        cmd += ["--vehicles", str(opts.vehicles)]
    if opts.seed is not None:
        cmd += ["--seed", str(opts.seed)]
    return cmd


def sim_command(opts: FleetOptions, endpoint: str, *, serve: bool = False) -> list[str]:
    """The simulator's argv. ``--resume`` is harmless on the first start (the launcher empties the
    run directory) and makes the same command, started again, carry on the run."""
    cmd = [sys.executable, "-m", "sim.cli", *_common_args(opts), "--listen", endpoint,
           "--start-timeout", str(opts.start_timeout), "--resume"]
    if serve:
        cmd.append("--serve")
    if opts.clock is not None:
        cmd += ["--clock", opts.clock.value]
    if opts.speed is not None:
        cmd += ["--speed", str(opts.speed)]
    if opts.duration is not None:
        cmd += ["--duration", str(opts.duration)]
    return cmd + list(opts.extra_sim_args)


def vehicle_command(opts: FleetOptions, vid: int, endpoints: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", "vehicle.process.cli", *_common_args(opts), "--id", str(vid)]
    for endpoint in endpoints:
        cmd += ["--connect", endpoint]
    if opts.mavlink_port_base == 0:
        cmd += ["--mavlink-port", "0"]
    else:
        cmd += ["--mavlink-port-base", str(opts.mavlink_port_base)]
    if opts.mavlink_out is not None:
        cmd += [a for target in opts.mavlink_out for a in ("--mavlink-out", target)] or ["--no-mavlink-out"]
    if opts.signing_key_file is not None:
        cmd += ["--signing-key-file", str(Path(opts.signing_key_file).resolve())]
    if opts.arm_on_start:
        cmd.append("--arm-on-start")
    if opts.controller is not None:
        cmd += ["--controller", opts.controller.value]
    return cmd + list(opts.extra_vehicle_args)


def clear_run_dir(run_dir: Path) -> None:
    """Remove what an earlier run left in ``run_dir`` (only the files a run writes)."""
    for name in _RUN_ARTIFACTS:
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
    # The vehicles' own files: estimates, arming and mode, parameters, MAVLink logs. The last three
    # carry a restarted vehicle through one run; a new run must not inherit them (a vehicle would
    # come up armed, or with the last run's parameters).
    for pattern in _VEHICLE_ARTIFACTS:
        for path in run_dir.glob(pattern):
            path.unlink()


class Fleet:
    """The simulator and vehicle processes of one run, their manifest and their events.

    Parameters
    ----------
    opts : FleetOptions
    scenario : Scenario
        ``effective_scenario(opts)``.
    serve : bool
        Start the simulator as a service (``--serve``).
    report : callable, optional
        Called with one line of text per event.
    """

    def __init__(self, opts: FleetOptions, scenario: Scenario, *, serve: bool = False,
                 report: Callable[[str], None] | None = None) -> None:
        self.opts = opts
        self.scenario = scenario
        self.serve = serve
        self.run_dir = Path(opts.run_dir)
        self._report = report or (lambda line: log.info("%s", line))
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        # The launcher's own session listens too: the vehicles meet there (and form their mesh)
        # before the simulator is up, so that they can be readied through MAVLink first.
        self.meeting = f"tcp/127.0.0.1:{free_port()}"
        clear_run_dir(self.run_dir)
        self._logs = self.run_dir / "logs"
        self._logs.mkdir(parents=True, exist_ok=True)
        self.watch = FleetWatch(self.endpoint, opts.prefix, scenario.n_vehicles, listen=self.meeting)
        self.sim = Child("sim", sim_command(opts, self.endpoint, serve=serve), self._logs / "sim.log",
                         start=False)
        self.vehicles = [Child(f"vehicle{i}", vehicle_command(opts, i, [self.endpoint, self.meeting]),
                               self._logs / f"vehicle{i}.log") for i in range(1, scenario.n_vehicles + 1)]
        self.stopping = False
        self._state = {c.name: ProcessState.RUNNING for c in self.children}
        self._exit: dict[str, int] = {}  # exit code of a child that died and was not restarted
        self._restart_at: dict[str, float] = {}
        self._backoff: dict[str, float] = {}
        self._manifest_written = False
        self._not_ours: set[int] = set()  # pids reported by processes that are not to be adopted

    @property
    def children(self) -> list[Child]:
        return [self.sim, *self.vehicles]

    # ---- manifest ----------------------------------------------------------------------------------

    def manifest(self) -> Manifest:
        sc = self.scenario
        clock = (self.opts.clock or (ClockMode.REALTIME if self.serve else sc.sim.clock)).value
        states = self.watch.states
        return Manifest(
            scenario=_scenario_arg(self.opts.scenario), clock=clock, run_dir=str(self.run_dir.resolve()),
            launcher_pid=os.getpid(),
            sim=ProcessEntry(self.sim.pid, self._state["sim"].value, self.sim.cmd),
            zenoh={"endpoints": [self.endpoint], "prefix": self.opts.prefix},
            # A vehicle state is the running process's own: a dead process has none, and one started
            # again has none until it reports (its predecessor's last status would read as its own --
            # "active" while it is still starting, deaf to MAVLink).
            vehicles=[VehicleEntry(pid=c.pid, state=self._state[c.name].value, cmd=c.cmd, sysid=i,
                                   vehicle_state=(states[i].name.lower() if i in states
                                                  and self._state[c.name] in _LIVE
                                                  and self.watch.pids.get(i) == c.pid
                                                  else None),
                                   mavlink_port=self.watch.mavlink_ports.get(i))
                      for i, c in enumerate(self.vehicles, start=1)])

    def write_manifest(self) -> None:
        self.manifest().write(self.run_dir)
        self._manifest_written = True

    def start_sim(self) -> None:
        self.sim.start()

    def wait_up(self, stop: threading.Event, timeout: float, *, sim: bool = True) -> bool:
        """Wait until every vehicle (and, with ``sim``, the simulator) has announced itself (its
        liveliness token, and the vehicles their MAVLink port); then, with ``sim``, write the
        manifest. False if ``timeout`` s passed first (the manifest is written anyway)."""
        deadline = time.monotonic() + timeout
        up = False
        n = len(self.vehicles)
        while not stop.is_set() and time.monotonic() < deadline:
            self.supervise()
            if ((self.watch.sim_up or not sim) and len(self.watch.tokens) == n
                    and len(self.watch.mavlink_ports) == n):
                up = True
                break
            if sim and self.sim.poll() is not None and not self.opts.restart:
                break
            stop.wait(0.05)
        if sim:
            self.write_manifest()
        return up

    # ---- supervision -------------------------------------------------------------------------------

    def supervise(self) -> bool:
        """Report what happened since the last call, start again what is due; whether anything
        changed (the manifest is then rewritten)."""
        changed = False
        for event in self.watch.poll():
            self._event(event)
            changed |= event.vehicle > 0
        now = time.monotonic()
        for i, child in enumerate(self.children):
            code = self._exit_code(child)
            if code is not None and self._state[child.name] is not ProcessState.DEAD and not self.stopping:
                self._state[child.name] = ProcessState.DEAD
                self._exit[child.name] = code
                # An error exit (not a signal, not unknown): the reason is the log's last line.
                why = last_line(child.log_path) if 0 < code < EXIT_UNKNOWN else ""
                self._event(FleetEvent(i, f"process {child.pid} ended: {describe_exit(code)}"
                                          + (f" ({why})" if why else "")))
                changed = True
                # A clean exit (0) is a process that was done (the clock stopped): not restarted.
                if self.opts.restart and code != 0 and not self.sim_finished():
                    wait = self._backoff.get(child.name, 0.0)
                    self._restart_at[child.name] = now + wait
                    self._backoff[child.name] = min(max(2.0 * wait, _RESTART_BACKOFF_S[0]),
                                                    _RESTART_BACKOFF_S[1])
            if (self._state[child.name] is ProcessState.DEAD and not self.stopping
                    and (pid := self.watch.pids.get(i)) and pid != child.pid and pid not in self._not_ours):
                # Started again by hand with its manifest command? Then ours to report and to stop.
                # A handle first, then the identity: a pid reused in between is not taken.
                proc = Adopted(pid)
                if self._hand_started(i, pid):
                    self._restart_at.pop(child.name, None)
                    self._exit.pop(child.name, None)
                    child.adopt(proc)
                    self._state[child.name] = ProcessState.RESTARTED
                    self._event(FleetEvent(i, f"started again by hand: pid {pid} (adopted)"))
                    changed = True
                else:
                    proc.close()
                    self._not_ours.add(pid)  # on another host, or another fleet's: looked at once
            due = self._restart_at.get(child.name)
            if due is not None and now >= due and not self.stopping:
                del self._restart_at[child.name]
                self._exit.pop(child.name, None)
                child.start()
                self._state[child.name] = ProcessState.RESTARTED
                self._event(FleetEvent(i, f"started again: pid {child.pid}"))
                changed = True
        if changed and self._manifest_written:
            self.write_manifest()
        return changed

    def _exit_code(self, child: Child) -> int | None:
        """``child.poll()``, where an adopted process that ended after the clock stopped -- as every
        process of a run does, the simulator first -- ended cleanly (0)."""
        code = child.poll()
        return 0 if code == EXIT_UNKNOWN and self.watch.clock_stopped else code

    def _hand_started(self, index: int, pid: int) -> bool:
        """Whether ``pid`` is a process on this host that we may signal and that was started as child
        ``index`` (0: the simulator) of this fleet: it meets the fleet at its endpoint, as that
        child's manifest command does, and is that vehicle."""
        argv = command_line(pid)
        if argv is None or self.endpoint not in argv:
            return False
        try:
            os.kill(pid, 0)
        except OSError:  # gone, or not ours to stop
            return False
        pairs = set(itertools.pairwise(argv))
        return ("--listen", self.endpoint) in pairs if index == 0 else ("--id", str(index)) in pairs

    def _event(self, event: FleetEvent) -> None:
        who = "simulator" if event.vehicle == 0 else f"vehicle {event.vehicle}"
        self._report(f"t={self.watch.t:8.1f} s  {who}: {event.text}")

    def died(self) -> list[str]:
        """The children that ended with an error by themselves and were not started again."""
        return sorted(name for name, code in self._exit.items() if code != 0)

    def sim_finished(self) -> bool:
        """The simulator ended by itself with success (duration, arrival) and is not to be restarted."""
        return self._exit.get("sim") == 0

    def sim_failed(self) -> bool:
        """The simulator died and will not be started again."""
        code = self._exit.get("sim")
        return code is not None and code != 0 and "sim" not in self._restart_at

    def stop(self) -> dict[str, int | None]:
        """Stop the simulator (it writes its stats and stops the clock), let the vehicles leave by
        themselves, then stop whatever is left; each child's exit code (0 for one we stopped)."""
        self.stopping = True
        codes: dict[str, int | None] = {}
        for event in self.watch.poll():  # the clock's stop among them, if the run ended by itself
            self._event(event)
        already = {c.name: self._exit_code(c) for c in self.children}
        codes.update(stop_all([self.sim]))
        deadline = time.monotonic() + _VEHICLE_GRACE_S
        for v in self.vehicles:
            v.wait(deadline - time.monotonic())
        codes.update(stop_all(self.vehicles))
        self.watch.close()
        for name in codes:
            # A child we had to stop did not crash; one that died by itself with an error did.
            dead, before = self._exit.get(name), already[name]
            codes[name] = dead if dead is not None else (before if before is not None else 0)
        for name, state in self._state.items():
            # Dead stays dead: a process that ended with an error; one that ended cleanly (the
            # clock stopped) was stopped with the fleet as much as one stopped just now.
            if state is not ProcessState.DEAD or self._exit.get(name) == 0:
                self._state[name] = ProcessState.STOPPED
        if self._manifest_written:  # no process of it is running now: its pids must not read as live
            self.write_manifest()
        return codes


def check_commands(opts: FleetOptions, n: int) -> None:
    """Check the vehicles' command lines as the vehicles themselves will, before any is started: a
    vehicle that would exit at once on a bad flag (a port out of range, a bad ``--mavlink-out``, an
    unreadable signing key) is a bad command line of the fleet. Raises ``ValueError`` with the
    vehicle's own one-line reason. The command lines differ only in ``--id`` (so in the MAVLink
    port): the first and the last (``n``) vehicle's stand for the rest."""
    from vehicle.process.cli import configure  # noqa: PLC0415 -- the vehicle's checks, not its stack

    host = "127.0.0.1"
    for vid in sorted({1, n}):
        try:
            host = configure(vehicle_command(opts, vid, [DEFAULT_SIM_ENDPOINT])[3:]).mavlink.host
        except (UsageError, ValueError) as exc:
            raise ValueError(f"vehicle {vid}: {exc}") from None
    if opts.mavlink_port_base:
        # A port taken (another fleet on the same base) would end that vehicle at once, its reason
        # in its log only. Checked here; a port taken between this check and the vehicle's start is
        # still reported by the vehicle.
        for vid in range(1, n + 1):
            port = opts.mavlink_port_base + vid
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                try:
                    probe.bind((host, port))
                except OSError as exc:
                    raise ValueError(f"vehicle {vid}: MAVLink UDP port {host}:{port} is not free "
                                     f"({exc.strerror}): another fleet? --mavlink-port-base 0 takes "
                                     "free ports") from None


def _prepare(scenario: Scenario, status: Callable[[str], None] | None) -> None:
    """Compile the numba kernels once here (the first run after an install or a change), so that the
    children find them in the cache instead of all compiling at once on two cores."""
    if kernels_compiled():
        return  # the children load them: no need to import the whole stack here first
    # The simulator's and a vehicle's whole stack, imported only for this.
    from sim.engine import warm_up as warm_sim  # noqa: PLC0415
    from vehicle.process.node import warm_up as warm_vehicle  # noqa: PLC0415

    message = "preparing the compiled kernels (the first run after an install compiles them, ~15 s)"
    log.info(message)
    if status is not None:
        status(message)
    warm_sim(scenario)
    warm_vehicle(scenario, 1)  # every vehicle runs the same kernels on the same array types
    mark_kernels_compiled()


def run_fleet(opts: FleetOptions, *, stop: threading.Event | None = None,
              progress: Callable[[float, float], None] | None = None,
              status: Callable[[str], None] | None = None,
              report: Callable[[str], None] | None = None,
              plots: bool = True) -> FleetResult:
    """Run the simulator and every vehicle as processes until the simulator ends, then evaluate.

    Parameters
    ----------
    opts : FleetOptions
    stop : threading.Event, optional
        Set it (a signal handler does) to stop every child early; the run is still evaluated.
    progress : callable, optional
        Called about twice a second with ``(sim time, duration)``.
    status : callable, optional
        Called with a line of text before each slow step of the start-up.
    report : callable, optional
        Called with one line per fleet event (a child died, restarted, declared dead, rejoined).
    plots : bool
        Write the PNG figures.

    Raises
    ------
    ScenarioError
        If the scenario does not load (checked before anything is started).
    """
    stop = stop or threading.Event()
    scenario = effective_scenario(opts)
    check_commands(opts, scenario.n_vehicles)
    _prepare(scenario, status)
    wall0 = time.monotonic()
    fleet = Fleet(opts, scenario, report=report)
    interrupted = False
    try:
        if not opts.arm_on_start:
            _ready_by_mavlink(fleet, stop, status)
        fleet.start_sim()
        fleet.wait_up(stop, opts.start_timeout)
        last = 0.0
        while not fleet.sim_finished() and not fleet.sim_failed():
            if stop.is_set() and not interrupted:
                interrupted = True
                fleet.sim.signal(signal.SIGINT)  # the sim writes its stats and stops the clock
                fleet.stopping = True
            if interrupted and fleet.sim.poll() is not None:
                break
            fleet.supervise()
            now = time.monotonic()
            if progress is not None and now - last >= 0.5:
                last = now
                progress(fleet.watch.t, scenario.sim.duration)
            fleet.sim.wait(0.1)
        if progress is not None:
            fleet.watch.poll()
            progress(fleet.watch.t, scenario.sim.duration)
    finally:
        codes = fleet.stop()
    return _finish(scenario, fleet, codes, time.monotonic() - wall0, interrupted, plots)


def serve_fleet(opts: FleetOptions, *, stop: threading.Event | None = None,
                status: Callable[[str], None] | None = None,
                report: Callable[[str], None] | None = None,
                ready: Callable[[Fleet], None] | None = None,
                plots: bool = True) -> FleetResult:
    """Keep the fleet up until ``stop`` is set or the simulator reaches ``opts.duration``.

    The clock defaults to ``realtime`` at speed 1 (a person or a ground station is on the other end).
    ``ready`` is called once with the fleet when every child is up (or the start-up timed out).
    The simulator dying is reported; without ``restart`` the vehicles hold (``sim_lost``) and the
    fleet stays up, so that a simulator started by hand with the manifest's command takes over.
    """
    stop = stop or threading.Event()
    if opts.clock is None:
        opts = replace(opts, clock=ClockMode.REALTIME, speed=opts.speed or 1.0)
    scenario = effective_scenario(opts)
    check_commands(opts, scenario.n_vehicles)
    _prepare(scenario, status)
    wall0 = time.monotonic()
    fleet = Fleet(opts, scenario, serve=True, report=report)
    try:
        fleet.start_sim()
        fleet.wait_up(stop, opts.start_timeout)
        if ready is not None:
            ready(fleet)
        while not stop.is_set() and not fleet.sim_finished():
            fleet.supervise()
            stop.wait(0.1)
    finally:
        codes = fleet.stop()
    return _finish(scenario, fleet, codes, time.monotonic() - wall0, stop.is_set(), plots)


def _ready_by_mavlink(fleet: Fleet, stop: threading.Event, status: Callable[[str], None] | None) -> None:
    """Before the clock starts: the launcher, as a ground station, uploads the mission, arms every
    vehicle and starts the mission (:mod:`fleet.operator`). Raises PreparationError."""
    opts = fleet.opts
    if not fleet.wait_up(stop, opts.start_timeout, sim=False):
        missing = sorted(set(range(1, len(fleet.vehicles) + 1)) - set(fleet.watch.mavlink_ports))
        raise PreparationError(f"vehicles {missing} not up after {opts.start_timeout:.0f} s")
    key = key_from_passphrase_file(opts.signing_key_file) if opts.signing_key_file else None
    took = prepare_fleet(fleet.scenario, dict(fleet.watch.mavlink_ports), timeout=opts.start_timeout,
                         signing_key=key, report=status)
    log.info("fleet readied through MAVLink in %.1f s", took)


def _finish(scenario: Scenario, fleet: Fleet, codes: dict[str, int | None], wall: float,
            interrupted: bool, plots: bool) -> FleetResult:
    died = fleet.died()
    # A service's processes may die and stay dead (reported as they did): its end is the stop.
    crashed = [name for name, c in codes.items()
               if c not in (0, None) and not (fleet.serve and name in died)]
    summary = evaluate(scenario, fleet.run_dir, wall, plots=plots)
    summary["fleet"] = {"exit_codes": codes, "crashed": crashed, "died": died, "interrupted": interrupted,
                        "launcher_wall_time_s": wall,
                        "restarts": {c.name: c.starts - 1 for c in fleet.children if c.starts > 1}}
    (fleet.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return FleetResult(fleet.run_dir, summary, codes, crashed, interrupted, fleet.serve, died)


def fleet_table(manifest: Manifest, title: str = "fleet") -> Any:
    """A rich table of the manifest's processes: id, pid, state, vehicle state, MAVLink port."""
    table = Table(title=title)
    for col in ("id", "pid", "process", "vehicle", "mavlink"):
        table.add_column(col)
    table.add_row("sim", str(manifest.sim.pid), manifest.sim.state, "-", "-")
    for v in manifest.vehicles:
        table.add_row(str(v.sysid), str(v.pid), v.state, v.vehicle_state or "-",
                      "-" if v.mavlink_port is None else str(v.mavlink_port))
    return table


def evaluate(scenario: Scenario, run_dir: Path, wall_time_s: float, *, plots: bool = True
             ) -> dict[str, object]:
    """``summary.json`` contents (and, if asked, the PNGs) from a run directory's truth log."""
    # The lab's evaluation and plotting (matplotlib), loaded once the fleet has flown, not before.
    from lab.metrics import nav_error_rms, summarize  # noqa: PLC0415
    from lab.report import write_figures  # noqa: PLC0415
    from sim.truthlog import read_contacts, read_truth, read_world  # noqa: PLC0415
    from vehicle.process.node import read_nav  # noqa: PLC0415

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
    # The simulator's own wall time covers the whole truth log unless it resumed a run (a restart):
    # the launcher's does then.
    wall = wall_time_s if stats.get("resumed_from_step") is not None else float(
        stats.get("wall_time_s", wall_time_s))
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
