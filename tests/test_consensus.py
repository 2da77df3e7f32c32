"""Consensus protocol (eqs. 30, 33): graphs, Laplacian, formation slots, exponential convergence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.scenario import CommGraph, Controller, FormationShape
from vehicle.guidance.consensus import (
    adjacency,
    consensus_input,
    formation_error,
    formation_offsets,
    laplacian,
    nearest_adjacency,
)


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
    # a fleet this small flies the complete graph under auto, and is its own 4-nearest up to 5
    degree = {CommGraph.COMPLETE: n - 1, CommGraph.AUTO: n - 1, CommGraph.LINE: None,
              CommGraph.RING: 2 if n > 2 else 1, CommGraph.NEAREST: n - 1 if n <= 5 else 4}[graph]
    if graph is CommGraph.NEAREST and n > 5:
        assert a.sum(axis=1).min() == degree
    elif degree is not None:
        np.testing.assert_array_equal(a.sum(axis=1), degree)
    else:
        assert a.sum() == 2 * (n - 1)


@pytest.mark.parametrize("shape", list(FormationShape))
@pytest.mark.parametrize("degree", [2, 4, 7])
def test_nearest_graph_is_symmetric_bounded_and_connected_for_every_fleet_size(shape: FormationShape,
                                                                               degree: int) -> None:
    for n in range(1, 65):
        a = adjacency(n, CommGraph.NEAREST, shape=shape, degree=degree)
        assert a.shape == (n, n)
        np.testing.assert_array_equal(a, a.T)
        assert np.all(np.diag(a) == 0.0)
        if n == 1:
            continue
        links = a.sum(axis=1)
        assert links.min() >= min(degree, n - 1), n
        assert links.max() <= 2 * degree, n  # bounded: a tick costs at most 2 k N messages, not N^2
        assert np.linalg.eigvalsh(laplacian(a))[1] > 1e-9, n  # connected
        chain = np.arange(n - 1)
        np.testing.assert_array_equal(a[chain, chain + 1], 1.0)  # the shape's own chain 1-2-...-N


@pytest.mark.parametrize("shape", list(FormationShape))
def test_nearest_graph_links_the_nearest_slots_at_any_spacing_and_course(shape: FormationShape) -> None:
    n, k = 20, 4
    a = adjacency(n, CommGraph.NEAREST, shape=shape, degree=k)
    slots = formation_offsets(n, shape, 7.5, 1.1)
    np.testing.assert_array_equal(nearest_adjacency(slots, k), a)
    dist = np.linalg.norm(slots[:, None] - slots[None], axis=-1)
    for i in range(n):
        linked = dist[i, a[i] > 0]
        others = dist[i, (a[i] == 0) & (np.arange(n) != i)]
        # every vehicle's k nearest slots are linked; any further link is a symmetrisation
        assert np.sum(linked <= np.sort(dist[i])[k] + 1e-9) >= k
        assert others.min() >= np.sort(dist[i])[k] - 1e-9


def test_nearest_line_links_two_slots_each_side() -> None:
    a = adjacency(20, CommGraph.NEAREST, shape=FormationShape.LINE, degree=4)
    assert np.flatnonzero(a[10]).tolist() == [8, 9, 11, 12]
    assert np.flatnonzero(a[0]).tolist() == [1, 2, 3, 4]
    assert np.flatnonzero(a[3]).tolist() == [0, 1, 2, 4, 5]  # vehicle 1 counts 4 among its nearest
    big = adjacency(64, CommGraph.NEAREST, shape=FormationShape.LINE, degree=4)
    assert big.sum() <= 4.2 * 64  # about k links a vehicle: 1/15 of the complete graph's 64 x 63


def test_auto_graph_is_complete_up_to_2k_plus_1_vehicles_then_nearest() -> None:
    for k in (2, 4, 6):
        for n in range(1, 65):
            expected = CommGraph.COMPLETE if n <= 2 * k + 1 else CommGraph.NEAREST
            assert CommGraph.AUTO.resolve(n, k) is expected
            np.testing.assert_array_equal(adjacency(n, CommGraph.AUTO, shape=FormationShape.WEDGE, degree=k),
                                          adjacency(n, expected, shape=FormationShape.WEDGE, degree=k))
    for graph in CommGraph:  # a graph the scenario names is kept at any size
        if graph is not CommGraph.AUTO:
            assert graph.resolve(64, 4) is graph


@pytest.mark.parametrize("shape", list(FormationShape))
def test_formation_slots_of_large_fleets_keep_the_spacing(shape: FormationShape) -> None:
    spacing = 10.0
    for n in range(2, 65):
        d = formation_offsets(n, shape, spacing, 0.4)
        dist = np.linalg.norm(d[:, None] - d[None], axis=-1)
        np.fill_diagonal(dist, np.inf)
        assert dist.min() >= spacing - 1e-9  # no two slots closer than the spacing
        assert dist.min(axis=1).max() <= math.sqrt(2.0) * spacing + 1e-9  # nor any slot far out
        # the shape's extent grows linearly with n: (n - 1) spacings across a line or a wedge
        across = d @ np.array([-math.sin(0.4), math.cos(0.4), 0.0])
        if shape is not FormationShape.COLUMN:
            assert across.max() - across.min() == pytest.approx((n - 1) * spacing)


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


def test_nearest_graph_consensus_of_a_large_fleet_converges_at_its_slowest_mode() -> None:
    """Bounded degree trades speed for messages: a line of 16 on its 4-nearest graph still converges,
    at the rate of its slowest Laplacian mode -- some twenty times slower than on the complete graph."""
    k_p, k_v, n = 0.05, 0.3, 16
    a = adjacency(n, CommGraph.NEAREST)

    def slowest_rate(a: np.ndarray) -> float:
        lam = np.sort(np.linalg.eigvals(np.eye(n) - a / a.sum(axis=1, keepdims=True)).real)[1]
        return float(-np.roots([1.0, k_v * lam, k_p * lam]).real.max())

    expected = slowest_rate(a)
    assert 0.0 < 20.0 * expected < slowest_rate(adjacency(n, CommGraph.COMPLETE))
    t, err = _simulate(CommGraph.NEAREST, n, k_p, k_v, t_end=600.0, dt=0.2, seed=3)
    assert err[-1] < 0.05 * err[0]
    envelope = np.maximum.accumulate(err[::-1])[::-1]
    sel = t > 150.0
    rate = -np.polyfit(t[sel], np.log(envelope[sel]), 1)[0]
    assert rate == pytest.approx(expected, rel=0.1)
