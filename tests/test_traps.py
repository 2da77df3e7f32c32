"""Designed traps: every shipped trap loads and is small; the verdict logic; the U-shaped cup as
observed (both fields stuck in it; the stall escape gets the improved field out). ``traps/line`` is
covered by ``tests/test_lab_scenarios.py``."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from common.scenario import SCENARIO_DIR, Controller, ControllerKind, load_scenario
from fleet.launcher import FleetOptions, run_fleet
from lab.runner import run_lab
from lab.traps import escapes_markdown, run_traps, stand_off, trap_names, traps_markdown, verdict
from sim.truthlog import read_truth


def _row(trap: str, controller: str, *, success: bool, stuck: int = 0, arrived: int = 1,
         collisions: int = 0, n: int = 1) -> dict[str, object]:
    return {"trap": trap, "controller": controller, "success": success, "collisions": collisions,
            "stuck": stuck > 0, "arrived": arrived == n, "min_obstacle_clearance_m": 5.0,
            "time_to_target_s": 100.0 if success else None, "vehicles": n, "n_stuck": stuck,
            "n_arrived": arrived, "sim_time_s": 400.0}


def test_every_shipped_trap_loads_and_is_small() -> None:
    names = trap_names()
    assert {"traps/line", "traps/u_shape", "traps/narrow_gap", "traps/neighbour_path"} <= set(names)
    for name in names:
        sc = load_scenario(name)
        assert 1 <= sc.n_vehicles <= 4 and sc.sim.duration <= 600.0  # the paper scenario's limit
        assert sc.world.obstacles and sc.world.random_obstacles is None  # designed, not drawn
        header = (SCENARIO_DIR / f"{name}.toml").read_text().splitlines()[0]
        assert header.startswith("# Designed trap:")


def test_verdicts() -> None:
    assert verdict(_row("t", "apf", success=False, stuck=1, arrived=0),
                   _row("t", "iapf", success=True)) == "classic stuck, improved escapes"
    assert verdict(_row("t", "apf", success=True), _row("t", "iapf", success=True)) == "both pass"
    both = verdict(_row("t", "apf", success=False, stuck=3, arrived=0, n=3),
                   _row("t", "iapf", success=False, arrived=1, collisions=2, n=3))
    assert both == "both fail: apf 3/3 stuck, 0/3 arrived in 400 s; iapf 2 collision(s), 1/3 arrived in 400 s"
    assert verdict(_row("t", "apf", success=True), _row("t", "iapf", success=False, arrived=0)).startswith(
        "classic passes, improved fails: 0/1 arrived")


def test_markdown_has_one_line_per_trap() -> None:
    rows = [_row("traps/a", "apf", success=False, stuck=1, arrived=0), _row("traps/a", "iapf", success=True),
            _row("traps/b", "apf", success=True), _row("traps/b", "iapf", success=True)]
    lines = traps_markdown(rows).strip().splitlines()
    assert len(lines) == 4
    assert lines[2].startswith("| traps/a | no | 0 | yes | no | 5.0 | - | yes |")
    assert lines[2].endswith("| classic stuck, improved escapes |")
    assert lines[3].endswith("| both pass |")


@pytest.mark.slow
def test_u_shape_cup_holds_both_fields_and_the_stall_escape_lets_the_improved_one_out() -> None:
    # Observed: the lone vehicle flies into the 35 m cup and the classic field stops it ~12 m short
    # of the bottom; the improved field keeps it moving but does not leave the cup: there the field
    # has a true minimum, which no auxiliary push perpendicular to the travel can leave.
    rows = {r["controller"]: r for r in run_traps(["traps/u_shape"])}
    apf, iapf = rows["apf"], rows["iapf"]
    assert rows["planned"]["success"] is True and rows["planned"]["collisions"] == 0  # the default gets out
    assert apf["stuck"] is True and apf["arrived"] is False
    assert iapf["arrived"] is False
    assert apf["collisions"] == 0 and iapf["collisions"] == 0
    assert "| both fail: apf 1/1 stuck, 0/1 arrived in " in traps_markdown([apf, iapf])
    # Correction 4 (virtual obstacles where the vehicle stalls) fills the cup until its mouth is the
    # way on: the vehicle backs out, goes round and arrives.
    sc = load_scenario("traps/u_shape")
    escape = replace(sc, controller=replace(sc.controller, kind=ControllerKind.IAPF, stall_escape_time=10.0))
    out = run_lab(escape, ideal_nav=True).summary
    assert out["success"] is True and out["collisions"] == 0
    assert out["min_obstacle_clearance_m"] > 5.0  # type: ignore[operator]


def test_stand_off_is_where_the_repulsion_stops_outweighing_the_attraction() -> None:
    c = Controller()
    d = stand_off(c)
    assert 11.0 < d < 13.0  # the ~12 m of the corrected repulsion (vehicle/guidance/potential_field.py)

    def push(x: float) -> float:
        return c.gamma**2 * c.repulsion_scale * c.repulsion_k * x * math.exp(-0.5 * c.repulsion_k * x * x)

    assert push(d - 0.1) > c.kappa / c.lam**2 > push(d + 0.1)
    assert stand_off(replace(c, repulsion_scale=0.01)) == 0.0  # too weak to stop anything


def test_escape_explanations_tell_a_minimum_from_a_closed_passage() -> None:
    cup = {**_row("traps/u_shape", "iapf+escape", success=True), "time_to_target_s": 461.4}
    gap = _row("traps/narrow_gap", "iapf+escape", success=False, arrived=0, n=3)
    text = escapes_markdown([cup, gap])
    lines = [ln for ln in text.splitlines() if ln.startswith("* ")]
    assert len(lines) == 2
    assert "`traps/u_shape` (a concave U" in lines[0] and "arrives at 461 s" in lines[0]
    assert "true minimum" in lines[0]
    assert "0/3 arrived in 400 s" in lines[1] and "passage the field closes" in lines[1]
    assert "8 m from each other" in lines[1]
    assert escapes_markdown([]) == "The improved field passes every designed trap.\n"


#: Two vehicles abreast (12 m) at a pair of cylinders 15 m apart on their route: the planned
#: controller plans at its first look (each vehicle its own way, then the lowest id's), and flies round.
PLANNED_PAIR = """\
name = "pair-planned"

