"""The vehicle side of the MAVLink mission protocol (vehicle/mavlink/mission_server.py): exact exchanges.

Every message a test sends is packed by a GCS-side ``mavlink.MAVLink`` and decoded by a vehicle-side
one (so the header carries the GCS's system and component ids), and every message the server sends is
packed and decoded again before it is recorded: each exchange is wire-valid MAVLink 2.
"""

from __future__ import annotations

import math
import random
from collections.abc import Hashable
from dataclasses import replace
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.mission_item import MissionItem, has_location
from vehicle.mavlink.mission_server import (
    BROADCAST,
    DEFAULT_COMMANDS,
    NO_MISSION_TOTAL,
    MissionLimits,
    MissionRejectedError,
    MissionServer,
    item_reached_message,
    mission_current_message,
    mission_to_route,
    validate_item,
)

M = mavlink
SYSID = 1
GCS: Hashable = ("127.0.0.1", 14550)
GCS_IDS = (255, 190)
OTHER: Hashable = ("127.0.0.1", 14551)
OTHER_IDS = (245, 190)
LIMITS = MissionLimits(capacity=8, max_depth=50.0)

Sent = tuple[Hashable, str, dict[str, Any]]


# -- test harness ---------------------------------------------------------------------------------------


def fields(msg: mavlink.MAVLink_message) -> dict[str, Any]:
    return {name: getattr(msg, name) for name in msg.get_fieldnames()}


class Recorder:
    """The ``send`` of the server under test: packs, decodes and records every message."""

    def __init__(self) -> None:
        self.vehicle = M.MAVLink(None, srcSystem=SYSID, srcComponent=M.MAV_COMP_ID_AUTOPILOT1)
        self.parser = M.MAVLink(None, srcSystem=GCS_IDS[0], srcComponent=GCS_IDS[1])
        self.sent: list[tuple[Hashable, mavlink.MAVLink_message]] = []

    def __call__(self, msg: mavlink.MAVLink_message, client: Hashable) -> None:
        decoded = self.parser.decode(bytearray(msg.pack(self.vehicle)))
        assert decoded.get_srcSystem() == SYSID
        self.sent.append((client, decoded))

    def take(self) -> list[Sent]:
        out = [(client, m.get_type(), fields(m)) for client, m in self.sent]
        self.sent.clear()
        return out

    def take_messages(self) -> list[mavlink.MAVLink_message]:
        out = [m for _, m in self.sent]
        self.sent.clear()
        return out


class Link:
    """A MissionServer with a recording ``send`` and GCS-side encoders."""

    def __init__(self, limits: MissionLimits = LIMITS, **kwargs: Any) -> None:
        self.rec = Recorder()
        self.missions: list[tuple[MissionItem, ...]] = []
        self.currents: list[int] = []
        kwargs.setdefault("sysid", SYSID)
        self.server = MissionServer(limits, self.rec, on_mission=self.missions.append,
                                    on_current=self.currents.append, **kwargs)
        self.vehicle_in = M.MAVLink(None, srcSystem=SYSID, srcComponent=1)

    def send(self, msg: mavlink.MAVLink_message, now: float = 0.0, client: Hashable = GCS,
             ids: tuple[int, int] = GCS_IDS) -> list[Sent]:
        encoder = M.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
        decoded = self.vehicle_in.decode(bytearray(msg.pack(encoder)))
        assert (decoded.get_srcSystem(), decoded.get_srcComponent()) == ids
        self.server.handle(decoded, client, now)
        return self.rec.take()

    def poll(self, now: float) -> list[Sent]:
        self.server.poll(now)
        return self.rec.take()


def wp(seq: int, lat: float = 47.0, lon: float = 8.0, depth: float = 10.0, *, current: int = 0,
       frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
       params: tuple[float, float, float, float] = (0.0, 2.0, 0.0, 0.0)) -> MissionItem:
    return MissionItem(seq, frame, M.MAV_CMD_NAV_WAYPOINT, current, 1, *params,
                       round(lat * 1e7), round(lon * 1e7), -depth)


def speed(seq: int, p2: float = 1.5, p1: float = 0.0, p3: float = -1.0) -> MissionItem:
    return MissionItem(seq, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, p1, p2, p3, 0.0, 0, 0, 0.0)


def loiter(seq: int, p1: float = 30.0, p3: float = 0.0, p4: float = 0.0) -> MissionItem:
    return MissionItem(seq, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_LOITER_TIME, 0, 1, p1, 0.0, p3, p4,
                       470010000, 80010000, -12.5)


def rtl(seq: int, frame: int = M.MAV_FRAME_MISSION) -> MissionItem:
    return MissionItem(seq, frame, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0)


def mission(n: int = 3) -> list[MissionItem]:
    return [wp(i, 47.0 + 0.001 * i, current=int(i == 0)) for i in range(n)]


def float_item(seq: int, lat: float, lon: float, z: float = -10.0, *,
               frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT, command: int = M.MAV_CMD_NAV_WAYPOINT,
               mission_type: int = 0) -> mavlink.MAVLink_mission_item_message:
    return M.MAVLink_mission_item_message(SYSID, 1, seq, frame, command, 0, 1, 0.0, 2.0, 0.0, 0.0,
                                          lat, lon, z, mission_type)


def count(n: int, mt: int = 0) -> mavlink.MAVLink_mission_count_message:
    return M.MAVLink_mission_count_message(SYSID, 1, n, mt)


def request_int(seq: int, mt: int = 0) -> mavlink.MAVLink_mission_request_int_message:
    return M.MAVLink_mission_request_int_message(SYSID, 1, seq, mt)


def gcs_ack(result: int, mt: int = 0) -> mavlink.MAVLink_mission_ack_message:
    return M.MAVLink_mission_ack_message(SYSID, 1, result, mt)


def to_vehicle(item: MissionItem) -> mavlink.MAVLink_mission_item_int_message:
    return item.to_message(SYSID, 1)


# Expected messages from the vehicle.


def e_request(seq: int, to: Hashable = GCS, ids: tuple[int, int] = GCS_IDS, *, legacy: bool = False) -> Sent:
    return (to, "MISSION_REQUEST" if legacy else "MISSION_REQUEST_INT",
            {"target_system": ids[0], "target_component": ids[1], "seq": seq, "mission_type": 0})


def e_retry(k: int, seq: int = 0) -> Sent:
    """The ``k``-th re-request (1-based) of an upload whose client has sent no item yet: the float
    MISSION_REQUEST and MISSION_REQUEST_INT alternate (the spec's fallback for older clients)."""
    return e_request(seq, legacy=k % 2 == 1)


