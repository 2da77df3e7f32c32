"""The control law in stages (:mod:`vehicle.guidance.law`): the lab flies bit for bit as the law did
before it was split into stages, and the planner hand-off does what its docstring says."""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import common
from common.auv_model import VehicleParams
from common.scenario import ControllerKind, FormationShape, Scenario, load_scenario, parse_scenario
from lab.runner import RunRecord, run_lab
from vehicle.guidance.autopilot import AutopilotOutput, FleetView, FormationAutopilot, Route
from vehicle.guidance.route_state import RouteEvent, RouteEventKind, RouteState, RouteStatus

P = VehicleParams.from_toml()


def _cases() -> dict[str, Scenario]:
    paper = load_scenario("paper")
    lossy = paper.with_overrides(controller=ControllerKind.APF, duration=120.0)
    lossy = replace(lossy, comms=replace(lossy.comms, loss_probability=0.2))
    cup = load_scenario("traps/u_shape")
    # iapf by name: the shipped traps fly the default controller (planned) as they are
    cup = replace(cup, controller=replace(cup.controller, kind=ControllerKind.IAPF, stall_escape_time=10.0))
    return {"paper_200s": paper.with_overrides(duration=200.0), "paper_apf_lossy": lossy,
            "u_shape_escape": cup.with_overrides(duration=200.0)}


#: sha256 of the lab records of :func:`_cases`, flown by the law before its split into stages (the
#: one-kernel ``_control_law`` of commit 6cf2d2c). The paper run with its obstacles in view; ``apf``
#: with 20 % message loss; the cup with the stall escape, which sets four virtual obstacles. A digest
#: of floats pins this build's numpy and numba on an x86-64 host as the lab-versus-stack test does.
GOLDEN = {
    "paper_200s": "86df0c3a45f5f4bf5ef7c1e43a6af7888ca8049b60b2f9c29398ca7f1dd55f77",
    "paper_apf_lossy": "54cb6d6eba930f2ebeab35b8c6431932d671aba6a2b3c2afc7a5e72a66e45304",
    "u_shape_escape": "1cf08cf3b03f0c5b257b5073bcdb461fd379ff55365f2dfdd4f522a2255453cd",
}


def _digest(rec: RunRecord) -> str:
    h = hashlib.sha256()
    for name in ("t", "eta", "nu", "tau", "est_pos", "offset", "obstacle_in_view"):
        h.update(np.ascontiguousarray(getattr(rec, name)).tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("case", sorted(GOLDEN))
def test_the_lab_flies_bit_for_bit_as_before_the_split(case: str) -> None:
    assert _digest(run_lab(_cases()[case]).record) == GOLDEN[case]


def test_planned_without_a_route_guide_flies_as_iapf() -> None:
    # The lab attaches the route guide (the sonar maps) to a planned autopilot; without it, the
    # planned autopilot is the improved field's, tick for tick.
    scenario = load_scenario("paper")
    rows = np.arange(scenario.n_vehicles)
    iapf = FormationAutopilot(scenario, rows, P)
    planned = FormationAutopilot(scenario.with_overrides(controller=ControllerKind.PLANNED), rows, P)
    assert planned.gains == iapf.gains
    starts = np.array([v.start for v in scenario.vehicles], dtype=float)
    eta = np.zeros((rows.shape[0], 5))
    eta[:, :3] = starts
    nu = np.zeros_like(eta)
    nu[:, 0] = 1.0
    view = FleetView(starts, np.zeros_like(starts), iapf.slots[0].copy(), np.zeros(rows.shape[0], dtype=int),
                     np.ones(rows.shape[0], dtype=bool))
    for k in range(50):
        eta[:, 0] += 0.1
        a = iapf.step(eta, nu, nu[:, :3], view, [np.zeros((0, 3))] * rows.shape[0])
        b = planned.step(eta, nu, nu[:, :3], view, [np.zeros((0, 3))] * rows.shape[0])
        np.testing.assert_array_equal(a.tau, b.tau, err_msg=f"tick {k}")


def test_planned_is_the_default_and_the_paper_keeps_naming_iapf() -> None:
    bare = parse_scenario({"world": {"seafloor_depth": 40.0}, "vehicles": [{"start": [0.0, 0.0, 5.0]}],
                           "mission": {"waypoints": [[50.0, 0.0, 5.0]]}})
    assert bare.controller.kind is ControllerKind.PLANNED
    assert bare.with_overrides(vehicles=6).controller.kind is ControllerKind.PLANNED  # --vehicles N
    for vehicles in (None, 16):  # the file names iapf: --vehicles N keeps it
        assert load_scenario("paper").with_overrides(vehicles=vehicles).controller.kind is ControllerKind.IAPF
    # The traps name no controller: flown as they are, they fly the default (the lab's trap study
    # flies each controller by name).
    traps = sorted((Path(common.__file__).parent / "scenarios" / "traps").glob("*.toml"))
    assert len(traps) >= 8
    for path in traps:
        assert load_scenario(str(path)).controller.kind is ControllerKind.PLANNED, path.name


# ---- the planner hand-off -------------------------------------------------------------------------

def _one_vehicle(waypoints: np.ndarray) -> tuple[FormationAutopilot, np.ndarray, FleetView]:
    """Row 0 of the paper's fleet, alone (no neighbour known), on a route from its start."""
    scenario = load_scenario("paper")
    n = scenario.n_vehicles
    pilot = FormationAutopilot(scenario, np.array([0]), P)
    start = np.array(scenario.vehicles[0].start, dtype=float)
    w = waypoints.shape[0]
    pilot.set_route(Route(start, start + waypoints, np.full(w, 5.0), np.zeros(w), np.full(w, np.nan)))
    view = FleetView(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n, dtype=int),
                     np.zeros(n, dtype=bool))
    return pilot, start, view


