"""``shoal-fleet up`` and ``run`` as a service: the manifest, a clean stop, and the faults a fleet
survives -- a vehicle SIGKILLed and started again, the simulator SIGKILLed and started again.

Real processes, real Zenoh on loopback; faults are injected from outside by pid, from ``fleet.json``.
Every wait is on a condition with a timeout.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest

from fleet import cli as fleet_cli
from fleet.launcher import clear_run_dir
from fleet.process import last_line
from sim.truthlog import read_truth
from tests.waiting import ended, wait_for
from vehicle.process.node import read_nav

WAIT_S = 90.0  # wall s for any one condition, generous for a loaded 2-core machine

# A fleet of processes: one such test at a time on the two cores (make test: -n 2 --dist loadgroup),
# with the kernels compiled beforehand.
pytestmark = [pytest.mark.xdist_group("fleet"), pytest.mark.usefixtures("compiled_kernels")]

#: Three vehicles line abreast on a long, open route: long enough in sim time that a vehicle killed
#: early and started again rejoins a formation still under way, even in lockstep.
LONG_ROUTE = """\
name = "long_route"

[world]
seafloor_depth = 40.0

[formation]
shape = "line"
spacing = 10.0

[[vehicles]]
start = [0.0, -10.0, 5.0]

[[vehicles]]
start = [0.0, 0.0, 5.0]

[[vehicles]]
start = [0.0, 10.0, 5.0]

[mission]
waypoints = [[{north}, 0.0, 5.0]]
settle_time = 5.0

[sim]
duration = {duration}
seed = 4
vehicle_timeout = 2.0

[comms]
timeout = 2.0
"""


@pytest.fixture
def long_route(tmp_path: Path) -> Callable[..., Path]:
    def make(north: float = 500.0, duration: float = 1200.0) -> Path:
        path = tmp_path / "long_route.toml"
        path.write_text(LONG_ROUTE.format(north=north, duration=duration))
        return path
    return make


class Launcher:
    """``shoal-fleet`` as a subprocess, its output collected in a file."""

    def __init__(self, argv: list[str], run_dir: Path) -> None:
        self.run_dir = run_dir
        self.out_path = run_dir.parent / f"{run_dir.name}.out"
        self._out: IO[bytes] = open(self.out_path, "wb")  # noqa: SIM115 -- closed in close()
        cmd = [sys.executable, "-m", "fleet.cli", *argv, "--run-dir", str(run_dir), "--no-plots",
               "--mavlink-port-base", "0", "--no-mavlink-out"]
        self.proc = subprocess.Popen(cmd, stdout=self._out, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)

    def output(self) -> str:
        return self.out_path.read_text(errors="replace")

    def logs(self) -> str:
        return self.output() + "".join(f"\n--- {p.name}\n{p.read_text(errors='replace')[-3000:]}"
                                       for p in sorted((self.run_dir / "logs").glob("*.log")))

    def manifest(self) -> dict[str, Any]:
        return json.loads((self.run_dir / "fleet.json").read_text())  # type: ignore[no-any-return]

    def wait_for(self, what: str, cond: Callable[[], bool], timeout: float = WAIT_S) -> None:
        wait_for(what, cond, timeout, abort=ended(self.proc, "launcher"), logs=self.logs)

    def wait_manifest(self) -> dict[str, Any]:
        self.wait_for("fleet.json", (self.run_dir / "fleet.json").exists)
        return self.manifest()

    def wait_exit(self, timeout: float = WAIT_S) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"launcher still running after {timeout} s:\n{self.logs()}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._out.close()


@contextmanager
def launcher(argv: list[str], run_dir: Path) -> Iterator[Launcher]:
    fl = Launcher(argv, run_dir)
    try:
        yield fl
    finally:
        fl.close()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is gone for good: its parent just has not reaped it.
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def entry_of(fl: Launcher, entry: dict[str, Any]) -> dict[str, Any]:
    """The manifest's current entry of the process that ``entry`` (an earlier one) described."""
    m = fl.manifest()
    return m["sim"] if "sysid" not in entry else m["vehicles"][entry["sysid"] - 1]  # type: ignore[no-any-return]