def e_ack(result: int, mt: int = 0, to: Hashable = GCS, ids: tuple[int, int] = GCS_IDS) -> Sent:
    return (to, "MISSION_ACK", {"target_system": ids[0], "target_component": ids[1], "type": result,
                                "mission_type": mt})


def e_count(n: int, mt: int = 0, to: Hashable = GCS, ids: tuple[int, int] = GCS_IDS) -> Sent:
    return (to, "MISSION_COUNT", {"target_system": ids[0], "target_component": ids[1], "count": n,
                                  "mission_type": mt})


def e_current(seq: int, total: int, state: int = M.MISSION_STATE_NOT_STARTED, mode: int = 0) -> Sent:
    return (BROADCAST, "MISSION_CURRENT", {"seq": seq, "total": total, "mission_state": state,
                                           "mission_mode": mode})


E_NO_MISSION = e_current(0, NO_MISSION_TOTAL, M.MISSION_STATE_NO_MISSION)


def e_item(item: MissionItem, current: int, to: Hashable = GCS, ids: tuple[int, int] = GCS_IDS) -> Sent:
    expected = fields(replace(item, current=current).to_message(*ids))
    return (to, "MISSION_ITEM_INT", expected)


def upload(link: Link, items: list[MissionItem], now: float = 0.0) -> None:
    """A complete, successful upload of ``items``, each step checked."""
    assert link.send(count(len(items)), now) == [e_request(0)]
    for item in items[:-1]:
        assert link.send(to_vehicle(item), now) == [e_request(item.seq + 1)]
    current = next((it.seq for it in items if it.current), 0)
    assert link.send(to_vehicle(items[-1]), now) == [e_ack(M.MAV_MISSION_ACCEPTED),
                                                     e_current(current, len(items),
                                                               mode=link.server.mission_mode)]


# -- upload -----------------------------------------------------------------------------------------------


def test_upload_exchange_requests_each_item_from_the_sender_and_acks_the_last() -> None:
    link = Link()
    items = [wp(0, current=1), speed(1), loiter(2), rtl(3)]
    assert link.send(count(4)) == [e_request(0)]
    assert link.send(to_vehicle(items[0])) == [e_request(1)]
    assert link.send(to_vehicle(items[1])) == [e_request(2)]
    assert link.send(to_vehicle(items[2])) == [e_request(3)]
    assert link.server.items == ()  # not before the last item
    assert link.missions == []
    assert link.send(to_vehicle(items[3])) == [e_ack(M.MAV_MISSION_ACCEPTED), e_current(0, 4)]
    assert link.server.items == tuple(items)
    assert link.server.current == 0
    assert link.missions == [tuple(items)]
    assert link.currents == []
    assert not link.server.busy


def test_upload_requests_go_to_the_uploaders_system_and_component() -> None:
    link = Link()
    ids = (17, 42)
    assert link.send(count(1), client=OTHER, ids=ids) == [e_request(0, to=OTHER, ids=ids)]
    assert link.send(to_vehicle(wp(0)), client=OTHER, ids=ids) == [
        e_ack(M.MAV_MISSION_ACCEPTED, to=OTHER, ids=ids), e_current(0, 1)]


def test_upload_current_is_the_item_flagged_current_else_zero() -> None:
    link = Link()
    items = [wp(0), wp(1, current=1), wp(2)]
    upload(link, items)
    assert link.server.current == 1
    upload(link, [wp(0), wp(1)])
    assert link.server.current == 0


def test_float_mission_item_is_converted_to_degE7() -> None:
    link = Link()
    lat, lon = 47.3977419, -122.0840575
    assert link.send(count(1)) == [e_request(0)]
    msg = float_item(0, lat, lon, -12.5)
    # The float32 on the wire, as the vehicle decodes it.
    wire = M.MAVLink(None).decode(bytearray(msg.pack(M.MAVLink(None, 255, 190))))
    assert link.send(msg) == [e_ack(M.MAV_MISSION_ACCEPTED), e_current(0, 1)]
    (item,) = link.server.items
    assert (item.x, item.y) == (round(wire.x * 1e7), round(wire.y * 1e7))
    # A float32 keeps about 7 digits: at 47 deg its step is 3.8e-6 deg, 38 degE7 (MISSION_ITEM_INT's reason).
    assert abs(item.x - lat * 1e7) < 40 and abs(item.y - lon * 1e7) < 80
    assert (item.frame, item.command, item.z, item.param2) == (M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                               M.MAV_CMD_NAV_WAYPOINT, -12.5, 2.0)


def test_float_conversion_rounds_half_away_from_zero() -> None:
    def x_of(lat: float, frame: int = M.MAV_FRAME_GLOBAL) -> int:
        return MissionItem.from_message(float_item(0, lat, 0.0, frame=frame)).x

    assert x_of(2.5e-7) == 3 and x_of(-2.5e-7) == -3  # round() would give 2 and -2
    assert x_of(4.75e-6) == 48 and x_of(-1.5e-7) == -2
    assert x_of(7.4, frame=M.MAV_FRAME_MISSION) == 7  # not a position: param 5 as an integer, unscaled
    # A command without a position, in a global frame: parameters 5/6 unscaled (as MAVProxy sends them).
    do = float_item(0, 3.0, -2.5, 0.0, frame=M.MAV_FRAME_GLOBAL, command=M.MAV_CMD_DO_CHANGE_SPEED)
    assert (MissionItem.from_message(do).x, MissionItem.from_message(do).y) == (3, -3)
    with pytest.raises(TypeError):
        MissionItem.from_message(count(1))


def test_out_of_order_and_repeated_items_are_dropped_and_the_expected_one_requested() -> None:
    link = Link()
    items = mission(3)
    assert link.send(count(3)) == [e_request(0)]
    assert link.send(to_vehicle(items[1])) == [e_request(0)]  # ahead
    assert link.send(to_vehicle(items[0])) == [e_request(1)]
    assert link.send(to_vehicle(items[0])) == [e_request(1)]  # a repeat: our request was lost
    assert link.send(to_vehicle(items[2])) == [e_request(1)]
    assert link.send(to_vehicle(items[1])) == [e_request(2)]
    assert link.send(to_vehicle(items[2])) == [e_ack(M.MAV_MISSION_ACCEPTED), e_current(0, 3)]
    assert link.server.items == tuple(items)


