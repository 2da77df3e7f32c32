"""The energy function of section 4 (eqs. 34-35) along a recorded trajectory, and a check of eq. 36.

The paper
---------
Section 4 splits the fleet into two subsystems of ``m1`` and ``m2`` vehicles, the two groups that
pass the obstacle field on different sides, and defines for each::

    W_k = V_k + X_k + 2 eta_k,   V_k = sum_i v_i^T v_i,   X_k = omega sum_i x_i^T x_i,
    eta_k = sum_i (U_req^i + U_att^i)

claiming ``dW_k/dt < 0`` (eq. 36). Its proof (eqs. 37-41) substitutes ``v_dot = -grad U - omega x +
u_in`` (eq. 30 with the position term as printed): the ``2 v^T grad U`` of ``dV/dt`` cancels the
``2 d eta/dt``, the ``-2 omega v^T x`` cancels the ``dX/dt``, and what is left are the Laplacian
quadratic forms of the consensus. The loose notation is read as follows.

Shoal's reading
---------------
Shoal's law (:mod:`vehicle.guidance.autopilot`) without its caps, with constant offsets ``h_i`` and the
double integrator of eq. 32 is::

    v_dot_i = -G grad U_i - omega v_i + u_in,i,        G = omega V_c lambda^2 / kappa,
    u_in,i  = -k_p (L e)_i - k_v (L v)_i,              e_i = x_i - h_i,

with ``U_i = U_att + U_req`` of :mod:`vehicle.guidance.potential_field`, ``V_c`` the cruise speed and
``L`` the
row-normalised Laplacian of :func:`vehicle.guidance.consensus.consensus_input` (``L = I - D^-1 A``). Then::

    W = sum_i |v_i|^2  +  k_p e^T (L_s (x) I_3) e  +  2 G sum_i U_i,      L_s = (L + L^T) / 2

has, for a symmetric ``L`` (the complete and ring graphs, whose degrees are equal),
``dW/dt = -2 omega sum_i |v_i|^2 - 2 k_v v^T (L (x) I_3) v <= 0``: the cancellations of the paper's
proof, term for term. Hence:

* ``V = sum_i |v_i|^2`` with *absolute* NED velocities, as printed: Shoal's ``omega`` damps the
  absolute velocity, so it is the absolute kinetic term whose derivative the field's work cancels.
  (The disagreement ``sum |v_i - v_bar|^2`` would leave the attraction's work uncancelled.)
* ``X = k_p e^T L_s e``: the paper's ``omega`` in ``X`` is the gain of the restoring position term of
  its eq. 30 (``-omega x_i``, which, on absolute positions, would pull every vehicle to the origin).
  In Shoal that term is the consensus ``-k_p L e`` on the consensus coordinates, which enters the
  double integrator with gain 1 (the autopilot feeds ``u_in / omega`` into ``v_des`` and multiplies
  by ``omega``). ``L_s 1 = 0``, so ``X`` sees only ``e_i - e_bar`` (a rigid shift of the formation
  costs nothing); for the complete graph of ``N`` vehicles ``X = k_p N / (N - 1) sum_i |e_i - e_bar|^2``.
  For the line graph ``L`` is not symmetric and ``L_s`` is the closest quadratic form, no more.
* ``eta = sum_i (U_att(x_i; target_i) + U_req(x_i; p_i))`` with the scenario's gains, where
  ``target_i`` is vehicle ``i``'s slot at its current waypoint and ``p_i`` the nearest surface point
  of every obstacle to ``x_i`` in the horizontal plane at its depth (the evaluation knows the world;
  the vehicles' own reference points are the nearest sonar return per bearing sector, several per
  obstacle, so their repulsion is larger than the ``U_req`` here). The weight on ``eta`` in ``W`` is
  ``2 G``, not the paper's 2: the paper's law applies ``-grad U`` itself, Shoal applies ``-G grad U``
  (the free-field attraction ``kappa / lambda^2`` then yields the cruise speed). With the defaults
  ``G = 3.75``.
* The subsystems: each vehicle is put on the side of the route on which it is, on average over the
  ticks an obstacle is in any vehicle's view, relative to the formation centre (the sign of its
  cross-track offset ``(x_i - x_bar) . n``, ``n`` the starboard normal of the centre's course to its
  waypoint): port (``<= 0``) terms make ``W1``, starboard ``W2``, and ``W = W1 + W2``. Per vehicle, the
  share of ``X`` is ``k_p e~_i . (L_s e~)_i`` with ``e~ = e - e_bar``. One vehicle alone is all ``W1``.

What is not in the derivation, and so may make ``W`` increase: the speed, braking and acceleration
caps; the real 5-DOF plant behind the feedback linearisation (a REMUS turns, it cannot accelerate
sideways); the corrected offsets ``h_i = delta_i + c_F F_obstacle`` moving while an obstacle is in
view (``e_dot = v - h_dot``); the auxiliary field of the improved APF, which is not the gradient of
any potential; and a waypoint switch, at which ``U_att`` jumps. :func:`energy_check` reports where.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from common.auv_model import BoolArray, FloatArray, IntArray, body_to_ned
from common.scenario import Scenario
from sim.world import Obstacles
from vehicle.guidance.autopilot import field_gain, route_slots
from vehicle.guidance.consensus import adjacency
from vehicle.guidance.potential_field import attractive_potential, repulsive_potential


class TrajectoryRecord(Protocol):
    """What :func:`energy_series` reads of a run (:class:`lab.runner.RunRecord` has it all)."""

    t: FloatArray  # (T,) s
    eta: FloatArray  # (T, N, 5) [n, e, d, theta, psi], m and rad (truth)
    nu: FloatArray  # (T, N, 5) [u, v, w, q, r], body m/s and rad/s (truth)
    offset: FloatArray  # (T, N, 3) corrected desired offsets h_i, NED m
    obstacle_in_view: NDArray[Any]  # (T, N) bool


@dataclass(frozen=True)
class EnergySeries:
    """Section 4's energy along a run; every term (T,) in (m/s)^2, ``W = V + X + 2 G eta``."""

    t: FloatArray  # (T,) s
    V: FloatArray  # sum_i |v_i|^2
    X: FloatArray  # k_p e^T L_s e
    eta: FloatArray  # sum_i U_att + U_req, unweighted
    W: FloatArray  # V + X + 2 G eta
    W1: FloatArray  # port subsystem's share of W
    W2: FloatArray  # starboard subsystem's share of W
    groups: IntArray  # (N,) 0 = port (W1), 1 = starboard (W2)
    field_gain: float  # G = omega V_c lambda^2 / kappa, the weight of 2 eta in W