def stop_process(proc: subprocess.Popen[bytes]) -> None:
    """Reap ``proc`` (it should have been stopped already); kill it if it was not."""
    try:
        proc.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def sim_time(run_dir: Path) -> float:
    """Sim time of the last truth row flushed to disk, s."""
    try:
        t = read_truth(run_dir)["t"]
    except (OSError, ValueError, KeyError):
        return 0.0
    return float(t[-1]) if t.size else 0.0


def summary(run_dir: Path) -> dict[str, Any]:
    return json.loads((run_dir / "summary.json").read_text())  # type: ignore[no-any-return]


def nav_error_after(run_dir: Path, vehicle: int, t0: float) -> float:
    """Largest horizontal distance between vehicle ``vehicle``'s estimate and the truth after ``t0``."""
    truth = read_truth(run_dir)
    nav = read_nav(run_dir / f"nav_{vehicle}.bin")
    nav = nav[nav[:, 0] > t0]
    idx = np.searchsorted(truth["t"].astype(float), nav[:, 0])
    ok = (idx < truth["t"].shape[0]) & np.isclose(truth["t"][np.minimum(idx, truth["t"].shape[0] - 1)],
                                                   nav[:, 0])
    true_ne = truth["eta"][idx[ok], vehicle - 1, :2]
    assert ok.sum() > 50, "too few estimates after the restart to judge"
    return float(np.max(np.linalg.norm(nav[ok, 1:3] - true_ne, axis=1)))


# ------------------------------------------------------------------------------------------ tests


@pytest.mark.slow
@pytest.mark.timeout(10 * WAIT_S)  # nine waits of WAIT_S each, and the stops
def test_up_serves_until_stopped_and_leaves_no_process(tmp_path: Path, pair_scenario: Callable[..., Path]
                                                      ) -> None:
    # Three vehicles from a two-vehicle file: the third start is generated.
    run_dir = tmp_path / "up"
    with launcher(["up", "--scenario", str(pair_scenario()), "--vehicles", "3", "--speed", "8",
                   "--duration", "36"], run_dir) as fl:
        m = fl.wait_manifest()
        assert m["clock"] == "realtime"
        assert [v["sysid"] for v in m["vehicles"]] == [1, 2, 3]
        assert all(v["state"] == "running" for v in m["vehicles"])
        ports = [v["mavlink_port"] for v in m["vehicles"]]  # any free ones (--mavlink-port-base 0)
        assert all(isinstance(p, int) and p > 0 for p in ports) and len(set(ports)) == 3
        assert m["zenoh"]["prefix"] == "shoal" and m["zenoh"]["endpoints"][0].startswith("tcp/127.0.0.1:")
        pids = [m["sim"]["pid"], *(v["pid"] for v in m["vehicles"])]
        assert all(alive(p) for p in pids)
        for v in m["vehicles"]:  # a command that starts the vehicle again, from anywhere
            assert v["cmd"][:3] == [sys.executable, "-m", "vehicle.process.cli"]
            assert Path(v["cmd"][v["cmd"].index("--run-dir") + 1]).is_absolute()
            assert v["cmd"][v["cmd"].index("--id") + 1] == str(v["sysid"])
        # A vehicle killed without --restart stays dead: the manifest says so (and no longer
        # shows the state it last reported), and the service stands on.
        os.kill(m["vehicles"][2]["pid"], signal.SIGKILL)
        fl.wait_for("vehicle 3 dead in the manifest", lambda: fl.manifest()["vehicles"][2]["state"] == "dead")
        assert fl.manifest()["vehicles"][2]["vehicle_state"] is None
        # Vehicle 2, then the simulator, killed and started again by hand with their manifest
        # commands: the launcher adopts each -- the manifest shows it, it is stopped with the rest.
        with ExitStack() as hands:
            for index, who in ((2, "vehicle 2"), (0, "the simulator")):
                entry = m["sim"] if index == 0 else m["vehicles"][index - 1]
                os.kill(entry["pid"], signal.SIGKILL)
                fl.wait_for(f"{who} dead in the manifest", lambda e=entry: entry_of(fl, e)["state"] == "dead")
                out = hands.enter_context(open(run_dir.parent / f"hand{index}.log", "wb"))
                hand = subprocess.Popen(entry["cmd"], stdout=out, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL)
                hands.callback(stop_process, hand)
                pids.append(hand.pid)
                fl.wait_for(f"{who} adopted", lambda e=entry, h=hand: entry_of(fl, e)["pid"] == h.pid
                            and entry_of(fl, e)["state"] == "restarted")
                assert f"started again by hand: pid {hand.pid} (adopted)" in fl.output()
            fl.wait_for("vehicle 2 flying again",
                        lambda: fl.manifest()["vehicles"][1]["vehicle_state"] == "active")
            # The pair scenario's 20 s duration does not end a service, its --duration does: the
            # adopted simulator ends it by itself, a clean end whatever died before it (reported as
            # it did). (A service's stop by a signal: tests/test_fleet_mavlink.py, test_gcs_fleet.py.)
            fl.wait_for("sim time past the scenario's duration", lambda: sim_time(run_dir) > 24.0)
            assert fl.wait_exit() == 0, fl.logs()
            assert not [p for p in pids if alive(p)], "orphan processes left"
    s = summary(run_dir)
    assert s["sim"]["ended_by"] == "duration" and s["fleet"]["crashed"] == []
    assert s["fleet"]["died"] == ["vehicle3"] and s["fleet"]["interrupted"] is False
    last = json.loads((run_dir / "fleet.json").read_text())  # nothing of it runs: no pid reads as live
    states = [last["sim"]["state"], *(v["state"] for v in last["vehicles"])]
    assert states == ["stopped", "stopped", "stopped", "dead"]
    assert [v["vehicle_state"] for v in last["vehicles"]] == [None, None, None]
    assert s["fleet"]["restarts"] == {"sim": 1, "vehicle2": 1}
    assert "died during the run, not started again: vehicle3" in fl.output()
    assert s["sim_time_s"] == pytest.approx(36.0) and s["collisions"] == 0
    assert read_truth(run_dir)["eta"].shape[1] == 3