def test_count_zero_clears_the_mission() -> None:
    link = Link()
    upload(link, mission(2))
    assert link.send(count(0)) == [e_ack(M.MAV_MISSION_ACCEPTED), E_NO_MISSION]
    assert link.server.items == ()
    assert link.missions[-1] == ()


def test_count_beyond_capacity_is_no_space_and_keeps_the_old_mission() -> None:
    link = Link()
    old = mission(2)
    upload(link, old)
    assert link.send(count(LIMITS.capacity + 1)) == [e_ack(M.MAV_MISSION_NO_SPACE)]
    assert link.server.items == tuple(old)
    assert len(link.missions) == 1
    assert not link.server.busy
    assert link.send(count(LIMITS.capacity)) == [e_request(0)]  # the capacity itself fits


def _float_nan_lat(seq: int) -> mavlink.MAVLink_message:
    return float_item(seq, math.nan, 8.0)


def _float_nan_lon(seq: int) -> mavlink.MAVLink_message:
    return float_item(seq, 47.0, math.nan)


def _item(**changes: Any) -> Any:
    return lambda seq: to_vehicle(replace(wp(seq), **changes))


def _of(make: Any, **changes: Any) -> Any:
    return lambda seq: to_vehicle(replace(make(seq), **changes))


REJECTIONS = [
    ("lat above 90", _item(x=900_000_001), M.MAV_MISSION_INVALID_PARAM5_X),
    ("lat below -90", _item(x=-900_000_001), M.MAV_MISSION_INVALID_PARAM5_X),
    ("float lat NaN", _float_nan_lat, M.MAV_MISSION_INVALID_PARAM5_X),
    ("float lat 95", lambda seq: float_item(seq, 95.0, 8.0), M.MAV_MISSION_INVALID_PARAM5_X),
    ("float lat beyond int32", lambda seq: float_item(seq, 500.0, 8.0), M.MAV_MISSION_INVALID_PARAM5_X),
    ("lon above 180", _item(y=1_800_000_001), M.MAV_MISSION_INVALID_PARAM6_Y),
    ("lon below -180", _item(y=-1_800_000_001), M.MAV_MISSION_INVALID_PARAM6_Y),
    ("float lon NaN", _float_nan_lon, M.MAV_MISSION_INVALID_PARAM6_Y),
    ("float lon inf", lambda seq: float_item(seq, 47.0, math.inf), M.MAV_MISSION_INVALID_PARAM6_Y),
    ("z NaN", _item(z=math.nan), M.MAV_MISSION_INVALID_PARAM7),
    ("z above the surface", _item(z=0.5), M.MAV_MISSION_INVALID_PARAM7),
    ("deeper than max_depth", _item(z=-50.5), M.MAV_MISSION_INVALID_PARAM7),
    ("z -inf", _item(z=-math.inf), M.MAV_MISSION_INVALID_PARAM7),
    ("loiter deeper than max_depth", _of(loiter, z=-60.0), M.MAV_MISSION_INVALID_PARAM7),
    ("local frame", _item(frame=M.MAV_FRAME_LOCAL_NED), M.MAV_MISSION_UNSUPPORTED_FRAME),
    ("terrain frame", _item(frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), M.MAV_MISSION_UNSUPPORTED_FRAME),
    ("waypoint in MAV_FRAME_MISSION", _item(frame=M.MAV_FRAME_MISSION), M.MAV_MISSION_UNSUPPORTED_FRAME),
    ("speed in a local frame", _of(speed, frame=M.MAV_FRAME_LOCAL_NED), M.MAV_MISSION_UNSUPPORTED_FRAME),
    ("unsupported command", _item(command=M.MAV_CMD_NAV_LAND), M.MAV_MISSION_UNSUPPORTED),
    ("unknown command", _item(command=31999), M.MAV_MISSION_UNSUPPORTED),
    ("waypoint hold < 0", _item(param1=-1.0), M.MAV_MISSION_INVALID_PARAM1),
    ("waypoint hold NaN", _item(param1=math.nan), M.MAV_MISSION_INVALID_PARAM1),
    ("waypoint radius < 0", _item(param2=-0.5), M.MAV_MISSION_INVALID_PARAM2),
    ("waypoint radius NaN", _item(param2=math.nan), M.MAV_MISSION_INVALID_PARAM2),
    ("waypoint pass radius NaN", _item(param3=math.nan), M.MAV_MISSION_INVALID_PARAM3),
    ("waypoint yaw inf", _item(param4=math.inf), M.MAV_MISSION_INVALID_PARAM4),
    ("loiter time < 0", _of(loiter, param1=-5.0), M.MAV_MISSION_INVALID_PARAM1),
    ("loiter time NaN", _of(loiter, param1=math.nan), M.MAV_MISSION_INVALID_PARAM1),
    ("loiter radius NaN", _of(loiter, param3=math.nan), M.MAV_MISSION_INVALID_PARAM3),
    ("loiter xtrack inf", _of(loiter, param4=-math.inf), M.MAV_MISSION_INVALID_PARAM4),
    ("speed type 4", _of(speed, param1=4.0), M.MAV_MISSION_INVALID_PARAM1),
    ("speed type 0.5", _of(speed, param1=0.5), M.MAV_MISSION_INVALID_PARAM1),
    ("speed 0", _of(speed, param2=0.0), M.MAV_MISSION_INVALID_PARAM2),
    ("speed -3", _of(speed, param2=-3.0), M.MAV_MISSION_INVALID_PARAM2),
    ("speed NaN", _of(speed, param2=math.nan), M.MAV_MISSION_INVALID_PARAM2),
    ("throttle 150", _of(speed, param3=150.0), M.MAV_MISSION_INVALID_PARAM3),
]


@pytest.mark.parametrize(("make", "result"), [(m, r) for _, m, r in REJECTIONS],
                         ids=[name for name, _, _ in REJECTIONS])
def test_invalid_item_ends_the_upload_with_its_result_and_keeps_the_old_mission(make: Any,
                                                                                result: int) -> None:
    link = Link()
    old = [wp(0, 46.0, current=1), wp(1, 46.001)]
    upload(link, old)
    link.server.set_current(1)
    link.rec.take()
    assert link.send(count(3), 1.0) == [e_request(0)]
    assert link.send(to_vehicle(wp(0)), 1.0) == [e_request(1)]
    assert link.send(make(1), 1.0) == [e_ack(result)]
    assert link.server.items == tuple(old)
    assert link.server.current == 1
    assert link.missions == [tuple(old)]
    assert not link.server.busy
    assert link.poll(10.0) == []  # nothing more is requested
    assert link.send(make(1), 10.0) == [e_ack(M.MAV_MISSION_ERROR)]  # no upload now