def _state(target: np.ndarray, status: RouteStatus = RouteStatus.DETOUR,
           events: tuple[RouteEvent, ...] = ()) -> RouteState:
    return RouteState(status, 0, np.asarray(target, dtype=float), FormationShape.LINE, 10.0, 1, events)


def _tick(pilot: FormationAutopilot, position: np.ndarray, view: FleetView) -> AutopilotOutput:
    eta = np.zeros((1, 5))
    eta[0, :3] = position
    return pilot.step(eta, np.zeros((1, 5)), np.zeros((1, 3)), view, [np.zeros((0, 3))])


def _towards(force: np.ndarray, direction: np.ndarray) -> bool:
    """The field force (3,) points along ``direction`` (3,) within a degree."""
    cos = force @ direction / (np.linalg.norm(force) * np.linalg.norm(direction))
    return bool(cos > np.cos(np.radians(1.0)))


def test_a_handoff_target_replaces_the_route_waypoint() -> None:
    pilot, start, view = _one_vehicle(np.array([[200.0, 0.0, 0.0]]))
    n = pilot.slots.shape[1]
    north = _tick(pilot, start, view).force[0]
    assert _towards(north, np.array([200.0, 0.0, 0.0]) + pilot.slots[0, 0])  # the route's item, its slot
    pilot, start, view = _one_vehicle(np.array([[200.0, 0.0, 0.0]]))
    pilot.lead(0, _state(start + np.array([0.0, 200.0, 0.0])), np.zeros((n, 3)))
    assert _towards(_tick(pilot, start, view).force[0], np.array([0.0, 200.0, 0.0]))  # the guidance's
    pilot.lead(0, None)
    np.testing.assert_array_equal(_tick(pilot, start, view).force[0], north)  # released: the route again


def test_the_route_advances_on_the_user_item_not_on_the_handoff_target() -> None:
    legs = np.array([[100.0, 0.0, 0.0], [200.0, 0.0, 0.0]])
    pilot, start, view = _one_vehicle(legs)
    slot = pilot.slots[0, 0]
    pilot.lead(0, _state(start + np.array([0.0, 50.0, 0.0])), pilot.slots[0])
    # at the intermediate target: the user's item is not reached
    assert _tick(pilot, start + np.array([0.0, 50.0, 0.0]) + slot, view).waypoint[0] == 0
    # at the user's item (its slot there, the hand-off's slot table): the route moves on
    assert _tick(pilot, start + legs[0] + slot, view).waypoint[0] == 1


def test_hold_stops_the_route_and_is_never_arrived() -> None:
    legs = np.array([[100.0, 0.0, 0.0], [200.0, 0.0, 0.0]])
    pilot, start, view = _one_vehicle(legs)
    at_first = start + legs[0] + pilot.slots[0, 0]
    pilot.lead(0, _state(start + legs[0], RouteStatus.NO_ROUTE), pilot.slots[0])
    for _ in range(20):
        assert _tick(pilot, at_first, view).waypoint[0] == 0
    pilot.lead(0, _state(start + legs[0]), pilot.slots[0])
    assert _tick(pilot, at_first, view).waypoint[0] == 1
    at_last = start + legs[1] + pilot.slots[1, 0]
    pilot.lead(0, _state(start + legs[1]), pilot.slots[1])
    assert _tick(pilot, at_last, view).arrived[0]
    pilot.lead(0, _state(start + legs[1], RouteStatus.ITEM_BLOCKED), pilot.slots[1])
    assert not _tick(pilot, at_last, view).arrived[0]


def test_the_handoff_slot_table_is_flown_and_sent() -> None:
    pilot, start, view = _one_vehicle(np.array([[200.0, 0.0, 0.0]]))
    n = pilot.slots.shape[1]
    column = np.zeros((n, 3))
    column[:, 0] = -10.0 * (np.arange(n) - 0.5 * (n - 1))
    assert not np.allclose(pilot.slots[0, 0], column[0])
    pilot.lead(0, _state(start + np.array([200.0, 0.0, 0.0])), column)
    out = _tick(pilot, start, view)  # no obstacle: h_i is the slot itself
    np.testing.assert_array_equal(out.offset[0], column[0])


def test_route_states_come_back_and_their_events_once() -> None:
    pilot, start, view = _one_vehicle(np.array([[200.0, 0.0, 0.0]]))
    assert _tick(pilot, start, view).route is None  # no guidance
    event = RouteEvent(RouteEventKind.REPLANNED, 0, "item 1: route replanned")
    pilot.lead(0, _state(start + np.array([200.0, 0.0, 0.0]), events=(event,)))
    first = _tick(pilot, start, view).route
    assert first is not None and first[0] is not None and first[0].events == (event,)
    second = _tick(pilot, start, view).route
    assert second is not None and second[0] is not None and second[0].events == ()
    assert second[0].status is RouteStatus.DETOUR
    pilot.lead(0, None)
    assert _tick(pilot, start, view).route is None


def test_the_memory_is_one_record_kept_in_place() -> None:
    pilot, start, view = _one_vehicle(np.array([[200.0, 0.0, 0.0]]))
    mem = pilot.memory
    assert not mem.has_prev.any()
    out = _tick(pilot, start, view)
    assert pilot.memory is mem and mem.has_prev.all()
    np.testing.assert_array_equal(mem.prev_tau, out.tau)
    np.testing.assert_array_equal(mem.prev_eta[0, :3], start)
    assert pilot.wp is mem.wp
