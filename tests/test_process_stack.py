"""The process stack end to end: ``shoal-sim`` and ``shoal-vehicle`` processes over real Zenoh on loopback.

Every wait is on a condition with a timeout (process exit, a clock sample); no fixed sleeps.
"""

from __future__ import annotations

import contextlib
import json
import queue
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

import numpy as np
import pytest

from common import wire
from common.scenario import load_scenario
from common.zenoh_config import ZenohSettings
from fleet.launcher import FleetOptions, free_port, run_fleet
from lab.runner import run_lab
from sim import cli as sim_cli
from sim.truthlog import TruthLog, read_truth
from vehicle.process import cli as vehicle_cli

#: Summary keys that differ between any two runs: wall time, and what is made of it.
_WALL = {"wall_time_s", "real_time_factor", "sim", "fleet"}
RUN_TIMEOUT_S = 40.0  # wall s for one short run, generous for a loaded 2-core machine

# A fleet of processes: one such test at a time on the two cores (make test: -n 2 --dist loadgroup),
# with the kernels compiled beforehand.
pytestmark = [pytest.mark.xdist_group("fleet"), pytest.mark.usefixtures("compiled_kernels")]


class Stack:
    """A simulator and its vehicles as subprocesses, with logs in ``run_dir/logs``."""

    def __init__(self, scenario: Path, endpoint: str, run_dir: Path, n: int = 2, seed: int = 3,
                 observer: str | None = None) -> None:
        self.run_dir = run_dir
        logs = run_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        common = ["--scenario", str(scenario), "--seed", str(seed), "--log-level", "WARNING"]
        self._files: list[IO[bytes]] = []
        # The simulator dials the test's observer (already listening), so that it hears every Clock:
        # an observer that dials a simulator not yet up retries with a growing back-off, and a short
        # run can be over before it connects.
        to_observer = ["--connect", observer] if observer else []
        self.sim = self._start([sys.executable, "-m", "sim.cli", *common, "--listen", endpoint, *to_observer,
                                "--run-dir", str(run_dir), "--start-timeout", "20"], logs / "sim.log")
        self.vehicles = [
            self._start([sys.executable, "-m", "vehicle.process.cli", *common, "--id", str(i), "--connect",
                         endpoint, "--run-dir", str(run_dir), "--first-bundle-timeout", "30",
                         "--mavlink-port", "0", "--no-mavlink-out", "--arm-on-start"],
                        logs / f"vehicle{i}.log")
            for i in range(1, n + 1)
        ]

    def _start(self, cmd: list[str], log: Path) -> subprocess.Popen[bytes]:
        f = open(log, "wb")  # noqa: SIM115 -- closed in close()
        self._files.append(f)
        return subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def wait(self, timeout: float = RUN_TIMEOUT_S) -> dict[str, int]:
        """Exit codes once the sim and every vehicle have ended (fails the test on a timeout)."""
        deadline = time.monotonic() + timeout
        codes = {}
        for name, p in [("sim", self.sim)] + [(f"v{i + 1}", v) for i, v in enumerate(self.vehicles)]:
            try:
                codes[name] = p.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                pytest.fail(f"{name} still running after {timeout} s; logs:\n{self.logs()}")
        return codes

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')}"
                         for p in sorted((self.run_dir / "logs").glob("*.log")))

    def close(self) -> None:
        for p in [self.sim, *self.vehicles]:
            if p.poll() is None:
                p.kill()
            p.wait()
        for f in self._files:
            f.close()


@contextmanager
def stack(*args: object, **kwargs: object) -> Iterator[Stack]:
    s = Stack(*args, **kwargs)  # type: ignore[arg-type]
    try:
        yield s
    finally:
        s.close()


@contextmanager
def observer(endpoint: str) -> Iterator[tuple[object, queue.Queue[wire.Clock]]]:
    """A test-owned Zenoh session listening on ``endpoint`` for the simulator to connect to
    (``Stack(observer=endpoint)``), and a queue of the clock samples."""
    session = ZenohSettings(listen=(endpoint,)).open()
    clocks: queue.Queue[wire.Clock] = queue.Queue()

    def on_clock(sample: object) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
        except wire.WireError:
            return
        if isinstance(msg, wire.Clock):
            clocks.put(msg)

    sub = session.declare_subscriber(wire.key_clock(), on_clock)
    try:
        yield session, clocks
    finally:
        sub.undeclare()
        session.close()


