"""Shared fixtures: free ports, the small scenarios of the process-stack tests, and the compiled kernels
the process-level tests' children load."""

from __future__ import annotations

import os

# pymavlink's mavutil speaks MAVLink 1 unless this is set before it is first imported.
os.environ.setdefault("MAVLINK20", "1")

from collections.abc import Callable
from pathlib import Path

import pytest

from common.kernel import kernels_compiled, mark_kernels_compiled
from common.scenario import load_scenario
from fleet.launcher import free_port
from sim.engine import warm_up as warm_sim
from vehicle.process.node import warm_up as warm_vehicle

#: A small process-stack scenario: two vehicles, one obstacle off their route, 20 s of sim time.
PAIR_SCENARIO = """\
name = "pair"

[world]
seafloor_depth = 40.0

[[world.obstacles]]
kind = "cylinder"
center = [40.0, 5.0]
radius = 4.0

[formation]
shape = "line"
spacing = 10.0

[[vehicles]]
start = [0.0, 0.0, 5.0]

[[vehicles]]
start = [0.0, 10.0, 5.0]

[mission]
waypoints = [[80.0, 5.0, 5.0]]

[sim]
duration = {duration}
seed = 3
vehicle_timeout = {vehicle_timeout}
"""


@pytest.fixture(scope="session")
def compiled_kernels() -> None:
    """numba's kernels compiled (or loaded from its cache) in this process before a test starts a fleet,
    as ``shoal-fleet`` prepares them: from a fresh clone, the first fleet's launcher would otherwise
    compile them inside that test's own waits, and each simulator or vehicle started by hand would
    compile them itself while the others wait for it. Once per pytest process (an xdist worker)."""
    if kernels_compiled():
        return
    scenario = load_scenario("paper")
    warm_sim(scenario)
    warm_vehicle(scenario, 1)  # every vehicle runs the same kernels on the same array types
    mark_kernels_compiled()


@pytest.fixture
def free_endpoint() -> str:
    """A Zenoh TCP endpoint on loopback with a port that was free a moment ago."""
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def pair_scenario(tmp_path: Path) -> Callable[..., Path]:
    """Factory writing :data:`PAIR_SCENARIO` into ``tmp_path``; returns the file's path."""

    def make(duration: float = 20.0, vehicle_timeout: float = 5.0, name: str = "pair.toml") -> Path:
        path = tmp_path / name
        path.write_text(PAIR_SCENARIO.format(duration=duration, vehicle_timeout=vehicle_timeout))
        return path

    return make
