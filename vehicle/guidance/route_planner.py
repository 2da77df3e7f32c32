"""A route for the formation centre around what the sonar has seen: A* on the map, then line of sight.

Choice of planner. The map (:class:`~vehicle.navigation.sonar_map.SonarMap`) is a set of occupied
cells; the planner cuts a bounded window of it around the start and the goal (at most
``MAX_WINDOW`` cells a side, ``WINDOW_PAD`` cells of margin), inflates it by the clearance the
formation needs (a disc: the formation's half-width plus the stand-off of the field, or one
vehicle's stand-off for a column), and runs A* with 8-connectivity and the octile heuristic on it,
unknown water free. The grid path is then pulled tight: a vertex is dropped while the straight line
from the last kept one to the next is free on the inflated grid (the result is what Theta* gives on
such maps, for a tenth of its line-of-sight tests). Re-planning is rare (on events: no progress, the
way ahead blocked, a new map revision on a blocked route), so D* Lite's incremental repairs would buy
little for their memory.

Bounds. A* stops after ``max_expansions`` cells (default :data:`MAX_EXPANSIONS`) and reports no
route; on a window of ``MAX_WINDOW``\\ :sup:`2` cells the inflation (an exact Euclidean distance
transform) and the smoothing are linear in the window, so the worst case is a few milliseconds (``bench/``
measures ``planner_replan_ms_max``). Every loop is compiled (:mod:`common.kernel`); :func:`warm_up`
compiles each signature before flight.

Frames and units: cells are (north, east) indices of ``CELL_M`` m squares, NED; routes are NED m.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.auv_model import BoolArray, FloatArray
from common.kernel import kernel
from vehicle.navigation.sonar_map import CELL_M, SonarMap

MAX_WINDOW = 240  #: cells a side of the planning window at most (480 m)
WINDOW_PAD = 40  #: cells of margin round the start and the goal (80 m)
MAX_EXPANSIONS = 40_000  #: A* expansions at most
_SQRT2 = math.sqrt(2.0)

IntGrid = NDArray[np.int64]


_FAR = 1e12  # squared cells: "no occupied cell in this row or column"


@kernel
def _distance_1d(f: FloatArray, out: FloatArray, v: NDArray[np.int64], z: FloatArray) -> None:
    """``out[q] = min_p (q - p)^2 + f[p]`` over one line (Felzenszwalb & Huttenlocher's lower envelope
    of parabolas); ``v`` and ``z`` are scratch of sizes n and n + 1."""
    n = f.shape[0]
    k = 0
    v[0] = 0
    z[0] = -np.inf
    z[1] = np.inf
    for q in range(1, n):
        s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        while s <= z[k]:
            k -= 1
            s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = np.inf
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        out[q] = (q - v[k]) * (q - v[k]) + f[v[k]]


@kernel
def inflate(grid: BoolArray, radius_cells: float) -> BoolArray:
    """``grid`` (H, W) with every cell within ``radius_cells`` (centre to centre) of an occupied one set.

    Through the exact squared Euclidean distance transform (two passes of :func:`_distance_1d`), so
    the cost is linear in the window whatever the radius (a 16-vehicle line's clearance is 40 cells).
    """
    h, w = grid.shape
    m = max(h, w)
    d2 = np.empty((h, w))
    f, out = np.empty(m), np.empty(m)
    v, z = np.empty(m, dtype=np.int64), np.empty(m + 1)
    for j in range(w):
        for i in range(h):
            f[i] = 0.0 if grid[i, j] else _FAR
        _distance_1d(f[:h], out[:h], v, z)
        for i in range(h):
            d2[i, j] = out[i]
    r2 = radius_cells * radius_cells
    blocked = np.empty((h, w), dtype=np.bool_)
    for i in range(h):
        for j in range(w):
            f[j] = d2[i, j]
        _distance_1d(f[:w], out[:w], v, z)
        for j in range(w):
            blocked[i, j] = out[j] <= r2
    return blocked


@kernel
def line_free(blocked: BoolArray, r0: float, c0: float, r1: float, c1: float) -> bool:
    """Whether the segment from (r0, c0) to (r1, c1) (cell units, cell (i, j) spans [i, i+1) x
    [j, j+1)) crosses no blocked cell, sampled every quarter cell; outside the grid is free."""
    h, w = blocked.shape
    n = math.ceil(4.0 * max(abs(r1 - r0), abs(c1 - c0))) + 1
    for k in range(n + 1):
        s = k / n
        i = math.floor(r0 + s * (r1 - r0))
        j = math.floor(c0 + s * (c1 - c0))
        if 0 <= i < h and 0 <= j < w and blocked[i, j]:
            return False
    return True


@kernel
def nearest_free(blocked: BoolArray, r: int, c: int, max_radius: int) -> tuple[int, int]:
    """The free cell nearest (Euclidean, ties to the first in row-major order) to (r, c) within
    ``max_radius`` cells (Chebyshev), or (-1, -1)."""
    h, w = blocked.shape
    if 0 <= r < h and 0 <= c < w and not blocked[r, c]:
        return r, c
    best_r, best_c, best_d = -1, -1, math.inf
    for rad in range(1, max_radius + 1):
        for i in range(r - rad, r + rad + 1):
            for j in range(c - rad, c + rad + 1):
                if max(abs(i - r), abs(j - c)) != rad or not (0 <= i < h and 0 <= j < w) or blocked[i, j]:
                    continue
                d = (i - r) ** 2 + (j - c) ** 2
                if d < best_d:
                    best_r, best_c, best_d = i, j, d
        if best_d <= rad * rad:  # no cell of a later ring can be nearer
            break
    return best_r, best_c


@kernel
def astar(blocked: BoolArray, sr: int, sc: int, gr: int, gc: int, max_expansions: int
          ) -> tuple[IntGrid, int]:
    """Shortest 8-connected path of free cells from (sr, sc) to (gr, gc) on ``blocked`` (H, W).

    A diagonal step may not cut a blocked cell's corner. Returns the path (P, 2) int64 cells, start
    first (P = 0: none within ``max_expansions`` expansions), and the expansions made.
    """
    h, w = blocked.shape
    empty = np.zeros((0, 2), dtype=np.int64)
    if blocked[sr, sc] or blocked[gr, gc]:
        return empty, 0
    size = h * w
    g = np.full(size, np.inf)
    parent = np.full(size, -1, dtype=np.int64)
    closed = np.zeros(size, dtype=np.bool_)
    cap = 8 * max_expansions + 8
    heap_f = np.empty(cap)
    heap_n = np.empty(cap, dtype=np.int64)
    count = 0
    start, goal = sr * w + sc, gr * w + gc
    g[start] = 0.0
    heap_f[0], heap_n[0] = 0.0, start
    count = 1
    expansions = 0
    dr = (-1, -1, -1, 0, 0, 1, 1, 1)
    dc = (-1, 0, 1, -1, 1, -1, 0, 1)
    found = False
    while count > 0:
        # pop the smallest f
        node = heap_n[0]
        count -= 1
        last_f, last_n = heap_f[count], heap_n[count]
        k = 0
        while True:
            child = 2 * k + 1
            if child >= count:
                break
            if child + 1 < count and heap_f[child + 1] < heap_f[child]:
                child += 1
            if heap_f[child] < last_f:
                heap_f[k], heap_n[k] = heap_f[child], heap_n[child]
                k = child
            else:
                break
        if count > 0:
            heap_f[k], heap_n[k] = last_f, last_n
        if closed[node]:
            continue
        closed[node] = True
        if node == goal:
            found = True
            break
        expansions += 1
        if expansions > max_expansions:
            break
        r, c = node // w, node % w
        for m in range(8):
            rr, cc = r + dr[m], c + dc[m]
            if rr < 0 or rr >= h or cc < 0 or cc >= w or blocked[rr, cc]:
                continue
            diagonal = dr[m] != 0 and dc[m] != 0
            if diagonal and (blocked[r, cc] or blocked[rr, c]):
                continue
            nb = rr * w + cc
            if closed[nb]:
                continue
            ng = g[node] + (_SQRT2 if diagonal else 1.0)
            if ng < g[nb]:
                g[nb] = ng
                parent[nb] = node
                ddr, ddc = abs(rr - gr), abs(cc - gc)
                f = ng + (ddr + ddc) + (_SQRT2 - 2.0) * min(ddr, ddc)
                if count >= cap:
                    return empty, expansions
                k = count
                count += 1
                while k > 0:
                    up = (k - 1) // 2
                    if heap_f[up] <= f:
                        break
                    heap_f[k], heap_n[k] = heap_f[up], heap_n[up]
                    k = up
                heap_f[k], heap_n[k] = f, nb
    if not found:
        return empty, expansions
    length = 1
    node = goal
    while node != start:
        node = parent[node]
        length += 1
    path = np.empty((length, 2), dtype=np.int64)
    node = goal
    for k in range(length - 1, -1, -1):
        path[k, 0], path[k, 1] = node // w, node % w
        node = parent[node]
    return path, expansions


@kernel
def pull_tight(blocked: BoolArray, path: FloatArray) -> FloatArray:
    """The vertices of ``path`` (P, 2) cell units that a line-of-sight walk keeps: from each kept
    vertex, the farthest later one in straight sight (first and last always kept)."""
    p = path.shape[0]
    keep = np.zeros(p, dtype=np.bool_)
    keep[0] = True
    keep[p - 1] = True
    i = 0
    while i < p - 1:
        j = p - 1
        while j > i + 1 and not line_free(blocked, path[i, 0], path[i, 1], path[j, 0], path[j, 1]):
            j -= 1
        keep[j] = True
        i = j
    out = np.empty((int(keep.sum()), 2))
    k = 0
    for m in range(p):
        if keep[m]:
            out[k] = path[m]
            k += 1
    return out


@dataclass(frozen=True)
class PlanResult:
    """A planner's answer: ``route`` (K, 2) NED m of intermediate points ending at the goal (or the
    free point nearest it), or None; the expansions and the CPU time it took, ms."""

    route: FloatArray | None
    expansions: int
    cpu_ms: float


def _window(start: FloatArray, goal: FloatArray) -> tuple[tuple[int, int], tuple[int, int], FloatArray]:
    """The planning window (lowest cell, shape) round ``start`` and ``goal`` (2,) NED m, and the goal
    moved onto the start-goal line inside it when the two are too far apart for one window."""
    s = np.floor(start / CELL_M)
    g = np.floor(goal / CELL_M)
    reach = MAX_WINDOW - 2 * WINDOW_PAD - 2
    span = np.abs(g - s).max()
    if span > reach:
        goal = start + (goal - start) * (reach / span)
        g = np.floor(goal / CELL_M)
    lo = np.minimum(s, g) - WINDOW_PAD
    hi = np.maximum(s, g) + WINDOW_PAD + 1
    return (int(lo[0]), int(lo[1])), (int(hi[0] - lo[0]), int(hi[1] - lo[1])), goal


def plan_route(sonar_map: SonarMap, start: FloatArray, goal: FloatArray, clearance: float,
               max_expansions: int = MAX_EXPANSIONS) -> PlanResult:
    """A route from ``start`` to ``goal`` ((2,) or (3,) NED m; only north and east are used) keeping
    ``clearance`` m from every occupied cell of ``sonar_map``.

    A start inside the clearance (the formation already close to an obstacle) leaves by the nearest
    free cell; a goal inside it is approached at the nearest free cell (the route's last point).
    Returns the route (K, 2) NED m with K >= 1, start excluded, or None when there is none.
    """
    t0 = time.process_time()
    s2 = np.asarray(start, dtype=np.float64)[:2]
    lo, shape, g2 = _window(s2, np.asarray(goal, dtype=np.float64)[:2])
    blocked = inflate(sonar_map.window(lo, shape), clearance / CELL_M)
    s_cell = np.floor(s2 / CELL_M).astype(np.int64) - np.array(lo)
    g_cell = np.floor(g2 / CELL_M).astype(np.int64) - np.array(lo)
    escape = math.ceil(clearance / CELL_M) + 2
    sr, sc = nearest_free(blocked, int(s_cell[0]), int(s_cell[1]), escape)
    gr, gc = nearest_free(blocked, int(g_cell[0]), int(g_cell[1]), escape)
    if sr < 0 or gr < 0:
        return PlanResult(None, 0, 1e3 * (time.process_time() - t0))
    cells, expansions = astar(blocked, sr, sc, gr, gc, max_expansions)
    if cells.shape[0] == 0:
        return PlanResult(None, expansions, 1e3 * (time.process_time() - t0))
    # Cell centres, with the true start and goal at the ends where they lie free.
    pts = cells.astype(np.float64) + 0.5
    start_cells = s2 / CELL_M - np.array(lo)
    goal_cells = g2 / CELL_M - np.array(lo)
    if (sr, sc) == (int(s_cell[0]), int(s_cell[1])):
        pts[0] = start_cells
    if (gr, gc) == (int(g_cell[0]), int(g_cell[1])):
        pts[-1] = goal_cells
    tight = pull_tight(blocked, pts)
    route = (tight[1:] + np.array(lo, dtype=np.float64)) * CELL_M
    if route.shape[0] == 0:  # start and goal in one cell
        route = (tight[-1:] + np.array(lo, dtype=np.float64)) * CELL_M
    return PlanResult(route, expansions, 1e3 * (time.process_time() - t0))


def warm_up() -> None:
    """Compile (or load) every planner kernel with the signatures flight uses."""
    m = SonarMap()
    m.add_points(np.array([[10.0, 0.0, 0.0], [10.0, 2.0, 0.0], [10.0, -2.0, 0.0]]))
    plan_route(m, np.zeros(2), np.array([30.0, 0.0]), 4.0)