def wait_for_step(clocks: queue.Queue[wire.Clock], step: int, timeout: float = RUN_TIMEOUT_S) -> wire.Clock:
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        try:
            c = clocks.get(timeout=left)
        except queue.Empty:
            break
        if c.step >= step:
            return c
    pytest.fail(f"no clock at step >= {step} within {timeout} s")


def stats(run_dir: Path) -> dict[str, object]:
    return json.loads((run_dir / "sim_stats.json").read_text())


# ------------------------------------------------------------------------------------------ tests


@pytest.mark.slow
def test_lockstep_run_is_bit_identical(tmp_path: Path, pair_scenario: Callable[..., Path],
                                       free_endpoint: str) -> None:
    scenario = pair_scenario()
    runs = []
    for k in range(2):
        run_dir = tmp_path / f"run{k}"
        # A fresh port per run: the first sim's socket may linger.
        endpoint = free_endpoint if k == 0 else f"tcp/127.0.0.1:{free_port()}"
        with stack(scenario, endpoint, run_dir) as s:
            codes = s.wait()
            assert codes == {"sim": 0, "v1": 0, "v2": 0}, s.logs()
        st = stats(run_dir)
        assert st["ended_by"] == "duration" and st["dead_vehicles"] == [], st
        assert st["steps"] == 200
        runs.append(run_dir)
    truth = sorted(p.name for p in (runs[0] / "truth").glob("*.bin"))
    assert truth == ["eta.bin", "nu.bin", "step.bin", "t.bin", "tau.bin"]
    for name in truth:
        a, b = ((r / "truth" / name).read_bytes() for r in runs)
        assert len(a) > 0
        assert a == b, f"truth/{name} differs between identical lockstep runs; logs:\n" + "\n".join(
            p.read_text() for r in runs for p in sorted((r / "logs").glob("*.log")))
    # The vehicles' own estimates are deterministic too (the very last bundle may race the clock stop).
    for i in (1, 2):
        a, b = ((r / f"nav_{i}.bin").read_bytes() for r in runs)
        common = min(len(a), len(b))
        assert common >= 199 * 32 and a[:common] == b[:common]


@pytest.mark.slow
def test_sim_survives_malformed_payloads(tmp_path: Path, pair_scenario: Callable[..., Path],
                                         free_endpoint: str) -> None:
    # long enough for the garbage to arrive mid-run (see below), short of the pair's arrival (71 s)
    scenario = pair_scenario(duration=60.0)
    good_nav = wire.NavState(1, 3, 0.3, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), (0.0, -5.0, 0.0))
    good_act = wire.encode(wire.ActuatorCommand(1, 3, (1.0, 0.0, 0.0, 0.0, 0.0), state=good_nav))
    wrong_version = good_act[:2] + bytes([wire.VERSION + 1]) + good_act[3:]
    garbage = [b"", b"\x00", b"not a shoal payload at all", good_act[:-3], good_act[:11], wrong_version,
               good_act + b"\x00", b"SH" + bytes([wire.VERSION, 99]) + bytes(4), wire.encode(good_nav)]
    watch = f"tcp/127.0.0.1:{free_port()}"
    with observer(watch) as (session, clocks), stack(scenario, free_endpoint, tmp_path / "run",
                                                     observer=watch) as s:
        wait_for_step(clocks, 5)
        pubs = [session.declare_publisher(wire.key_actuators(1)),  # type: ignore[attr-defined]
                session.declare_publisher(wire.key_sensors(2))]  # type: ignore[attr-defined]
        for payload in garbage:
            for pub in pubs:
                pub.put(payload)
        codes = s.wait()
        for pub in pubs:
            pub.undeclare()
        assert codes == {"sim": 0, "v1": 0, "v2": 0}, s.logs()
    st = stats(tmp_path / "run")
    assert st["ended_by"] == "duration", st
    assert st["steps"] == 600
    assert int(st["dropped_payloads"]) > 0  # type: ignore[call-overload]
    assert st["dead_vehicles"] == []