def consensus_laplacian(scenario: Scenario) -> FloatArray:
    """Symmetric part ``L_s`` (N, N) of the row-normalised Laplacian the consensus term uses."""
    f = scenario.formation
    a = adjacency(scenario.n_vehicles, f.graph, shape=f.shape, degree=f.degree)
    deg = a.sum(axis=1, keepdims=True)
    w = np.divide(a, deg, out=np.zeros_like(a), where=deg > 0)
    lap = np.diag((deg[:, 0] > 0).astype(float)) - w  # an isolated vehicle has no consensus term
    return 0.5 * (lap + lap.T)


def waypoint_index(scenario: Scenario, position: FloatArray) -> IntArray:
    """The waypoint (T,) the fleet heads for at each tick, replaying the autopilot's switching rule.

    The route is shared: the fleet moves on from waypoint ``k`` at the first tick any vehicle is
    within the acceptance radius of its slot there (:meth:`FormationAutopilot.step`). ``position``
    (T, N, 3) NED m. Loops over waypoints, not ticks.
    """
    slots, wps = route_slots(scenario)
    idx = np.zeros(position.shape[0], dtype=int)
    start = 0
    for k in range(wps.shape[0] - 1):
        dist = np.linalg.norm(position[start:] - (wps[k] + slots[k]), axis=-1)
        hit = np.nonzero((dist < scenario.mission.acceptance_radius).any(axis=1))[0]
        if not hit.size:
            break
        start += int(hit[0])
        idx[start:] = k + 1
    return idx