@pytest.mark.slow
def test_killed_launcher_takes_its_children_along(tmp_path: Path, pair_scenario: Callable[..., Path]
                                                  ) -> None:
    run_dir = tmp_path / "up"
    with launcher(["up", "--scenario", str(pair_scenario())], run_dir) as fl:
        m = fl.wait_manifest()
        pids = [m["sim"]["pid"], *(v["pid"] for v in m["vehicles"])]
        fl.proc.kill()
        fl.proc.wait()
        wait_for("the children's end after the launcher's SIGKILL", lambda: not [p for p in pids if alive(p)],
                 30.0)


@pytest.mark.slow
@pytest.mark.timeout(4 * WAIT_S + 300.0)  # four waits of WAIT_S, the run's end (240 s), the stops
@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_killed_vehicle_is_dropped_restarted_and_rejoins(tmp_path: Path, long_route: Callable[..., Path],
                                                         clock: str) -> None:
    """Realtime: started again by the launcher (``--restart``). Lockstep: by hand, with the manifest's
    command -- adopted, and when the run ends it ends with it, cleanly (its exit status is not ours
    to read)."""
    run_dir = tmp_path / clock
    # Realtime at 8x: a shorter route, still long enough in sim time for the restart to rejoin.
    route = long_route(north=350.0 if clock == "realtime" else 500.0)
    argv = ["run", "--scenario", str(route), "--clock", clock]
    argv += ["--speed", "8", "--restart"] if clock == "realtime" else []
    with launcher(argv, run_dir) as fl, open(tmp_path / "hand.log", "wb") as hand_log:
        victim = fl.wait_manifest()["vehicles"][1]
        fl.wait_for("t > 30 s", lambda: sim_time(run_dir) > 30.0)
        os.kill(victim["pid"], signal.SIGKILL)
        killed_at = sim_time(run_dir)
        hand = None
        if clock == "lockstep":
            fl.wait_for("vehicle 2 dead", lambda: fl.manifest()["vehicles"][1]["state"] == "dead")
            hand = subprocess.Popen(victim["cmd"], stdout=hand_log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL)
        try:
            fl.wait_for("the restart", lambda: fl.manifest()["vehicles"][1]["state"] == "restarted")
            restarted = fl.manifest()["vehicles"][1]
            assert restarted["pid"] == (hand.pid if hand else restarted["pid"]) != victim["pid"]
            if hand is None:
                # Started again by the launcher and still starting (its imports alone take longer than
                # a look): no vehicle state of its own yet, and not the dead one's "active" either.
                # (An adopted one is adopted on its own first status.)
                assert restarted["vehicle_state"] != "active", restarted
            assert restarted["cmd"] == victim["cmd"]
            assert fl.wait_exit(240.0) == 0, fl.logs()
        finally:
            if hand is not None:
                stop_process(hand)
    out = fl.output()
    for i in (1, 2, 3):  # every vehicle's start is reported, also one first heard already flying
        assert re.search(rf"^t=\s*[0-9.]+ s  vehicle {i}: (waiting -> )?active$", out, re.MULTILINE), out
    for event in ("vehicle 2: process", "killed by SIGKILL", "vehicle 2: started again",
                  "vehicle 2: declared dead by the simulator", "vehicle 2: rejoined"):
        assert event in out, f"{event!r} not reported:\n{fl.logs()}"
    s = summary(run_dir)
    assert s["success"], (s, fl.logs())
    assert s["collisions"] == 0 and all(s["arrived"])
    assert s["sim"]["ended_by"] == "arrived"
    assert s["fleet"]["restarts"] == {"vehicle2": 1}
    # It navigated from its own fix after the restart, not from the scenario's start (where the
    # plant no longer was): its estimate stayed within a few metres of the truth.
    assert nav_error_after(run_dir, 2, killed_at + 1.0) < 5.0
    log = (tmp_path / "hand.log" if clock == "lockstep" else run_dir / "logs" / "vehicle2.log").read_text()
    assert "joining a run under way" in log and "estimating and flying from step" in log