@pytest.mark.slow
def test_killed_vehicle_does_not_stall_lockstep(tmp_path: Path, pair_scenario: Callable[..., Path],
                                                free_endpoint: str) -> None:
    # 600 steps: the Clock the kill waits for goes out every 0.25 s of wall time, a few hundred
    # steps late on a fast host (at 200 steps the run once ended before the kill).
    scenario = pair_scenario(duration=60.0, vehicle_timeout=1.0)
    watch = f"tcp/127.0.0.1:{free_port()}"
    with observer(watch) as (_, clocks), stack(scenario, free_endpoint, tmp_path / "run",
                                               observer=watch) as s:
        wait_for_step(clocks, 30)
        s.vehicles[1].send_signal(signal.SIGKILL)
        codes = s.wait()
        assert codes["sim"] == 0 and codes["v1"] == 0, s.logs()
        assert codes["v2"] == -signal.SIGKILL
    st = stats(tmp_path / "run")
    assert st["ended_by"] == "duration", st
    assert st["dead_vehicles"] == [2]
    assert st["steps"] == 600


@pytest.mark.slow
def test_launcher_writes_summary_and_plots(tmp_path: Path, pair_scenario: Callable[..., Path]) -> None:
    result = run_fleet(FleetOptions(scenario=str(pair_scenario(duration=10.0)), run_dir=tmp_path / "run",
                                    mavlink_port_base=0, mavlink_out=()))
    assert result.ok, result.exit_codes
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["collisions"] == 0
    assert summary["sim_time_s"] == pytest.approx(10.0)
    assert summary["nav_error_rms_m"] is not None and summary["nav_error_rms_m"] < 5.0
    for png in ("paths.png", "positions.png", "velocities.png", "attitude.png", "formation.png"):
        assert (tmp_path / "run" / png).stat().st_size > 0
    assert sorted(p.name for p in (tmp_path / "run" / "logs").iterdir()) == [
        "sim.log", "vehicle1.log", "vehicle2.log"]


BROKEN = """\
[world]
seafloor_depth = 40.0
[[vehicles]]
start = [0.0, 0.0, 5.0]
[mission]
waypoints = [[80.0, 5.0, 5.0]]
[sim]
duration = "long"
"""


@pytest.mark.parametrize("main", [vehicle_cli.main, sim_cli.main], ids=["shoal-vehicle", "shoal-sim"])
def test_broken_scenario_exits_2_naming_file_and_field(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       main: Callable[[list[str]], int]) -> None:
    path = tmp_path / "broken.toml"
    path.write_text(BROKEN)
    argv = ["--scenario", str(path)] + (["--id", "1"] if main is vehicle_cli.main else [])
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "sim.duration" in err, err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_vehicle_cli_rejects_bad_id_and_flags(pair_scenario: Callable[..., Path],
                                              capsys: pytest.CaptureFixture[str]) -> None:
    scenario = str(pair_scenario())
    for argv, needle in [(["--scenario", scenario, "--id", "3"], "out of range"),
                         (["--scenario", scenario, "--id", "0"], "out of range"),
                         (["--scenario", scenario, "--id", "one"], "--id"),
                         (["--scenario", scenario, "--id", "1", "--controller", "pid"], "--controller"),
                         (["--scenario", scenario, "--id", "1", "--bogus"], "--bogus"),
                         (["--scenario", scenario, "--id", "1", "--sim-timeout", "-1"], "--sim-timeout"),
                         (["--scenario", scenario, "--id", "1", "--first-bundle-timeout", "x"],
                          "--first-bundle-timeout"),
                         (["--scenario", scenario, "--id", "1", "--prefix", "a*b"], "--prefix"),
                         (["--scenario", scenario, "--id", "1", "--prefix", ""], "--prefix"),
                         (["--scenario", scenario, "--id", "1", "--mavlink-port-base", "65535"],
                          "MAVLink port 65536 out of range"),
                         (["--scenario", scenario, "--id", "1", "--mavlink-port-base", "-1"],
                          "--mavlink-port-base: must be a port number"),
                         (["--scenario", scenario, "--id", "1", "--seed", "-1"], "--seed"),
                         (["--scenario", scenario, "--id", "1", "--signing-key-file", "/no/such/key"],
                          "does not exist"),
                         (["--scenario", "no-such-scenario", "--id", "1"], "no such file")]:
        assert vehicle_cli.main(argv) == 2
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err, (argv, err)
        assert len(err.strip().splitlines()) == 1, err


