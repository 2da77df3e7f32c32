"""Wire schema shared by ``shoal-sim`` and ``shoal-vehicle``: Zenoh key expressions and a compact,
versioned binary encoding (little-endian ``struct``; no JSON on the hot path).

Key expressions (``P`` is the fleet prefix, default ``shoal``; ``I`` the vehicle id, 1-based)::

    P/sim/clock               sim -> all      Clock         with a tick, at most every 0.25 s of wall time;
                                                            every 0.25 s while the clock waits
    P/sim/truth               sim -> logger   Truth         every tick, when someone subscribes
                                                            (evaluation only, never a vehicle)
    P/sim/status              sim -> all      SimStatus     on every change of the live set, and every
                                                            STATUS_PERIOD_S
    P/sim/alive               liveliness token of the simulator
    P/vehicle/I/sensors       sim -> I        SensorBundle  every tick: every sample taken in the tick
    P/vehicle/I/actuators     I -> sim        ActuatorCommand, answers the bundle of the same step,
                                                            with the vehicle's NavState of that step
    P/vehicle/I/status        I -> all        VehicleStatus on every change of its state, and every
                                                            STATUS_PERIOD_S (the simulator tells
                                                            a lost link from a silent vehicle by it)
    P/vehicle/I/alive         liveliness token of vehicle I
    P/fleet/mission           I -> fleet      FleetMission  on every accepted upload; also a queryable
                                                            (a vehicle that starts late asks for it)
    P/fleet/command           I -> fleet      FleetCommand  a command the whole formation obeys

The neighbour-state exchange (the paper's eq. 33) goes through the simulator, which plays the
acoustic medium: each vehicle's answer carries its :class:`NavState`, and the next tick's bundle of
every vehicle carries the NavStates the simulator received since the last tick (``neighbours``). A
vehicle thus receives one message a tick whatever the fleet size, instead of one per neighbour, and
a lockstep bundle holds exactly the answers of the previous step: nothing to wait for.

Every payload starts with the 8-byte header ``magic(2s) version(B) kind(B) vehicle(H) reserved(H)``.
:func:`decode` raises :class:`WireError` for anything malformed, truncated, of an unknown kind or of
another version; receivers drop such payloads and count them. What it accepts is exactly what
:func:`encode` writes (``encode(decode(b)) == b``): reserved and unused fields zero, flags 0 or 1, a
bundle's records once each and in :func:`encode_bundle`'s order, so no byte of a payload is ignored.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

MAGIC = b"SH"
VERSION = 5
DEFAULT_PREFIX = "shoal"
STATUS_PERIOD_S = 1.0  #: s wall between the repeats of SimStatus and VehicleStatus

_HEADER = struct.Struct("<2sBBHH")


class WireError(ValueError):
    """A payload that is not a valid message of this wire version."""


class Kind(IntEnum):
    CLOCK = 1
    SENSORS = 2
    ACTUATORS = 3
    NAV = 4
    TRUTH = 5
    STATUS = 6
    VEHICLE_STATUS = 7
    MISSION = 8
    COMMAND = 9


class VehicleState(IntEnum):
    """What a vehicle process is doing (its ``VehicleStatus``)."""

    WAITING = 0  # for the simulator's first sensor bundle
    INITIALISING = 1  # joined a run under way: waiting for a position fix (USBL or GPS)
    ACTIVE = 2  # estimating and flying
    SIM_LOST = 3  # no word from the simulator: zero thrust, waiting for it to come back


class Sample(IntEnum):
    """Record types inside a :class:`SensorBundle`."""

    IMU = 1  # t, specific force f_b (3) m/s^2, angular rate (p, q, r) rad/s
    DVL = 2  # t, valid, body velocity over ground (3) m/s, altitude m
    DEPTH = 3  # t, depth m
    AHRS = 4  # t, pitch, yaw rad
    GPS = 5  # t, lat deg, lon deg, horizontal sigma m
    USBL = 6  # t, north, east, down m, sigma m
    SONAR = 7  # t, layers, beams, ranges float32 (layers*beams) m, NaN = no return
    NEIGHBOURS = 8  # NavStates relayed by the acoustic medium: vehicle (H) and a NavState body each


# ------------------------------------------------------------------------------------------ keys


def key_clock(prefix: str = DEFAULT_PREFIX) -> str:
    return f"{prefix}/sim/clock"


def key_truth(prefix: str = DEFAULT_PREFIX) -> str:
    return f"{prefix}/sim/truth"


def key_sim_status(prefix: str = DEFAULT_PREFIX) -> str:
    return f"{prefix}/sim/status"


def key_sim_alive(prefix: str = DEFAULT_PREFIX) -> str:
    return f"{prefix}/sim/alive"


def key_sensors(vehicle: int, prefix: str = DEFAULT_PREFIX) -> str:
    return f"{prefix}/vehicle/{vehicle}/sensors"


def key_actuators(vehicle: int | str, prefix: str = DEFAULT_PREFIX) -> str:
    return f"{prefix}/vehicle/{vehicle}/actuators"


def key_fleet_mission(prefix: str = DEFAULT_PREFIX) -> str:
    return f"{prefix}/fleet/mission"


def key_fleet_command(prefix: str = DEFAULT_PREFIX) -> str:
    return f"{prefix}/fleet/command"


def key_vehicle_status(vehicle: int | str, prefix: str = DEFAULT_PREFIX) -> str:
    return f"{prefix}/vehicle/{vehicle}/status"


def key_vehicle_alive(vehicle: int | str, prefix: str = DEFAULT_PREFIX) -> str:
    return f"{prefix}/vehicle/{vehicle}/alive"


#: The last segment of every per-vehicle key, ``P/vehicle/I/<leaf>``.
_VEHICLE_LEAVES = frozenset({"sensors", "actuators", "nav", "status", "alive"})


def vehicle_from_key(key: str) -> int:
    """The vehicle id in ``P/vehicle/I/<leaf>``; raises :class:`WireError` if there is none.

    The id is taken after the last ``vehicle`` segment followed by an integer and a known leaf, so a
    prefix that itself contains ``vehicle`` (e.g. ``fleet/vehicle``) is not mistaken for it.
    """
    parts = key.split("/")
    for i in range(len(parts) - 3, -1, -1):
        if parts[i] == "vehicle" and parts[i + 2] in _VEHICLE_LEAVES:
            try:
                return int(parts[i + 1])
            except ValueError:
                continue
    raise WireError(f"no vehicle id in key {key!r}")


# -------------------------------------------------------------------------------------- messages


@dataclass(frozen=True)
class Clock:
    step: int
    t: float  # s sim time
    running: bool = True


@dataclass(frozen=True)
class SimStatus:
    """Which vehicles the simulator flies: bit ``j - 1`` of ``live`` set for a vehicle it applies
    commands of, of ``dead`` for one it declared dead (zero thrust until it answers again).
    ``pid``: the simulator's process id on its host (the fleet launcher adopts a simulator started
    again by hand by it)."""

    step: int
    t: float  # s sim time
    live: int
    dead: int
    pid: int = 0


@dataclass(frozen=True)
class VehicleStatus:
    """A vehicle process's state; ``step`` is the last sensor step it answered (-1: none yet)."""

    vehicle: int
    state: VehicleState
    step: int
    mavlink_port: int = 0  # UDP port of its MAVLink endpoint (0: none)
    pid: int = 0  # its process id on its host (see SimStatus.pid)


