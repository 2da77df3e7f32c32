"""Wire codec: round trips of every message kind, malformed payloads, and a seeded fuzz loop.

The contract of :func:`common.wire.decode` is that anything that is not a valid message of this
wire version raises :class:`WireError` -- never ``struct.error``, ``IndexError``, ``ValueError``
of another type, or a silently wrong message.
"""

from __future__ import annotations

import math
import struct
from dataclasses import replace

import numpy as np
import pytest

from common.wire import (
    DIGEST_MAX,
    MAGIC,
    PLAN_POINTS_MAX,
    PLAN_SHAPE_MAX,
    PLAN_STATUS_MAX,
    VERSION,
    ActuatorCommand,
    Clock,
    FleetCommand,
    FleetMission,
    Kind,
    Message,
    NavState,
    PlanBlock,
    Sample,
    SensorBundle,
    SimStatus,
    Truth,
    VehicleState,
    VehicleStatus,
    WireError,
    decode,
    empty_samples,
    encode,
    encode_bundle,
    encode_neighbours,
    key_actuators,
    key_sensors,
    key_vehicle_alive,
    key_vehicle_status,
    vehicle_from_key,
)

HEADER = struct.Struct("<2sBBHH")


def _bundle(rng: np.random.Generator, *, with_sonar: bool = True, rows: int = 3) -> SensorBundle:
    sonar = rng.uniform(0.5, 80.0, (4, 16)).astype(np.float32)
    sonar[0, :5] = np.nan  # no return
    sonar[3, -1] = np.nan
    return SensorBundle(
        vehicle=3,
        step=1234,
        t=123.4,
        imu=rng.normal(size=(rows, 7)),
        dvl=rng.normal(size=(1, 6)),
        depth=rng.normal(size=(2, 2)),
        ahrs=rng.normal(size=(rows, 3)),
        gps=empty_samples(Sample.GPS),
        usbl=rng.normal(size=(1, 5)),
        sonar_t=123.35 if with_sonar else None,
        sonar=sonar if with_sonar else None,
        answered=(1 << 63) | 0b1011 if with_sonar else 0,  # every bit of the 64-bit mask survives
        neighbours=(_NAV_1, _NAV_64) if with_sonar else (),
    )


_NAV_1 = NavState(1, 41, 4.1, (1.0, -2.0, 5.0), (1.5, 0.1, -0.01), (0.0, 15.0, 0.0), (7 << 16) | 3)
_NAV_64 = NavState(64, 40, 4.0, (-1e3, 2e3, 0.0), (0.0, 0.0, 0.0), (-5.0, 0.0, 0.0), 0xFFFFFFFF)
#: A planned controller's NavState: a map digest and a route plan block.
_PLAN = PlanBlock(owner=0, version=7, item=2, status=1, shape=1, spacing=15.0, leg=1,
                  points=((10.0, -2.5), (95.0, 11.0), (230.0, 0.0)))
_NAV_PLANNED = NavState(2, 41, 4.1, (1.0, -2.0, 5.0), (1.5, 0.1, -0.01), (0.0, 15.0, 0.0), 3,
                        ((55, -3), (-32768, 32767)), _PLAN)


def _empty_bundle() -> SensorBundle:
    e = {n: empty_samples(Sample[n.upper()]) for n in ("imu", "dvl", "depth", "ahrs", "gps", "usbl")}
    return SensorBundle(vehicle=1, step=0, t=0.0, **e)  # type: ignore[arg-type]


#: Header plus the bundle's fixed part: the shortest valid SENSORS payload.
BUNDLE_MIN = len(encode(_empty_bundle()))


def _truth(n: int = 4) -> Truth:
    rng = np.random.default_rng(5)
    return Truth(step=77, t=7.7, eta=rng.normal(size=(n, 5)), nu=rng.normal(size=(n, 5)),
                 tau=rng.normal(size=(n, 5)))