@pytest.mark.slow
@pytest.mark.timeout(3 * WAIT_S + 300.0)  # three waits of WAIT_S, the run's end (240 s), the stops
def test_killed_simulator_is_held_through_and_resumed(tmp_path: Path, long_route: Callable[..., Path]
                                                      ) -> None:
    run_dir = tmp_path / "sim"
    with launcher(["run", "--scenario", str(long_route(north=300.0)), "--clock", "lockstep", "--restart"],
                  run_dir) as fl:
        first = fl.wait_manifest()["sim"]
        fl.wait_for("t > 40 s", lambda: sim_time(run_dir) > 40.0)
        os.kill(first["pid"], signal.SIGKILL)
        fl.wait_for("the simulator's restart", lambda: fl.manifest()["sim"]["state"] == "restarted")
        assert fl.wait_exit(240.0) == 0, fl.logs()
    out = fl.output()
    for i in (1, 2, 3):
        assert f"vehicle {i}: active -> sim_lost" in out, fl.logs()
    # The restarted simulator's clock reads the resumed time from its first Clock, while it waits
    # for the vehicles too: the events after the restart are not dated t = 0.
    after = out[out.index("simulator: started again"):]
    times = [float(m) for m in re.findall(r"^t=\s*([0-9.]+) s", after, flags=re.MULTILINE)]
    assert times and min(times) > 30.0, after
    s = summary(run_dir)
    assert s["success"] and s["collisions"] == 0, (s, fl.logs())
    stats = json.loads((run_dir / "sim_stats.json").read_text())
    assert stats["resumed_from_step"] is not None and stats["resumed_from_step"] > 0
    # One truth log across both simulators: every step once, in order, none missing.
    steps = read_truth(run_dir)["step"]
    np.testing.assert_array_equal(steps, np.arange(steps[0], steps[0] + steps.shape[0]))
    for i in (1, 2, 3):
        log = (run_dir / "logs" / f"vehicle{i}.log").read_text()
        assert "simulator lost" in log and "new simulator session" in log, log[-2000:]


def test_list_scenarios(capsys: pytest.CaptureFixture[str]) -> None:
    assert fleet_cli.main(["--list-scenarios"]) == 0
    names = capsys.readouterr().out.split()
    assert "paper" in names and "traps/line" in names