@dataclass(frozen=True)
class SensorBundle:
    """Everything vehicle ``vehicle`` sensed during the tick that ended at ``step``/``t``."""

    vehicle: int
    step: int
    t: float
    imu: NDArray[np.float64]  # (k, 7): t, fx, fy, fz, p, q, r
    dvl: NDArray[np.float64]  # (k, 6): t, valid, u, v, w, altitude
    depth: NDArray[np.float64]  # (k, 2): t, depth
    ahrs: NDArray[np.float64]  # (k, 3): t, pitch, yaw
    gps: NDArray[np.float64]  # (k, 4): t, lat, lon, sigma
    usbl: NDArray[np.float64]  # (k, 5): t, n, e, d, sigma
    sonar_t: float | None = None  # time of the sonar scan in this tick, if any
    sonar: NDArray[np.float32] | None = None  # (layers, beams) m, NaN = no return
    # Bit ``j - 1`` set: vehicle j's command for step - 1 was applied (it is flown).
    answered: int = 0
    # The NavStates the acoustic medium delivers with this tick: every one the simulator received
    # since the previous tick's bundles (lockstep: exactly the answers of step - 1), this vehicle's
    # own included (one block serves every bundle of a tick).
    neighbours: tuple[NavState, ...] = ()


@dataclass(frozen=True)
class ActuatorCommand:
    vehicle: int
    step: int  # the sensor step this answers
    tau: tuple[float, float, float, float, float]  # body X, Y, Z (N), M, N (N m)
    # The vehicle holds its slot at the last waypoint: the simulator's rule for the end of a run.
    arrived: bool = False
    # The vehicle's NavState of the same step, for the simulator to relay to the fleet.
    state: NavState | None = None