@pytest.mark.slow
def test_lab_runner_flies_the_process_stack_bit_for_bit(tmp_path: Path,
                                                        pair_scenario: Callable[..., Path]) -> None:
    # The lab runner claims to be the process stack minus Zenoh: same engine, estimators, autopilot,
    # one-tick-old neighbour messages and message loss. Then the truth must be identical, not close --
    # to the tick the run ends on (the mission flown to arrival, readied through MAVLink).
    path = pair_scenario(duration=200.0)
    result = run_fleet(FleetOptions(scenario=str(path), run_dir=tmp_path / "run", mavlink_port_base=0,
                                    mavlink_out=()), plots=False)
    assert result.ok, result.exit_codes
    truth = read_truth(tmp_path / "run")
    lab_run = run_lab(load_scenario(path))
    lab = lab_run.record
    assert result.summary["sim"]["ended_by"] == "arrived"  # type: ignore[index]
    assert truth["t"].shape[0] == lab.t.shape[0]
    assert {k: v for k, v in result.summary.items() if k not in _WALL} == \
        {k: v for k, v in lab_run.summary.items() if k not in _WALL}
    rows = truth["t"].shape[0]
    np.testing.assert_array_equal(truth["t"][:rows], lab.t[:rows])
    np.testing.assert_array_equal(truth["eta"][:rows], lab.eta[:rows])
    # the truth logs the thrust applied over the tick that ended at t, the lab the command given at t
    np.testing.assert_array_equal(truth["tau"][1:rows], lab.tau[:rows - 1])


#: An acoustic medium that exercises every part of it on the pair's 10 m spacing: a 1 s TDMA cycle,
#: 3-5 ticks of delay (0.15 s + r / 50 m/s), a 50 % range between the two and a broadcast loss.
ACOUSTIC_COMMS = """
[comms]
medium = "acoustic"
tdma_period = 1.0
latency = 0.15
sound_speed = 50.0
loss_range_50 = 11.0
loss_range_width = 2.0
loss_probability = 0.1
timeout = 3.0
"""


@pytest.mark.slow
def test_lab_runner_flies_the_process_stack_bit_for_bit_over_an_acoustic_medium(
        tmp_path: Path, pair_scenario: Callable[..., Path]) -> None:
    # The simulator plays the medium (TDMA slots, delays, range loss) and each vehicle process
    # predicts and ages its neighbours; the lab runner does both through the same code. Lockstep
    # makes the delayed deliveries deterministic, so the truth must be identical to the last tick.
    ideal = pair_scenario(duration=200.0)
    path = pair_scenario(duration=200.0, name="pair_acoustic.toml")
    path.write_text(path.read_text() + ACOUSTIC_COMMS)
    lab_run = run_lab(load_scenario(path))
    lab = lab_run.record
    # the medium does change the flight (else this test would prove nothing about it)
    assert not np.array_equal(run_lab(load_scenario(ideal)).record.eta[:200], lab.eta[:200])
    result = run_fleet(FleetOptions(scenario=str(path), run_dir=tmp_path / "run", mavlink_port_base=0,
                                    mavlink_out=()), plots=False)
    assert result.ok, result.exit_codes
    truth = read_truth(tmp_path / "run")
    assert result.summary["sim"]["ended_by"] == "arrived"  # type: ignore[index]
    assert truth["t"].shape[0] == lab.t.shape[0]
    assert {k: v for k, v in result.summary.items() if k not in _WALL} == \
        {k: v for k, v in lab_run.summary.items() if k not in _WALL}
    np.testing.assert_array_equal(truth["eta"], lab.eta)
    np.testing.assert_array_equal(truth["tau"][1:], lab.tau[:-1])


