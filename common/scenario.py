"""Scenario model: the TOML file that describes a world, a formation, a mission and a controller.

The simulator reads the world and sensor sections; a vehicle reads its start, the mission, the
formation, the controller, its own sensors' datasheet values (noise levels, sonar geometry) and the
world's geodetic origin (to read GPS fixes), never the obstacles. The format is documented in
``docs/scenario.md``.

Every problem in a file raises :class:`ScenarioError` naming the file, the field and the reason.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: The shipped scenarios: package data of ``common``, so they travel with an installed copy.
SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

#: A vehicle's NavState carries the index of the waypoint it heads for in 8 bits (0..255).
MAX_WAYPOINTS = 256
#: Random obstacles a scenario may ask for: placing them is rejection sampling, quadratic in the count.
MAX_RANDOM_OBSTACLES = 1000
#: m between two explicit starts at least: a REMUS-class hull is 1.6 m long, closer starts would be
#: a contact at t = 0.
MIN_START_SEPARATION_M = 2.0

#: A SensorBundle says which vehicles answered the last step in a 64-bit mask (``answered``).
MAX_VEHICLES = 64

#: Generated starts keep at least this many formation spacings between any two vehicles.
START_SEPARATION = 2.0


class ScenarioError(ValueError):
    """A scenario file is unreadable or invalid: ``file``, ``field`` and ``reason`` say where and why."""

    def __init__(self, file: str, field_name: str, reason: str) -> None:
        super().__init__(f"{file}: {field_name}: {reason}")
        self.file = file
        self.field = field_name
        self.reason = reason


class ObstacleKind(Enum):
    SPHERE = "sphere"
    CYLINDER = "cylinder"  # vertical, from the seafloor to the surface


class ControllerKind(Enum):
    APF = "apf"  # classic field: attraction plus repulsion
    IAPF = "iapf"  # improved field: plus the auxiliary field of eqs. 21-23
    # iapf led by route guidance on the vehicles' own sonar map (a route around what has been seen,
    # shape changes for gaps; vehicle/guidance/route_state.py); without a route guide, iapf exactly
    PLANNED = "planned"

    @property
    def improved_field(self) -> bool:
        """Whether the law adds the auxiliary field (eqs. 21-23) and the stall escape: iapf, planned."""
        return self is not ControllerKind.APF


class ClockMode(Enum):
    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


class FormationShape(Enum):
    LINE = "line"  # line abreast, across the direction of travel
    COLUMN = "column"  # in trail, along the direction of travel
    WEDGE = "wedge"


class CommGraph(Enum):
    AUTO = "auto"  # complete while it costs no more links than nearest would, nearest above
    COMPLETE = "complete"
    RING = "ring"
    LINE = "line"
    NEAREST = "nearest"  # each vehicle with the [formation] degree nearest slots, symmetrised

    def resolve(self, n: int, degree: int) -> CommGraph:
        """The graph a fleet of ``n`` flies: ``auto`` by fleet size, any other graph as stated.

        A symmetrised nearest graph gives a vehicle at most ``2 degree`` links (see
        :func:`vehicle.guidance.consensus.nearest_adjacency`), so up to ``2 degree + 1`` vehicles the complete
        graph costs no more per vehicle, and its consensus is the fastest; above, it grows as ``N^2``.
        """
        if self is not CommGraph.AUTO:
            return self
        return CommGraph.COMPLETE if n - 1 <= 2 * degree else CommGraph.NEAREST


@dataclass(frozen=True)
class Obstacle:
    kind: ObstacleKind
    center: tuple[float, float, float]  # NED m; a cylinder uses north, east (down ignored)
    radius: float  # m


@dataclass(frozen=True)
class RandomObstacles:
    count: int
    seed: int
    region: tuple[tuple[float, float], tuple[float, float]]  # ((n_min, e_min), (n_max, e_max)), m
    radius: tuple[float, float]  # m, uniform range
    kind: ObstacleKind = ObstacleKind.CYLINDER
    clearance: float = 4.0  # m, minimum free gap between generated obstacles


@dataclass(frozen=True)
class World:
    origin_lat: float = 59.9  # deg
    origin_lon: float = 10.7  # deg
    seafloor_depth: float = 60.0  # m
    current: tuple[float, float, float] = (0.0, 0.0, 0.0)  # NED m/s
    obstacles: tuple[Obstacle, ...] = ()
    random_obstacles: RandomObstacles | None = None


@dataclass(frozen=True)
class Formation:
    shape: FormationShape = FormationShape.LINE
    spacing: float = 10.0  # m
    graph: CommGraph = CommGraph.AUTO
    degree: int = 4  # k of the nearest graph: a vehicle's own links before symmetrisation


@dataclass(frozen=True)
class VehicleStart:
    start: tuple[float, float, float]  # NED m
    heading: float = 0.0  # rad, 0 = north


@dataclass(frozen=True)
class Fleet:
    """Where a fleet of any size starts: the ``[[vehicles]]`` tables and the ``[fleet]`` start region.

    The tables are flown as they are when the fleet has as many vehicles; any other size gets
    generated starts (:func:`fleet_starts`).
    """

    explicit: tuple[VehicleStart, ...] = ()  # the file's [[vehicles]] tables
    start_region: tuple[tuple[float, float], tuple[float, float]] | None = None  # ((n0, e0), (n1, e1))
    # m; None: derived from the explicit starts (fleet_starts)
    start_depth: float = 5.0  # m, depth of the generated starts


@dataclass(frozen=True)
class Mission:
    waypoints: tuple[tuple[float, float, float], ...]  # NED m, route of the formation centre
    acceptance_radius: float = 5.0  # m
    settle_time: float = 5.0  # s every vehicle must hold its slot before the run counts as done


@dataclass(frozen=True)
class Controller:
    """Gains of the APF-consensus law; the laws and corrections are documented in ``vehicle/``."""

    # planned for a file that names no kind (and so for --vehicles N fleets of such a file); the
    # shipped paper scenario names iapf, so the paper's figures stay the paper's
    kind: ControllerKind = ControllerKind.PLANNED
    gamma: float = 1.0  # repulsive coefficient of eq. (19), paper value
    kappa: float = 0.1  # attractive coefficient of eq. (25), m/s^2, paper value
    lam: float = 1.0  # lambda of eq. (25), m, paper value
    threat_k: float = 0.002  # K_i = threat_k * I of the threat map, eq. (17), 1/m^2, paper value
    repulsion_k: float = 0.05  # K of the repulsive potential, eq. (19), 1/m^2 (correction 2)
    repulsion_scale: float = 6.0  # multiplies gamma^2 in eq. (19) (correction 2)
    influence_radius: float = 25.0  # d of eq. (19), m
    k_o: float = 0.15  # auxiliary-field gain, g_v = k_o^2 (1 + r_n), eq. (21)
    cruise_speed: float = 1.5  # m/s, free-field speed
    max_speed: float = 2.0  # m/s, cap on the commanded velocity
    omega: float = 0.5  # 1/s, velocity damping (the omega of eq. 30)
    accel_max: float = 0.4  # m/s^2, cap on the horizontal double-integrator input
    brake_accel: float = 0.05  # m/s^2, deceleration used to approach the target
    k_p: float = 0.05  # consensus position gain (K_1 of eq. 33), 1/s^2
    k_v: float = 0.3  # consensus velocity gain (K_2 of eq. 33), 1/s
    formation_correction: float = 20.0  # c_F, s^2: H = D + c_F F_obstacle
    separation_radius: float = 8.0  # m, range of the inter-vehicle repulsion F_in (6 m let 2 of 500
    # random-map runs end in a hull contact while re-forming with estimated, delayed neighbour states)
    model_mismatch: float = 1.0  # controller's hydrodynamic coefficients / plant's
    # s an iapf vehicle may stay within 3 m of one spot with an obstacle in view, away from its
    # target and its neighbours, before it marks the spot with a virtual obstacle (Shoal's escape
    # from concave traps, correction 4 of vehicle/guidance/autopilot.py); 0 = off, the default: it lets a
    # lone vehicle out of a cup but disturbs a formation squeezing through a gap
    stall_escape_time: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class SimSettings:
    physics_rate: float = 50.0  # Hz
    control_rate: float = 10.0  # Hz, one lockstep tick
    clock: ClockMode = ClockMode.LOCKSTEP
    speed: float = 1.0  # realtime speed factor
    duration: float = 600.0  # s, sim time limit
    seed: int = 0
    vehicle_timeout: float = 5.0  # s wall, a silent vehicle is declared dead (lockstep)


@dataclass(frozen=True)
class SensorNoise:
    """One sensor's datasheet: rate (Hz), white noise (1 sigma) and constant-bias spread (1 sigma)."""

    rate: float
    noise: float
    bias: float = 0.0