@dataclass(frozen=True)
class NavState:
    """A vehicle's own estimate, broadcast to its neighbours (the D_j - H_j of eq. 33) through the
    simulator's acoustic medium."""

    vehicle: int
    step: int
    t: float
    position: tuple[float, float, float]  # NED m (estimate)
    velocity: tuple[float, float, float]  # NED m/s (estimate)
    offset: tuple[float, float, float]  # corrected desired formation offset h_j, NED m
    flags: int = 0  # bit 0 arrived, bit 1 obstacle in view, bit 2 no position fix yet, 8..15 waypoint
    # The planned controller's blocks (vehicle/guidance/route_guide.py): at most DIGEST_MAX cells of
    # the sender's sonar map, (north, east) int16 cell indices, and the route plan it flies.
    digest: tuple[tuple[int, int], ...] = ()
    plan: PlanBlock | None = None


#: Cells a NavState digest may carry at most, and route points a plan block.
DIGEST_MAX = 64
PLAN_POINTS_MAX = 32
PLAN_STATUS_MAX = 3  # RouteStatus values 0..3
PLAN_SHAPE_MAX = 2  # FormationShape codes 0..2 (line, column, wedge)


@dataclass(frozen=True)
class PlanBlock:
    """The route plan a vehicle flies, as its neighbours receive it (see route_guide.Plan)."""

    owner: int  # fleet row of the planner
    version: int
    item: int  # the user's item (0-based) it leads to
    status: int  # RouteStatus value
    shape: int  # FormationShape code
    spacing: float  # m
    leg: int  # index into points of the point the formation heads for
    points: tuple[tuple[float, float], ...]  # (north, east) NED m


#: Columns of FleetMission.items: a MISSION_ITEM_INT as stored (x, y degE7; z m, negative down).
MISSION_COLUMNS = ("seq", "frame", "command", "current", "autocontinue", "param1", "param2", "param3",
                   "param4", "x", "y", "z", "mission_type")


@dataclass(frozen=True)
class FleetMission:
    """The formation's mission, shared by every vehicle; the highest ``(version, -origin)`` wins.

    ``start`` (NED m) is where the formation centre starts its first leg, fixed by the vehicle that
    accepted the upload, so that every member computes the same slots."""

    origin: int  # the vehicle that accepted the upload
    version: int
    current: int  # seq of the current item
    start: tuple[float, float, float]
    items: NDArray[np.float64]  # (K, 13), MISSION_COLUMNS