def _all_messages() -> list[Message]:
    rng = np.random.default_rng(1)
    return [
        Clock(step=42, t=4.2, running=True),
        Clock(step=0, t=0.0, running=False),
        ActuatorCommand(vehicle=2, step=41, tau=(15.0, -20.0, 0.5, -1e-3, 10.0)),
        ActuatorCommand(vehicle=5, step=7, tau=(0.0, 0.0, 0.0, 0.0, 0.0), arrived=True),
        ActuatorCommand(vehicle=1, step=41, tau=(1.0, 0.0, 0.0, 0.0, 0.0), state=_NAV_1),
        ActuatorCommand(vehicle=2, step=41, tau=(1.0, 0.0, 0.0, 0.0, 0.0), state=_NAV_PLANNED),
        _NAV_PLANNED,
        NavState(vehicle=4, step=9, t=0.9, position=(1.0, -2.0, 5.0), velocity=(1.5, 0.1, -0.01),
                 offset=(0.0, 15.0, 0.0), flags=3),
        _bundle(rng),
        _bundle(rng, with_sonar=False, rows=0),
        _truth(),
        _truth(0),
        SimStatus(step=7, t=0.7, live=0b1011, dead=0b0100, pid=4_194_304),
        SimStatus(step=0, t=0.0, live=(1 << 64) - 1, dead=0),
        VehicleStatus(vehicle=3, state=VehicleState.SIM_LOST, step=120, mavlink_port=14563, pid=31337),
        VehicleStatus(vehicle=64, state=VehicleState.WAITING, step=-1),
        FleetMission(origin=2, version=7, current=1, start=(1.0, 2.0, 5.0),
                     items=np.array([[0, 6, 16, 1, 1, 0.0, 5.0, 0.0, np.nan, 599000000, 107000000, -5.0, 0],
                                     [1, 2, 178, 0, 1, 1.0, 1.2, -1.0, 0.0, 0, 0, 0.0, 0]])),
        FleetMission(origin=1, version=0, current=0, start=(0.0, 0.0, 0.0), items=np.zeros((0, 13))),
        FleetCommand(origin=4, seq=2, command=192, params=(-1.0, 1.0, 0.0, float("nan"), 59.9, 10.7, -5.0)),
    ]


def _assert_same(a: Message, b: Message) -> None:
    assert type(a) is type(b)
    if isinstance(a, SensorBundle):
        assert isinstance(b, SensorBundle)
        assert (a.vehicle, a.step, a.t, a.sonar_t, a.answered) == (b.vehicle, b.step, b.t, b.sonar_t,
                                                                    b.answered)
        assert a.neighbours == b.neighbours
        for name in ("imu", "dvl", "depth", "ahrs", "gps", "usbl"):
            x, y = getattr(a, name), getattr(b, name)
            assert y.shape == (x.shape[0], empty_samples(Sample[name.upper()]).shape[1]), name
            np.testing.assert_array_equal(y, x, err_msg=name)
        if a.sonar is None:
            assert b.sonar is None
        else:
            assert b.sonar is not None
            assert b.sonar.dtype == np.float32
            np.testing.assert_array_equal(b.sonar, a.sonar)  # NaN == NaN here
            np.testing.assert_array_equal(np.isnan(b.sonar), np.isnan(a.sonar))
    elif isinstance(a, FleetCommand):
        assert isinstance(b, FleetCommand)
        assert (a.origin, a.seq, a.command) == (b.origin, b.seq, b.command)
        np.testing.assert_array_equal(b.params, a.params)
    elif isinstance(a, FleetMission):
        assert isinstance(b, FleetMission)
        assert (a.origin, a.version, a.current, a.start) == (b.origin, b.version, b.current, b.start)
        np.testing.assert_array_equal(b.items, a.items)  # NaN == NaN here: a param may be NaN
    elif isinstance(a, Truth):
        assert isinstance(b, Truth)
        assert (a.step, a.t) == (b.step, b.t)
        for name in ("eta", "nu", "tau"):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
            assert getattr(b, name).shape == getattr(a, name).shape
    else:
        assert a == b


@pytest.mark.parametrize("msg", _all_messages(), ids=lambda m: type(m).__name__)
def test_round_trip(msg: Message) -> None:
    buf = encode(msg)
    assert buf[:2] == MAGIC and buf[2] == VERSION
    out = decode(buf)
    _assert_same(msg, out)
    assert encode(out) == buf


def test_round_trip_covers_every_kind() -> None:
    kinds = {HEADER.unpack_from(encode(m))[2] for m in _all_messages()}
    assert kinds == {k.value for k in Kind}


def test_bundle_answered_mask_round_trips() -> None:
    for mask in (0, 1, 0b1010, (1 << 64) - 1):
        out = decode(encode(replace(_empty_bundle(), answered=mask)))
        assert isinstance(out, SensorBundle)
        assert out.answered == mask


#: Golden payloads of wire VERSION 5 (2: the ActuatorCommand carries the arrival flag; 3: it carries
#: the vehicle's NavState, and a bundle the NavStates relayed to it; 4: SimStatus and VehicleStatus
#: carry the process id; 5: the NavState carries a sonar-map digest and a route plan block).
#: If a layout changes, these fail: bump VERSION with it, so that a peer of
#: the other layout gets WireError("wire version ...") instead of a silently misparsed message.
#: The NavState body of the golden payloads: step 9, t 0.9, position, velocity, offset, flags 0x100.
_GOLDEN_NAV = ("09000000cdccccccccccec3f000000000000f03f00000000000000400000000000001440"
               "000000000000e03f00000000000000000000000000000000000000000000000000000000"
               "00001440000000000000000000010000" "0000")
