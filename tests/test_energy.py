"""Section 4's energy function: hand-computed terms, monotone decrease on the law it is derived for,
and the check's detection of an increase."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from common.auv_model import FloatArray
from common.scenario import Scenario, parse_scenario
from lab.energy import EnergySeries, energy_check, energy_series, plot_energy
from sim.world import Obstacles
from vehicle.guidance.autopilot import field_gain
from vehicle.guidance.consensus import adjacency, consensus_input, formation_offsets
from vehicle.guidance.potential_field import attractive_gradient


@dataclass
class Record:
    t: FloatArray
    eta: FloatArray
    nu: FloatArray
    offset: FloatArray
    obstacle_in_view: FloatArray


def _scenario(starts: list[list[float]], waypoint: list[float]) -> Scenario:
    return parse_scenario({"world": {}, "vehicles": [{"start": s} for s in starts],
                           "mission": {"waypoints": [waypoint]}})


def _record(pos: FloatArray, vel: FloatArray, offset: FloatArray, dt: float = 0.1) -> Record:
    """Heading north, level: body velocity = NED velocity."""
    t_n, n = pos.shape[:2]
    eta = np.zeros((t_n, n, 5))
    eta[..., :3] = pos
    nu = np.zeros((t_n, n, 5))
    nu[..., :3] = vel
    return Record(np.arange(t_n, dtype=float) * dt, eta, nu, offset, np.zeros((t_n, n), dtype=bool))


def test_terms_equal_hand_computation() -> None:
    sc = _scenario([[0.0, -5.0, 5.0], [0.0, 5.0, 5.0]], [100.0, 0.0, 5.0])
    c = sc.controller
    obstacles = Obstacles(cylinders=np.array([[50.0, 20.0, 5.0]]))
    pos = np.array([[[10.0, -6.0, 5.0], [12.0, 7.0, 5.0]],
                    [[40.0, 3.0, 5.0], [41.0, 12.0, 5.0]]])
    vel = np.array([[[1.0, 0.5, 0.0], [1.5, -0.2, 0.1]],
                    [[0.3, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    offset = np.array([[[0.0, -5.0, 0.0], [0.0, 5.0, 0.0]],
                       [[1.0, -6.0, 0.0], [0.0, 5.0, 0.0]]])
    s = energy_series(sc, obstacles, _record(pos, vel, offset))

    targets = np.array([[100.0, -5.0, 5.0], [100.0, 5.0, 5.0]])  # line abreast, course north
    gamma2 = c.gamma**2 * c.repulsion_scale
    for k in range(2):
        v = np.sum(vel[k] ** 2)
        e = pos[k] - offset[k]
        x = c.k_p * np.sum((e[0] - e[1]) ** 2)  # complete graph of 2: k_p |e_1 - e_2|^2
        rho = np.linalg.norm(pos[k] - targets, axis=1)
        u_att = c.kappa / c.lam**2 * rho + c.kappa / (rho + c.lam)
        r = np.hypot(pos[k, :, 0] - 50.0, pos[k, :, 1] - 20.0) - 5.0  # to the cylinder's surface
        cut = np.exp(-0.5 * c.repulsion_k * c.influence_radius**2)  # continuity at d (correction 1)
        u_req = np.where(r <= c.influence_radius, gamma2 * (np.exp(-0.5 * c.repulsion_k * r**2) - cut), 0.0)
        eta = np.sum(u_att + u_req)
        assert s.V[k] == pytest.approx(v)
        assert s.X[k] == pytest.approx(x)
        assert s.eta[k] == pytest.approx(eta)
        assert s.W[k] == pytest.approx(v + x + 2 * field_gain(sc.controller) * eta)
    assert u_req[1] > 0  # the second tick is inside the obstacle's field: U_req is exercised
    assert s.groups.tolist() == [0, 1]  # vehicle 1 is to port of the centre, vehicle 2 to starboard
    assert np.allclose(s.W1 + s.W2, s.W)
    assert field_gain(sc.controller) == pytest.approx(c.omega * c.cruise_speed * c.lam**2 / c.kappa)


def _free_field_run(steps: int = 6000, dt: float = 0.01) -> tuple[Scenario, Record]:
    """Shoal's law without caps or obstacles, on exact double integrators (the law W is built for)."""
    starts = np.array([[0.0, -20.0, 5.0], [8.0, 3.0, 5.0], [-4.0, 30.0, 5.0]])
    sc = _scenario(starts.tolist(), [400.0, 0.0, 5.0])
    c = sc.controller
    n = 3
    slots = formation_offsets(n, sc.formation.shape, sc.formation.spacing, 0.0)
    target = np.array([400.0, 0.0, 5.0]) + slots
    a = adjacency(n, sc.formation.graph)
    rows, known = np.arange(n), np.ones(n, dtype=bool)
    g = field_gain(sc.controller)
    x, v = starts.copy(), np.zeros((n, 3))
    every = 10
    pos, vel = np.zeros((steps // every, n, 3)), np.zeros((steps // every, n, 3))
    for k in range(steps):
        if k % every == 0:
            pos[k // every], vel[k // every] = x, v
        u = (-g * attractive_gradient(x, target, c.kappa, c.lam) - c.omega * v
             + consensus_input(rows, x, v, slots, known, a, c.k_p, c.k_v))
        v = v + dt * u
        x = x + dt * v
    return sc, _record(pos, vel, np.broadcast_to(slots, pos.shape).copy(), dt * every)


@pytest.fixture(scope="module")
def free_field() -> tuple[Scenario, Record, EnergySeries]:
    sc, rec = _free_field_run()
    return sc, rec, energy_series(sc, Obstacles(), rec)


def test_energy_decreases_monotonically_without_obstacles(free_field) -> None:  # type: ignore[no-untyped-def]
    _, rec, s = free_field
    assert np.all(np.diff(s.W) <= 1e-9 * s.W[0])
    assert s.W[-1] < 0.9 * s.W[0]
    assert s.X[-1] < 0.05 * s.X[0]  # the consensus has converged
    chk = energy_check(s, rec.obstacle_in_view)
    assert chk["bounded"] is True
    assert chk["k"] == pytest.approx(1.0)
    assert chk["decreasing_fraction"] == 1.0
    assert chk["increases"] == []


def test_energy_check_flags_an_artificial_increase(free_field, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    s = free_field[2]
    w = s.W.copy()
    bump = (s.t >= 20.0) & (s.t <= 25.0)
    w[bump] += 2.0 * s.W[0] * np.sin(np.pi * (s.t[bump] - 20.0) / 5.0)  # up and back down
    bumped = replace(s, W=w)
    in_view = np.zeros(s.t.shape, dtype=bool)
    chk = energy_check(bumped, in_view)
    assert chk["bounded"] is False and float(chk["k"]) > 2.0  # type: ignore[arg-type]
    assert float(chk["decreasing_fraction"]) < 1.0  # type: ignore[arg-type]
    top = chk["increases"][0]  # type: ignore[index]
    assert 19.8 <= top["start"] <= 20.2 and 22.0 <= top["end"] <= 22.7
    assert top["rise"] == pytest.approx(2.0 * s.W[0], rel=0.05)
    assert top["obstacle_in_view"] is False
    assert "free water" in str(chk["verdict"])
    in_view[(s.t >= 21.0) & (s.t <= 23.0)] = True
    assert energy_check(bumped, in_view)["increases"][0]["obstacle_in_view"] is True  # type: ignore[index]
    plot_energy(bumped, in_view, tmp_path / "energy.png")
    assert (tmp_path / "energy.png").stat().st_size > 10_000