@dataclass(frozen=True)
class FleetCommand:
    """A MAVLink command accepted by vehicle ``origin`` that every formation member carries out
    (MISSION_START, DO_REPOSITION, NAV_RETURN_TO_LAUNCH); ``params`` 1..7, 5 and 6 in degrees."""

    origin: int
    seq: int  # the origin's count of such commands
    command: int  # MAV_CMD
    params: tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True)
class Truth:
    step: int
    t: float
    eta: NDArray[np.float64]  # (N, 5)
    nu: NDArray[np.float64]  # (N, 5)
    tau: NDArray[np.float64]  # (N, 5), after saturation


Message = (Clock | SensorBundle | ActuatorCommand | NavState | Truth | SimStatus | VehicleStatus
           | FleetMission | FleetCommand)

# ---------------------------------------------------------------------------------------- codec

_CLOCK = struct.Struct("<IdB")
_BUNDLE = struct.Struct("<IdQ")
_REC = struct.Struct("<BH")  # record type, row count
_SONAR = struct.Struct("<dHH")
_ACT = struct.Struct("<I5dBB")  # step, tau, arrived, a NavState follows
_NAV = struct.Struct("<Id9dI")
_NAV_EXTRA = struct.Struct("<BB")  # digest cells, plan follows
_PLAN = struct.Struct("<BIHBBdBB")  # owner, version, item, status, shape, spacing, leg, points
_VEHICLE = struct.Struct("<H")
_TRUTH = struct.Struct("<IdH")
_STATUS = struct.Struct("<IdQQI")
_VEHICLE_STATUS = struct.Struct("<BqHI")
_MISSION = struct.Struct("<QI3dH")
_COMMAND = struct.Struct("<IH7d")

#: Kinds whose header carries no vehicle id (encode writes 0).
_NO_VEHICLE = frozenset({Kind.CLOCK, Kind.STATUS, Kind.TRUTH})

_SAMPLE_WIDTH = {Sample.IMU: 7, Sample.DVL: 6, Sample.DEPTH: 2, Sample.AHRS: 3, Sample.GPS: 4,
                 Sample.USBL: 5}
_SAMPLE_FIELD = {Sample.IMU: "imu", Sample.DVL: "dvl", Sample.DEPTH: "depth", Sample.AHRS: "ahrs",
                 Sample.GPS: "gps", Sample.USBL: "usbl"}


def empty_samples(kind: Sample) -> NDArray[np.float64]:
    return np.zeros((0, _SAMPLE_WIDTH[kind]))


def _header(kind: Kind, vehicle: int) -> bytes:
    return _HEADER.pack(MAGIC, VERSION, kind, vehicle, 0)


def encode(msg: Message) -> bytes:
    """Serialise a message to bytes."""
    if isinstance(msg, Clock):
        return _header(Kind.CLOCK, 0) + _CLOCK.pack(msg.step, msg.t, msg.running)
    if isinstance(msg, SimStatus):
        return _header(Kind.STATUS, 0) + _STATUS.pack(msg.step, msg.t, msg.live, msg.dead, msg.pid)
    if isinstance(msg, FleetCommand):
        return _header(Kind.COMMAND, msg.origin) + _COMMAND.pack(msg.seq, msg.command, *msg.params)
    if isinstance(msg, FleetMission):
        items = np.ascontiguousarray(msg.items, dtype="<f8").reshape(-1, len(MISSION_COLUMNS))
        return (_header(Kind.MISSION, msg.origin)
                + _MISSION.pack(msg.version, msg.current, *msg.start, items.shape[0]) + items.tobytes())
    if isinstance(msg, VehicleStatus):
        return _header(Kind.VEHICLE_STATUS, msg.vehicle) + _VEHICLE_STATUS.pack(msg.state, msg.step,
                                                                                 msg.mavlink_port, msg.pid)
    if isinstance(msg, ActuatorCommand):
        out = _header(Kind.ACTUATORS, msg.vehicle) + _ACT.pack(msg.step, *msg.tau, msg.arrived,
                                                               msg.state is not None)
        return out if msg.state is None else out + _nav_body(msg.state)
    if isinstance(msg, NavState):
        return _header(Kind.NAV, msg.vehicle) + _nav_body(msg)
    if isinstance(msg, SensorBundle):
        return encode_bundle(msg, encode_neighbours(msg.neighbours))
    if isinstance(msg, Truth):
        n = msg.eta.shape[0]
        block = np.concatenate([msg.eta, msg.nu, msg.tau], axis=1).astype("<f8")
        return _header(Kind.TRUTH, 0) + _TRUTH.pack(msg.step, msg.t, n) + block.tobytes()
    raise TypeError(f"cannot encode {type(msg).__name__}")


