"""The vehicle side of the MAVLink mission protocol (``mission_type`` 0, MAV_MISSION_TYPE_MISSION).

A pure state machine: :class:`MissionServer` maps received mission-protocol messages to the mission it
owns and to the replies it hands to ``send(msg, client)``. It owns no socket and no clock; the caller
passes the time of each message (``handle(msg, client, now)``) and calls :meth:`MissionServer.poll` to
drive the re-request timeouts. Every message is a real :mod:`pymavlink.dialects.v20.common` message.

Protocol (MAVLink developer guide, "Mission Protocol"; the exchanges are tested exactly)
----------------------------------------------------------------------------------------
Upload
    MISSION_COUNT(count) -> MISSION_REQUEST_INT(0) -> MISSION_ITEM_INT(0) -> ... ->
    MISSION_REQUEST_INT(count - 1) -> MISSION_ITEM_INT(count - 1) -> MISSION_ACK(ACCEPTED).
    Requests go to the uploader's ``srcSystem``/``srcComponent``. A float MISSION_ITEM is accepted as
    well (a position's x/y in degrees, converted to degE7 by
    :meth:`~common.mavlink.mission_item.MissionItem.from_message`). Requests
    are MISSION_REQUEST_INT; a client that answers none before its first item times out is asked
    again with the float MISSION_REQUEST (the spec allows it; older scripting libraries answer only
    that), the two forms alternating on each re-request until one is answered, and after a float
    first item every request is a MISSION_REQUEST. A MISSION_ACK(UNSUPPORTED) to such a fallback
    request (MAVSDK answers a MISSION_REQUEST so) sends the upload back to MISSION_REQUEST_INT
    instead of cancelling it. An item with
    an unexpected ``seq`` (out of order, or a repeat of the previous item because our request was
    lost) is dropped and the expected item re-requested. Each item is validated on arrival
    (:func:`validate_item`); the first invalid one ends the upload with MISSION_ACK(<its
    MAV_MISSION_RESULT>). The accepted mission is replaced only when the last item has arrived; until
    then, and after any failure, the previous mission stays. ``count`` 0 clears. ``count`` > capacity
    -> MISSION_ACK(NO_SPACE). A new MISSION_COUNT from the uploader restarts the upload; one from any
    other client (or its items, or its MISSION_CLEAR_ALL) -> MISSION_ACK(DENIED). A MISSION_ACK with
    an error from the uploader cancels the upload silently (spec, "Canceling Operations"). After the
    final ACK the current item and total are broadcast in MISSION_CURRENT (spec: "broadcast
    MISSION_CURRENT if the current mission item is changed").
Timeouts
    With no item ``item_timeout`` s after a request, the same request is sent again, at most
    ``retries`` times; at the next timeout the upload is abandoned with
    MISSION_ACK(OPERATION_CANCELLED) to the uploader and the old mission kept. The defaults, 0.25 s
    and 5, are the spec's mission-item timeout and retry count; 6 x 0.25 s is its 1500 ms default.
Download
    MISSION_REQUEST_LIST -> MISSION_COUNT(len). MISSION_REQUEST_INT(seq) is answered statelessly
    with MISSION_ITEM_INT(seq), the deprecated MISSION_REQUEST(seq) in kind with a float
    MISSION_ITEM(seq) (a client that asks so reads no other), in any order and as often as asked:
    MAVProxy keeps several requests in flight. ``current`` in a downloaded item is 1 for the
    vehicle's current item. ``seq`` out of range -> MISSION_ACK(INVALID_SEQUENCE). The client's
    final MISSION_ACK needs no answer. A download during an upload sees the old mission.
Clear and current item
    MISSION_CLEAR_ALL -> MISSION_ACK(ACCEPTED) (``mission_type`` 255, ALL, clears the mission too).
    MISSION_SET_CURRENT(seq) -> MISSION_CURRENT broadcast and ``on_current(seq)``. The command
    MAV_CMD_DO_SET_MISSION_CURRENT belongs to the command handler, which answers its COMMAND_ACK and
    calls :meth:`MissionServer.set_current`.
Progress
    The mission executor calls :meth:`MissionServer.reached` (MISSION_ITEM_REACHED broadcast) and
    :meth:`MissionServer.set_current`, and streams :meth:`MissionServer.current_message` at about 1 Hz.

Choices where the spec and the flight stacks differ (sources read: mavlink-devguide
``en/services/mission.md``, PX4 ``src/modules/mavlink/mavlink_mission.cpp``, ArduPilot
``libraries/GCS_MAVLink/MissionItemProtocol.cpp`` and ``GCS_Common.cpp``, QGC ``GeoFenceManager.cc``)

* Give-up after the retries: MISSION_ACK(OPERATION_CANCELLED), the spec's cancellation and what
  ArduPilot sends on its upload timeout (PX4 sends only a STATUSTEXT "Operation timeout").
* MISSION_SET_CURRENT out of range: a broadcast STATUSTEXT (MAV_SEVERITY_ERROR), as the spec requires
  ("On failure, the Drone must broadcast a STATUSTEXT") and PX4 does ("WPM: WP CURR CMD: Not in
  list"); no MISSION_ACK (MISSION_SET_CURRENT has no ACK in the protocol). ArduPilot stays silent.
* Busy (another client uploading): MISSION_ACK(DENIED), as ArduPilot (PX4 sends ERROR).
* A MISSION_COUNT from the uploader during its upload restarts it (ArduPilot; PX4 only while at seq 0).
* Out-of-order items are re-requested (spec; PX4 drops them silently, ArduPilot NACKs with
  INVALID_SEQUENCE).
* The last item repeated after the final ACK (the ACK was lost) is answered with MISSION_ACK(ACCEPTED)
  again (PX4); any other item when no upload is running gets MISSION_ACK(ERROR) (PX4).
* Fence (1) and rally (2): this vehicle stores neither. MISSION_REQUEST_LIST for them is answered with
  MISSION_COUNT(0, mission_type) -- "none", what PX4 and ArduPilot's MissionItemProtocol send for an
  empty list -- so a client that asks on connect finishes at once instead of reporting an error (QGC
  asks only when AUTOPILOT_VERSION advertises MAV_PROTOCOL_CAPABILITY_MISSION_FENCE / _RALLY, which
  Shoal should not). An upload with count > 0 or an item of those types -> MISSION_ACK(UNSUPPORTED,
  mission_type), as ArduPilot answers a type it has no protocol for. Emptying them (MISSION_COUNT 0,
  MISSION_CLEAR_ALL) is accepted: the empty list is already true. An item request for them ->
  INVALID_SEQUENCE (the list is empty). Any other ``mission_type`` -> UNSUPPORTED. Every reply
  carries the request's ``mission_type`` (clients drop replies of another type).
* Addressing: messages whose ``target_system`` is neither ``sysid`` nor 0, or whose
  ``target_component`` is none of ``compid``, 0 (MAV_COMP_ID_ALL) and 190 (MAV_COMP_ID_MISSIONPLANNER,
  accepted by PX4) are ignored.
* Global frames: GLOBAL (0), GLOBAL_RELATIVE_ALT (3), GLOBAL_INT (5), GLOBAL_RELATIVE_ALT_INT (6). In a
  MISSION_ITEM_INT the x/y of all four are degE7 (PX4 reads them so, and MAVProxy sends a file's
  frame-3 items so; the spec admits "in practice, many systems will assume you have encoded the
  value"); in a float MISSION_ITEM they are degrees (the conversions are
  :mod:`common.mavlink.mission_item`'s). ``z`` is metres above the sea surface, negative below it
  (depth = -z), in both the MSL and the home-relative frames: home is at the surface. The terrain
  frames (10, 11) are refused with UNSUPPORTED_FRAME: their z is a height above the seafloor. The
  frame is stored and returned as received.

Units: x/y degE7 (int), z m (up positive), hold and loiter times s, radii m, speeds m/s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Final

import pymap3d
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.mission_item import GLOBAL_FRAMES as ALL_GLOBAL_FRAMES
from common.mavlink.mission_item import (
    LAT_E7_MAX,
    LON_E7_MAX,
    TERRAIN_FRAMES,
    MissionItem,
    MissionItemError,
)

#: The ``client`` that :class:`MissionServer` hands to ``send`` for a broadcast (MISSION_CURRENT,
#: MISSION_ITEM_REACHED, STATUSTEXT): send to every client.
BROADCAST: Final = None

#: Global frames this vehicle flies: z is above the sea surface (MSL and home are both the surface).
#: The terrain frames are refused: their z is a height above the seafloor, which no mission item
#: can promise the vehicle knows.
GLOBAL_FRAMES: Final = ALL_GLOBAL_FRAMES - TERRAIN_FRAMES

#: The commands a Shoal vehicle executes: go to, hold at a point for a time, change speed, return home.
DEFAULT_COMMANDS: Final = frozenset({
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_DO_CHANGE_SPEED,
})

#: MISSION_CURRENT.total when the vehicle holds no mission (message definition).
NO_MISSION_TOTAL: Final = 0xFFFF

_MISSIONPLANNER: Final = mavlink.MAV_COMP_ID_MISSIONPLANNER
_OTHER_TYPES: Final = frozenset({mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY})
_ITEM_MESSAGES: Final = (mavlink.MAVLink_mission_item_int_message, mavlink.MAVLink_mission_item_message)
_REQUEST_MESSAGES: Final = (mavlink.MAVLink_mission_request_int_message,
                            mavlink.MAVLink_mission_request_message)
_PARAM_RESULTS: Final = (
    mavlink.MAV_MISSION_INVALID_PARAM1,
    mavlink.MAV_MISSION_INVALID_PARAM2,
    mavlink.MAV_MISSION_INVALID_PARAM3,
    mavlink.MAV_MISSION_INVALID_PARAM4,
)


class MissionRejectedError(MissionItemError):
    """A mission or mission item that this vehicle refuses.

    Attributes
    ----------
    result : int
        The MAV_MISSION_RESULT a MISSION_ACK would carry.
    """


@dataclass(frozen=True)
class MissionLimits:
    """What :func:`validate_item` checks a mission against.

    Attributes
    ----------
    capacity : int
        Most items a mission may have (MAV_MISSION_NO_SPACE beyond).
    max_depth : float
        Deepest allowed item, m (positive down): the shallower of the seafloor depth and the
        vehicle's rated depth, ``min(seafloor_depth, rated_depth)``. ``math.inf`` for no limit.
    commands : frozenset of int
        Supported MAV_CMD values (MAV_MISSION_UNSUPPORTED for others).
    """

    capacity: int
    max_depth: float
    commands: frozenset[int] = field(default=DEFAULT_COMMANDS)

    def __post_init__(self) -> None:
        if self.capacity < 0 or self.capacity > 0xFFFF:
            raise ValueError(f"capacity must be in [0, 65535] (MISSION_COUNT.count), got {self.capacity}")
        if not self.max_depth >= 0.0:
            raise ValueError(f"max_depth must be >= 0 m, got {self.max_depth}")


def _finite(v: float) -> bool:
    return math.isfinite(v)


def _nan_or_finite(v: float) -> bool:
    return not math.isinf(v)


def _waypoint_params(p: tuple[float, float, float, float]) -> int:
    # MAV_CMD_NAV_WAYPOINT: 1 hold time s >= 0, 2 acceptance radius m >= 0, 3 pass radius m (signed),
    # 4 yaw deg (NaN: keep the system's heading mode).
    checks = (_finite(p[0]) and p[0] >= 0.0, _finite(p[1]) and p[1] >= 0.0, _finite(p[2]),
              _nan_or_finite(p[3]))
    return _first_failed(checks)


def _loiter_time_params(p: tuple[float, float, float, float]) -> int:
    # MAV_CMD_NAV_LOITER_TIME: 1 loiter time s >= 0, 2 empty (heading required in newer common.xml),
    # 3 radius m (signed: direction), 4 xtrack / yaw (NaN: system default).
    checks = (_finite(p[0]) and p[0] >= 0.0, True, _finite(p[2]), _nan_or_finite(p[3]))
    return _first_failed(checks)


def _loiter_unlim_params(p: tuple[float, float, float, float]) -> int:
    # MAV_CMD_NAV_LOITER_UNLIM: 1, 2 empty, 3 radius m (signed), 4 yaw deg (NaN: system default).
    return _first_failed((True, True, _finite(p[2]), _nan_or_finite(p[3])))


def _change_speed_params(p: tuple[float, float, float, float]) -> int:
    # MAV_CMD_DO_CHANGE_SPEED: 1 SPEED_TYPE (0 air/water, 1 ground, 2 climb, 3 descent), 2 speed m/s > 0
    # (-1 no change, -2 default), 3 throttle % in [0, 100] (-1 no change, -2 default), 4 reserved.
    speed_type_ok = p[0] in (mavlink.SPEED_TYPE_AIRSPEED, mavlink.SPEED_TYPE_GROUNDSPEED,
                             mavlink.SPEED_TYPE_CLIMB_SPEED, mavlink.SPEED_TYPE_DESCENT_SPEED)
    speed_ok = (_finite(p[1]) and p[1] > 0.0) or p[1] in (-1.0, -2.0)
    throttle_ok = (_finite(p[2]) and 0.0 <= p[2] <= 100.0) or p[2] in (-1.0, -2.0)
    return _first_failed((speed_type_ok, speed_ok, throttle_ok, True))


def _first_failed(checks: tuple[bool, bool, bool, bool]) -> int:
    for ok, result in zip(checks, _PARAM_RESULTS, strict=True):
        if not ok:
            return result
    return mavlink.MAV_MISSION_ACCEPTED


#: Parameter 1-4 checks of the commands whose parameters have a defined range.
_PARAM_CHECKS: Final[dict[int, Callable[[tuple[float, float, float, float]], int]]] = {
    mavlink.MAV_CMD_NAV_WAYPOINT: _waypoint_params,
    mavlink.MAV_CMD_NAV_LOITER_TIME: _loiter_time_params,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM: _loiter_unlim_params,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: _change_speed_params,
}


def validate_item(item: MissionItem, limits: MissionLimits) -> int:
    """Check one mission item; the MAV_MISSION_RESULT of the first problem, or MAV_MISSION_ACCEPTED.

    Checks, in this order:

    1. ``mission_type`` is MAV_MISSION_TYPE_MISSION, else MAV_MISSION_UNSUPPORTED.
    2. ``command`` in ``limits.commands``, else MAV_MISSION_UNSUPPORTED.
    3. ``frame``: one of :data:`GLOBAL_FRAMES` for a command with a position (``hasLocation``);
       those or MAV_FRAME_MISSION for one without; else MAV_MISSION_UNSUPPORTED_FRAME.
    4. Parameters 1-4 where the command defines a range (MAV_MISSION_INVALID_PARAM1..4): NAV_WAYPOINT
       hold time >= 0 s, acceptance radius >= 0 m, pass radius finite, yaw finite or NaN;
       NAV_LOITER_TIME time >= 0 s, radius finite, xtrack/yaw finite or NaN; NAV_LOITER_UNLIM radius
       finite, yaw finite or NaN; DO_CHANGE_SPEED a SPEED_TYPE, speed > 0 m/s or -1 (no change) or -2
       (default), throttle in [0, 100] % or -1 or -2.
    5. With a position, latitude in [-90, 90] deg (INVALID_PARAM5_X) and longitude in [-180, 180]
       deg (INVALID_PARAM6_Y).
    6. With a position, z (MAV_MISSION_INVALID_PARAM7): finite, not above the surface (z <= 0) and
       not deeper than ``limits.max_depth`` (-z <= max_depth).

    That every field fits its MISSION_ITEM_INT type (int32 x/y, float32 parameters) holds for every
    :class:`~common.mavlink.mission_item.MissionItem`: it refuses anything else when it is made.

    Parameters
    ----------
    item : MissionItem
        The item; ``seq`` is not checked (it depends on the upload).
    limits : MissionLimits
        Supported commands and the depth limit.

    Returns
    -------
    int
        MAV_MISSION_RESULT.
    """
    if item.mission_type != mavlink.MAV_MISSION_TYPE_MISSION or item.command not in limits.commands:
        return mavlink.MAV_MISSION_UNSUPPORTED
    positional = item.has_location
    frames = GLOBAL_FRAMES if positional else GLOBAL_FRAMES | {mavlink.MAV_FRAME_MISSION}
    if item.frame not in frames:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    params = (item.param1, item.param2, item.param3, item.param4)
    check = _PARAM_CHECKS.get(item.command)
    if check is not None and (result := check(params)) != mavlink.MAV_MISSION_ACCEPTED:
        return result
    if positional and abs(item.x) > LAT_E7_MAX:
        return mavlink.MAV_MISSION_INVALID_PARAM5_X
    if positional and abs(item.y) > LON_E7_MAX:
        return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    if positional and not (math.isfinite(item.z) and item.z <= 0.0 and -item.z <= limits.max_depth):
        return mavlink.MAV_MISSION_INVALID_PARAM7
    return mavlink.MAV_MISSION_ACCEPTED


def mission_current_message(seq: int, total: int, mission_state: int = mavlink.MISSION_STATE_UNKNOWN,
                            mission_mode: int = 0) -> mavlink.MAVLink_mission_current_message:
    """MISSION_CURRENT: the current item ``seq`` of a mission of ``total`` items.

    Parameters
    ----------
    seq : int
        Current item.
    total : int
        Items in the mission; :data:`NO_MISSION_TOTAL` (UINT16_MAX) when there is none.
    mission_state : int
        MISSION_STATE (MISSION_STATE_UNKNOWN when not reported).
    mission_mode : int
        0 unknown, 1 in a mode that executes the mission, 2 suspended.
    """
    return mavlink.MAVLink_mission_current_message(seq, total, mission_state, mission_mode)


def item_reached_message(seq: int) -> mavlink.MAVLink_mission_item_reached_message:
    """MISSION_ITEM_REACHED: item ``seq`` has been reached (broadcast by the vehicle)."""
    return mavlink.MAVLink_mission_item_reached_message(seq)


def mission_to_route(items: Iterable[MissionItem], origin_lat: float,
                     origin_lon: float) -> list[tuple[float, float, float]]:
    """The positions of the items with one, as (north, east, down) m about an origin on the surface.

    Parameters
    ----------
    items : iterable of MissionItem
        A mission; items without a position (DO_ commands, RETURN_TO_LAUNCH) are skipped.
    origin_lat, origin_lon : float
        Origin of the NED frame, degrees, at the surface (altitude 0).

    Returns
    -------
    list of (float, float, float)
        ``pymap3d.geodetic2ned`` of each positional item (down = depth, about -z).
    """
    route = []
    for item in items:
        if item.has_location and item.frame in GLOBAL_FRAMES:
            n, e, d = pymap3d.geodetic2ned(item.x * 1e-7, item.y * 1e-7, item.z, origin_lat, origin_lon, 0.0)
            route.append((float(n), float(e), float(d)))
    return route


@dataclass
class _Upload:
    """An upload in progress: who sends it, what has arrived, and the re-request timer."""

    partner: tuple[Hashable, int, int]  # (client, srcSystem, srcComponent)
    count: int
    received: list[MissionItem]
    sent_at: float
    resends: int = 0
    #: The uploader's form: None until its first item, then True for float MISSION_ITEMs (it is
    #: asked with MISSION_REQUEST from then on), False for MISSION_ITEM_INT.
    legacy: bool | None = None
    ask_float: bool = False  # the next request is a MISSION_REQUEST (fallback, module docstring)

    @property
    def client(self) -> Hashable:
        return self.partner[0]

    @property
    def expected(self) -> int:
        return len(self.received)


class MissionServer:
    """The vehicle's mission store and its MAVLink mission protocol edge (``mission_type`` 0).

    Parameters
    ----------
    limits : MissionLimits
        Capacity, depth limit and supported commands.
    send : callable
        ``send(msg, client)`` transmits ``msg`` to ``client`` (whatever hashable the caller passed to
        :meth:`handle`), or to every client when ``client`` is :data:`BROADCAST`.
    item_timeout : float
        s to wait for an item before requesting it again.
    retries : int
        Re-requests of one item before the upload is abandoned.
    sysid : int or None
        This vehicle's system id; messages for another system are ignored. None accepts any.
    compid : int
        This component's id (MAV_COMP_ID_AUTOPILOT1).
    on_mission : callable, optional
        ``on_mission(items)`` after a new mission is accepted (a complete upload, or a clear: ``()``).
        The new current item is then :attr:`current`.
    on_current : callable, optional
        ``on_current(seq)`` when a client sets the current item (MISSION_SET_CURRENT).

    Attributes
    ----------
    items : tuple of MissionItem
        The accepted mission (empty at start).
    current : int
        Index of the current item (0 when the mission is empty).
    mission_state, mission_mode : int
        What MISSION_CURRENT reports while a mission is held (MISSION_STATE and 0/1/2); the mission
        executor updates them. A new mission (upload or :meth:`load`) resets ``mission_state`` to
        MISSION_STATE_NOT_STARTED; with no mission, MISSION_CURRENT says MISSION_STATE_NO_MISSION.
    """

    def __init__(self, limits: MissionLimits, send: Callable[[mavlink.MAVLink_message, Hashable], None], *,
                 item_timeout: float = 0.25, retries: int = 5, sysid: int | None = None,
                 compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
                 on_mission: Callable[[tuple[MissionItem, ...]], None] | None = None,
                 on_current: Callable[[int], None] | None = None) -> None:
        if not item_timeout > 0.0:
            raise ValueError(f"item_timeout must be > 0 s, got {item_timeout}")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.limits = limits
        self.item_timeout = item_timeout
        self.retries = retries
        self.sysid = sysid
        self.compid = compid
        self.on_mission = on_mission
        self.on_current = on_current
        self.items: tuple[MissionItem, ...] = ()
        self.current = 0
        self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
        self.mission_mode = 0
        self._send = send
        self._upload: _Upload | None = None
        # The partner and the last item of the last completed upload, to re-ACK a repeated last item.
        self._completed: tuple[tuple[Hashable, int, int], MissionItem] | None = None

    # -- state from elsewhere --------------------------------------------------------------------------

    @property
    def busy(self) -> bool:
        """Whether an upload is in progress."""
        return self._upload is not None

    def load(self, items: Sequence[MissionItem], current: int = 0) -> None:
        """Set the mission from elsewhere (scenario, fleet adoption), validated as an upload would be.

        Sends nothing and calls no callback. An upload in progress goes on; if it completes it
        replaces this mission.

        Raises
        ------
        MissionRejectedError
            (a ValueError) with the MAV_MISSION_RESULT an upload would get: NO_SPACE beyond the
            capacity, INVALID_SEQUENCE when ``items[i].seq != i`` or ``current`` is out of range, or
            the result of :func:`validate_item` of the first invalid item.
        """
        items = tuple(items)
        if len(items) > self.limits.capacity:
            raise MissionRejectedError(mavlink.MAV_MISSION_NO_SPACE,
                                       f"{len(items)} items, capacity {self.limits.capacity}")
        for i, item in enumerate(items):
            if item.seq != i:
                raise MissionRejectedError(mavlink.MAV_MISSION_INVALID_SEQUENCE,
                                           f"item {i} has seq {item.seq}")
            result = validate_item(item, self.limits)
            if result != mavlink.MAV_MISSION_ACCEPTED:
                raise MissionRejectedError(result, f"item {i}: {_result_name(result)}")
        if not (0 <= current < len(items) or current == 0):
            raise MissionRejectedError(mavlink.MAV_MISSION_INVALID_SEQUENCE,
                                       f"current {current} out of range for {len(items)} items")
        self.items = items
        self.current = current
        self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
        self._completed = None

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item and broadcast MISSION_CURRENT; False (nothing sent) if out of range.

        For the mission executor, and for a MAV_CMD_DO_SET_MISSION_CURRENT handler (which answers the
        COMMAND_ACK itself). Calls no callback.
        """
        if not 0 <= seq < len(self.items):
            return False
        self.current = seq
        self._send(self.current_message(), BROADCAST)
        return True

    def reached(self, seq: int) -> None:
        """Broadcast MISSION_ITEM_REACHED(seq).

        Raises
        ------
        ValueError
            If ``seq`` is not an item of the mission.
        """
        if not 0 <= seq < len(self.items):
            raise ValueError(f"no item {seq} in a mission of {len(self.items)}")
        self._send(item_reached_message(seq), BROADCAST)

    def current_message(self) -> mavlink.MAVLink_mission_current_message:
        """MISSION_CURRENT for the mission held (to stream at about 1 Hz)."""
        if not self.items:
            return mission_current_message(0, NO_MISSION_TOTAL, mavlink.MISSION_STATE_NO_MISSION,
                                           self.mission_mode)
        return mission_current_message(self.current, len(self.items), self.mission_state, self.mission_mode)

    # -- protocol ----------------------------------------------------------------------------------------

    def handle(self, msg: mavlink.MAVLink_message, client: Hashable, now: float) -> None:
        """Take one received message from ``client`` at time ``now`` (s, the caller's clock).

        Mission-protocol messages addressed to this vehicle are acted on; everything else is ignored.
        """
        if not self._for_us(msg):
            return
        if isinstance(msg, mavlink.MAVLink_mission_count_message):
            self._on_count(msg, client, now)
        elif isinstance(msg, _ITEM_MESSAGES):
            self._on_item(msg, client, now)
        elif isinstance(msg, _REQUEST_MESSAGES):
            self._on_request(msg, client)
        elif isinstance(msg, mavlink.MAVLink_mission_request_list_message):
            self._on_request_list(msg, client)
        elif isinstance(msg, mavlink.MAVLink_mission_clear_all_message):
            self._on_clear_all(msg, client)
        elif isinstance(msg, mavlink.MAVLink_mission_set_current_message):
            self._on_set_current(msg)
        elif isinstance(msg, mavlink.MAVLink_mission_ack_message):
            self._on_ack(msg, client)

    def poll(self, now: float) -> None:
        """Drive the upload timer at time ``now``: re-request the awaited item, or give up.

        Call it often compared with ``item_timeout`` (every control tick, say).
        """
        up = self._upload
        if up is None or now - up.sent_at < self.item_timeout:
            return
        if up.resends < self.retries:
            up.resends += 1
            if up.legacy is None:
                # No item yet: maybe a client that only answers MISSION_REQUEST (older libraries);
                # the spec allows asking so. Alternate the two forms until one is answered.
                up.ask_float = not up.ask_float
            self._request(up, now)
            return
        self._upload = None
        self._ack(up.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED)

    # -- message handlers --------------------------------------------------------------------------------

    def _for_us(self, msg: mavlink.MAVLink_message) -> bool:
        target_system = getattr(msg, "target_system", None)
        if target_system is None:
            return False
        if self.sysid is not None and target_system not in (self.sysid, 0):
            return False
        return getattr(msg, "target_component", 0) in (self.compid, mavlink.MAV_COMP_ID_ALL, _MISSIONPLANNER)

    def _on_count(self, msg: mavlink.MAVLink_mission_count_message, client: Hashable, now: float) -> None:
        partner = _partner(msg, client)
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            ok = msg.mission_type in _OTHER_TYPES and msg.count == 0
            self._ack(partner, mavlink.MAV_MISSION_ACCEPTED if ok else mavlink.MAV_MISSION_UNSUPPORTED,
                      msg.mission_type)
            return
        if self._denied(partner):
            return
        self._upload = None
        self._completed = None
        if msg.count > self.limits.capacity:
            self._ack(partner, mavlink.MAV_MISSION_NO_SPACE)
            return
        if msg.count == 0:
            self._replace(partner, (), 0)
            return
        up = _Upload(partner, msg.count, [], now)
        self._upload = up
        self._request(up, now)

    def _on_item(self, msg: mavlink.MAVLink_message, client: Hashable, now: float) -> None:
        partner = _partner(msg, client)
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        up = self._upload
        if up is None:
            self._on_stray_item(msg, partner)
            return
        if self._denied(partner):
            return
        if msg.seq != up.expected:
            self._request(up, now)  # out of order, or a repeat: ask for the one we need
            return
        try:
            item = MissionItem.from_message(msg)
        except MissionItemError as e:
            result = e.result
        else:
            result = validate_item(item, self.limits)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self._upload = None
            self._ack(partner, result)
            return
        up.received.append(item)
        up.resends = 0
        if up.legacy is None:
            up.legacy = isinstance(msg, mavlink.MAVLink_mission_item_message)
            up.ask_float = up.legacy
        if up.expected < up.count:
            self._request(up, now)
            return
        self._upload = None
        current = next((it.seq for it in up.received if it.current == 1), 0)
        self._replace(partner, tuple(up.received), current)
        self._completed = (partner, up.received[-1])

    def _on_stray_item(self, msg: mavlink.MAVLink_message, partner: tuple[Hashable, int, int]) -> None:
        """An item with no upload running: a repeat of the last one re-ACKs it, anything else is an error."""
        if self._completed is not None and self._completed[0] == partner:
            try:
                item = MissionItem.from_message(msg)
            except MissionItemError:
                item = None
            if item == self._completed[1]:
                self._ack(partner, mavlink.MAV_MISSION_ACCEPTED)
                return
        self._ack(partner, mavlink.MAV_MISSION_ERROR)

    def _on_request(self, msg: mavlink.MAVLink_message, client: Hashable) -> None:
        partner = _partner(msg, client)
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            result = (mavlink.MAV_MISSION_INVALID_SEQUENCE if msg.mission_type in _OTHER_TYPES
                      else mavlink.MAV_MISSION_UNSUPPORTED)
            self._ack(partner, result, msg.mission_type)
            return
        if not 0 <= msg.seq < len(self.items):
            self._ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        item = self.items[msg.seq]
        flagged = replace(item, current=int(item.seq == self.current))
        if isinstance(msg, mavlink.MAVLink_mission_request_message):
            self._send(flagged.to_float_message(partner[1], partner[2]), client)  # answered in kind
        else:
            self._send(flagged.to_message(partner[1], partner[2]), client)

    def _on_request_list(self, msg: mavlink.MAVLink_mission_request_list_message, client: Hashable) -> None:
        partner = _partner(msg, client)
        if msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            count = len(self.items)
        elif msg.mission_type in _OTHER_TYPES:
            count = 0
        else:
            self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        reply = mavlink.MAVLink_mission_count_message(partner[1], partner[2], count, msg.mission_type)
        self._send(reply, client)

    def _on_clear_all(self, msg: mavlink.MAVLink_mission_clear_all_message, client: Hashable) -> None:
        partner = _partner(msg, client)
        if msg.mission_type in _OTHER_TYPES:
            self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)
            return
        if msg.mission_type not in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if self._denied(partner, msg.mission_type):
            return
        self._upload = None
        self._completed = None
        self._replace(partner, (), 0, msg.mission_type)

    def _on_set_current(self, msg: mavlink.MAVLink_mission_set_current_message) -> None:
        if self.set_current(msg.seq):
            if self.on_current is not None:
                self.on_current(msg.seq)
            return
        text = f"Mission: no item {msg.seq} (mission has {len(self.items)})"
        self._send(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_ERROR, text.encode("ascii")),
                   BROADCAST)

    def _on_ack(self, msg: mavlink.MAVLink_mission_ack_message, client: Hashable) -> None:
        # A download's final ACK needs nothing (downloads are stateless). An error ACK from the
        # uploader cancels its upload (spec: an error "must cancel the operation").
        up = self._upload
        if (up is not None and up.partner == _partner(msg, client)
                and msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION
                and msg.type != mavlink.MAV_MISSION_ACCEPTED):
            if up.ask_float and up.legacy is None and msg.type == mavlink.MAV_MISSION_UNSUPPORTED:
                # Our fallback MISSION_REQUEST refused (MAVSDK does): back to MISSION_REQUEST_INT.
                up.legacy = up.ask_float = False
                return
            self._upload = None

    # -- helpers -----------------------------------------------------------------------------------------

    def _denied(self, partner: tuple[Hashable, int, int], mission_type: int = 0) -> bool:
        """Whether another client's upload is running; if so, tell ``partner`` MISSION_ACK(DENIED)."""
        if self._upload is None or self._upload.partner == partner:
            return False
        self._ack(partner, mavlink.MAV_MISSION_DENIED, mission_type)
        return True

    def _replace(self, partner: tuple[Hashable, int, int], items: tuple[MissionItem, ...], current: int,
                 mission_type: int = 0) -> None:
        """Accept ``items`` as the mission: ACK, MISSION_CURRENT broadcast, ``on_mission``."""
        self.items = items
        self.current = current
        self.mission_state = mavlink.MISSION_STATE_NOT_STARTED
        self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        self._send(self.current_message(), BROADCAST)
        if self.on_mission is not None:
            self.on_mission(items)

    def _request(self, up: _Upload, now: float) -> None:
        client, system, component = up.partner
        up.sent_at = now
        kind = (mavlink.MAVLink_mission_request_message if up.ask_float
                else mavlink.MAVLink_mission_request_int_message)
        self._send(kind(system, component, up.expected, mavlink.MAV_MISSION_TYPE_MISSION), client)

    def _ack(self, partner: tuple[Hashable, int, int], result: int, mission_type: int = 0) -> None:
        client, system, component = partner
        self._send(mavlink.MAVLink_mission_ack_message(system, component, result, mission_type), client)


def _partner(msg: mavlink.MAVLink_message, client: Hashable) -> tuple[Hashable, int, int]:
    """Who sent ``msg``: the caller's client and the header's system and component ids."""
    return (client, msg.get_srcSystem(), msg.get_srcComponent())


def _result_name(result: int) -> str:
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else str(result)
