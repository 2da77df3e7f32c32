"""Any fleet size: generated starts (deterministic, 2 spacings apart, in slot order) and large fleets
flown through the lab runner and ``shoal-lab run --vehicles N``."""

from __future__ import annotations

import itertools
import json
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from common.scenario import (
    MAX_VEHICLES,
    START_SEPARATION,
    CommGraph,
    FormationShape,
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
)
from lab.cli import main
from lab.metrics import time_series
from lab.runner import LabResult, run_lab
from vehicle.guidance.autopilot import route_slots

#: Open water, no obstacles: a fleet of any size from a generated grid, 200 m to the goal.
OPEN_WATER = """\
name = "open-water"

[world]
seafloor_depth = 40.0

[formation]
shape = "{shape}"
spacing = 10.0

[fleet]
count = {count}
start_region = [[0.0, -40.0], [60.0, 40.0]]
start_depth = 5.0

[mission]
waypoints = [[{goal}, 0.0, 5.0]]
settle_time = 10.0

[sim]
duration = 300.0
seed = 1
"""


def _open_water(count: int = 16, shape: str = "line", goal: float = 200.0) -> Scenario:
    return parse_scenario(tomllib.loads(OPEN_WATER.format(count=count, shape=shape, goal=goal)),
                          "open.toml", "open-water")


def _starts(s: Scenario) -> np.ndarray:
    return np.array([v.start for v in s.vehicles])


def _min_distance(p: np.ndarray) -> float:
    return min((float(np.linalg.norm(a - b)) for a, b in itertools.combinations(p, 2)), default=math.inf)


def test_generated_starts_are_deterministic() -> None:
    first = load_scenario("paper").with_fleet_size(12)
    assert load_scenario("paper").with_fleet_size(12) == first
    assert first.with_fleet_size(5) == load_scenario("paper").with_fleet_size(5)
    assert _open_water(16) == _open_water(16)


@pytest.mark.parametrize("shape", list(FormationShape))
def test_generated_starts_keep_twice_the_spacing_for_every_fleet_size(shape: FormationShape) -> None:
    paper = load_scenario("paper")
    paper = replace(paper, formation=replace(paper.formation, shape=shape))
    goal = np.array(paper.mission.waypoints[0])
    gap = START_SEPARATION * paper.formation.spacing
    for n in range(1, MAX_VEHICLES + 1):
        s = paper.with_fleet_size(n)
        if n == paper.n_vehicles:
            assert s is paper  # the paper's own starts (tested in test_scenario.py)
            continue
        p = _starts(s)
        assert s.n_vehicles == n
        assert _min_distance(p) >= gap - 1e-9, n
        np.testing.assert_allclose(p[:, 2], 5.0)
        assert max(p[:, 0]) <= 50.0, n  # grown behind the paper's box, never towards the obstacles
        bearing = np.arctan2(goal[1] - p[:, 1], goal[0] - p[:, 0])
        np.testing.assert_allclose([v.heading for v in s.vehicles], bearing)  # each heads for the goal


def test_generated_starts_fill_the_given_region() -> None:
    s = _open_water(16)
    p = _starts(s)
    assert p[:, 0].min() >= 0.0 and p[:, 0].max() <= 60.0
    assert p[:, 1].min() >= -40.0 and p[:, 1].max() <= 40.0
    assert p[:, 0].max() - p[:, 0].min() == pytest.approx(60.0)  # spread over it, corners included
    assert p[:, 1].max() - p[:, 1].min() == pytest.approx(80.0)
    assert _min_distance(p) >= 20.0
    # 60 x 80 m holds a 4 x 5 grid 20 m apart and no more
    assert _open_water(20).n_vehicles == 20
    with pytest.raises(ScenarioError) as info:
        _open_water(21)
    assert info.value.field == "fleet.start_region"
    assert "holds at most 20" in info.value.reason


@pytest.mark.parametrize("shape", list(FormationShape))
def test_vehicle_ids_follow_the_slot_order(shape: FormationShape) -> None:
    """Vehicle 1 starts on the port side for a line or a wedge (its slot is the port wing), in front
    for a column (its slot leads): no vehicle crosses the fleet to reach its slot."""
    s = _open_water(16, shape.value)
    p = _starts(s)
    if shape is FormationShape.COLUMN:  # course north: front is north
        assert np.all(np.diff(p[:, 0]) <= 0.0)
    else:  # course north: port is west
        assert np.all(np.diff(p[:, 1]) >= 0.0)
    slots = route_slots(s)[0][0]
    key = -slots[:, 0] if shape is FormationShape.COLUMN else slots[:, 1]
    assert np.all(np.diff(key) >= -1e-9)  # and the slots run the same way


def test_with_fleet_size_changes_only_the_starts() -> None:
    paper = load_scenario("paper")
    big = paper.with_fleet_size(16)
    assert replace(big, vehicles=paper.vehicles) == paper
    assert big.formation.graph is CommGraph.COMPLETE  # the paper names its graph: kept at 16


def _formation_error(result: LabResult, scenario: Scenario) -> np.ndarray:
    rec = result.record
    return time_series(scenario, result.engine.obstacles, result.engine.params.hull_radius, rec.t,
                       rec.eta).formation_error


@pytest.mark.slow
@pytest.mark.parametrize(("count", "shape"), [(16, "line"), (12, "wedge"), (12, "column")])
def test_large_fleet_reaches_the_goal_in_formation(count: int, shape: str) -> None:
    sc = _open_water(count, shape)
    assert sc.formation.graph.resolve(count, sc.formation.degree) is CommGraph.NEAREST  # auto above 9
    r = run_lab(sc)
    s = r.summary
    assert s["success"] is True
    assert all(s["arrived"]) and len(s["arrived"]) == count  # type: ignore[arg-type]
    assert s["collisions"] == 0
    assert s["min_separation_m"] > 3.0  # type: ignore[operator]
    assert s["final_formation_error_m"] < 1.0  # type: ignore[operator]
    fe = _formation_error(r, sc)
    at = round(0.75 * s["time_to_target_s"] * sc.sim.control_rate)  # type: ignore[operator]
    assert fe[at] < 0.5 * fe[0]  # the shape forms on the way, not only at the goal


@pytest.mark.slow
def test_lab_cli_flies_the_requested_fleet_size(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "open.toml"
    path.write_text(OPEN_WATER.format(count=4, shape="line", goal=60.0))
    out = tmp_path / "run"
    assert main(["run", "--scenario", str(path), "--vehicles", "6", "--run-dir", str(out), "--no-plots"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["arrived"]) == 6 and all(summary["arrived"])
    assert summary["collisions"] == 0
    capsys.readouterr()
    assert main(["run", "--scenario", str(path), "--vehicles", "65", "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "fleet.count" in err and "1..64" in err
