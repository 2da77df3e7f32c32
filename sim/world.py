"""The world: obstacles, the probabilistic threat map of eq. (17), and collision detection.

Ground truth lives here and only here; vehicles learn about obstacles through their sonar.

Obstacles are held as two arrays so that every query is vectorised:

* ``spheres``   (S, 4): ``[north, east, down, radius]`` m
* ``cylinders`` (C, 3): ``[north, east, radius]`` m, vertical, from the surface to the seafloor
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from common.auv_model import BoolArray, FloatArray
from common.kernel import kernel
from common.scenario import ObstacleKind, RandomObstacles, World


class ContactKind(Enum):
    OBSTACLE = "obstacle"
    VEHICLE = "vehicle"
    SEAFLOOR = "seafloor"


@dataclass(frozen=True)
class Obstacles:
    spheres: FloatArray = field(default_factory=lambda: np.zeros((0, 4)))
    cylinders: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def count(self) -> int:
        return self.spheres.shape[0] + self.cylinders.shape[0]

    def centres_horizontal(self) -> FloatArray:
        """(S + C, 2) north, east of every obstacle centre, spheres first."""
        return np.concatenate([self.spheres[:, :2], self.cylinders[:, :2]])

    def radii(self) -> FloatArray:
        return np.concatenate([self.spheres[:, 3], self.cylinders[:, 2]])


def generate_obstacles(
    spec: RandomObstacles,
    seafloor_depth: float,
    keep_out: FloatArray,
    keep_out_radius: float,
    depth: float = 5.0,
    existing: Obstacles | None = None,
) -> Obstacles:
    """Draw ``spec.count`` non-overlapping obstacles uniformly in ``spec.region`` with ``spec.seed``.

    Obstacles keep ``spec.clearance`` m of free water between each other and from the ``existing``
    ones (the scenario's explicit obstacles), and ``keep_out_radius`` m from the ``keep_out`` points
    (N, 2 or 3; vehicle starts and the goal), so a map is never unsolvable by construction. Spheres
    are centred at ``depth`` m, in the vehicles' plane as the paper places its obstacle reference
    points. Rejection sampling with a bounded number of draws: a crowded region yields fewer
    obstacles rather than an endless loop.
    """
    rng = np.random.default_rng(spec.seed)
    keep_out = np.asarray(keep_out, dtype=float)
    (n0, e0), (n1, e1) = spec.region
    rmin, rmax = spec.radius
    fixed_c = existing.centres_horizontal() if existing is not None else np.zeros((0, 2))
    fixed_r = existing.radii() if existing is not None else np.zeros(0)
    centres = np.zeros((fixed_c.shape[0] + spec.count, 2))
    radii = np.zeros(fixed_c.shape[0] + spec.count)
    centres[: fixed_c.shape[0]], radii[: fixed_c.shape[0]] = fixed_c, fixed_r
    placed = first = fixed_c.shape[0]
    keep = keep_out.reshape(-1, keep_out.shape[-1])[:, :2]
    for _ in range(200 * max(spec.count, 1)):
        if placed == first + spec.count:
            break
        c = rng.uniform((n0, e0), (n1, e1))
        r = rng.uniform(rmin, rmax)
        if keep.size and np.min(np.hypot(*(keep - c).T)) < r + keep_out_radius:
            continue
        if placed and np.any(
            np.hypot(*(centres[:placed] - c).T) < radii[:placed] + r + spec.clearance
        ):
            continue
        centres[placed], radii[placed] = c, r
        placed += 1
    centres, radii = centres[first:placed], radii[first:placed]
    if spec.kind is ObstacleKind.CYLINDER:
        return Obstacles(cylinders=np.column_stack([centres, radii]))
    d = np.full(centres.shape[0], min(depth, seafloor_depth))
    return Obstacles(spheres=np.column_stack([centres, d, radii]))


def build_obstacles(world: World, keep_out: FloatArray, keep_out_radius: float = 15.0) -> Obstacles:
    """The scenario's explicit obstacles plus its seeded random field."""
    spheres = [[*o.center, o.radius] for o in world.obstacles if o.kind is ObstacleKind.SPHERE]
    cyl = [[o.center[0], o.center[1], o.radius] for o in world.obstacles
           if o.kind is ObstacleKind.CYLINDER]
    fixed = Obstacles(np.array(spheres, dtype=float).reshape(-1, 4),
                      np.array(cyl, dtype=float).reshape(-1, 3))
    if world.random_obstacles is None:
        return fixed
    extra = generate_obstacles(world.random_obstacles, world.seafloor_depth, keep_out,
                               keep_out_radius, existing=fixed)
    return Obstacles(np.concatenate([fixed.spheres, extra.spheres]),
                     np.concatenate([fixed.cylinders, extra.cylinders]))


def obstacle_clearance(obstacles: Obstacles, positions: FloatArray) -> FloatArray:
    """Distance (N, K) m from each vehicle centre (N, 3) NED to the surface of each obstacle.

    Negative inside. Columns: spheres first, then cylinders.
    """
    sph, cyl = obstacles.spheres, obstacles.cylinders
    ds = np.linalg.norm(positions[:, None, :] - sph[None, :, :3], axis=-1) - sph[None, :, 3]
    dc = np.hypot(positions[:, None, 0] - cyl[None, :, 0],
                  positions[:, None, 1] - cyl[None, :, 1]) - cyl[None, :, 2]
    return np.concatenate([ds, dc], axis=1)


def separations(positions: FloatArray) -> FloatArray:
    """Pairwise centre distances (N, N) m with ``inf`` on the diagonal."""
    d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    return d


def threat_map(points: FloatArray, centres: FloatArray, k: float) -> FloatArray:
    """Probabilistic threat of eq. (17) at ``points`` (..., D) from ``centres`` (m, D), ``K_i = k I``.

    ``threat(r) = sum_i 1/(2 pi) exp(-1/2 (r - r_i)^T K_i (r - r_i))``; D = 2 evaluates it in the
    horizontal plane (cylinders, plots), D = 3 in space.
    """
    diff = points[..., None, :] - centres
    return np.sum(np.exp(-0.5 * k * np.sum(diff * diff, axis=-1)), axis=-1) / (2.0 * np.pi)


@dataclass(frozen=True)
class Contact:
    t: float
    kind: ContactKind
    vehicle: int  # 0-based index
    other: int  # obstacle index (spheres first), other vehicle index, or -1 for the seafloor
    distance: float  # m, centre to surface (obstacle) or centre to centre (vehicle)


class CollisionMonitor:
    """Edge-triggered contact detection: one event when a contact starts, none while it lasts."""

    def __init__(self, obstacles: Obstacles, n_vehicles: int, hull_radius: float) -> None:
        self.obstacles = obstacles
        self.hull_radius = hull_radius
        self._obstacle = np.zeros((n_vehicles, obstacles.count), dtype=bool)
        self._vehicle = np.zeros((n_vehicles, n_vehicles), dtype=bool)
        self._floor = np.zeros(n_vehicles, dtype=bool)

    def update(self, t: float, positions: FloatArray, floor_contact: BoolArray) -> list[Contact]:
        """Check contacts at time ``t`` for positions (N, 3); return the contacts that just began."""
        rows = _contact_edges(np.ascontiguousarray(positions, dtype=np.float64), self.obstacles.spheres,
                              self.obstacles.cylinders, self.hull_radius, self._obstacle, self._vehicle)
        events = [Contact(t, ContactKind.OBSTACLE if kind == 0 else ContactKind.VEHICLE, int(i), int(k), dist)
                  for kind, i, k, dist in rows.tolist()]
        floor = np.array(floor_contact, dtype=bool)  # a copy: the caller may reuse its mask
        events.extend(Contact(t, ContactKind.SEAFLOOR, int(i), -1, 0.0)
                      for i in np.nonzero(floor & ~self._floor)[0])
        self._floor = floor
        return events


@kernel
def _contact_edges(positions: FloatArray, spheres: FloatArray, cylinders: FloatArray, hull_radius: float,
                   obstacle: BoolArray, vehicle: BoolArray) -> FloatArray:
    """Contacts that began (E, 4) ``[kind (0 obstacle, 1 vehicle), i, k or j, distance m]``; updates the
    touching masks ``obstacle`` (N, K) and ``vehicle`` (N, N) in place. Distances as in
    :func:`obstacle_clearance` and :func:`separations`."""
    n, n_sph = positions.shape[0], spheres.shape[0]
    out = np.empty((n * (spheres.shape[0] + cylinders.shape[0]) + n * n, 4))
    e = 0
    for i in range(n):
        x, y, z = positions[i, 0], positions[i, 1], positions[i, 2]
        for k in range(n_sph + cylinders.shape[0]):
            if k < n_sph:
                o = spheres[k]
                clear = math.sqrt((x - o[0]) ** 2 + (y - o[1]) ** 2 + (z - o[2]) ** 2) - o[3]
            else:
                o = cylinders[k - n_sph]
                clear = math.hypot(x - o[0], y - o[1]) - o[2]
            touching = clear < hull_radius
            if touching and not obstacle[i, k]:
                out[e, 0], out[e, 1], out[e, 2], out[e, 3] = 0.0, i, k, clear
                e += 1
            obstacle[i, k] = touching
    for i in range(n):  # vehicle pairs after all obstacle contacts, i < j
        for j in range(i + 1, n):
            d = positions[i] - positions[j]
            sep = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
            close = sep < 2.0 * hull_radius
            if close and not vehicle[i, j]:
                out[e, 0], out[e, 1], out[e, 2], out[e, 3] = 1.0, i, j, sep
                e += 1
            vehicle[i, j] = close
    return out[:e]