@pytest.mark.parametrize("argv, needle", [
    (["up", "--scenario", "paper", "--vehicles", "0"], "--vehicles"),
    (["up", "--scenario", "paper", "--speed", "-2"], "--speed"),
    (["run", "--scenario", "paper", "--duration", "nan"], "--duration"),
    (["up", "--scenario", "paper", "--clock", "fast"], "--clock"),
    (["up", "--scenario", "paper", "--bogus"], "--bogus"),
    (["down", "--scenario", "paper"], "invalid choice"),
    (["up"], "--scenario"),
    (["up", "--scenario", "no-such-scenario"], "no such file"),
    (["up", "--scenario", "paper", "--vehicles", "65"], "64"),
    # The vehicles' own flags, checked as the vehicles check them before any process starts (each
    # vehicle used to exit 2 into its log while the fleet stood up with every vehicle dead).
    (["up", "--scenario", "paper", "--mavlink-port-base", "70000"],
     "--mavlink-port-base: must be a port number 0..65535, got '70000'"),
    (["up", "--scenario", "paper", "--vehicles", "8", "--mavlink-port-base", "65530"],
     "vehicle 8: MAVLink port 65538 out of range"),
    (["up", "--scenario", "paper", "--mavlink-out", "nohost"], "--mavlink-out"),
    (["up", "--scenario", "paper", "--signing-key-file", "/no/such/key"], "does not exist"),
    (["up", "--scenario", "paper", "--prefix", "a*b"], "--prefix"),
    (["run", "--scenario", "paper", "--prefix", ""], "--prefix"),
    (["run", "--scenario", "paper", "--seed", "-1"], "--seed: must be a whole number >= 0"),
    (["up", "--scenario", "paper", "--mavlink-port-base", "-1"], "--mavlink-port-base"),
])
def test_bad_command_lines_exit_2_with_one_line(argv: list[str], needle: str, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    run_dir = tmp_path / "run"
    assert fleet_cli.main([*argv, "--run-dir", str(run_dir)]) == 2
    assert not run_dir.exists()  # refused before anything was started or written
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("where", ["file", "file/below"])
def test_a_run_directory_that_cannot_be_one_exits_2(where: str, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("not a directory\n")
    argv = ["up", "--scenario", "paper", "--run-dir", str(tmp_path / where)]
    assert fleet_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"--run-dir: {tmp_path / 'file'} is not a directory" in err and "Traceback" not in err, err
    assert (tmp_path / "file").read_text() == "not a directory\n"  # nothing written over it


def test_a_mavlink_port_another_fleet_holds_is_refused_before_anything_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A second fleet on the first one's port base used to stand up with vehicle 1 dead, the reason
    in its log only."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        run_dir = tmp_path / "run"
        argv = ["up", "--scenario", "paper", "--mavlink-port-base", str(port - 1), "--run-dir", str(run_dir)]
        assert fleet_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"vehicle 1: MAVLink UDP port 127.0.0.1:{port} is not free" in err, err
    assert len(err.strip().splitlines()) == 1 and not run_dir.exists()


def test_last_line_of_a_log_says_why_a_process_ended(tmp_path: Path) -> None:
    log = tmp_path / "vehicle1.log"
    assert last_line(log) == ""  # no log yet
    log.write_text("x" * 10000 + "\nstarting\nshoal-vehicle: error: cannot open MAVLink UDP port\n\n  \n")
    assert last_line(log) == "shoal-vehicle: error: cannot open MAVLink UDP port"
    log.write_text("y" * 500)
    assert last_line(log, limit=50) == "y" * 47 + "..."


def test_old_spelling_is_run(capsys: pytest.CaptureFixture[str]) -> None:
    # ``shoal-fleet --scenario X`` is still ``run``: its errors are run's.
    assert fleet_cli.main(["--scenario", "no-such-scenario"]) == 2
    assert "no such file" in capsys.readouterr().err


def test_a_new_run_clears_only_what_a_run_writes(tmp_path: Path) -> None:
    # A vehicle restarted within a run takes its arming, mode and parameters from RUN/state-I.json
    # and RUN/params-I.json: a new run in the same directory must not (it would come up armed).
    written = ["state-1.json", "params-2.json", "vehicle-3.tlog", "nav_4.bin", "summary.json", "fleet.json"]
    for name in written:
        (tmp_path / name).write_text("{}")
    (tmp_path / "truth").mkdir()
    (tmp_path / "truth" / "eta.f64").write_bytes(b"\0" * 8)
    kept = ["notes.md", "state.json", "mission.plan"]
    for name in kept:
        (tmp_path / name).write_text("mine")
    clear_run_dir(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(kept)