@dataclass(frozen=True)
class Sonar:
    rate: float = 5.0  # Hz
    fov_horizontal: float = math.radians(120.0)  # rad
    fov_vertical: float = math.radians(20.0)  # rad
    beams: int = 64
    layers: int = 4
    max_range: float = 80.0  # m
    range_noise: float = 0.1  # m, 1 sigma
    miss_probability: float = 0.05

    def azimuths(self) -> NDArray[np.float64]:
        """Beam azimuths (beams,), rad, positive to starboard, centred on the bow."""
        half = 0.5 * self.fov_horizontal
        return np.linspace(-half, half, self.beams) if self.beams > 1 else np.zeros(1)

    def elevations(self) -> NDArray[np.float64]:
        """Layer depression angles (layers,), rad, positive down (body z)."""
        half = 0.5 * self.fov_vertical
        return np.linspace(-half, half, self.layers) if self.layers > 1 else np.zeros(1)

    def directions(self) -> NDArray[np.float64]:
        """Unit beam vectors in the body frame (layers, beams, 3): x forward, y starboard, z down."""
        az = self.azimuths()[None, :]
        el = self.elevations()[:, None]
        return np.stack(
            np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)), axis=-1
        )


@dataclass(frozen=True)
class Sensors:
    imu_accel: SensorNoise = SensorNoise(rate=50.0, noise=0.02, bias=0.01)  # m/s^2
    imu_gyro: SensorNoise = SensorNoise(rate=50.0, noise=0.002, bias=0.0005)  # rad/s
    dvl: SensorNoise = SensorNoise(rate=5.0, noise=0.01, bias=0.002)  # m/s
    dvl_max_altitude: float = 80.0  # m, bottom lock range
    dvl_dropout: float = 0.02  # probability a ping is lost
    depth: SensorNoise = SensorNoise(rate=10.0, noise=0.05)  # m
    ahrs: SensorNoise = SensorNoise(rate=10.0, noise=0.005, bias=0.002)  # rad
    gps: SensorNoise = SensorNoise(rate=1.0, noise=1.5)  # m horizontal, only at the surface
    gps_max_depth: float = 0.5  # m
    usbl: SensorNoise = SensorNoise(rate=0.1, noise=1.0)  # m; rate 0 disables
    sonar: Sonar = Sonar()