def test_every_rejection_result_is_exercised() -> None:
    covered = {r for _, _, r in REJECTIONS}
    assert covered == {M.MAV_MISSION_UNSUPPORTED_FRAME, M.MAV_MISSION_UNSUPPORTED,
                       M.MAV_MISSION_INVALID_PARAM1, M.MAV_MISSION_INVALID_PARAM2,
                       M.MAV_MISSION_INVALID_PARAM3, M.MAV_MISSION_INVALID_PARAM4,
                       M.MAV_MISSION_INVALID_PARAM5_X, M.MAV_MISSION_INVALID_PARAM6_Y,
                       M.MAV_MISSION_INVALID_PARAM7}


def test_invalid_first_item_is_rejected_too() -> None:
    link = Link()
    assert link.send(count(1)) == [e_request(0)]
    assert link.send(to_vehicle(replace(wp(0), z=1.0))) == [e_ack(M.MAV_MISSION_INVALID_PARAM7)]
    assert link.server.items == () and link.missions == []


def test_count_from_the_uploader_restarts_the_upload() -> None:
    link = Link()
    assert link.send(count(3)) == [e_request(0)]
    assert link.send(to_vehicle(wp(0, 40.0))) == [e_request(1)]
    assert link.send(count(2)) == [e_request(0)]
    new = [wp(0, 41.0), wp(1, 41.001)]
    assert link.send(to_vehicle(new[0])) == [e_request(1)]
    assert link.send(to_vehicle(new[1])) == [e_ack(M.MAV_MISSION_ACCEPTED), e_current(0, 2)]
    assert link.server.items == tuple(new)


def test_restart_beyond_capacity_ends_the_upload() -> None:
    link = Link()
    assert link.send(count(2)) == [e_request(0)]
    assert link.send(count(99)) == [e_ack(M.MAV_MISSION_NO_SPACE)]
    assert not link.server.busy
    assert link.send(to_vehicle(wp(0))) == [e_ack(M.MAV_MISSION_ERROR)]


def test_another_client_is_denied_while_an_upload_runs() -> None:
    link = Link()
    old = mission(1)
    upload(link, old)
    new = mission(2)
    assert link.send(count(2)) == [e_request(0)]
    denied = [e_ack(M.MAV_MISSION_DENIED, to=OTHER, ids=OTHER_IDS)]
    assert link.send(count(1), client=OTHER, ids=OTHER_IDS) == denied
    assert link.send(to_vehicle(new[0]), client=OTHER, ids=OTHER_IDS) == denied
    assert link.send(M.MAVLink_mission_clear_all_message(SYSID, 1, 0), client=OTHER, ids=OTHER_IDS) == denied
    assert link.send(M.MAVLink_mission_clear_all_message(SYSID, 1, M.MAV_MISSION_TYPE_ALL), client=OTHER,
                     ids=OTHER_IDS) == [e_ack(M.MAV_MISSION_DENIED, M.MAV_MISSION_TYPE_ALL, OTHER, OTHER_IDS)]
    # Same address, another component: another partner.
    assert link.send(count(1), ids=(255, 1)) == [e_ack(M.MAV_MISSION_DENIED, ids=(255, 1))]
    # Downloads are not blocked: they see the old mission.
    assert link.send(M.MAVLink_mission_request_list_message(SYSID, 1, 0), client=OTHER, ids=OTHER_IDS) == [
        e_count(1, to=OTHER, ids=OTHER_IDS)]
    assert link.send(to_vehicle(new[0])) == [e_request(1)]
    assert link.send(to_vehicle(new[1])) == [e_ack(M.MAV_MISSION_ACCEPTED), e_current(0, 2)]
    assert link.server.items == tuple(new)
    # Idle again: the other client may upload.
    assert link.send(count(1), client=OTHER, ids=OTHER_IDS) == [e_request(0, to=OTHER, ids=OTHER_IDS)]


def test_last_item_repeated_after_the_ack_is_acked_again() -> None:
    link = Link()
    items = mission(2)
    upload(link, items)
    assert link.send(to_vehicle(items[1])) == [e_ack(M.MAV_MISSION_ACCEPTED)]  # our ACK was lost
    assert link.missions == [tuple(items)]  # not a second mission
    assert link.send(to_vehicle(items[0])) == [e_ack(M.MAV_MISSION_ERROR)]
    assert link.send(to_vehicle(replace(items[1], z=-20.0))) == [e_ack(M.MAV_MISSION_ERROR)]
    assert link.send(to_vehicle(items[1]), client=OTHER, ids=OTHER_IDS) == [
        e_ack(M.MAV_MISSION_ERROR, to=OTHER, ids=OTHER_IDS)]


def test_last_item_with_a_nan_yaw_repeated_is_acked_again() -> None:
    # NaN (keep the heading) equals NaN in a MissionItem: the repeat is the same item.
    link = Link()
    items = [wp(0, current=1, params=(0.0, 2.0, 0.0, math.nan))]
    upload(link, items)
    assert link.send(to_vehicle(items[0])) == [e_ack(M.MAV_MISSION_ACCEPTED)]


def test_error_ack_from_the_uploader_cancels_silently() -> None:
    link = Link()
    old = mission(1)
    upload(link, old)
    assert link.send(count(2), 1.0) == [e_request(0)]
    assert link.send(gcs_ack(M.MAV_MISSION_ACCEPTED), 1.0) == []  # not an error: the upload goes on
    assert link.server.busy
    assert link.send(gcs_ack(M.MAV_MISSION_OPERATION_CANCELLED), 1.0) == []
    assert not link.server.busy
    assert link.poll(5.0) == []
    assert link.send(to_vehicle(wp(0)), 5.0) == [e_ack(M.MAV_MISSION_ERROR)]
    assert link.server.items == tuple(old)


def test_ack_from_another_client_does_not_cancel() -> None:
    link = Link()
    assert link.send(count(1)) == [e_request(0)]
    assert link.send(gcs_ack(M.MAV_MISSION_ERROR), client=OTHER, ids=OTHER_IDS) == []
    assert link.send(gcs_ack(M.MAV_MISSION_ERROR, mt=M.MAV_MISSION_TYPE_FENCE)) == []
    assert link.server.busy


# -- timeouts -------------------------------------------------------------------------------------------