def _nav_body(msg: NavState) -> bytes:
    digest = np.array(msg.digest, dtype="<i2").reshape(-1, 2)
    parts = [_NAV.pack(msg.step, msg.t, *msg.position, *msg.velocity, *msg.offset, msg.flags),
             _NAV_EXTRA.pack(digest.shape[0], msg.plan is not None), digest.tobytes()]
    if msg.plan is not None:
        p = msg.plan
        pts = np.array(p.points, dtype="<f8").reshape(-1, 2)
        parts += [_PLAN.pack(p.owner, p.version, p.item, p.status, p.shape, p.spacing, p.leg, pts.shape[0]),
                  pts.tobytes()]
    return b"".join(parts)


def encode_neighbours(states: tuple[NavState, ...] | list[NavState]) -> bytes:
    """The ``neighbours`` record of a :class:`SensorBundle`, encoded once for every bundle of a tick."""
    if not states:
        return b""
    return _REC.pack(Sample.NEIGHBOURS, len(states)) + b"".join(
        _VEHICLE.pack(m.vehicle) + _nav_body(m) for m in states)


def encode_bundle(msg: SensorBundle, neighbours: bytes) -> bytes:
    """:func:`encode` of ``msg`` with its ``neighbours`` record already encoded
    (:func:`encode_neighbours`); ``msg.neighbours`` itself is ignored."""
    parts = [_header(Kind.SENSORS, msg.vehicle), _BUNDLE.pack(msg.step, msg.t, msg.answered)]
    for kind, name in _SAMPLE_FIELD.items():
        rows = np.ascontiguousarray(getattr(msg, name), dtype="<f8")
        if rows.shape[0]:
            parts += [_REC.pack(kind, rows.shape[0]), rows.tobytes()]
    if msg.sonar is not None and msg.sonar_t is not None:
        ranges = np.ascontiguousarray(msg.sonar, dtype="<f4")
        parts += [_REC.pack(Sample.SONAR, 1), _SONAR.pack(msg.sonar_t, *ranges.shape), ranges.tobytes()]
    parts.append(neighbours)
    return b"".join(parts)