class CommsMedium(Enum):
    IDEAL = "ideal"  # every state reaches every vehicle at the next tick (the paper's assumption)
    ACOUSTIC = "acoustic"  # TDMA cycle, propagation delay, range-dependent loss (common/acoustic.py)


@dataclass(frozen=True)
class Comms:
    """The neighbour-state link; the medium's model is :mod:`common.acoustic`, the keys are in
    ``docs/scenario.md``. Only ``loss_probability`` and ``timeout`` apply to the ``ideal`` medium."""

    loss_probability: float = 0.0  # per broadcast: a lost message is lost for every receiver
    # s of sim time after which a neighbour's latest message no longer stands in for it: the
    # neighbour leaves the consensus graph until it is heard again (a dead or unreachable vehicle)
    timeout: float = 2.0
    medium: CommsMedium = CommsMedium.IDEAL
    tdma_period: float = 0.0  # s, the TDMA cycle; 0: every vehicle transmits every tick
    tdma_slot: float | None = None  # s, one vehicle's slot; None: the cycle shared evenly by the fleet
    latency: float = 0.0  # s, fixed part of the delay (modem processing)
    sound_speed: float = 1500.0  # m/s, the delay's range part is range / sound_speed
    loss_range_50: float = math.inf  # m, range of 50 % loss of the logistic; inf: no range loss
    loss_range_width: float | None = None  # m, its width; None: a tenth of loss_range_50
    max_range: float = math.inf  # m, beyond it nothing is heard

    @property
    def range_width(self) -> float:
        """m, the logistic's width (``loss_range_width`` or a tenth of ``loss_range_50``)."""
        return self.loss_range_width if self.loss_range_width is not None else 0.1 * self.loss_range_50

    def slots_problem(self, n: int) -> str | None:
        """Why ``n`` TDMA slots of ``tdma_slot`` do not fit in the cycle, or None if they do."""
        if self.tdma_slot is None or self.tdma_period <= 0.0:
            return None
        if n * self.tdma_slot > self.tdma_period * (1.0 + 1e-12):
            return (f"{n} slots of {self.tdma_slot:g} s do not fit in the {self.tdma_period:g} s "
                    f"tdma_period: two vehicles would transmit at once")
        return None


@dataclass(frozen=True)
class Scenario:
    name: str
    world: World
    formation: Formation
    vehicles: tuple[VehicleStart, ...]
    mission: Mission
    controller: Controller = Controller()
    sim: SimSettings = SimSettings()
    sensors: Sensors = Sensors()
    comms: Comms = Comms()
    fleet: Fleet = Fleet()
    source: str = "<memory>"
    description: str = ""

    @property
    def n_vehicles(self) -> int:
        return len(self.vehicles)

    def with_seed(self, seed: int) -> Scenario:
        """The same scenario with every seeded draw (obstacles, sensors, controller) re-seeded."""
        world = self.world
        if world.random_obstacles is not None:
            world = replace(world, random_obstacles=replace(world.random_obstacles, seed=seed))
        return replace(
            self,
            world=world,
            sim=replace(self.sim, seed=seed),
            controller=replace(self.controller, seed=seed),
        )

    def with_overrides(self, *, vehicles: int | None = None, seed: int | None = None,
                       controller: ControllerKind | None = None, duration: float | None = None) -> Scenario:
        """The scenario as a command line's ``--vehicles``, ``--seed``, ``--controller`` and
        ``--duration`` make it (None: the scenario's own); every process of a fleet applies the same
        ones. Raises :class:`ScenarioError` as :meth:`with_fleet_size` does."""
        sc = self if vehicles is None else self.with_fleet_size(vehicles)
        if seed is not None:
            sc = sc.with_seed(seed)
        if controller is not None:
            sc = replace(sc, controller=replace(sc.controller, kind=controller))
        if duration is not None:
            sc = replace(sc, sim=replace(sc.sim, duration=duration))
        return sc

    def with_fleet_size(self, n: int) -> Scenario:
        """The same scenario flown by ``n`` vehicles (``--vehicles N``): this one if it has ``n``,
        the file's ``[[vehicles]]`` if there are ``n`` of them, else generated starts.

        Raises
        ------
        ScenarioError
            ``n`` outside 1..:data:`MAX_VEHICLES`, or a start region that cannot hold ``n`` starts.
        """
        if n == self.n_vehicles:
            return self
        problem = self.comms.slots_problem(n)
        if problem is not None:
            raise ScenarioError(self.source, "comms.tdma_slot", problem)
        starts = fleet_starts(n, self.fleet, self.formation, self.world, self.mission.waypoints[0],
                              self.source)
        return replace(self, vehicles=starts)


