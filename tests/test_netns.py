"""Two hosts that lose each other: the simulator in one network namespace, the vehicles in another,
joined by a veth pair (tests/netns.py). The link is cut silently for 5 s mid-run and restored: the
vehicles go to ``sim_lost`` and back, the lockstep clock waits for them, the run completes, and the
simulator's truth log has every step. Needs root (``ip netns``); skips with the reason otherwise."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

import numpy as np
import pytest

from sim.truthlog import read_truth
from tests.netns import NetnsPair, can_create
from tests.waiting import wait_for

CUT_S = 5.0
DURATION_S = 300.0  # sim s; the lockstep clock waits out the cut, so the run always spans it

# A fleet of processes: one such test at a time on the two cores (make test: -n 2 --dist loadgroup),
# with the kernels compiled beforehand.
pytestmark = [pytest.mark.xdist_group("fleet"), pytest.mark.usefixtures("compiled_kernels")]


def _rows(run_dir: Path) -> int:
    try:
        return int(read_truth(run_dir)["step"].shape[0])
    except (OSError, ValueError, KeyError):
        return 0


@pytest.mark.slow
@pytest.mark.timeout(600)  # its waits: 60 + 120 + 10 + 180 + 60 s, and the namespaces' set-up
def test_a_five_second_cut_between_simulator_and_vehicles(tmp_path: Path,
                                                          pair_scenario: Callable[..., Path]) -> None:
    reason = can_create()
    if reason:
        pytest.skip(reason)
    # Long in sim time, and not ended by arrival: the clock is still running when the link is cut,
    # however fast the lockstep goes (the cut follows the first truth rows within a look, 50 ms).
    scenario = str(pair_scenario(duration=DURATION_S))
    run_dir = tmp_path / "run"
    logs = tmp_path / "logs"
    logs.mkdir()
    files: list[IO[bytes]] = []

    def log(name: str) -> IO[bytes]:
        files.append(open(logs / f"{name}.log", "wb"))  # noqa: SIM115 -- closed below
        return files[-1]

    common = ["--scenario", scenario, "--run-dir", str(run_dir)]
    try:
        with NetnsPair() as net:
            sim_ep = net.endpoint("a", 7447)
            sim = net.run("a", [sys.executable, "-m", "sim.cli", *common, "--listen", sim_ep,
                                "--start-timeout", "60", "--no-stop-when-arrived"], stdout=log("sim"),
                               stderr=subprocess.STDOUT)
            wait_for("the simulator listening", lambda: net.listening("a", 7447), 60.0)
            vehicles = [net.run("b", [sys.executable, "-m", "vehicle.process.cli", *common, "--id", str(i),
                                      "--connect", sim_ep, "--listen", net.endpoint("b", 0),
                                      "--mavlink-port", "0", "--no-mavlink-out", "--arm-on-start"],
                                stdout=log(f"vehicle{i}"), stderr=subprocess.STDOUT) for i in (1, 2)]
            wait_for("the run under way (its first truth rows)", lambda: _rows(run_dir) > 0, 120.0)
            net.cut()
            cut_at = time.monotonic()
            wait_for("the cut lasting 5 s", lambda: time.monotonic() - cut_at >= CUT_S, CUT_S + 5.0)
            net.restore()
            assert sim.wait(timeout=180) == 0
            assert [v.wait(timeout=60) for v in vehicles] == [0, 0]
    finally:
        for f in files:
            f.close()
    text = {p.stem: p.read_text(errors="replace") for p in logs.glob("*.log")}
    for i in (1, 2):
        assert "simulator lost" in text[f"vehicle{i}"] and "simulator back" in text[f"vehicle{i}"], text
    stats = json.loads((run_dir / "sim_stats.json").read_text())
    assert stats["ended_by"] == "duration" and stats["dead_vehicles"] == [], stats
    steps = read_truth(run_dir)["step"]
    np.testing.assert_array_equal(steps, np.arange(round(DURATION_S * 10) + 1))  # every tick, once, in order