def test_timeout_re_requests_retries_times_then_cancels_and_keeps_the_old_mission() -> None:
    link = Link()
    old = mission(1)
    upload(link, old)
    assert link.send(count(2), 10.0) == [e_request(0)]
    assert link.poll(10.2) == []
    for k in range(1, 6):
        assert link.poll(10.0 + 0.25 * k - 0.01) == []
        assert link.poll(10.0 + 0.25 * k) == [e_retry(k)]
    assert link.poll(11.49) == []
    assert link.poll(11.5) == [e_ack(M.MAV_MISSION_OPERATION_CANCELLED)]
    assert not link.server.busy
    assert link.poll(20.0) == []
    assert link.server.items == tuple(old)
    assert link.missions == [tuple(old)]


def test_progress_resets_the_retries() -> None:
    link = Link()
    assert link.send(count(2), 0.0) == [e_request(0)]
    assert link.poll(0.25) == [e_retry(1)]
    assert link.send(to_vehicle(wp(0)), 0.375) == [e_request(1)]
    assert link.poll(0.5) == []
    for k in range(1, 6):
        assert link.poll(0.375 + 0.25 * k) == [e_request(1)]
    assert link.poll(1.875) == [e_ack(M.MAV_MISSION_OPERATION_CANCELLED)]


def test_a_re_request_restarts_the_timer() -> None:
    link = Link()
    assert link.send(count(2), 0.0) == [e_request(0)]
    assert link.send(to_vehicle(wp(1)), 0.125) == [e_request(0)]  # out of order: asked again now
    assert link.poll(0.25) == []
    assert link.poll(0.375) == [e_retry(1)]


def test_timeout_and_retries_are_configurable() -> None:
    link = Link(item_timeout=0.5, retries=1)
    assert link.send(count(1), 0.0) == [e_request(0)]
    assert link.poll(0.25) == []
    assert link.poll(0.5) == [e_retry(1)]
    assert link.poll(1.0) == [e_ack(M.MAV_MISSION_OPERATION_CANCELLED)]
    link = Link(retries=0)
    assert link.send(count(1), 0.0) == [e_request(0)]
    assert link.poll(0.25) == [e_ack(M.MAV_MISSION_OPERATION_CANCELLED)]


def test_poll_without_an_upload_sends_nothing() -> None:
    link = Link()
    assert link.poll(0.0) == [] and link.poll(1e9) == []


# -- download -------------------------------------------------------------------------------------------


def test_download_is_stateless_any_order_repeats_and_legacy_requests() -> None:
    link = Link()
    items = [wp(0, current=1), speed(1), loiter(2)]
    upload(link, items)
    assert link.send(M.MAVLink_mission_request_list_message(SYSID, 1, 0)) == [e_count(3)]
    assert link.send(request_int(2)) == [e_item(items[2], 0)]
    assert link.send(request_int(0)) == [e_item(items[0], 1)]
    assert link.send(request_int(2)) == [e_item(items[2], 0)]
    # Legacy MISSION_REQUEST is answered in kind, with a float MISSION_ITEM.
    [(to, kind, got)] = link.send(M.MAVLink_mission_request_message(SYSID, 1, 1, 0))
    assert (to, kind) == (GCS, "MISSION_ITEM")
    assert {k: v for k, v in got.items() if k not in ("x", "y")} == \
        {k: v for k, v in e_item(items[1], 0)[2].items() if k not in ("x", "y")}
    assert link.send(request_int(3)) == [e_ack(M.MAV_MISSION_INVALID_SEQUENCE)]
    assert link.send(M.MAVLink_mission_request_message(SYSID, 1, 9, 0)) == [
        e_ack(M.MAV_MISSION_INVALID_SEQUENCE)]
    assert link.send(gcs_ack(M.MAV_MISSION_ACCEPTED)) == []  # the client's final ACK


def test_download_of_an_empty_mission() -> None:
    link = Link()
    assert link.send(M.MAVLink_mission_request_list_message(SYSID, 1, 0)) == [e_count(0)]
    assert link.send(request_int(0)) == [e_ack(M.MAV_MISSION_INVALID_SEQUENCE)]


def test_download_reports_the_live_current_item() -> None:
    link = Link()
    items = mission(3)
    upload(link, items)
    link.server.set_current(2)
    link.rec.take()
    assert [link.send(request_int(i))[0][2]["current"] for i in range(3)] == [0, 0, 1]


def test_download_during_an_upload_sees_the_old_mission() -> None:
    link = Link()
    old = mission(2)
    upload(link, old)
    assert link.send(count(1)) == [e_request(0)]
    assert link.send(M.MAVLink_mission_request_list_message(SYSID, 1, 0)) == [e_count(2)]
    assert link.send(request_int(1)) == [e_item(old[1], 0)]
    assert link.server.busy


def test_upload_then_download_gives_identical_items() -> None:
    link = Link()
    items = [wp(0, 47.123456, 8.654321, 3.25, current=1, params=(5.0, 1.5, 0.0, math.nan)), speed(1, 0.75),
             loiter(2), wp(3, -33.5, -70.25, 49.0, frame=M.MAV_FRAME_GLOBAL_INT), rtl(4),
             rtl(5, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT)]
    upload(link, items)
    assert link.send(M.MAVLink_mission_request_list_message(SYSID, 1, 0)) == [e_count(len(items))]
    downloaded = []
    for seq in range(len(items)):
        wire = bytearray(request_int(seq).pack(M.MAVLink(None, *GCS_IDS)))
        link.server.handle(link.vehicle_in.decode(wire), GCS, 0.0)
        (msg,) = link.rec.take_messages()
        assert (msg.target_system, msg.target_component) == GCS_IDS
        downloaded.append(MissionItem.from_message(msg))
    assert [replace(d, param4=0.0) for d in downloaded] == [replace(i, param4=0.0) for i in items]
    assert math.isnan(downloaded[0].param4)  # NaN yaw (keep heading mode) survives
    assert [d.param4 for d in downloaded[1:]] == [i.param4 for i in items[1:]]


def test_float_upload_downloads_as_int() -> None:
    link = Link()
    assert link.send(count(1)) == [e_request(0)]
    assert link.send(float_item(0, 47.25, -8.5, -7.0)) == [e_ack(M.MAV_MISSION_ACCEPTED), e_current(0, 1)]
    (reply,) = link.send(request_int(0))
    assert reply[1] == "MISSION_ITEM_INT"
    assert (reply[2]["x"], reply[2]["y"], reply[2]["z"], reply[2]["frame"]) == (
        472_500_000, -85_000_000, -7.0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)