GOLDEN_V5 = {
    "clock": "534805010000000007000000000000000000e03f01",
    "actuators": "534805030200000009000000000000000000f03f00000000000000c0000000000000e03f"
                 "000000000000000000000000000024400001" + _GOLDEN_NAV,
    "sensors": "534805020300000005000000000000000000e03f0600000000000000" "080100" "0200" + _GOLDEN_NAV,
    "vehicle_status": "5348050703000000" "02" "7800000000000000" "e338" "697a0000",
    "sim_status": "5348050600000000" "07000000" "000000000000e03f" "0b00000000000000" "0400000000000000"
                  "6a7a0000",
}


def test_layout_matches_the_golden_payloads_of_this_version() -> None:
    assert VERSION == 5, "new wire version: replace GOLDEN_V5 with the new layout's payloads"
    nav = NavState(2, 9, 0.9, (1.0, 2.0, 5.0), (0.5, 0.0, 0.0), (0.0, 5.0, 0.0), 1 << 8)
    bundle = replace(_empty_bundle(), vehicle=3, step=5, t=0.5, answered=6, neighbours=(nav,))
    got = {
        "clock": encode(Clock(7, 0.5, True)).hex(),
        "actuators": encode(ActuatorCommand(2, 9, (1.0, -2.0, 0.5, 0.0, 10.0), state=nav)).hex(),
        "sensors": encode(bundle).hex(),
        "vehicle_status": encode(VehicleStatus(3, VehicleState.ACTIVE, 120, 14563, 31337)).hex(),
        "sim_status": encode(SimStatus(7, 0.5, 0b1011, 0b0100, 31338)).hex(),
    }
    assert got == GOLDEN_V5
    for hexed in GOLDEN_V5.values():
        assert encode(decode(bytes.fromhex(hexed))).hex() == hexed


def test_one_neighbours_record_serves_every_bundle_of_a_tick() -> None:
    """The simulator encodes the relayed NavStates once a tick: the same bytes as a bundle's own."""
    bundle = _bundle(np.random.default_rng(3))
    assert encode_bundle(bundle, encode_neighbours(bundle.neighbours)) == encode(bundle)
    out = decode(encode_bundle(replace(bundle, neighbours=()), encode_neighbours([_NAV_64])))
    assert isinstance(out, SensorBundle) and out.neighbours == (_NAV_64,)
    assert encode_neighbours([]) == b""


def test_non_finite_relayed_state_is_rejected() -> None:
    bad = replace(_NAV_1, velocity=(0.0, math.inf, 0.0))
    with pytest.raises(WireError, match="non-finite"):
        decode(encode(replace(_empty_bundle(), neighbours=(bad,))))
    with pytest.raises(WireError, match="non-finite"):
        decode(encode(ActuatorCommand(1, 41, (0.0,) * 5, state=bad)))  # type: ignore[arg-type]


def test_digest_and_plan_are_relayed_with_the_neighbours() -> None:
    out = decode(encode(replace(_empty_bundle(), neighbours=(_NAV_1, _NAV_PLANNED, _NAV_64))))
    assert isinstance(out, SensorBundle) and out.neighbours == (_NAV_1, _NAV_PLANNED, _NAV_64)


@pytest.mark.parametrize("bad, needle", [
    (replace(_NAV_PLANNED, digest=((1, 2),) * (DIGEST_MAX + 1)), "malformed digest"),
    (replace(_NAV_PLANNED, plan=replace(_PLAN, status=PLAN_STATUS_MAX + 1)), "malformed plan"),
    (replace(_NAV_PLANNED, plan=replace(_PLAN, shape=PLAN_SHAPE_MAX + 1)), "malformed plan"),
    (replace(_NAV_PLANNED, plan=replace(_PLAN, leg=3)), "malformed plan"),
    (replace(_NAV_PLANNED, plan=replace(_PLAN, points=())), "malformed plan"),
    (replace(_NAV_PLANNED, plan=replace(_PLAN, points=((0.0, 0.0),) * (PLAN_POINTS_MAX + 1))),
     "malformed plan"),
    (replace(_NAV_PLANNED, plan=replace(_PLAN, spacing=0.0)), "malformed plan"),
    (replace(_NAV_PLANNED, plan=replace(_PLAN, spacing=math.nan)), "malformed plan"),
    (replace(_NAV_PLANNED, plan=replace(_PLAN, points=((0.0, 0.0), (0.0, math.inf)))), "non-finite plan"),
])
def test_malformed_digest_or_plan_is_rejected(bad: NavState, needle: str) -> None:
    relayed = replace(_empty_bundle(), neighbours=(bad,))
    for msg in (bad, ActuatorCommand(2, 41, (0.0,) * 5, state=bad), relayed):
        with pytest.raises(WireError, match=needle):
            decode(encode(msg))  # type: ignore[arg-type]