def _nav_state(vehicle: int, buf: bytes, off: int) -> tuple[NavState, int]:
    """The NavState body at ``off`` of ``buf`` (step, t, 9 floats, flags, then its digest and plan
    blocks), and the offset after it."""
    step, t, *xs, flags = _unpack(_NAV, buf, off)
    off += _NAV.size
    # A NaN or an infinity anywhere makes the sum so (as would a sum past 1e308 m: no position either);
    # a vehicle decodes every neighbour's state every tick, and numpy's isfinite costs 10 times this.
    if not math.isfinite(sum(xs)):
        raise WireError("non-finite navigation state")
    cells, has_plan = _unpack(_NAV_EXTRA, buf, off)
    off += _NAV_EXTRA.size
    if cells > DIGEST_MAX or has_plan > 1:  # (the flag as _flag checks it, with the block's message)
        raise WireError(f"malformed digest block ({cells} cells, plan flag {has_plan})")
    if len(buf) < off + 4 * cells:
        raise WireError("truncated digest")
    digest = np.frombuffer(buf, dtype="<i2", count=2 * cells, offset=off).reshape(cells, 2).tolist()
    off += 4 * cells
    plan = None
    if has_plan:
        owner, version, item, status, shape, spacing, leg, count = _unpack(_PLAN, buf, off)
        off += _PLAN.size
        if (count == 0 or count > PLAN_POINTS_MAX or leg >= count or status > PLAN_STATUS_MAX
                or shape > PLAN_SHAPE_MAX or not (math.isfinite(spacing) and spacing > 0.0)):
            raise WireError("malformed plan block")
        if len(buf) < off + 16 * count:
            raise WireError("truncated plan")
        points = np.frombuffer(buf, dtype="<f8", count=2 * count, offset=off).reshape(count, 2)
        off += 16 * count
        if not np.all(np.isfinite(points)):
            raise WireError("non-finite plan")
        plan = PlanBlock(owner, version, item, status, shape, spacing, leg,
                         tuple((n, e) for n, e in points.tolist()))
    state = NavState(vehicle, step, t, (xs[0], xs[1], xs[2]), (xs[3], xs[4], xs[5]), (xs[6], xs[7], xs[8]),
                     flags, tuple((n, e) for n, e in digest), plan)
    return state, off


def _unpack(s: struct.Struct, buf: bytes, offset: int) -> tuple:  # type: ignore[type-arg]
    if len(buf) < offset + s.size:
        raise WireError("truncated payload")
    return s.unpack_from(buf, offset)


def decode(buf: bytes) -> Message:
    """Parse bytes produced by :func:`encode`; raises :class:`WireError` on anything else."""
    magic, version, kind, vehicle, reserved = _unpack(_HEADER, buf, 0)
    if magic != MAGIC:
        raise WireError("bad magic")
    if version != VERSION:
        raise WireError(f"wire version {version}, expected {VERSION}")
    off = _HEADER.size
    try:
        kind = Kind(kind)
    except ValueError:
        raise WireError(f"unknown message kind {kind}") from None
    if reserved or (vehicle and kind in _NO_VEHICLE):
        raise WireError(f"reserved header field set in a {kind.name} payload")
    if kind is Kind.CLOCK:
        step, t, running = _unpack(_CLOCK, buf, off)
        _expect_end(buf, off + _CLOCK.size)
        return Clock(step, t, _flag(running))
    if kind is Kind.STATUS:
        step, t, live, dead, pid = _unpack(_STATUS, buf, off)
        _expect_end(buf, off + _STATUS.size)
        return SimStatus(step, t, live, dead, pid)
    if kind is Kind.COMMAND:
        seq, command, *params = _unpack(_COMMAND, buf, off)
        _expect_end(buf, off + _COMMAND.size)
        return FleetCommand(vehicle, seq, command, tuple(params))  # type: ignore[arg-type]
    if kind is Kind.MISSION:
        version, current, n, e, d, count = _unpack(_MISSION, buf, off)
        off += _MISSION.size
        width = len(MISSION_COLUMNS)
        _expect_end(buf, off + count * width * 8)
        items = np.frombuffer(buf, dtype="<f8", count=count * width, offset=off).reshape(count, width)
        if not np.all(np.isfinite(items[:, [0, 1, 2, 3, 4, 9, 10, 12]])) or not all(
                np.isfinite((n, e, d))):
            raise WireError("non-finite mission")
        return FleetMission(vehicle, version, current, (n, e, d), items.copy())
    if kind is Kind.VEHICLE_STATUS:
        state, step, port, pid = _unpack(_VEHICLE_STATUS, buf, off)
        _expect_end(buf, off + _VEHICLE_STATUS.size)
        try:
            return VehicleStatus(vehicle, VehicleState(state), step, port, pid)
        except ValueError:
            raise WireError(f"unknown vehicle state {state}") from None
    if kind is Kind.ACTUATORS:
        step, *tau, arrived, has_state = _unpack(_ACT, buf, off)
        off += _ACT.size
        state = None
        if _flag(has_state):
            state, off = _nav_state(vehicle, buf, off)
        _expect_end(buf, off)
        if not all(np.isfinite(tau)):
            raise WireError("non-finite actuator command")
        return ActuatorCommand(vehicle, step, tuple(tau), _flag(arrived), state)  # type: ignore[arg-type]
    if kind is Kind.NAV:
        state, off = _nav_state(vehicle, buf, off)
        _expect_end(buf, off)
        return state
    if kind is Kind.TRUTH:
        step, t, n = _unpack(_TRUTH, buf, off)
        off += _TRUTH.size
        _expect_end(buf, off + n * 15 * 8)
        block = np.frombuffer(buf, dtype="<f8", count=n * 15, offset=off).reshape(n, 15)
        return Truth(step, t, block[:, 0:5].copy(), block[:, 5:10].copy(), block[:, 10:15].copy())
    return _decode_bundle(buf, off, vehicle)