# -- clear, current item, progress ----------------------------------------------------------------------


def test_clear_all_clears_and_acks() -> None:
    link = Link()
    upload(link, mission(2))
    assert link.send(M.MAVLink_mission_clear_all_message(SYSID, 1, 0)) == [
        e_ack(M.MAV_MISSION_ACCEPTED), E_NO_MISSION]
    assert link.server.items == () and link.server.current == 0
    assert link.missions[-1] == ()


def test_clear_all_of_every_type_clears_the_mission() -> None:
    link = Link()
    upload(link, mission(2))
    assert link.send(M.MAVLink_mission_clear_all_message(SYSID, 1, M.MAV_MISSION_TYPE_ALL)) == [
        e_ack(M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_ALL), E_NO_MISSION]
    assert link.server.items == ()


def test_clear_all_from_the_uploader_ends_its_upload() -> None:
    link = Link()
    assert link.send(count(2)) == [e_request(0)]
    assert link.send(M.MAVLink_mission_clear_all_message(SYSID, 1, 0)) == [
        e_ack(M.MAV_MISSION_ACCEPTED), E_NO_MISSION]
    assert not link.server.busy
    assert link.send(to_vehicle(wp(0))) == [e_ack(M.MAV_MISSION_ERROR)]


def test_set_current_broadcasts_mission_current_and_calls_back() -> None:
    link = Link()
    upload(link, mission(3))
    assert link.send(M.MAVLink_mission_set_current_message(SYSID, 1, 2)) == [e_current(2, 3)]
    assert link.server.current == 2
    assert link.currents == [2]
    assert link.send(M.MAVLink_mission_set_current_message(SYSID, 1, 2)) == [e_current(2, 3)]  # again
    assert link.currents == [2, 2]


def test_set_current_out_of_range_broadcasts_statustext() -> None:
    link = Link()
    upload(link, mission(3))
    assert link.send(M.MAVLink_mission_set_current_message(SYSID, 1, 3)) == [
        (BROADCAST, "STATUSTEXT", {"severity": M.MAV_SEVERITY_ERROR,
                                   "text": "Mission: no item 3 (mission has 3)", "id": 0, "chunk_seq": 0})]
    assert link.server.current == 0
    assert link.currents == []
    empty = Link()
    (reply,) = empty.send(M.MAVLink_mission_set_current_message(SYSID, 1, 0))
    assert reply[1] == "STATUSTEXT" and empty.currents == []


def test_set_current_by_the_owner_broadcasts_without_callback() -> None:
    link = Link()
    upload(link, mission(3))
    assert link.server.set_current(1)
    assert link.rec.take() == [e_current(1, 3)]
    assert not link.server.set_current(3)
    assert link.rec.take() == []
    assert link.currents == []


def test_mission_current_reports_the_executors_state() -> None:
    link = Link()
    assert fields(link.server.current_message()) == E_NO_MISSION[2]
    upload(link, mission(2))
    link.server.mission_state = M.MISSION_STATE_ACTIVE
    link.server.mission_mode = 1
    assert fields(link.server.current_message()) == e_current(0, 2, M.MISSION_STATE_ACTIVE, 1)[2]
    upload(link, mission(3))  # a new mission has not started; the mode is the executor's
    assert fields(link.server.current_message()) == e_current(0, 3, M.MISSION_STATE_NOT_STARTED, 1)[2]
    link.server.mission_state = M.MISSION_STATE_COMPLETE
    link.server.load(mission(1))
    assert link.server.mission_state == M.MISSION_STATE_NOT_STARTED


def test_reached_broadcasts_mission_item_reached() -> None:
    link = Link()
    upload(link, mission(2))
    link.server.reached(1)
    assert link.rec.take() == [(BROADCAST, "MISSION_ITEM_REACHED", {"seq": 1})]
    with pytest.raises(ValueError, match="no item 2"):
        link.server.reached(2)


def test_builders() -> None:
    assert fields(mission_current_message(3, 7, M.MISSION_STATE_PAUSED, 2)) == {
        "seq": 3, "total": 7, "mission_state": M.MISSION_STATE_PAUSED, "mission_mode": 2}
    assert fields(item_reached_message(4)) == {"seq": 4}
    msg = wp(2, current=1).to_message(255, 190)
    assert msg.get_type() == "MISSION_ITEM_INT"
    assert (msg.target_system, msg.target_component, msg.seq, msg.x, msg.current) == (
        255, 190, 2, 470_000_000, 1)


# -- fence, rally, other mission types -----------------------------------------------------------------


@pytest.mark.parametrize("mt", [M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY])
def test_fence_and_rally_are_empty_and_refuse_uploads(mt: int) -> None:
    link = Link()
    old = mission(2)
    upload(link, old)
    assert link.send(M.MAVLink_mission_request_list_message(SYSID, 1, mt)) == [e_count(0, mt)]
    assert link.send(request_int(0, mt)) == [e_ack(M.MAV_MISSION_INVALID_SEQUENCE, mt)]
    assert link.send(M.MAVLink_mission_request_message(SYSID, 1, 0, mt)) == [
        e_ack(M.MAV_MISSION_INVALID_SEQUENCE, mt)]
    assert link.send(count(3, mt)) == [e_ack(M.MAV_MISSION_UNSUPPORTED, mt)]
    assert link.send(to_vehicle(replace(wp(0), mission_type=mt))) == [e_ack(M.MAV_MISSION_UNSUPPORTED, mt)]
    assert link.send(count(0, mt)) == [e_ack(M.MAV_MISSION_ACCEPTED, mt)]  # emptying them: true already
    assert link.send(M.MAVLink_mission_clear_all_message(SYSID, 1, mt)) == [e_ack(M.MAV_MISSION_ACCEPTED, mt)]
    assert link.server.items == tuple(old)
    assert link.missions == [tuple(old)]


def test_fence_traffic_does_not_disturb_a_mission_upload() -> None:
    link = Link()
    items = mission(2)
    fence = M.MAV_MISSION_TYPE_FENCE
    assert link.send(count(2)) == [e_request(0)]
    assert link.send(M.MAVLink_mission_request_list_message(SYSID, 1, fence)) == [e_count(0, fence)]
    assert link.send(float_item(0, 47.0, 8.0, mission_type=fence)) == [
        e_ack(M.MAV_MISSION_UNSUPPORTED, fence)]
    assert link.send(to_vehicle(items[0])) == [e_request(1)]
    assert link.send(to_vehicle(items[1])) == [e_ack(M.MAV_MISSION_ACCEPTED), e_current(0, 2)]