[world]
seafloor_depth = 40.0

[[world.obstacles]]
kind = "cylinder"
center = [45.0, 0.0]
radius = 5.0

[[world.obstacles]]
kind = "cylinder"
center = [45.0, 25.0]
radius = 5.0

[formation]
shape = "line"
spacing = 12.0

[[vehicles]]
start = [0.0, 6.5, 5.0]

[[vehicles]]
start = [0.0, 18.5, 5.0]

[mission]
waypoints = [[100.0, 12.5, 5.0]]

[controller]
kind = "planned"

[sim]
duration = 200.0
seed = 3
"""


@pytest.mark.slow
def test_the_planned_controller_flies_the_process_stack_as_the_lab_bit_for_bit(tmp_path: Path) -> None:
    # The digests and plans go through the wire and the simulator's relay in the stack, as arrays
    # in the lab: the same map, the same plan, the same flight, to the last bit.
    path = tmp_path / "pair_planned.toml"
    path.write_text(PLANNED_PAIR)
    result = run_fleet(FleetOptions(scenario=str(path), run_dir=tmp_path / "run", mavlink_port_base=0,
                                    mavlink_out=()), plots=False)
    assert result.ok, result.exit_codes
    truth = read_truth(tmp_path / "run")
    lab_run = run_lab(load_scenario(path))
    lab = lab_run.record
    assert lab_run.summary["success"] is True and lab_run.summary["collisions"] == 0
    assert float(lab.eta[:, 0, 1].min()) < -10.0  # it went round, not through the 15 m gap abreast
    assert truth["t"].shape[0] == lab.t.shape[0]
    np.testing.assert_array_equal(truth["eta"], lab.eta)
    wall = {"wall_time_s", "real_time_factor", "sim", "fleet"}
    assert {k: v for k, v in result.summary.items() if k not in wall} == \
        {k: v for k, v in lab_run.summary.items() if k not in wall}


@pytest.mark.slow
@pytest.mark.parametrize("name", trap_names())
def test_the_planned_controller_passes_every_trap(name: str) -> None:
    # The default behaviour on every designed trap, with the estimators on (as shoal-lab run flies
    # it): every vehicle through, no collision, the vehicles kept apart and off the obstacles.
    sc = load_scenario(name)
    assert sc.controller.kind is ControllerKind.PLANNED  # the trap names none: the default flies it
    s = run_lab(sc).summary
    assert s["success"] is True and s["collisions"] == 0, s
    # (the least measured: 0.9 m, traps/dense_field, a vehicle cut a post's corner on a DIRECT leg)
    assert s["min_obstacle_clearance_m"] > 0.5  # type: ignore[operator]
    assert s["min_separation_m"] is None or s["min_separation_m"] > 3.0  # type: ignore[operator]