# ------------------------------------------------------------------------------------ fleet starts


def fleet_starts(n: int, fleet: Fleet, formation: Formation, world: World,
                 toward: tuple[float, float, float], file: str = "<memory>") -> tuple[VehicleStart, ...]:
    """Starts of a fleet of ``n``: the explicit ones if there are ``n``, else a deterministic grid.

    The grid is the one of ``rows x cols >= n`` nodes spread evenly over the start region (corners
    included) with the largest pitch; its ``n`` nodes nearest the first waypoint ``toward`` are the
    starts, at ``fleet.start_depth``, every two at least ``START_SEPARATION * spacing`` apart, each
    heading for ``toward``. Vehicle ids follow the formation's slot order (port to starboard for
    ``line`` and ``wedge``, front to back for ``column``, across and along the course from the starts'
    centroid to ``toward``) so that no vehicle has to cross the fleet to reach its slot. The default
    region is the bounding box of the explicit starts, each side grown away from ``toward`` to the
    side of the square grid of ``ceil(sqrt(n))`` nodes a side, which always holds ``n``.

    Parameters
    ----------
    n : fleet size, 1..MAX_VEHICLES
    fleet, formation, world : the scenario's sections (the starts keep ``spacing`` m from the surface
        of every explicit obstacle)
    toward : (3,) NED m, the first waypoint
    file : named in errors

    Returns
    -------
    tuple of n VehicleStart

    Raises
    ------
    ScenarioError
        ``fleet.count`` outside 1..MAX_VEHICLES; ``fleet.start_region`` missing (no explicit starts),
        too small for ``n`` starts, or putting a start at an obstacle.
    """
    if not 1 <= n <= MAX_VEHICLES:
        raise ScenarioError(file, "fleet.count",
                            f"must be 1..{MAX_VEHICLES} (a sensor bundle's `answered` mask has one bit "
                            f"per vehicle), got {n}")
    if n == len(fleet.explicit):
        return fleet.explicit
    gap = START_SEPARATION * formation.spacing
    goal = np.array(toward[:2])
    if fleet.start_region is not None:
        lo, hi = np.array(fleet.start_region[0]), np.array(fleet.start_region[1])
    elif fleet.explicit:
        pts = np.array([v.start[:2] for v in fleet.explicit])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        grow = np.maximum((math.ceil(math.sqrt(n)) - 1) * gap - (hi - lo), 0.0)
        # Grown behind the fleet (both ways on an axis the goal is level with the centre on): the
        # water ahead, towards the first waypoint, may hold obstacles.
        behind = np.sign(0.5 * (lo + hi) - goal)
        lo, hi = lo - 0.5 * grow * (1.0 - behind), hi + 0.5 * grow * (1.0 + behind)
    else:
        raise ScenarioError(file, "fleet.start_region", "is required when there are no [[vehicles]] tables")
    size = hi - lo

    def grid(rows: int) -> tuple[float, int]:
        """(pitch, minus the empty nodes) of the grid of ``rows`` rows that holds ``n``."""
        cols = -(-n // rows)
        return min(_pitch(size[0], rows), _pitch(size[1], cols)), n - rows * cols

    rows = max(range(1, n + 1), key=grid)  # the coarsest grid; of equals, the fullest, then fewest rows
    cols = -(-n // rows)
    if grid(rows)[0] < gap:
        fits = (math.floor(size[0] / gap) + 1) * (math.floor(size[1] / gap) + 1)
        raise ScenarioError(file, "fleet.start_region",
                            f"{size[0]:g} x {size[1]:g} m holds at most {fits} starts {gap:g} m apart "
                            f"({START_SEPARATION:g} x formation.spacing), {n} asked")
    nodes = np.stack(np.meshgrid(_spread(lo[0], size[0], rows), _spread(lo[1], size[1], cols),
                                 indexing="ij"), axis=-1).reshape(-1, 2)
    # Rounded keys: ties (a grid square to the goal) break by node index, the same on every machine.
    near = np.argsort(np.round(np.hypot(*(nodes - goal).T), 6), kind="stable")[:n]
    pts = nodes[near]
    d = goal - pts.mean(axis=0)
    course = math.atan2(d[1], d[0])
    along = np.round(pts @ np.array([math.cos(course), math.sin(course)]), 6)
    across = np.round(pts @ np.array([-math.sin(course), math.cos(course)]), 6)  # to starboard
    if formation.shape is FormationShape.COLUMN:
        order = np.lexsort((across, -along))  # vehicle 1 leads
    else:
        order = np.lexsort((-along, across))  # vehicle 1 on the port wing
    pts = pts[order]
    depth = fleet.start_depth
    for j, o in enumerate(world.obstacles):
        c = np.array(o.center)
        dist = (np.hypot(*(pts - c[:2]).T) if o.kind is ObstacleKind.CYLINDER
                else np.sqrt(np.sum((pts - c[:2]) ** 2, axis=1) + (depth - c[2]) ** 2))
        i = int(np.argmin(dist))
        if dist[i] - o.radius < formation.spacing:
            derived = "" if fleet.start_region is not None else " (region derived from [[vehicles]])"
            raise ScenarioError(file, "fleet.start_region",
                                f"the start of vehicle {i + 1} of {n}, ({pts[i, 0]:g}, {pts[i, 1]:g}) m, "
                                f"is within formation.spacing of world.obstacles[{j}]{derived}")
    return tuple(VehicleStart((float(p[0]), float(p[1]), depth),
                              math.atan2(toward[1] - p[1], toward[0] - p[0])) for p in pts)


def _obstacle_holding(world: World, point: tuple[float, ...]) -> int | None:
    """The index of the first explicit obstacle of ``world`` whose body holds ``point`` (NED m)."""
    for j, o in enumerate(world.obstacles):
        dn, de, dd = (point[k] - o.center[k] for k in range(3))
        reach = math.hypot(dn, de) if o.kind is ObstacleKind.CYLINDER else math.hypot(dn, de, dd)
        if reach < o.radius:
            return j
    return None


def _pitch(extent: float, count: int) -> float:
    """Distance (m) between ``count`` points spread evenly over ``extent`` m, ends included."""
    return extent / (count - 1) if count > 1 else math.inf


def _spread(lo: float, extent: float, count: int) -> NDArray[np.float64]:
    """``count`` coordinates (count,) spread evenly over ``[lo, lo + extent]``; one sits mid-way."""
    if count == 1:
        return np.array([lo + 0.5 * extent])
    return lo + extent * np.arange(count) / (count - 1)


# --------------------------------------------------------------------------------------------- loading


class _Reader:
    """Typed access to one TOML table with errors that name the file and the dotted field."""

    def __init__(self, file: str, table: dict[str, Any], prefix: str) -> None:
        self.file, self.table, self.prefix = file, table, prefix
        self.used: set[str] = set()

    def error(self, key: str, reason: str) -> ScenarioError:
        name = f"{self.prefix}.{key}" if self.prefix else key
        return ScenarioError(self.file, name, reason)

    def get(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        return self.table.get(key, default)

    def number(self, key: str, default: float | None = None, *, lo: float | None = None,
               hi: float | None = None, positive: bool = False) -> float:
        val = self.get(key, default)
        if val is None:
            raise self.error(key, "is required")
        if isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val):
            raise self.error(key, f"must be a finite number, got {val!r}")
        val = float(val)
        if positive and val <= 0:
            raise self.error(key, f"must be > 0, got {val}")
        if lo is not None and val < lo:
            raise self.error(key, f"must be >= {lo}, got {val}")
        if hi is not None and val > hi:
            raise self.error(key, f"must be <= {hi}, got {val}")
        return val

    def integer(self, key: str, default: int | None = None, *, lo: int | None = None,
                hi: int | None = None) -> int:
        val = self.get(key, default)
        if val is None:
            raise self.error(key, "is required")
        if isinstance(val, bool) or not isinstance(val, int):
            raise self.error(key, f"must be an integer, got {val!r}")
        if lo is not None and val < lo:
            raise self.error(key, f"must be >= {lo}, got {val}")
        if hi is not None and val > hi:
            raise self.error(key, f"must be <= {hi}, got {val}")
        return val

    def boolean(self, key: str, default: bool) -> bool:
        val = self.get(key, default)
        if not isinstance(val, bool):
            raise self.error(key, f"must be true or false, got {val!r}")
        return val

    def vector(self, key: str, n: int, default: Any = None, *, value: Any = None) -> tuple[float, ...]:
        val = self.get(key, default) if value is None else value
        if val is None:
            raise self.error(key, "is required")
        if (
            not isinstance(val, list | tuple)
            or len(val) != n
            or any(isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x)
                   for x in val)
        ):
            raise self.error(key, f"must be a list of {n} finite numbers, got {val!r}")
        return tuple(float(x) for x in val)

    def enum(self, key: str, kind: type[Enum], default: Enum) -> Any:
        val = self.get(key, default.value)
        try:
            return kind(val)
        except ValueError:
            allowed = ", ".join(repr(k.value) for k in kind)
            raise self.error(key, f"must be one of {allowed}, got {val!r}") from None

    def sub(self, key: str, *, required: bool = False) -> _Reader:
        val = self.get(key)
        if val is None:
            if required:
                raise self.error(key, "section is required")
            val = {}
        if not isinstance(val, dict):
            raise self.error(key, "must be a table")
        return _Reader(self.file, val, f"{self.prefix}.{key}" if self.prefix else key)

    def tables(self, key: str) -> list[_Reader]:
        val = self.get(key, [])
        if not isinstance(val, list) or any(not isinstance(x, dict) for x in val):
            raise self.error(key, "must be an array of tables ([[...]])")
        name = f"{self.prefix}.{key}" if self.prefix else key
        return [_Reader(self.file, x, f"{name}[{i}]") for i, x in enumerate(val)]

    def finish(self) -> None:
        """Reject unknown keys: a typo must not silently fall back to a default."""
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise self.error(unknown[0], "unknown field")


def _obstacle(r: _Reader) -> Obstacle:
    kind = r.enum("kind", ObstacleKind, ObstacleKind.SPHERE)
    raw = r.get("center")
    if kind is ObstacleKind.CYLINDER and isinstance(raw, list) and len(raw) == 2:
        n, e = r.vector("center", 2)
        center = (n, e, 0.0)
    else:
        center = r.vector("center", 3)  # type: ignore[assignment]
    radius = r.number("radius", positive=True)
    r.finish()
    return Obstacle(kind, center, radius)  # type: ignore[arg-type]


def _region(r: _Reader, key: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """A horizontal box ``[[north_min, east_min], [north_max, east_max]]``, m (corner order unchecked)."""
    region = r.get(key)
    if (
        not isinstance(region, list)
        or len(region) != 2
        or any(not isinstance(c, list) or len(c) != 2 for c in region)
    ):
        raise r.error(key, "must be [[north_min, east_min], [north_max, east_max]]")
    lo = r.vector(key, 2, value=region[0])
    hi = r.vector(key, 2, value=region[1])
    return (lo[0], lo[1]), (hi[0], hi[1])


def _random_obstacles(r: _Reader) -> RandomObstacles:
    lo, hi = _region(r, "region")
    if hi[0] <= lo[0] or hi[1] <= lo[1]:
        raise r.error("region", "max corner must be north and east of min corner")
    rad = r.vector("radius", 2)
    if not 0 < rad[0] <= rad[1]:
        raise r.error("radius", f"must be [min, max] with 0 < min <= max, got {list(rad)}")
    out = RandomObstacles(
        count=r.integer("count", lo=0, hi=MAX_RANDOM_OBSTACLES),
        seed=r.integer("seed", 0, lo=0),
        region=(lo, hi),
        radius=rad,  # type: ignore[arg-type]
        kind=r.enum("kind", ObstacleKind, ObstacleKind.CYLINDER),
        clearance=r.number("clearance", 4.0, lo=0.0),
    )
    r.finish()
    return out


def _noise(r: _Reader, default: SensorNoise) -> SensorNoise:
    out = SensorNoise(
        rate=r.number("rate", default.rate, lo=0.0),
        noise=r.number("noise", default.noise, lo=0.0),
        bias=r.number("bias", default.bias, lo=0.0),
    )
    r.finish()
    return out


def _sensors(r: _Reader) -> Sensors:
    d = Sensors()
    kw: dict[str, Any] = {}
    for f in fields(Sensors):
        if f.name == "sonar" or f.name not in r.table:
            continue
        if isinstance(getattr(d, f.name), SensorNoise):
            kw[f.name] = _noise(r.sub(f.name), getattr(d, f.name))
        else:
            hi = 1.0 if f.name == "dvl_dropout" else None  # a probability
            kw[f.name] = r.number(f.name, getattr(d, f.name), lo=0.0, hi=hi)
    s = r.sub("sonar")
    ds = Sonar()
    sonar = Sonar(
        rate=s.number("rate", ds.rate, positive=True),
        fov_horizontal=math.radians(s.number("fov_horizontal_deg", math.degrees(ds.fov_horizontal),
                                             positive=True, hi=360.0)),
        fov_vertical=math.radians(s.number("fov_vertical_deg", math.degrees(ds.fov_vertical),
                                           lo=0.0, hi=180.0)),
        beams=s.integer("beams", ds.beams, lo=1),
        layers=s.integer("layers", ds.layers, lo=1),
        max_range=s.number("max_range", ds.max_range, positive=True),
        range_noise=s.number("range_noise", ds.range_noise, lo=0.0),
        miss_probability=s.number("miss_probability", ds.miss_probability, lo=0.0, hi=1.0),
    )
    s.finish()
    r.finish()
    return replace(d, sonar=sonar, **kw)


#: Gains the law divides by (or scales speeds with): zero would be a division by zero, not a choice.
_DIVISOR_GAINS = {"kappa", "lam", "omega", "cruise_speed", "max_speed", "accel_max", "model_mismatch"}


def _controller(r: _Reader) -> Controller:
    d = Controller()
    kw: dict[str, Any] = {"kind": r.enum("kind", ControllerKind, d.kind)}
    for f in fields(Controller):
        if f.name == "kind":
            continue
        key = "lambda" if f.name == "lam" else f.name
        default = getattr(d, f.name)
        if f.name == "seed":
            kw[f.name] = r.integer(key, default, lo=0)
        elif f.name in _DIVISOR_GAINS:
            kw[f.name] = r.number(key, default, positive=True)
        else:
            kw[f.name] = r.number(key, default, lo=0.0)
    r.finish()
    return Controller(**kw)


#: [comms] keys of the acoustic medium: refused on the ideal one, where they would mean nothing.
_ACOUSTIC_KEYS = ("tdma_period", "tdma_slot", "latency", "sound_speed", "loss_range_50",
                  "loss_range_width", "max_range")


def _comms(r: _Reader, n: int) -> Comms:
    """``[comms]`` for a fleet of ``n``: every number finite (``inf`` only for the ranges) and
    non-negative, the slots within the cycle, the timeout longer than the cycle."""
    d = Comms()
    medium = r.enum("medium", CommsMedium, d.medium)
    if medium is CommsMedium.IDEAL:
        extra = [k for k in _ACOUSTIC_KEYS if k in r.table]
        if extra:
            raise r.error(extra[0], 'applies only with medium = "acoustic"')
    ranges = {k: _range(r, k) for k in ("loss_range_50", "max_range")}
    width = r.number("loss_range_width", positive=True) if "loss_range_width" in r.table else None
    slot = r.number("tdma_slot", positive=True) if "tdma_slot" in r.table else None
    out = Comms(
        loss_probability=r.number("loss_probability", d.loss_probability, lo=0.0, hi=1.0),
        timeout=r.number("timeout", d.timeout, positive=True),
        medium=medium,
        tdma_period=r.number("tdma_period", d.tdma_period, lo=0.0),
        tdma_slot=slot,
        latency=r.number("latency", d.latency, lo=0.0),
        sound_speed=r.number("sound_speed", d.sound_speed, positive=True),
        loss_range_50=ranges["loss_range_50"],
        loss_range_width=width,
        max_range=ranges["max_range"],
    )
    if slot is not None and 0.0 < out.tdma_period < slot:
        raise r.error("tdma_slot", f"{slot:g} s is longer than the tdma_period ({out.tdma_period:g} s)")
    problem = out.slots_problem(n)
    if problem is not None:
        raise r.error("tdma_slot", problem)
    if out.tdma_period > 0.0 and out.timeout <= out.tdma_period:
        raise r.error("timeout", f"{out.timeout:g} s must be longer than the tdma_period "
                                 f"({out.tdma_period:g} s): every neighbour would age out before its "
                                 f"next slot")
    r.finish()
    return out


def _range(r: _Reader, key: str) -> float:
    """A positive range in m; TOML's ``inf`` (the default) means unbounded."""
    val = r.get(key, math.inf)
    if isinstance(val, float) and val == math.inf:
        return math.inf
    return r.number(key, positive=True)


def _sim(r: _Reader) -> SimSettings:
    d = SimSettings()
    out = SimSettings(
        physics_rate=r.number("physics_rate", d.physics_rate, positive=True),
        control_rate=r.number("control_rate", d.control_rate, positive=True),
        clock=r.enum("clock", ClockMode, d.clock),
        speed=r.number("speed", d.speed, positive=True),
        duration=r.number("duration", d.duration, positive=True),
        seed=r.integer("seed", d.seed, lo=0),
        vehicle_timeout=r.number("vehicle_timeout", d.vehicle_timeout, positive=True),
    )
    ratio = out.physics_rate / out.control_rate
    if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
        raise r.error("physics_rate", "must be a whole multiple of control_rate")
    r.finish()
    return out


def parse_scenario(data: dict[str, Any], file: str = "<memory>", name: str = "scenario") -> Scenario:
    """Validate a decoded TOML document and build a :class:`Scenario`."""
    top = _Reader(file, data, "")
    w = top.sub("world", required=True)
    origin = w.sub("origin")
    world = World(
        origin_lat=origin.number("lat", 59.9, lo=-90.0, hi=90.0),
        origin_lon=origin.number("lon", 10.7, lo=-180.0, hi=180.0),
        seafloor_depth=w.number("seafloor_depth", 60.0, positive=True),
        current=w.vector("current", 3, [0.0, 0.0, 0.0]),  # type: ignore[arg-type]
        obstacles=tuple(_obstacle(o) for o in w.tables("obstacles")),
        random_obstacles=_random_obstacles(w.sub("random_obstacles"))
        if "random_obstacles" in w.table
        else None,
    )
    origin.finish()
    w.finish()

    f = top.sub("formation")
    formation = Formation(
        shape=f.enum("shape", FormationShape, FormationShape.LINE),
        spacing=f.number("spacing", 10.0, positive=True),
        graph=f.enum("graph", CommGraph, CommGraph.AUTO),
        # >= 2: then every slot's nearest include the slots next to it in the shape, so the nearest
        # graph holds the chain 1-2-...-N and is connected (vehicle.guidance.consensus.nearest_adjacency)
        degree=f.integer("degree", 4, lo=2),
    )
    f.finish()

    vehicles = []
    for v in top.tables("vehicles"):
        start = v.vector("start", 3)
        if start[2] < 0 or start[2] >= world.seafloor_depth:
            raise v.error("start", f"depth {start[2]} m is outside the water column")
        inside = _obstacle_holding(world, start)
        if inside is not None:
            raise v.error("start", f"{list(start)} is inside world.obstacles[{inside}]")
        vehicles.append(VehicleStart(start, math.radians(v.number("heading_deg", 0.0))))  # type: ignore[arg-type]
        v.finish()
    for j, later in enumerate(vehicles):
        for i in range(j):
            gap = math.dist(vehicles[i].start, later.start)
            if gap < MIN_START_SEPARATION_M:
                raise ScenarioError(file, f"vehicles[{j}].start",
                                    f"{gap:.2f} m from vehicles[{i}].start: starts must be at least "
                                    f"{MIN_START_SEPARATION_M:g} m apart")
    if len(vehicles) > MAX_VEHICLES:
        raise ScenarioError(file, "vehicles", f"at most {MAX_VEHICLES} (a sensor bundle's `answered` mask "
                                              f"has one bit per vehicle), got {len(vehicles)}")
    fl = top.sub("fleet")
    if not vehicles and "count" not in fl.table:
        raise ScenarioError(file, "vehicles",
                            "at least one [[vehicles]] table (or a [fleet] count) is required")

    m = top.sub("mission", required=True)
    wps = m.get("waypoints")
    if not isinstance(wps, list) or not wps:
        raise m.error("waypoints", "must be a non-empty list of [north, east, down] points")
    if len(wps) > MAX_WAYPOINTS:
        raise m.error("waypoints", f"at most {MAX_WAYPOINTS} waypoints (the NavState carries the index "
                                   f"in 8 bits), got {len(wps)}")
    waypoints = tuple(m.vector(f"waypoints[{i}]", 3, value=wp) for i, wp in enumerate(wps))
    for i, wp in enumerate(waypoints):
        if not 0.0 <= wp[2] < world.seafloor_depth:
            raise m.error(f"waypoints[{i}]", f"depth {wp[2]} m is outside the water column")
        inside = _obstacle_holding(world, wp)
        if inside is not None:  # nobody could ever reach it: the run would fly to its duration
            raise m.error(f"waypoints[{i}]", f"{list(wp)} is inside world.obstacles[{inside}]")
    mission = Mission(waypoints, m.number("acceptance_radius", 5.0, positive=True),  # type: ignore[arg-type]
                      m.number("settle_time", 5.0, lo=0.0))
    m.finish()

    count = fl.integer("count", len(vehicles))
    region = _region(fl, "start_region") if "start_region" in fl.table else None
    if region is not None and (region[1][0] < region[0][0] or region[1][1] < region[0][1]):
        raise fl.error("start_region", "max corner must not be south or west of min corner")
    depth_default = (sum(v.start[2] for v in vehicles) / len(vehicles)) if vehicles else waypoints[0][2]
    fleet = Fleet(tuple(vehicles), region, fl.number("start_depth", depth_default, lo=0.0))
    if fleet.start_depth >= world.seafloor_depth:
        raise fl.error("start_depth", f"depth {fleet.start_depth} m is outside the water column")
    fl.finish()
    starts = fleet_starts(count, fleet, formation, world, waypoints[0], file)  # type: ignore[arg-type]

    comms = _comms(top.sub("comms"), len(starts))

    controller = _controller(top.sub("controller"))
    sim = _sim(top.sub("sim"))
    sensors = _sensors(top.sub("sensors"))
    if sensors.sonar.rate > sim.control_rate:
        raise ScenarioError(file, "sensors.sonar.rate",
                            f"must be <= sim.control_rate ({sim.control_rate} Hz): the sonar scans on "
                            f"control ticks, got {sensors.sonar.rate}")

    scenario = Scenario(
        name=str(top.get("name", name)),
        world=world,
        formation=formation,
        vehicles=starts,
        mission=mission,
        controller=controller,
        sim=sim,
        sensors=sensors,
        comms=comms,
        fleet=fleet,
        source=file,
        description=str(top.get("description", "")),
    )
    top.finish()
    return scenario


def resolve_scenario_path(name_or_path: str) -> Path:
    """A shipped scenario name (``paper``, ``traps/line``) or a path to a TOML file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    return SCENARIO_DIR / f"{name_or_path}.toml"


def shipped_scenarios() -> list[str]:
    return sorted(str(p.relative_to(SCENARIO_DIR).with_suffix("")) for p in SCENARIO_DIR.rglob("*.toml"))


def read_scenario_file(path: Path) -> dict[str, Any]:
    """The TOML table of the scenario file ``path``; raises :class:`ScenarioError` naming the file
    if it is missing, unreadable, not UTF-8 or not TOML."""
    if not path.exists():
        known = ", ".join(shipped_scenarios()) or "none"
        raise ScenarioError(str(path), "-", f"no such file (shipped scenarios: {known})")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(path), "-", f"not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(str(path), "-", f"not UTF-8 text, as TOML must be ({exc.reason} at byte "
                                            f"{exc.start})") from None
    except OSError as exc:
        raise ScenarioError(str(path), "-", f"cannot read: {exc.strerror}") from None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario; raises :class:`ScenarioError` with file, field and reason."""
    path = resolve_scenario_path(str(name_or_path))
    data = read_scenario_file(path)
    return parse_scenario(data, str(path), path.stem)