def surface_points(obstacles: Obstacles, position: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Nearest point of each obstacle's horizontal section to each position (M, 3) NED m.

    Returns the points (M, K, 3), spheres first, and a mask (M, K): a sphere whose section at the
    vehicle's depth is empty has no point. A vehicle on an obstacle's axis gets the point north of it.
    """
    centres = np.concatenate([obstacles.spheres[:, :2], obstacles.cylinders[:, :2]])  # (K, 2)
    dz = position[:, None, 2] - obstacles.spheres[None, :, 2]  # (M, S)
    r_sph = np.sqrt(np.maximum(obstacles.spheres[None, :, 3] ** 2 - dz**2, 0.0))
    r_cyl = np.broadcast_to(obstacles.cylinders[None, :, 2],
                            (position.shape[0], obstacles.cylinders.shape[0]))
    radius = np.concatenate([r_sph, r_cyl], axis=1)  # (M, K)
    mask = np.concatenate([np.abs(dz) < obstacles.spheres[None, :, 3], np.ones(r_cyl.shape, bool)], axis=1)
    rel = position[:, None, :2] - centres[None]
    dist = np.hypot(rel[..., 0], rel[..., 1])
    unit = np.where(dist[..., None] > 1e-9, rel / np.maximum(dist, 1e-9)[..., None], [1.0, 0.0])
    points = np.empty((*radius.shape, 3))
    points[..., :2] = centres[None] + radius[..., None] * unit
    points[..., 2] = position[:, None, 2]
    return points, mask


def subsystem_groups(scenario: Scenario, position: FloatArray, in_view: NDArray[Any]) -> IntArray:
    """Side of the route (N,) each vehicle passes the obstacle field on: 0 port, 1 starboard.

    ``position`` (T, N, 3) NED m; ``in_view`` (T,) or (T, N) bool. The mean over the in-view ticks
    (all ticks if there are none) of the cross-track offset from the formation centre decides.
    """
    centre = position.mean(axis=1)  # (T, 3)
    _, wps = route_slots(scenario)
    to_wp = wps[waypoint_index(scenario, position)] - centre
    course = np.arctan2(to_wp[:, 1], to_wp[:, 0])
    normal = np.stack([-np.sin(course), np.cos(course)], axis=-1)  # starboard, (T, 2)
    cross = np.einsum("tnk,tk->tn", position[..., :2] - centre[:, None, :2], normal)
    view = _any_vehicle(in_view)
    ticks = view if view.any() else np.ones(view.shape, dtype=bool)
    return (cross[ticks].mean(axis=0) > 0).astype(int)


def energy_series(scenario: Scenario, obstacles: Obstacles, record: TrajectoryRecord) -> EnergySeries:
    """Evaluate ``V``, ``X``, ``eta``, ``W`` and the subsystem split at every tick of ``record``.

    Parameters
    ----------
    scenario : the run's scenario (gains, formation graph, route)
    obstacles : the run's true obstacles (``engine.obstacles``)
    record : truth ``t`` (T,), ``eta``, ``nu`` (T, N, 5), the offsets ``h_i`` (T, N, 3) and
        ``obstacle_in_view`` (T, N)

    Returns
    -------
    the series, vectorised over ticks and vehicles (see the module docstring for each term)
    """
    c = scenario.controller
    pos = record.eta[..., :3]
    n_t, n = pos.shape[:2]
    flat = pos.reshape(-1, 3)
    e5 = record.eta.reshape(-1, 5)
    vel = body_to_ned(e5[:, 3], e5[:, 4], record.nu.reshape(-1, 5)[:, :3]).reshape(n_t, n, 3)
    v_i = np.sum(vel * vel, axis=-1)  # (T, N)

    e = pos - record.offset
    e = e - e.mean(axis=1, keepdims=True)
    x_i = c.k_p * np.sum(e * np.einsum("ij,tjk->tik", consensus_laplacian(scenario), e), axis=-1)

    slots, wps = route_slots(scenario)
    wp = waypoint_index(scenario, pos)
    target = (wps[wp][:, None, :] + slots[wp]).reshape(-1, 3)
    u_i = attractive_potential(flat, target, c.kappa, c.lam)
    if obstacles.count:
        points, mask = surface_points(obstacles, flat)
        u_i = u_i + repulsive_potential(flat, points, mask, c.gamma**2 * c.repulsion_scale,
                                        c.repulsion_k, c.influence_radius)
    eta_i = u_i.reshape(n_t, n)

    g = field_gain(scenario.controller)
    w_i = v_i + x_i + 2.0 * g * eta_i
    groups = subsystem_groups(scenario, pos, record.obstacle_in_view)
    port = groups == 0
    return EnergySeries(record.t, v_i.sum(axis=1), x_i.sum(axis=1), eta_i.sum(axis=1), w_i.sum(axis=1),
                        w_i[:, port].sum(axis=1), w_i[:, ~port].sum(axis=1), groups, g)


def _any_vehicle(in_view: NDArray[Any]) -> BoolArray:
    """(T,) whether any vehicle has an obstacle in view, from (T,) or (T, N)."""
    view: BoolArray = np.asarray(in_view, dtype=bool)
    if view.ndim == 2:
        view = np.asarray(view.any(axis=1), dtype=bool)
    return view


def _runs(flag: BoolArray) -> tuple[IntArray, IntArray]:
    """Start and end indices (inclusive) of the runs of ``True`` in a (T,) bool array."""
    edges = np.diff(np.concatenate([[0], flag.astype(np.int8), [0]]))
    return np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1


def energy_check(series: EnergySeries, in_view: NDArray[Any], *, bound_factor: float = 1.0,
                 rate_tol: float = 1e-4) -> dict[str, object]:
    """Test eq. 36 on a series: is ``W`` bounded by its start, and does it decrease in free water?

    Parameters
    ----------
    series : from :func:`energy_series`
    in_view : (T,) or (T, N) bool, an obstacle within the influence radius of (any) vehicle
    bound_factor : ``W`` counts as bounded if ``max W <= bound_factor W(0)`` (Theorem 4.1: 1)
    rate_tol : ``dW/dt`` up to ``rate_tol max|W|`` per second counts as not increasing (1/s): the
        derivative is a finite difference of 10 Hz samples of a noisy plant

    Returns
    -------
    ``bounded``, ``k`` (``max W / W(0)``), ``w0``, ``w_max``, ``tolerance`` ((m/s)^2/s),
    ``decreasing_fraction`` (of the obstacle-free ticks with ``dW/dt <= tolerance``),
    ``increases``: list of ``{"start", "end"}`` (s), ``"rise"`` (W gained, (m/s)^2) and
    ``"obstacle_in_view"``, largest rise first; and ``verdict``, one paragraph.
    """
    t, w = series.t, series.W
    view = _any_vehicle(in_view)
    w_max = float(np.max(w))
    k = w_max / float(w[0]) if w[0] > 0 else float("inf")
    bounded = bool(np.isfinite(w_max) and k <= bound_factor * (1.0 + 1e-9))
    tol = rate_tol * float(np.max(np.abs(w)))
    rate = np.gradient(w, t) if t.size > 1 else np.zeros(t.shape)
    rising = rate > tol
    free = ~view
    frac = float(np.mean(~rising[free])) if free.any() else float("nan")
    starts, ends = _runs(rising)
    last = t.size - 1
    # A run of positive central differences over ticks s..e spans the samples s-1..e+1.
    increases: list[dict[str, float | bool]] = [
        {"start": float(t[s]), "end": float(t[e]), "rise": float(w[min(e + 1, last)] - w[max(s - 1, 0)]),
         "obstacle_in_view": bool(view[s:e + 1].any())} for s, e in zip(starts, ends, strict=True)]
    increases.sort(key=lambda d: -d["rise"])
    free_inc = [d for d in increases if not d["obstacle_in_view"]]
    view_inc = [d for d in increases if d["obstacle_in_view"]]

    def total(items: list[dict[str, float | bool]]) -> float:
        return float(sum(d["rise"] for d in items))

    words = [f"W starts at {w[0]:.4g} (m/s)^2 and peaks at {k:.3g} W(0), so it is "
             + ("bounded by its initial value as Theorem 4.1 requires" if bounded
                else f"{'finite' if np.isfinite(w_max) else 'not finite'} but not bounded by "
                     f"{bound_factor:g} W(0)") + "."]
    words.append(f"On {100 * frac:.1f}% of the obstacle-free ticks dW/dt <= {tol:.2g} (m/s)^2/s."
                 if free.any() else "Every tick has an obstacle in view, so there is no free-water test.")
    if increases:
        biggest = increases[0]
        words.append(
            f"W rises in {len(increases)} interval(s): {len(view_inc)} with an obstacle in view "
            f"(total rise {total(view_inc):.3g}), where the moving offsets, the repulsion's mismatch with "
            f"the sonar points and (iapf) the non-conservative auxiliary field are outside the "
            f"derivation, and {len(free_inc)} in free water (total rise {total(free_inc):.3g}), which "
            f"the derivation does not explain (candidates: the caps, the plant's turning dynamics); "
            f"the largest, {biggest['rise']:.3g} from "
            f"{biggest['start']:.1f} s to {biggest['end']:.1f} s, "
            + ("had an obstacle in view." if biggest["obstacle_in_view"] else "was in free water."))
    else:
        words.append("W never rises: dW/dt <= 0 (eq. 36) holds along the whole run.")
    return {"bounded": bounded, "k": k, "w0": float(w[0]), "w_max": w_max, "tolerance": tol,
            "decreasing_fraction": frac, "increases": increases, "verdict": " ".join(words)}


def plot_energy(series: EnergySeries, in_view: NDArray[Any], path: Path) -> None:
    """PNG of ``W``, ``V``, ``X`` and ``2 G eta`` (log y), and ``W1``, ``W2``; obstacle-in-view shaded.

    ``in_view`` (T,) or (T, N) bool; ``path`` the PNG file (its directory is created).
    """
    t = series.t
    view = _any_vehicle(in_view)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    # Log axes drop non-positive samples (V is 0 at rest): mask them rather than warn.
    curves = [("W", series.W), ("V", series.V), ("X", series.X),
              ("2 G eta", 2 * series.field_gain * series.eta)]
    for label, y in curves:
        ax.plot(t, np.where(y > 0, y, np.nan), label=label, lw=2.0 if label == "W" else 1.2)
    ax.set_yscale("log")
    ax.set_ylabel("energy, (m/s)^2")
    ax.set_title(f"Energy function of section 4 (G = {series.field_gain:.3g})")
    ax2.plot(t, series.W1, label=f"W1 (port, {int(np.sum(series.groups == 0))} AUVs)")
    ax2.plot(t, series.W2, label=f"W2 (starboard, {int(np.sum(series.groups == 1))} AUVs)")
    ax2.set_ylabel("subsystem energy, (m/s)^2")
    ax2.set_xlabel("t, s")
    starts, ends = _runs(view)
    for a in (ax, ax2):
        for s, e in zip(starts, ends, strict=True):
            a.axvspan(t[s], t[e], color="0.85", zorder=0)
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    if starts.size:
        ax2.text(0.01, 0.03, "shaded: obstacle in view", transform=ax2.transAxes, fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