def test_unknown_mission_types_are_unsupported() -> None:
    link = Link()
    for mt in (7, M.MAV_MISSION_TYPE_ALL):
        assert link.send(M.MAVLink_mission_request_list_message(SYSID, 1, mt)) == [
            e_ack(M.MAV_MISSION_UNSUPPORTED, mt)]
        assert link.send(count(1, mt)) == [e_ack(M.MAV_MISSION_UNSUPPORTED, mt)]
        assert link.send(request_int(0, mt)) == [e_ack(M.MAV_MISSION_UNSUPPORTED, mt)]
    assert link.send(M.MAVLink_mission_clear_all_message(SYSID, 1, 7)) == [
        e_ack(M.MAV_MISSION_UNSUPPORTED, 7)]


# -- addressing -----------------------------------------------------------------------------------------


def _addressed(kind: str, system: int, component: int) -> mavlink.MAVLink_message:
    return {
        "count": lambda: mavlink.MAVLink_mission_count_message(system, component, 1, 0),
        "request_list": lambda: mavlink.MAVLink_mission_request_list_message(system, component, 0),
        "request_int": lambda: mavlink.MAVLink_mission_request_int_message(system, component, 0, 0),
        "clear_all": lambda: mavlink.MAVLink_mission_clear_all_message(system, component, 0),
        "set_current": lambda: mavlink.MAVLink_mission_set_current_message(system, component, 0),
        "item": lambda: wp(0).to_message(system, component),
    }[kind]()


KINDS = ["count", "request_list", "request_int", "clear_all", "set_current", "item"]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("target", [(2, 1), (SYSID, 5), (0, 2)])
def test_messages_for_another_system_or_component_are_ignored(kind: str, target: tuple[int, int]) -> None:
    link = Link()
    upload(link, mission(1))
    assert link.send(_addressed(kind, *target)) == []
    assert link.server.items == tuple(mission(1)) and not link.server.busy and link.currents == []


@pytest.mark.parametrize("target", [(SYSID, 1), (0, 0), (SYSID, 0), (SYSID, M.MAV_COMP_ID_MISSIONPLANNER)])
def test_broadcast_and_mission_planner_targets_are_accepted(target: tuple[int, int]) -> None:
    link = Link()
    assert link.send(_addressed("request_list", *target)) == [e_count(0)]
    assert link.send(_addressed("count", *target)) == [e_request(0)]


def test_without_a_sysid_every_system_is_accepted() -> None:
    link = Link(sysid=None)
    assert link.send(_addressed("request_list", 42, 1)) == [e_count(0)]


def test_unrelated_messages_are_ignored() -> None:
    link = Link()
    link.server.handle(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), GCS, 0.0)
    link.server.handle(M.MAVLink_command_long_message(SYSID, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), GCS, 0.0)
    assert link.rec.take() == []


# -- validation, load, limits ---------------------------------------------------------------------------


ACCEPTED = [
    ("surface", replace(wp(0), z=0.0)),
    ("at max_depth", replace(wp(0), z=-50.0)),
    ("lat/lon at the limits", replace(wp(0), x=900_000_000, y=-1_800_000_000)),
    ("lat/lon 0", replace(wp(0), x=0, y=0)),
    ("waypoint yaw NaN", replace(wp(0), param4=math.nan)),
    ("waypoint zeros", replace(wp(0), param1=0.0, param2=0.0, param3=-3.0)),
    ("waypoint MSL frame", replace(wp(0), frame=M.MAV_FRAME_GLOBAL)),
    ("waypoint relative frame", replace(wp(0), frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT)),
    ("speed no change", speed(0, -1.0)),
    ("speed default", speed(0, -2.0, p3=-2.0)),
    ("speed ground, throttle 100", speed(0, 2.0, p1=1.0, p3=100.0)),
    ("speed in a global frame", replace(speed(0), frame=M.MAV_FRAME_GLOBAL_INT)),
    ("loiter xtrack NaN", loiter(0, p4=math.nan)),
    ("loiter counter-clockwise", loiter(0, p3=-5.0)),
    ("rtl", rtl(0)),
    ("rtl in a global frame ignores x/y/z", replace(rtl(0, M.MAV_FRAME_GLOBAL_INT), x=2_000_000_000, z=5.0)),
]


@pytest.mark.parametrize("item", [i for _, i in ACCEPTED], ids=[n for n, _ in ACCEPTED])
def test_validate_item_accepts(item: MissionItem) -> None:
    assert validate_item(item, LIMITS) == M.MAV_MISSION_ACCEPTED


