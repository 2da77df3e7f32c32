"""Consensus protocol (eqs. 30, 33): graphs, Laplacian, formation slots, exponential convergence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.scenario import CommGraph, Controller, FormationShape
from vehicle.consensus import adjacency, consensus_input, formation_error, formation_offsets, laplacian


@pytest.mark.parametrize("graph", list(CommGraph))
@pytest.mark.parametrize("n", [2, 3, 4, 7])
def test_adjacency_and_laplacian(graph: CommGraph, n: int) -> None:
    a = adjacency(n, graph)
    assert a.shape == (n, n)
    np.testing.assert_array_equal(a, a.T)
    assert np.all(np.diag(a) == 0.0)
    lap = laplacian(a)
    np.testing.assert_allclose(lap.sum(axis=1), 0.0, atol=1e-15)
    np.testing.assert_array_equal(lap, lap.T)
    eig = np.linalg.eigvalsh(lap)
    assert eig[0] == pytest.approx(0.0, abs=1e-12)
    assert eig[1] > 1e-9  # connected: a single zero eigenvalue
    degree = {CommGraph.COMPLETE: n - 1, CommGraph.LINE: None, CommGraph.RING: 2 if n > 2 else 1}[graph]
    if degree is not None:
        np.testing.assert_array_equal(a.sum(axis=1), degree)
    else:
        assert a.sum() == 2 * (n - 1)


@pytest.mark.parametrize("shape", list(FormationShape))
@pytest.mark.parametrize("n", [1, 2, 4, 5])
@pytest.mark.parametrize("course", [0.0, 0.7, -2.0])
def test_formation_offsets_are_centred_and_spaced(shape: FormationShape, n: int, course: float) -> None:
    spacing = 10.0
    d = formation_offsets(n, shape, spacing, course)
    assert d.shape == (n, 3)
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=1e-12)
    assert np.all(d[:, 2] == 0.0)
    if n < 2:
        return
    along = np.array([math.cos(course), math.sin(course), 0.0])
    across = np.array([-math.sin(course), math.cos(course), 0.0])
    step = np.diff(d, axis=0)
    if shape is FormationShape.LINE:
        np.testing.assert_allclose(step, np.broadcast_to(spacing * across, step.shape), atol=1e-12)
    elif shape is FormationShape.COLUMN:
        np.testing.assert_allclose(step, np.broadcast_to(-spacing * along, step.shape), atol=1e-12)
    else:  # wedge: every slot `spacing` across from its neighbour, a V opening astern
        np.testing.assert_allclose(step @ across, spacing, atol=1e-12)
        k = np.abs(np.arange(n) - 0.5 * (n - 1))
        np.testing.assert_allclose(d @ along, -spacing * (k - k.mean()), atol=1e-12)
        np.testing.assert_allclose(d @ along, (d @ along)[::-1], atol=1e-12)  # symmetric wings


def test_line_abreast_puts_vehicle_1_on_the_port_wing() -> None:
    d = formation_offsets(4, FormationShape.LINE, 10.0, 0.0)  # heading north: port is west
    assert d[0, 1] == pytest.approx(-15.0)
    assert d[-1, 1] == pytest.approx(15.0)


def test_consensus_input_vanishes_in_formation() -> None:
    n = 5
    slots = formation_offsets(n, FormationShape.WEDGE, 10.0, 0.3)
    pos = slots + np.array([120.0, -40.0, 5.0])
    vel = np.tile([1.0, 0.5, 0.0], (n, 1))
    for graph in CommGraph:
        u = consensus_input(np.arange(n), pos, vel, slots, np.ones(n, dtype=bool), adjacency(n, graph),
                            0.05, 0.3)
        np.testing.assert_allclose(u, 0.0, atol=1e-12)


def test_unknown_neighbours_are_left_out() -> None:
    n = 3
    a = adjacency(n, CommGraph.COMPLETE)
    pos = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [1e6, 1e6, 0.0]])  # vehicle 2 is stale
    vel = np.zeros((n, 3))
    known = np.array([True, True, False])
    u = consensus_input(np.array([0]), pos, vel, np.zeros((n, 3)), known, a, 1.0, 0.0)
    np.testing.assert_allclose(u, [[10.0, 0.0, 0.0]])  # only the known neighbour, full weight
    alone = consensus_input(np.array([0]), pos, vel, np.zeros((n, 3)), np.array([True, False, False]),
                            a, 1.0, 1.0)
    np.testing.assert_array_equal(alone, 0.0)


def _simulate(graph: CommGraph, n: int, k_p: float, k_v: float, t_end: float, dt: float = 0.1,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Double integrators x'' = u_in (RK4); returns times and formation errors."""
    rng = np.random.default_rng(seed)
    slots = formation_offsets(n, FormationShape.LINE, 10.0, 0.0)
    a = adjacency(n, graph)
    rows = np.arange(n)
    known = np.ones(n, dtype=bool)
    x = np.column_stack([rng.uniform(0, 50, n), rng.uniform(0, 140, n), np.full(n, 5.0)])
    v = rng.normal(0.0, 0.5, (n, 3))

    def f(x: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return v, consensus_input(rows, x, v, slots, known, a, k_p, k_v)

    steps = round(t_end / dt)
    err = np.empty(steps + 1)
    err[0] = formation_error(x, slots)
    for i in range(steps):
        k1 = f(x, v)
        k2 = f(x + 0.5 * dt * k1[0], v + 0.5 * dt * k1[1])
        k3 = f(x + 0.5 * dt * k2[0], v + 0.5 * dt * k2[1])
        k4 = f(x + dt * k3[0], v + dt * k3[1])
        x = x + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v = v + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        err[i + 1] = formation_error(x, slots)
    return np.arange(steps + 1) * dt, err


@pytest.mark.parametrize("graph", list(CommGraph))
def test_consensus_alone_converges_exponentially(graph: CommGraph) -> None:
    c = Controller()
    t, err = _simulate(graph, 4, c.k_p, c.k_v, t_end=300.0)
    assert err[0] > 10.0
    assert err[-1] < 1e-3
    # fitted exponential rate of the error envelope (running max from the end removes the wiggles)
    envelope = np.maximum.accumulate(err[::-1])[::-1]
    keep = envelope > 1e-9
    rate = -np.polyfit(t[keep], np.log(envelope[keep]), 1)[0]
    assert rate > 0.03
    # and it keeps shrinking: every 50 s window ends at a fraction of where it started
    for start in range(0, 250, 50):
        i0, i1 = start * 10, (start + 50) * 10
        if envelope[i0] > 1e-9:  # above the round-off floor
            assert envelope[i1] < 0.5 * envelope[i0]


@pytest.mark.parametrize("graph", list(CommGraph))
def test_convergence_rate_matches_the_slowest_laplacian_mode(graph: CommGraph) -> None:
    """Row-normalised weights: modes s^2 + k_v l s + k_p l = 0 for the eigenvalues l of I - D^-1 A."""
    k_p, k_v = 0.05, 0.3
    n = 4
    a = adjacency(n, graph)
    lw = np.eye(n) - a / a.sum(axis=1, keepdims=True)
    lam = np.sort(np.linalg.eigvals(lw).real)[1]  # slowest non-zero mode
    roots = np.roots([1.0, k_v * lam, k_p * lam])
    expected = -roots.real.max()
    t, err = _simulate(graph, n, k_p, k_v, t_end=200.0, seed=3)
    envelope = np.maximum.accumulate(err[::-1])[::-1]
    sel = (t > 40.0) & (envelope > 1e-9)
    rate = -np.polyfit(t[sel], np.log(envelope[sel]), 1)[0]
    assert rate == pytest.approx(expected, rel=0.15)