def test_plan_flag_other_than_zero_or_one_is_rejected() -> None:
    buf = bytearray(encode(_NAV_1))
    buf[-1] = 2  # the plan flag, after a digest of no cells
    with pytest.raises(WireError, match="malformed digest"):
        decode(bytes(buf))


def test_sonar_nan_is_kept_as_nan_and_float32() -> None:
    msg = _bundle(np.random.default_rng(2))
    out = decode(encode(msg))
    assert isinstance(out, SensorBundle) and out.sonar is not None
    assert int(np.isnan(out.sonar).sum()) == 6
    assert out.sonar.shape == (4, 16)


def test_decoded_arrays_do_not_alias_the_buffer() -> None:
    buf = bytearray(encode(_truth()))
    out = decode(bytes(buf))
    assert isinstance(out, Truth)
    out.eta[0, 0] = 1e6  # writable copies
    again = decode(bytes(buf))
    assert isinstance(again, Truth)
    assert again.eta[0, 0] != 1e6


@pytest.mark.parametrize("msg", _all_messages(), ids=lambda m: type(m).__name__)
def test_every_truncation_raises_wire_error(msg: Message) -> None:
    buf = encode(msg)
    for n in range(len(buf)):
        cut = buf[:n]
        if isinstance(msg, SensorBundle) and n >= BUNDLE_MIN:
            # A bundle is a sequence of records: a cut exactly at a record boundary is itself a valid
            # (shorter) bundle. Every other cut must be rejected.
            try:
                out = decode(cut)
            except WireError:
                continue
            assert isinstance(out, SensorBundle)
            assert encode(out) == cut
            continue
        with pytest.raises(WireError):
            decode(cut)


def test_bad_magic() -> None:
    buf = bytearray(encode(Clock(1, 0.1)))
    buf[0:2] = b"XX"
    with pytest.raises(WireError, match="magic"):
        decode(bytes(buf))


@pytest.mark.parametrize("version", [0, VERSION + 1, 255])
def test_wrong_version(version: int) -> None:
    buf = bytearray(encode(Clock(1, 0.1)))
    buf[2] = version
    with pytest.raises(WireError, match="version"):
        decode(bytes(buf))


@pytest.mark.parametrize("kind", [0, 10, 200, 255])
def test_unknown_kind(kind: int) -> None:
    buf = bytearray(encode(Clock(1, 0.1)))
    buf[3] = kind
    with pytest.raises(WireError, match="kind"):
        decode(bytes(buf))


def test_unknown_sample_type_in_bundle() -> None:
    buf = encode(_bundle(np.random.default_rng(3), with_sonar=False)) + struct.pack("<BH", 99, 1)
    with pytest.raises(WireError, match="sample type"):
        decode(buf)


@pytest.mark.parametrize(
    "msg", [m for m in _all_messages() if not isinstance(m, SensorBundle)], ids=lambda m: type(m).__name__
)
@pytest.mark.parametrize("extra", [b"\x00", b"\x01\x02\x03", bytes(64)])
def test_trailing_bytes(msg: Message, extra: bytes) -> None:
    with pytest.raises(WireError, match="bytes"):
        decode(encode(msg) + extra)


def test_trailing_partial_record_in_bundle() -> None:
    buf = encode(_bundle(np.random.default_rng(4)))
    for extra in (b"\x01", b"\x01\x05\x00", b"\x01\x01\x00" + bytes(7 * 8 - 1)):
        with pytest.raises(WireError):
            decode(buf + extra)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("dof", [0, 4])
def test_non_finite_actuator_is_rejected(bad: float, dof: int) -> None:
    tau = [1.0, 2.0, 3.0, 4.0, 5.0]
    tau[dof] = bad
    buf = encode(ActuatorCommand(1, 5, tuple(tau)))  # type: ignore[arg-type]
    with pytest.raises(WireError, match="non-finite"):
        decode(buf)


def test_unknown_vehicle_state_is_rejected() -> None:
    buf = bytearray(encode(VehicleStatus(2, VehicleState.ACTIVE, 5)))
    buf[8] = 99
    with pytest.raises(WireError, match="vehicle state"):
        decode(bytes(buf))