@pytest.mark.parametrize("flags, needle", [
    (["--speed", "-1"], "--speed"), (["--speed", "nan"], "--speed"), (["--duration", "0"], "--duration"),
    (["--duration", "inf"], "--duration"), (["--start-timeout", "-1"], "--start-timeout"),
    (["--prefix", "fleet/*"], "--prefix"), (["--bogus"], "--bogus"), (["--seed", "-1"], "--seed"),
    (["--run-dir", "/proc/self/status"], "--run-dir: /proc/self/status is not a directory"),
    (["--run-dir", "/proc/shoal-no-such"], "--run-dir: [Errno 2]"),  # a directory none can make
    (["--zenoh-runtime", "((("], "--zenoh-runtime: must be one, default or a RON map"),  # a Rust panic
])
def test_sim_cli_rejects_bad_flags_in_one_line(flags: list[str], needle: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    # Checked before anything starts: a simulator at speed -1 or for -1 s used to start (and end at
    # once), a wildcard prefix to end in a Zenoh traceback.
    assert sim_cli.main(["--scenario", "paper", *flags]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err


@pytest.mark.slow
def test_a_resuming_simulator_clocks_the_resumed_step_while_it_waits(
        tmp_path: Path, pair_scenario: Callable[..., Path]) -> None:
    # A restarted simulator waits for the vehicles before its first tick, repeating the Clock: that
    # Clock must carry the step it resumes from (it said step 0 once, and the launcher dated the
    # fleet's events after a restart t = 0).
    run_dir = tmp_path / "run"
    scenario = load_scenario(pair_scenario())
    log = TruthLog(run_dir, 2)
    eta = np.array([(*v.start, 0.0, 0.0) for v in scenario.vehicles])
    for step in range(43):
        log.append(step, 0.1 * step, eta, np.zeros((2, 5)), np.zeros((2, 5)))
    log.close()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with observer(endpoint) as (_session, clocks), open(tmp_path / "sim.log", "wb") as out:
        sim = subprocess.Popen([sys.executable, "-m", "sim.cli", "--scenario", str(pair_scenario()),
                                "--run-dir", str(run_dir), "--resume", "--connect", endpoint,
                                "--listen", f"tcp/127.0.0.1:{free_port()}", "--start-timeout", "60"],
                               stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            first = clocks.get(timeout=RUN_TIMEOUT_S)  # no vehicle: the heartbeat of the wait
        finally:
            sim.send_signal(signal.SIGINT)
            sim.wait(timeout=30)
    assert (first.step, first.t) == (42, pytest.approx(4.2)), (tmp_path / "sim.log").read_text()


class HandVehicles:
    """Vehicles played by the test on its own Zenoh session: liveliness tokens, answers to the
    simulator's bundles and statuses, each sent (or withheld) when the test says -- so that a link
    cut can fall exactly between two vehicles' answers to one step."""

    def __init__(self, endpoint: str, ids: tuple[int, ...]) -> None:
        self.session = ZenohSettings(connect=(endpoint,)).open()
        self.bundles: queue.Queue[tuple[int, int]] = queue.Queue()  # (vehicle, step)
        self._subs = [self.session.declare_subscriber(wire.key_sensors(i), self._on_bundle) for i in ids]
        self._acts = {i: self.session.declare_publisher(wire.key_actuators(i)) for i in ids}
        self._status = {i: self.session.declare_publisher(wire.key_vehicle_status(i)) for i in ids}
        self._tokens = [self.session.liveliness().declare_token(wire.key_vehicle_alive(i)) for i in ids]

    def _on_bundle(self, sample: object) -> None:
        msg = wire.decode(sample.payload.to_bytes())  # type: ignore[attr-defined]
        assert isinstance(msg, wire.SensorBundle)
        self.bundles.put((msg.vehicle, msg.step))

    def answer(self, vehicle: int, step: int) -> None:
        self._acts[vehicle].put(wire.encode(wire.ActuatorCommand(vehicle, step, (0.0,) * 5)))  # type: ignore[arg-type]

    def status(self, vehicle: int, step: int) -> None:
        self._status[vehicle].put(wire.encode(wire.VehicleStatus(vehicle, wire.VehicleState.ACTIVE, step)))

    def serve(self, until: int, answering: tuple[int, ...], timeout: float = RUN_TIMEOUT_S) -> int:
        """Answer every bundle of the vehicles ``answering``, and send their status twice a second
        (as a vehicle does every second), until a bundle of step ``until`` arrives, which is left
        unanswered; the others say nothing."""
        deadline = next_status = time.monotonic()
        deadline += timeout
        step = -1
        while (left := deadline - time.monotonic()) > 0:
            if time.monotonic() >= next_status:
                next_status += 0.5
                for vehicle in answering:
                    self.status(vehicle, step)
            try:
                vehicle, step = self.bundles.get(timeout=min(left, max(next_status - time.monotonic(), 0.0)))
            except queue.Empty:
                continue
            if step >= until:
                return step
            if vehicle in answering:
                self.answer(vehicle, step)
        pytest.fail(f"no bundle of step {until} within {timeout} s")

    def close(self) -> None:
        for t in self._tokens:
            t.undeclare()
        self.session.close()


@pytest.mark.slow
def test_a_cut_between_two_answers_is_waited_out_and_a_silent_vehicle_among_talking_ones_is_not(
        tmp_path: Path, pair_scenario: Callable[..., Path], free_endpoint: str) -> None:
    """Lockstep: a link cut that falls after vehicle 1 answered step 10 and before vehicle 2 did. No
    vehicle is heard at all -- no answer, no status -- so the clock waits out the cut (3 x the
    vehicle timeout) and flies both on. Then vehicle 2 alone falls silent while vehicle 1 keeps
    sending its status: vehicle 2 is declared dead after the timeout. (A netns test once saw the
    first case declare vehicle 2 dead: it was told apart only when *nobody* had answered.)"""
    timeout = 2.0
    run_dir = tmp_path / "run"
    with open(tmp_path / "sim.log", "wb") as out:
        sim = subprocess.Popen([sys.executable, "-m", "sim.cli", "--scenario",
                                str(pair_scenario(duration=60.0, vehicle_timeout=timeout)),
                                "--clock", "lockstep", "--listen", free_endpoint, "--run-dir", str(run_dir),
                                "--start-timeout", "60"], stdout=out, stderr=subprocess.STDOUT,
                               stdin=subprocess.DEVNULL)
        hands = HandVehicles(free_endpoint, (1, 2))
        try:
            assert hands.serve(10, (1, 2)) == 10
            hands.answer(1, 10)  # vehicle 1 answers step 10; then the link goes: nothing either way
            cut_until = time.monotonic() + 3 * timeout
            while (left := cut_until - time.monotonic()) > 0:
                with contextlib.suppress(queue.Empty):
                    hands.bundles.get(timeout=left)  # the resent bundles of step 10, lost in the cut
            hands.status(1, 10)  # the link is back: vehicle 1 is heard first ...
            hands.answer(2, 10)  # ... then vehicle 2's answer to step 10
            assert hands.serve(20, (1, 2)) == 20
            silent_at = time.monotonic()
            assert hands.serve(25, (1,), timeout=5 * timeout) == 25  # vehicle 2 silent, vehicle 1 talks
            assert time.monotonic() - silent_at >= timeout
        finally:
            sim.send_signal(signal.SIGINT)
            sim.wait(timeout=30)
            hands.close()
    log = (tmp_path / "sim.log").read_text()
    assert "step 10 unanswered" in log and "no vehicle heard: the clock waits" in log, log
    assert "vehicle 2 declared dead: no answer to step 20" in log, log
    assert "step 10 within" not in log, log  # nobody was declared dead during the cut
    assert stats(run_dir)["dead_vehicles"] == [2]