def test_validate_item_limits_and_representability() -> None:
    no_rtl = MissionLimits(capacity=4, max_depth=50.0, commands=frozenset({M.MAV_CMD_NAV_WAYPOINT}))
    assert validate_item(rtl(0), no_rtl) == M.MAV_MISSION_UNSUPPORTED
    shallow = MissionLimits(capacity=4, max_depth=5.0)
    assert validate_item(wp(0, depth=5.0), shallow) == M.MAV_MISSION_ACCEPTED
    assert validate_item(wp(0, depth=5.5), shallow) == M.MAV_MISSION_INVALID_PARAM7
    assert validate_item(replace(wp(0), mission_type=1), LIMITS) == M.MAV_MISSION_UNSUPPORTED
    # What MISSION_ITEM_INT cannot carry is no MissionItem at all: refused when it is made.
    for bad in ({"param4": 1e39}, {"x": 2**31}, {"y": -(2**31) - 1}, {"z": -1e39}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            replace(speed(0), **bad)
    assert validate_item(replace(speed(0), z=math.nan), LIMITS) == M.MAV_MISSION_ACCEPTED  # reserved


def test_has_location_follows_common_xml() -> None:
    assert has_location(M.MAV_CMD_NAV_WAYPOINT) and has_location(M.MAV_CMD_NAV_LOITER_TIME)
    assert not has_location(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) and not has_location(M.MAV_CMD_DO_CHANGE_SPEED)
    assert not has_location(31999)
    expected = {M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                M.MAV_CMD_DO_CHANGE_SPEED}
    assert expected == DEFAULT_COMMANDS


def test_load_sets_the_mission_silently() -> None:
    link = Link()
    items = mission(3)
    link.server.load(items, current=2)
    assert link.server.items == tuple(items) and link.server.current == 2
    assert link.rec.take() == [] and link.missions == [] and link.currents == []
    link.server.load([])
    assert link.server.items == () and link.server.current == 0


@pytest.mark.parametrize(("items", "current", "result"), [
    (mission(9), 0, M.MAV_MISSION_NO_SPACE),
    ([wp(0), wp(2)], 0, M.MAV_MISSION_INVALID_SEQUENCE),
    (mission(2), 2, M.MAV_MISSION_INVALID_SEQUENCE),
    (mission(2), -1, M.MAV_MISSION_INVALID_SEQUENCE),
    ([], 1, M.MAV_MISSION_INVALID_SEQUENCE),
    ([wp(0), replace(wp(1), z=3.0)], 0, M.MAV_MISSION_INVALID_PARAM7),
    ([replace(wp(0), command=M.MAV_CMD_NAV_LAND)], 0, M.MAV_MISSION_UNSUPPORTED),
])
def test_load_rejects_with_the_upload_result(items: list[MissionItem], current: int, result: int) -> None:
    link = Link()
    old = mission(1)
    link.server.load(old)
    with pytest.raises(ValueError) as info:
        link.server.load(items, current)
    assert isinstance(info.value, MissionRejectedError) and info.value.result == result
    assert link.server.items == tuple(old)


def test_load_during_an_upload_is_replaced_when_the_upload_completes() -> None:
    link = Link()
    assert link.send(count(1)) == [e_request(0)]
    link.server.load(mission(2))
    assert link.send(to_vehicle(wp(0, 40.0))) == [e_ack(M.MAV_MISSION_ACCEPTED), e_current(0, 1)]
    assert link.server.items == (wp(0, 40.0),)


def test_limits_and_server_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="capacity"):
        MissionLimits(capacity=-1, max_depth=10.0)
    with pytest.raises(ValueError, match="capacity"):
        MissionLimits(capacity=70000, max_depth=10.0)
    with pytest.raises(ValueError, match="max_depth"):
        MissionLimits(capacity=1, max_depth=math.nan)
    with pytest.raises(ValueError, match="max_depth"):
        MissionLimits(capacity=1, max_depth=-1.0)
    assert MissionLimits(capacity=0, max_depth=math.inf).commands == DEFAULT_COMMANDS
    with pytest.raises(ValueError, match="item_timeout"):
        MissionServer(LIMITS, Recorder(), item_timeout=0.0)
    with pytest.raises(ValueError, match="retries"):
        MissionServer(LIMITS, Recorder(), retries=-1)


def test_capacity_zero_still_clears() -> None:
    link = Link(MissionLimits(capacity=0, max_depth=10.0))
    assert link.send(count(1)) == [e_ack(M.MAV_MISSION_NO_SPACE)]
    assert link.send(count(0)) == [e_ack(M.MAV_MISSION_ACCEPTED), E_NO_MISSION]


def test_mission_to_route_gives_ned_of_the_positional_items() -> None:
    items = [wp(0, 47.0, 8.0, 10.0), speed(1), wp(2, 47.001, 8.0, 20.0), rtl(3)]
    route = mission_to_route(items, 47.0, 8.0)
    assert len(route) == 2
    assert route[0] == pytest.approx((0.0, 0.0, 10.0), abs=1e-6)
    n, e, d = route[1]
    assert n == pytest.approx(111.2, abs=0.5) and e == pytest.approx(0.0, abs=1e-3)
    assert d == pytest.approx(20.0, abs=0.01)


# -- property: a rejected upload never changes the mission ----------------------------------------------


def _invalid_variant(rng: random.Random, seq: int) -> tuple[mavlink.MAVLink_message, int]:
    _, make, result = rng.choice(REJECTIONS)
    return make(seq), result


def _random_valid(rng: random.Random, seq: int) -> MissionItem:
    kind = rng.randrange(4)
    if kind == 0:
        return wp(seq, rng.uniform(-89.0, 89.0), rng.uniform(-179.0, 179.0), rng.choice([0.0, 3.5, 50.0]))
    if kind == 1:
        return speed(seq, rng.choice([0.5, 1.25, -1.0]))
    if kind == 2:
        return loiter(seq, rng.choice([0.0, 15.0]))
    return rtl(seq)


ENDINGS = ("invalid", "no_space", "timeout", "cancel", "denied_then_invalid")


@pytest.mark.parametrize("seed", range(8))
def test_property_a_rejected_upload_never_changes_items(seed: int) -> None:
    rng = random.Random(seed)
    endings = dict.fromkeys(ENDINGS, 0)
    for _trial in range(40):
        link = Link()
        old = [_random_valid(rng, i) for i in range(rng.randrange(0, LIMITS.capacity + 1))]
        link.server.load(old, current=rng.randrange(len(old)) if old else 0)
        old_current = link.server.current
        now = 0.0
        n = rng.randrange(1, LIMITS.capacity + 1)
        ending = rng.choice(ENDINGS)
        endings[ending] += 1
        if ending == "no_space":
            replies = link.send(count(rng.randrange(LIMITS.capacity + 1, 0x10000)), now)
            assert replies == [e_ack(M.MAV_MISSION_NO_SPACE)]
        else:
            assert link.send(count(n), now) == [e_request(0)]
            stop = rng.randrange(n)  # the item that fails, or where the client goes quiet
            seq = 0
            while seq < stop:
                now += rng.choice([0.0, 0.1, 0.2])
                link.poll(now)
                if rng.random() < 0.2:  # noise: a repeat, an item ahead, another client
                    noise = rng.choice([seq - 1, seq + 1]) if seq > 0 else seq + 1
                    link.send(to_vehicle(_random_valid(rng, noise)), now)
                    if ending == "denied_then_invalid":
                        denied = link.send(count(2), now, client=OTHER, ids=OTHER_IDS)
                        assert denied == [e_ack(M.MAV_MISSION_DENIED, to=OTHER, ids=OTHER_IDS)]
                link.send(to_vehicle(_random_valid(rng, seq)), now)
                seq += 1
            link.rec.take()
            if ending in ("invalid", "denied_then_invalid"):
                invalid, result = _invalid_variant(rng, stop)
                assert link.send(invalid, now) == [e_ack(result)]
            elif ending == "timeout":
                replies = []
                for _ in range(7):
                    now += 0.25
                    replies += link.poll(now)
                assert replies[-1] == e_ack(M.MAV_MISSION_OPERATION_CANCELLED)
            else:
                assert link.send(gcs_ack(M.MAV_MISSION_OPERATION_CANCELLED), now) == []
        assert not link.server.busy
        assert link.server.items == tuple(old)
        assert link.server.current == old_current
        assert link.missions == []
    assert all(endings.values()), endings