def _decode_bundle(buf: bytes, off: int, vehicle: int) -> SensorBundle:
    step, t, answered = _unpack(_BUNDLE, buf, off)
    off += _BUNDLE.size
    rows: dict[str, NDArray[np.float64]] = {n: empty_samples(k) for k, n in _SAMPLE_FIELD.items()}
    sonar_t: float | None = None
    sonar: NDArray[np.float32] | None = None
    neighbours: tuple[NavState, ...] = ()
    last = 0
    while off < len(buf):
        rec, count = _unpack(_REC, buf, off)
        off += _REC.size
        # encode_bundle writes each record once, in Sample order, and none empty: a repeated record
        # would silently replace the first one's rows.
        if rec <= last:
            raise WireError(f"record {rec} repeated or out of order in a bundle")
        if not count:
            raise WireError(f"empty record {rec} in a bundle")
        last = rec
        if rec == Sample.NEIGHBOURS:
            relayed = []
            for _ in range(count):
                (sender,) = _unpack(_VEHICLE, buf, off)
                state, off = _nav_state(sender, buf, off + _VEHICLE.size)
                relayed.append(state)
            neighbours = tuple(relayed)
            continue
        if rec == Sample.SONAR:
            if count != 1:
                raise WireError(f"sonar record of {count} scans, expected 1")
            sonar_t, layers, beams = _unpack(_SONAR, buf, off)
            off += _SONAR.size
            size = layers * beams * 4
            if len(buf) < off + size:
                raise WireError("truncated sonar record")
            sonar = np.frombuffer(buf, dtype="<f4", count=layers * beams, offset=off).reshape(
                layers, beams).astype(np.float32)
            off += size
            continue
        try:
            kind = Sample(rec)
        except ValueError:
            raise WireError(f"unknown sample type {rec}") from None
        width = _SAMPLE_WIDTH[kind]
        size = count * width * 8
        if len(buf) < off + size:
            raise WireError(f"truncated {kind.name} record")
        data = np.frombuffer(buf, dtype="<f8", count=count * width, offset=off).reshape(count, width)
        rows[_SAMPLE_FIELD[kind]] = data.copy()
        off += size
    return SensorBundle(vehicle, step, t, sonar_t=sonar_t, sonar=sonar, answered=answered,
                        neighbours=neighbours, **rows)


def _flag(byte: int) -> bool:
    """A flag byte as :func:`encode` writes it: 0 or 1."""
    if byte > 1:
        raise WireError(f"flag byte {byte}, expected 0 or 1")
    return bool(byte)


def _expect_end(buf: bytes, end: int) -> None:
    if len(buf) != end:
        raise WireError(f"payload of {len(buf)} bytes, expected {end}")