def test_non_finite_nav_state_is_rejected() -> None:
    buf = encode(NavState(1, 2, 0.2, (0.0, math.nan, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    with pytest.raises(WireError, match="non-finite"):
        decode(buf)


def test_vehicle_from_key() -> None:
    assert vehicle_from_key("shoal/vehicle/12/actuators") == 12
    for key in ("shoal/sim/clock", "shoal/vehicle", "shoal/vehicle/x/nav"):
        with pytest.raises(WireError):
            vehicle_from_key(key)


def test_vehicle_from_key_with_prefix_containing_vehicle() -> None:
    for prefix in ("fleet/vehicle", "vehicle", "a/vehicle/7/b"):
        assert vehicle_from_key(key_sensors(3, prefix)) == 3
        assert vehicle_from_key(key_actuators(4, prefix)) == 4
        assert vehicle_from_key(key_vehicle_status(5, prefix)) == 5
        assert vehicle_from_key(key_vehicle_alive(6, prefix)) == 6
    with pytest.raises(WireError):
        vehicle_from_key("fleet/vehicle/2/other")


# ------------------------------------------------------------------------------------------- fuzz
#
# Every accepted payload must be exactly what encode() writes for the decoded message (the decoder
# ignores no byte and misreads none), and satisfy its kind's invariants; everything else must raise
# WireError. The fuzz reaches each kind's payload decoder: valid frames of every kind, mutated after
# the header, and random bodies behind a valid header.

#: Rejections by the header checks: a payload rejected with one of these never reached a decoder.
_HEADER_REJECTIONS = ("bad magic", "wire version", "unknown message kind")


def _floats(rng: np.random.Generator, n: int) -> tuple[float, ...]:
    return tuple(float(x) for x in rng.normal(0.0, 100.0, n))


def _random_nav(rng: np.random.Generator, vehicle: int | None = None) -> NavState:
    xs = _floats(rng, 9)
    return NavState(int(rng.integers(1, 65)) if vehicle is None else vehicle, int(rng.integers(0, 2**32)),
                    float(rng.uniform(0, 1e4)), xs[0:3], xs[3:6], xs[6:9],  # type: ignore[arg-type]
                    int(rng.integers(0, 2**32)))


def _random_bundle(rng: np.random.Generator) -> SensorBundle:
    rows = {name: rng.normal(size=(int(rng.integers(0, 3)), empty_samples(Sample[name.upper()]).shape[1]))
            for name in ("imu", "dvl", "depth", "ahrs", "gps", "usbl")}
    scan = rng.random() < 0.5
    sonar = rng.uniform(0.5, 80.0, (int(rng.integers(0, 4)), int(rng.integers(0, 9)))).astype(np.float32)
    return SensorBundle(int(rng.integers(1, 65)), int(rng.integers(0, 2**32)), float(rng.uniform(0, 1e4)),
                        sonar_t=float(rng.uniform(0, 1e4)) if scan else None, sonar=sonar if scan else None,
                        answered=int(rng.integers(0, 2**63)) * 2 + int(rng.integers(0, 2)),
                        neighbours=tuple(_random_nav(rng) for _ in range(int(rng.integers(0, 3)))),
                        **rows)  # type: ignore[arg-type]


def _random_message(kind: Kind, rng: np.random.Generator) -> Message:
    """A valid message of ``kind`` with random field values."""
    vehicle = int(rng.integers(1, 65))
    if kind is Kind.CLOCK:
        return Clock(int(rng.integers(0, 2**32)), float(rng.uniform(0, 1e4)), bool(rng.integers(0, 2)))
    if kind is Kind.SENSORS:
        return _random_bundle(rng)
    if kind is Kind.ACTUATORS:
        state = _random_nav(rng, vehicle) if rng.random() < 0.5 else None
        return ActuatorCommand(vehicle, int(rng.integers(0, 2**32)), _floats(rng, 5),  # type: ignore[arg-type]
                               bool(rng.integers(0, 2)), state)
    if kind is Kind.NAV:
        return _random_nav(rng)
    if kind is Kind.TRUTH:
        n = int(rng.integers(0, 4))
        return Truth(int(rng.integers(0, 2**32)), float(rng.uniform(0, 1e4)), rng.normal(size=(n, 5)),
                     rng.normal(size=(n, 5)), rng.normal(size=(n, 5)))
    if kind is Kind.STATUS:
        return SimStatus(int(rng.integers(0, 2**32)), float(rng.uniform(0, 1e4)), int(rng.integers(0, 2**63)),
                         int(rng.integers(0, 2**63)), int(rng.integers(0, 2**32)))
    if kind is Kind.VEHICLE_STATUS:
        return VehicleStatus(vehicle, VehicleState(int(rng.integers(0, len(VehicleState)))),
                             int(rng.integers(-1, 2**40)), int(rng.integers(0, 2**16)),
                             int(rng.integers(0, 2**32)))
    if kind is Kind.MISSION:
        items = rng.normal(0.0, 1e3, (int(rng.integers(0, 4)), 13))
        items[rng.random(items.shape) < 0.2] = np.nan
        items[:, [0, 1, 2, 3, 4, 9, 10, 12]] = np.nan_to_num(items[:, [0, 1, 2, 3, 4, 9, 10, 12]])
        return FleetMission(vehicle, int(rng.integers(0, 2**63)), int(rng.integers(0, 2**32)),
                            _floats(rng, 3), items)  # type: ignore[arg-type]
    assert kind is Kind.COMMAND, f"no random {kind.name} message: add one to _random_message"
    params = [math.nan if rng.random() < 0.2 else x for x in _floats(rng, 7)]
    return FleetCommand(vehicle, int(rng.integers(0, 2**32)), int(rng.integers(0, 2**16)),
                        tuple(params))  # type: ignore[arg-type]


def _finite_nav(state: NavState) -> bool:
    return all(math.isfinite(x) for x in (*state.position, *state.velocity, *state.offset))


def _assert_invariants(kind: Kind, msg: Message) -> None:
    """What a decoded message of ``kind`` guarantees a receiver, beyond its bytes."""
    expected = {Kind.CLOCK: Clock, Kind.SENSORS: SensorBundle, Kind.ACTUATORS: ActuatorCommand,
                Kind.NAV: NavState, Kind.TRUTH: Truth, Kind.STATUS: SimStatus,
                Kind.VEHICLE_STATUS: VehicleStatus, Kind.MISSION: FleetMission, Kind.COMMAND: FleetCommand}
    assert type(msg) is expected[kind]
    if isinstance(msg, NavState):
        assert _finite_nav(msg)
    elif isinstance(msg, ActuatorCommand):
        assert len(msg.tau) == 5 and all(math.isfinite(x) for x in msg.tau)
        assert msg.state is None or (_finite_nav(msg.state) and msg.state.vehicle == msg.vehicle)
    elif isinstance(msg, VehicleStatus):
        assert isinstance(msg.state, VehicleState)
    elif isinstance(msg, FleetMission):
        assert msg.items.shape[1:] == (13,) and msg.items.dtype == np.float64
        assert np.isfinite(msg.items[:, [0, 1, 2, 3, 4, 9, 10, 12]]).all() and np.isfinite(msg.start).all()
    elif isinstance(msg, Truth):
        assert msg.eta.shape == msg.nu.shape == msg.tau.shape == (msg.eta.shape[0], 5)
    elif isinstance(msg, SensorBundle):
        for name in ("imu", "dvl", "depth", "ahrs", "gps", "usbl"):
            rows = getattr(msg, name)
            assert rows.dtype == np.float64
            assert rows.shape[1:] == empty_samples(Sample[name.upper()]).shape[1:]
            assert rows.flags.writeable  # a copy, not a view of the receive buffer
        assert (msg.sonar is None) == (msg.sonar_t is None)
        assert msg.sonar is None or (msg.sonar.dtype == np.float32 and msg.sonar.ndim == 2)
        assert all(_finite_nav(n) for n in msg.neighbours)


class _Outcomes:
    """Per kind: how many fuzzed payloads decoded, and how many a payload decoder rejected."""

    def __init__(self) -> None:
        self.decoded = dict.fromkeys(Kind, 0)
        self.rejected = dict.fromkeys(Kind, 0)

    def check(self, buf: bytes) -> None:
        """Decode ``buf``: a WireError, or a message of the header's kind that re-encodes to ``buf``."""
        kind = Kind(buf[3])
        try:
            msg = decode(buf)
        except WireError as exc:
            if not str(exc).startswith(_HEADER_REJECTIONS):
                self.rejected[kind] += 1
            return
        _assert_invariants(kind, msg)
        assert encode(msg) == buf, (kind, buf.hex())
        self.decoded[kind] += 1

    def assert_every_decoder_reached(self) -> None:
        assert all(self.decoded.values()) and all(self.rejected.values()), (self.decoded, self.rejected)


def _mutate(buf: bytearray, rng: np.random.Generator) -> bytearray:
    """One to three edits after the header: a byte, a bit, a count or length field, a float, the
    end cut or extended, a byte inserted or deleted."""
    for _ in range(int(rng.integers(1, 4))):
        if len(buf) <= HEADER.size:
            buf += rng.integers(0, 256, int(rng.integers(1, 16)), dtype=np.uint8).tobytes()
            continue
        pos = int(rng.integers(HEADER.size, len(buf)))
        op = int(rng.integers(0, 8))
        if op == 0:
            buf[pos] = int(rng.integers(0, 256))
        elif op == 1:
            buf[pos] ^= 1 << int(rng.integers(0, 8))
        elif op == 2 and pos + 2 <= len(buf):  # a 16-bit count or length: small, off by one, or huge
            value = int(rng.choice([0, 1, 2, 3, 0xFFFF, int.from_bytes(buf[pos:pos + 2], "little") + 1]))
            buf[pos:pos + 2] = (value & 0xFFFF).to_bytes(2, "little")
        elif op == 3 and pos + 8 <= len(buf):
            special = float(rng.choice([math.nan, math.inf, -math.inf, 0.0, 1e300]))
            buf[pos:pos + 8] = struct.pack("<d", special)
        elif op == 4:
            del buf[pos:]
        elif op == 5:
            buf += rng.integers(0, 256, int(rng.integers(1, 16)), dtype=np.uint8).tobytes()
        elif op == 6:
            buf.insert(pos, int(rng.integers(0, 256)))
        else:
            del buf[pos]
    return buf


def test_fuzz_mutated_frames_of_every_kind() -> None:
    rng = np.random.default_rng(11)
    frames = [encode(_random_message(kind, rng)) for kind in Kind for _ in range(12)]
    frames += [encode(m) for m in _all_messages()]
    outcomes = _Outcomes()
    for i in range(3000):
        outcomes.check(bytes(_mutate(bytearray(frames[i % len(frames)]), rng)))
    outcomes.assert_every_decoder_reached()


def _random_records(rng: np.random.Generator) -> bytes:
    """A SENSORS body: random record types (an unknown one now and then) with consistent or random
    sizes, in random order."""
    out = bytearray(rng.integers(0, 256, 20, dtype=np.uint8).tobytes())
    for _ in range(int(rng.integers(0, 4))):
        rec = int(rng.integers(0, 10))
        count = int(rng.integers(0, 3))
        if rec in _SAMPLE_SIZE:
            size = count * _SAMPLE_SIZE[rec]
        elif rec == Sample.SONAR:
            size = 12 + 4 * int(rng.integers(0, 4))
            count = 1
        elif rec == Sample.NEIGHBOURS:
            size = count * 86
        else:
            size = int(rng.integers(0, 40))
        out += struct.pack("<BH", rec, count) + rng.integers(0, 256, size, dtype=np.uint8).tobytes()
    return bytes(out)


#: Bytes per row of each sample record.
_SAMPLE_SIZE = {int(k): 8 * empty_samples(k).shape[1] for k in Sample
                if k not in (Sample.SONAR, Sample.NEIGHBOURS)}
#: Body sizes of the fixed-size kinds; for the others, the size of the fixed part and of one row.
_FIXED = {Kind.CLOCK: 13, Kind.NAV: 90, Kind.STATUS: 32, Kind.VEHICLE_STATUS: 15, Kind.COMMAND: 62,
          Kind.ACTUATORS: 46}
_ROWS = {Kind.TRUTH: (14, 12, 120), Kind.MISSION: (38, 36, 104)}  # fixed part, offset of the count, row


def _random_body(kind: Kind, rng: np.random.Generator) -> bytes:
    """Random bytes behind a valid header, of a length that the kind's decoder can accept at least
    some of the time (its exact size, or a count that matches the length), or of any length."""
    if rng.random() < 0.2:
        return rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8).tobytes()
    if kind is Kind.SENSORS:
        return _random_records(rng)
    if kind in _FIXED:
        size = _FIXED[kind] + (_FIXED[Kind.NAV] * int(rng.integers(0, 2)) if kind is Kind.ACTUATORS else 0)
        body = bytearray(rng.integers(0, 256, size, dtype=np.uint8).tobytes())
        flags = {Kind.CLOCK: (12,), Kind.ACTUATORS: (44, 45)}.get(kind, ())
        for at in flags:  # a flag is 0 or 1 most of the time, so that some bodies decode
            if rng.random() < 0.8:
                body[at] = int(rng.integers(0, 2))
        if kind is Kind.ACTUATORS:
            body[45] = int(size > _FIXED[kind]) if rng.random() < 0.8 else body[45]
        if kind is Kind.VEHICLE_STATUS and rng.random() < 0.8:
            body[0] = int(rng.integers(0, len(VehicleState)))
        nav_at = {Kind.NAV: 0, Kind.ACTUATORS: _FIXED[Kind.ACTUATORS]}.get(kind)
        if nav_at is not None and size >= nav_at + _FIXED[Kind.NAV] and rng.random() < 0.8:
            body[nav_at + 88:nav_at + 90] = b"\0\0"  # a NavState without a digest or a plan
        return bytes(body)
    assert kind in _ROWS, f"no random {kind.name} body: add its sizes to _FIXED or _ROWS"
    fixed, at, row = _ROWS[kind]
    count = int(rng.integers(0, 3))
    body = bytearray(rng.integers(0, 256, fixed + count * row, dtype=np.uint8).tobytes())
    body[at:at + 2] = struct.pack("<H", count)
    return bytes(body)


def test_fuzz_random_bodies_behind_a_valid_header_of_every_kind() -> None:
    rng = np.random.default_rng(7)
    outcomes = _Outcomes()
    for i in range(2700):
        kind = Kind(i % len(Kind) + 1)
        vehicle = 0 if kind in (Kind.CLOCK, Kind.STATUS, Kind.TRUTH) else int(rng.integers(1, 65))
        outcomes.check(HEADER.pack(MAGIC, VERSION, kind, vehicle, 0) + _random_body(kind, rng))
    outcomes.assert_every_decoder_reached()


def test_fuzz_header_fields() -> None:
    """Valid bodies behind headers with random fields: each bad field is rejected by its own check,
    and a payload decodes only with every header field as encode writes it."""
    rng = np.random.default_rng(3)
    for i in range(900):
        kind = Kind(i % len(Kind) + 1)
        buf = encode(_random_message(kind, rng))
        magic, version, kind_byte, vehicle, reserved = HEADER.unpack_from(buf)
        fields = [magic, version, kind_byte, vehicle, reserved]
        which = int(rng.integers(0, 5))
        fields[which] = [bytes(rng.integers(0, 256, 2, dtype=np.uint8)), int(rng.integers(0, 256)),
                         int(rng.integers(0, 256)), int(rng.integers(0, 2**16)),
                         int(rng.integers(0, 2**16))][which]
        mutated = HEADER.pack(*fields) + buf[HEADER.size:]
        try:
            msg = decode(mutated)
        except WireError as exc:
            assert mutated != buf
            if which == 0:
                assert str(exc) == "bad magic"
            elif which == 1:
                assert str(exc).startswith("wire version")
            elif which == 4:
                assert "reserved" in str(exc)
            continue
        assert encode(msg) == mutated  # a vehicle id, a kind whose layout fits, or nothing changed


def test_a_repeated_or_reordered_record_is_rejected_not_merged() -> None:
    """A second IMU record would silently replace the first one's rows: rejected, as is any record
    out of encode_bundle's order."""
    rng = np.random.default_rng(8)
    imu = rng.normal(size=(2, 7))
    buf = encode(replace(_empty_bundle(), imu=imu))
    with pytest.raises(WireError, match="repeated or out of order"):
        decode(buf + struct.pack("<BH", Sample.IMU, 1) + rng.normal(size=7).tobytes())
    with pytest.raises(WireError, match="repeated or out of order"):
        decode(encode(replace(_empty_bundle(), depth=rng.normal(size=(1, 2))))
               + struct.pack("<BH", Sample.IMU, 1) + bytes(56))
    with pytest.raises(WireError, match="empty record"):
        decode(encode(_empty_bundle()) + struct.pack("<BH", Sample.DVL, 0))


@pytest.mark.parametrize("msg, at", [(Clock(1, 0.1), 20), (ActuatorCommand(1, 2, (0.0,) * 5), 52),
                                     (ActuatorCommand(1, 2, (0.0,) * 5), 53)])
def test_a_flag_byte_other_than_0_or_1_is_rejected(msg: Message, at: int) -> None:
    buf = bytearray(encode(msg))
    buf[at] = 2
    with pytest.raises(WireError, match="flag byte 2"):
        decode(bytes(buf))


@pytest.mark.parametrize("vehicle, reserved", [(0, 1), (3, 0)])
def test_header_fields_encode_leaves_zero_must_be_zero(vehicle: int, reserved: int) -> None:
    """The reserved field, and the vehicle field of a kind that has no vehicle (CLOCK)."""
    buf = HEADER.pack(MAGIC, VERSION, Kind.CLOCK, vehicle, reserved) + encode(Clock(1, 0.1))[HEADER.size:]
    with pytest.raises(WireError, match="reserved header field"):
        decode(buf)
