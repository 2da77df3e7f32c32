"""A MAVLink ground station for any standard vehicle: discovery, telemetry, commands, missions and
parameters, as a library (:class:`GroundStation`) under the ``shoal-gcs`` CLI.

Threads
    One reader per connection waits on its socket, parses what arrives under the connection's
    lock and puts the messages on one queue; one dispatcher takes them off, keeps each vehicle's
    :class:`VehicleInfo` and hands copies to the transactions waiting for them (subscriptions);
    one thread sends the GCS HEARTBEAT (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) at 1 Hz on every
    connection. pymavlink connections are not thread-safe, so every send and every parse on a
    connection holds its lock (the signing clock is shared by both).

Discovery
    The first GCS heartbeat on each connection is followed by a broadcast REQUEST_MESSAGE(HEARTBEAT)
    (target system 0), so that vehicles answer at once rather than within their next second.
    A vehicle is a system whose HEARTBEAT is not a ground station's (type GCS) nor a component
    without an autopilot (MAV_AUTOPILOT_INVALID); its component id is the one that sent that
    HEARTBEAT. :meth:`GroundStation.wait_for_vehicles` waits for given system ids, or, without
    them, for one vehicle on every connection -- and, on a listening connection (``udpin:``,
    ``tcpin:``), for one more heartbeat period, since several vehicles may talk to it.
    With a signing key, a message signed with another key (or replayed) is dropped: pymavlink
    would hand it over as if unsigned, since unsigned replies are accepted. A vehicle heard only
    in such heartbeats is reported as :class:`SigningMismatch`, not as silent.

Protocols (MAVLink developer guide; exchanges tested exactly in ``tests/test_gcs_*.py``)
    Commands: COMMAND_LONG (``confirmation`` counts the resends) or COMMAND_INT, resent after
    ``timeout`` s without a COMMAND_ACK, ``retries`` times; IN_PROGRESS extends the wait; any
    result but ACCEPTED raises :class:`CommandRefused` with the result's name and the STATUSTEXT
    the vehicle sent with it. DO_SET_MODE, once accepted, waits for a HEARTBEAT showing the mode
    (asked for with REQUEST_MESSAGE, else the next one); another mode raises
    :class:`ModeNotReached`. Missions: MISSION_COUNT -> MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT
    ... -> MISSION_ACK for an upload (a float MISSION_REQUEST is answered with a float
    MISSION_ITEM); MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT(seq) ->
    MISSION_ITEM_INT ... -> our MISSION_ACK for a download; MISSION_CLEAR_ALL -> MISSION_ACK. The
    last message is resent after 1.5 s (waiting for the first reply) or 0.25 s (per item), 5 times
    (the spec's defaults); a MISSION_ACK with an error raises :class:`MissionRefused` with the
    MAV_MISSION_RESULT's name. Parameters: PARAM_REQUEST_LIST (missing indices asked again with
    PARAM_REQUEST_READ), PARAM_REQUEST_READ, PARAM_SET answered by PARAM_VALUE; integer values are
    encoded as the vehicle says in AUTOPILOT_VERSION (PARAM_ENCODE_C_CAST or _BYTEWISE), else
    bytewise for PX4-style vehicles and C-cast for the rest.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import select
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from gcs.mission_files import MissionItem, f32, home_item, renumber
from gcs.modes import ModeStyle, detect_style, mode_name, mode_request
from gcs.statustext import StatusTextAssembler

Progress = Callable[[int, int], None]

HEARTBEAT_PERIOD = 1.0  # s, our GCS heartbeat and the vehicles' (MAVLink's 1 Hz)
MISSION_TIMEOUT = 1.5  # s, the spec's default: waiting for MISSION_COUNT / the first request / an ACK
MISSION_ITEM_TIMEOUT = 0.25  # s, the spec's per-item timeout
MISSION_RETRIES = 5  # the spec's default
MODE_CONFIRM = 1.5 * HEARTBEAT_PERIOD  # s after an accepted DO_SET_MODE for a HEARTBEAT in that mode
COMMAND_TIMEOUT = 1.0  # s without a COMMAND_ACK before a resend
COMMAND_RETRIES = 3
PARAM_TIMEOUT = 1.0  # s without a PARAM_VALUE before asking again
PARAM_RETRIES = 3
STATUSTEXT_GRACE = 0.3  # s to wait for the STATUSTEXT that explains a refusal
LISTEN_SETTLE = 1.2 * HEARTBEAT_PERIOD  # s of more listening on a listening connection
ENDPOINT_KINDS = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")

_LISTENING = ("udpin", "udp", "tcpin")
_SIGNING_EPOCH = 1_420_070_400  # 2015-01-01 UTC
_INT_TYPES = {mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
              mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
              mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i"}
_MISSION_REPLIES = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")


# ---- errors ---------------------------------------------------------------------------------------------


class GcsError(Exception):
    """Anything the ground station cannot do; ``str()`` is one line."""


class EndpointError(GcsError):
    """A connection string that is not an endpoint, or one that cannot be opened."""


class VehicleUnreachable(GcsError):  # noqa: N818  (the API's name)
    """Vehicles that were not heard, or stopped answering. ``sysids``: which."""

    def __init__(self, sysids: Iterable[int], detail: str = "", *, text: str | None = None) -> None:
        self.sysids = sorted(sysids)
        ids = ", ".join(str(s) for s in self.sysids)
        what = f"vehicle{'s' if len(self.sysids) != 1 else ''} {ids} unreachable" if ids else "no vehicle"
        super().__init__(text if text is not None else f"{what}{': ' + detail if detail else ''}")


class SigningMismatch(VehicleUnreachable):
    """Vehicles heard only in heartbeats whose MAVLink 2 signature did not verify with our key."""

    def __init__(self, sysids: Iterable[int]) -> None:
        ids = sorted(sysids)
        plural = "s" if len(ids) != 1 else ""
        super().__init__(ids, text=f"vehicle{plural} {', '.join(str(s) for s in ids)}: heartbeats arrive but "
                                   "their signatures do not match the key")


class NoReply(VehicleUnreachable):
    """A vehicle that was heard did not answer a request after every retry."""


class CommandRefused(GcsError):  # noqa: N818
    """COMMAND_ACK with a result other than ACCEPTED."""

    def __init__(self, sysid: int, command: int, result: int, statustext: str | None = None) -> None:
        self.sysid, self.command, self.result = sysid, command, result
        self.result_name = enum_name("MAV_RESULT", result)
        self.statustext = statustext
        why = f" ({statustext})" if statustext else ""
        super().__init__(f"vehicle {sysid} refused {enum_name('MAV_CMD', command)}: {self.result_name}{why}")


class MissionRefused(GcsError):  # noqa: N818
    """MISSION_ACK with a MAV_MISSION_RESULT other than ACCEPTED."""

    def __init__(self, sysid: int, what: str, result: int, statustext: str | None = None) -> None:
        self.sysid, self.result = sysid, result
        self.result_name = enum_name("MAV_MISSION_RESULT", result)
        self.statustext = statustext
        why = f" ({statustext})" if statustext else ""
        super().__init__(f"vehicle {sysid} refused the mission {what}: {self.result_name}{why}")


class ModeNotReached(GcsError):  # noqa: N818
    """DO_SET_MODE accepted, but the vehicle's HEARTBEAT then shows another mode (or none came)."""


class ParamError(GcsError):
    """A parameter the vehicle does not have, or a value it did not take."""


def enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum} {value}"


def short_name(enum: str, value: int, prefix: str) -> str:
    name = enum_name(enum, value)
    return name[len(prefix):] if name.startswith(prefix) else name


# ---- vehicles -------------------------------------------------------------------------------------------


@dataclass
class VehicleInfo:
    """What the ground station knows of one vehicle (a copy: :meth:`GroundStation.info`)."""

    sysid: int
    compid: int
    type: int
    autopilot: int
    endpoint: str
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    mode_style: ModeStyle = ModeStyle.ARDUSUB
    last_heard: float = 0.0  # time.monotonic() of its last message
    heartbeats: int = 0  # HEARTBEATs received from it
    lat: float | None = None  # deg
    lon: float | None = None  # deg
    depth: float | None = None  # m below the surface
    speed: float | None = None  # m/s over ground
    heading: float | None = None  # deg
    battery: int | None = None  # %
    voltage: float | None = None  # V
    mission_seq: int | None = None
    mission_count: int | None = None
    distance: float | None = None  # m, nearest obstacle return (DISTANCE_SENSOR); None: none in range
    distance_seen: bool = False  # a DISTANCE_SENSOR arrived at all
    capabilities: int | None = None  # AUTOPILOT_VERSION
    home: tuple[float, float, float] | None = None  # lat, lon, alt (HOME_POSITION)
    statustexts: deque[tuple[float, int, str]] = field(default_factory=lambda: deque(maxlen=20))
    seen: set[str] = field(default_factory=set)  # message types received

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        return mode_name(self.mode_style, self.custom_mode, self.base_mode, self.type)

    @property
    def type_name(self) -> str:
        return short_name("MAV_TYPE", self.type, "MAV_TYPE_")

    @property
    def autopilot_name(self) -> str:
        return short_name("MAV_AUTOPILOT", self.autopilot, "MAV_AUTOPILOT_")

    @property
    def status_name(self) -> str:
        return short_name("MAV_STATE", self.system_status, "MAV_STATE_")

    @property
    def failsafe(self) -> bool:
        return self.system_status in (mavlink.MAV_STATE_CRITICAL, mavlink.MAV_STATE_EMERGENCY)

    def link_age(self, now: float | None = None) -> float:
        return (time.monotonic() if now is None else now) - self.last_heard

    def copy(self) -> VehicleInfo:
        return replace(self, statustexts=deque(self.statustexts, maxlen=20), seen=set(self.seen))


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


def decode_param(value: float, ptype: int, bytewise: bool) -> float:
    """The value a PARAM_VALUE carries, decoded (bytewise: integers packed into the float's bytes)."""
    fmt = _INT_TYPES.get(ptype)
    if fmt is None or not bytewise:
        return float(value)
    raw = struct.pack("<f", value)
    return float(struct.unpack(fmt, raw[:struct.calcsize(fmt)])[0])


def encode_param(value: float, ptype: int, bytewise: bool) -> float:
    """The float field that sets ``value`` of type ``ptype``."""
    fmt = _INT_TYPES.get(ptype)
    if fmt is None:
        return f32(value)
    if not bytewise:
        return float(int(value))
    packed = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    return float(struct.unpack("<f", packed)[0])


class _Subscription:
    def __init__(self, match: Callable[[Any], bool]) -> None:
        self.match = match
        self.queue: queue.Queue[Any] = queue.Queue()

    def get(self, timeout: float) -> Any:
        try:
            return self.queue.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None


class _Link:
    """One pymavlink connection and the lock that serialises its sends and parses."""

    def __init__(self, endpoint: str, conn: Any) -> None:
        self.endpoint = endpoint
        self.conn = conn
        self.lock = threading.Lock()
        self.listening = endpoint.split(":", 1)[0] in _LISTENING
        self.tcp = endpoint.startswith("tcp")
        self.first_vehicle_at: float | None = None
        self.dead: str | None = None

    def send(self, build: Callable[[Any], None]) -> None:
        with self.lock:
            signing = self.conn.mav.signing
            if signing.sign_outgoing:
                # Never behind the wall clock: a vehicle drops a stream's timestamps that go back.
                now = int((time.time() - _SIGNING_EPOCH) * 100_000)
                signing.timestamp = max(signing.timestamp, now)
            with contextlib.suppress(OSError):
                build(self.conn.mav)


def check_endpoint(endpoint: str) -> str:
    """``endpoint`` if it is a pymavlink network endpoint (KIND:HOST:PORT), else EndpointError."""
    kind, _, rest = endpoint.partition(":")
    host, _, port = rest.rpartition(":")
    if kind not in ENDPOINT_KINDS or not port.isdigit() or not 0 < int(port) < 65536 or (not host and
                                                                                        kind != "udpin"):
        raise EndpointError(f"{endpoint!r} is not a MAVLink endpoint: use udpout:HOST:PORT, "
                            "udpin:HOST:PORT or tcp:HOST:PORT")
    return endpoint


class GroundStation:
    """A ground station on ``endpoints`` (pymavlink strings: ``udpout:127.0.0.1:14561``,
    ``udpin:0.0.0.0:14550``, ``tcp:HOST:PORT``); a context manager.

    Parameters
    ----------
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key: everything sent is signed (unsigned replies are accepted).
    source_system, source_component : int
        Our ids (255/190: a ground station's and MAV_COMP_ID_MISSIONPLANNER).
    mode_style : ModeStyle, optional
        Read every vehicle's modes in this style instead of detecting it from its HEARTBEAT.
    """

    def __init__(self, endpoints: list[str], *, signing_key: bytes | None = None, source_system: int = 255,
                 source_component: int = 190, mode_style: ModeStyle | None = None) -> None:
        if not endpoints:
            raise EndpointError("no endpoint: give --connect ENDPOINT or --fleet DIR")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"a MAVLink 2 signing key has 32 bytes, not {len(signing_key)}")
        self.source_system = source_system
        self.source_component = source_component
        self.mode_style = mode_style
        self._lock = threading.Condition()
        self._texts = StatusTextAssembler()
        self._vehicles: dict[int, VehicleInfo] = {}
        self._vehicle_links: dict[int, _Link] = {}
        self._subs: list[_Subscription] = []
        self._inbox: queue.Queue[tuple[_Link, Any] | None] = queue.Queue()
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()  # wakes the readers' select() on close
        self._links: list[_Link] = []
        self.mission_counts: dict[int, int] = {}
        self._bad_signatures: dict[int, str] = {}  # system -> endpoint of vehicle heartbeats failing our key
        # A vehicle that requires signing ignores a ground station signing with another key and so
        # never sends it a heartbeat: to us that looks like silence. Said beside every silence.
        self._silence_hint = (" (signing: a vehicle whose key differs ignores this ground station)"
                              if signing_key is not None else "")
        try:
            for ep in endpoints:
                self._links.append(_Link(ep, self._open(check_endpoint(ep), signing_key)))
        except BaseException:
            for link in self._links:
                link.conn.close()
            os.close(self._wake_r)
            os.close(self._wake_w)
            raise
        self._threads = [threading.Thread(target=self._read, args=(link,), name=f"gcs-read-{link.endpoint}",
                                          daemon=True) for link in self._links]
        self._threads.append(threading.Thread(target=self._dispatch, name="gcs-dispatch", daemon=True))
        self._threads.append(threading.Thread(target=self._heartbeats, name="gcs-heartbeat", daemon=True))
        for t in self._threads:
            t.start()

    def _open(self, endpoint: str, signing_key: bytes | None) -> Any:
        try:
            conn = mavutil.mavlink_connection(endpoint, source_system=self.source_system,
                                              source_component=self.source_component, retries=0,
                                              autoreconnect=False)
        except (OSError, ValueError) as e:
            raise EndpointError(f"cannot open {endpoint}: {getattr(e, 'strerror', None) or e}") from None
        conn.mav.robust_parsing = True
        if signing_key is not None:
            conn.setup_signing(bytes(signing_key), sign_outgoing=True,
                               allow_unsigned_callback=lambda _mav, _msgid: True, link_id=0)
        return conn

    # ---- lifetime ---------------------------------------------------------------------------------------

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        os.write(self._wake_w, b"x")
        self._inbox.put(None)
        for t in self._threads:
            t.join(timeout=5.0)
        for link in self._links:
            with contextlib.suppress(OSError):
                link.conn.close()
        os.close(self._wake_r)
        os.close(self._wake_w)

    def __enter__(self) -> GroundStation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- threads ----------------------------------------------------------------------------------------

    def _read(self, link: _Link) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([link.conn.fd, self._wake_r], [], [], 1.0)
            except (OSError, ValueError):
                ready = []
            if link.conn.fd not in ready:
                continue
            msgs = []
            with link.lock:
                try:
                    while (msg := link.conn.recv_msg()) is not None:
                        msgs.append(msg)
                except Exception as e:  # pymavlink raises assorted errors on a dead socket
                    link.dead = str(e) or type(e).__name__
            for msg in msgs:
                self._inbox.put((link, msg))
            if link.dead:
                return
            if not msgs and link.tcp:
                self._stop.wait(0.05)  # a stream socket readable with nothing parsed: back off

    def _heartbeats(self) -> None:
        first = True
        while True:
            for link in self._links:
                link.send(lambda mav: mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                         0, 0, mavlink.MAV_STATE_ACTIVE))
                if first:  # ask every vehicle for a HEARTBEAT now rather than within its next second
                    link.send(lambda mav: mav.command_long_send(0, 0, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                                mavlink.MAVLINK_MSG_ID_HEARTBEAT, *[0] * 6))
            first = False
            if self._stop.wait(HEARTBEAT_PERIOD):
                return

    def _dispatch(self) -> None:
        while (item := self._inbox.get()) is not None:
            link, msg = item
            try:
                self._on_message(link, msg)
            except Exception:  # a malformed field must not stop the station
                continue

    def _on_message(self, link: _Link, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        now = time.monotonic()
        discovered = None
        is_vehicle = (kind == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS
                      and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID)
        if _signed_badly(link, msg):
            if is_vehicle:
                with self._lock:
                    self._bad_signatures[sysid] = link.endpoint
            return
        if kind == "STATUSTEXT":
            whole = self._texts.add(msg)  # only this thread reads messages: no lock needed
            if whole is None:
                return  # a chunk: the text goes out whole, with its last chunk
            msg.text = whole  # everyone downstream reads msg.text
        with self._lock:
            v = self._vehicles.get(sysid)
            if is_vehicle:
                if v is None:
                    v = VehicleInfo(sysid, compid, msg.type, msg.autopilot, link.endpoint)
                    self._vehicles[sysid] = v
                    discovered = v
                    if link.first_vehicle_at is None:
                        link.first_vehicle_at = now
                if compid == v.compid:
                    v.type, v.autopilot, v.endpoint = msg.type, msg.autopilot, link.endpoint
                    v.base_mode, v.custom_mode = msg.base_mode, msg.custom_mode
                    v.system_status = msg.system_status
                    v.mode_style = self.mode_style or detect_style(msg.autopilot, msg.type, msg.custom_mode)
                    v.heartbeats += 1
                    self._vehicle_links[sysid] = link
            if v is not None:
                v.last_heard = now
                v.seen.add(kind)
                _update(v, kind, msg, now)
            subs = list(self._subs)
            self._lock.notify_all()
        for sub in subs:
            if sub.match(msg):
                sub.queue.put(msg)
        if discovered is not None and discovered.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            # ArduPilot streams to a GCS that asks (MAVProxy does the same).
            link.send(lambda mav: mav.request_data_stream_send(sysid, compid, mavlink.MAV_DATA_STREAM_ALL,
                                                               4, 1))

    # ---- discovery --------------------------------------------------------------------------------------

    def vehicles(self) -> dict[int, VehicleInfo]:
        """Copies of every vehicle heard so far, by system id."""
        with self._lock:
            return {s: v.copy() for s, v in sorted(self._vehicles.items())}

    def info(self, sysid: int) -> VehicleInfo:
        with self._lock:
            v = self._vehicles.get(sysid)
            if v is None:
                raise VehicleUnreachable([sysid], "never heard")
            return v.copy()

    def wait_for_vehicles(self, sysids: Iterable[int] | None = None,
                          timeout: float = 10.0) -> dict[int, VehicleInfo]:
        """Wait for the vehicles ``sysids`` (or, without them, for the discovery rule of the module
        docstring); their VehicleInfo by system id. Raises VehicleUnreachable naming the missing."""
        wanted = None if sysids is None else set(sysids)
        deadline = time.monotonic() + timeout
        with self._lock:
            while True:
                now = time.monotonic()
                silent = [ln for ln in self._links if ln.first_vehicle_at is None]
                settle_until = max((ln.first_vehicle_at + LISTEN_SETTLE for ln in self._links
                                    if ln.listening and ln.first_vehicle_at is not None), default=now)
                if wanted is not None:
                    missing = wanted - set(self._vehicles)
                    if not missing:
                        return {s: self._vehicles[s].copy() for s in sorted(wanted)}
                elif not silent and settle_until <= now:
                    return {s: v.copy() for s, v in sorted(self._vehicles.items())}
                left = deadline - now
                if left <= 0:
                    break
                wait = left if wanted is not None or silent else min(left, settle_until - now)
                self._lock.wait(timeout=max(wait, 0.005))
            if wanted is not None:
                raise self._unheard(missing, f"no heartbeat within {timeout:g} s")
            # A silent connection may carry a vehicle whose heartbeats fail our key: say so instead.
            bad = {s for s, ep in self._bad_signatures.items() if s not in self._vehicles
                   and ep in {ln.endpoint for ln in silent}}
            silent = [ln for ln in silent if ln.endpoint not in self._bad_signatures.values()]
            where = ", ".join(ln.endpoint + (f" ({ln.dead})" if ln.dead else "") for ln in silent)
            quiet = VehicleUnreachable([], f"no heartbeat on {where} within {timeout:g} s"
                                           f"{self._silence_hint}")
            if not bad:
                raise quiet
            if not silent:
                raise SigningMismatch(bad)
            raise VehicleUnreachable(bad, text=f"{quiet}; {SigningMismatch(bad)}")

    def _unheard(self, missing: Iterable[int], detail: str) -> VehicleUnreachable:
        """The error for the vehicles ``missing``: SigningMismatch for those heard with another key."""
        missing = set(missing)
        bad = missing & set(self._bad_signatures)
        silent = VehicleUnreachable(missing - bad, detail + self._silence_hint)
        if not bad:
            return silent
        if bad == missing:
            return SigningMismatch(bad)
        return VehicleUnreachable(missing, text=f"{silent}; {SigningMismatch(bad)}")

    def unheard(self, sysids: Iterable[int], detail: str) -> VehicleUnreachable:
        """The error for the vehicles ``sysids`` not heard (``detail``: what the silent ones did not
        do, e.g. ``no heartbeat within 5 s``); SigningMismatch for those heard with another key."""
        with self._lock:
            return self._unheard(sysids, detail)

    def wait_for(self, predicate: Callable[[dict[int, VehicleInfo]], bool], timeout: float) -> bool:
        """Wait until ``predicate(vehicles)`` holds (re-checked on every message); whether it did."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while not predicate(self._vehicles):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._lock.wait(timeout=left)
            return True

    def vehicle(self, sysid: int) -> VehicleHandle:
        """A handle on vehicle ``sysid`` (heard already: see :meth:`wait_for_vehicles`)."""
        with self._lock:
            if sysid not in self._vehicles:
                raise VehicleUnreachable([sysid], "never heard")
        return VehicleHandle(self, sysid)

    # ---- plumbing for the handles ------------------------------------------------------------------------

    @contextlib.contextmanager
    def _subscribe(self, match: Callable[[Any], bool]) -> Iterator[_Subscription]:
        sub = _Subscription(match)
        with self._lock:
            self._subs.append(sub)
        try:
            yield sub
        finally:
            with self._lock:
                self._subs.remove(sub)

    def _send_to(self, sysid: int, build: Callable[[Any], None]) -> None:
        with self._lock:
            link = self._vehicle_links.get(sysid)
        if link is None:
            raise VehicleUnreachable([sysid], "never heard")
        link.send(build)


def _signed_badly(link: _Link, msg: Any) -> bool:
    """Whether ``msg`` came signed but failed our key (another key, replayed, stale)."""
    if link.conn.mav.signing.secret_key is None:
        return False  # nothing can be verified: a signed message is taken as unsigned
    header = getattr(msg, "_header", None)
    flagged = header is not None and header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED
    return bool(flagged) and not getattr(msg, "_signed", False)


def _update(v: VehicleInfo, kind: str, msg: Any, now: float) -> None:
    """Fold one telemetry message into ``v``."""
    if kind == "GLOBAL_POSITION_INT":
        if msg.lat == 0 and msg.lon == 0:
            v.lat = v.lon = None
        else:
            v.lat, v.lon = msg.lat * 1e-7, msg.lon * 1e-7
        v.depth = -msg.relative_alt / 1000.0
        v.speed = math.hypot(msg.vx, msg.vy) / 100.0
        if msg.hdg != 65535:
            v.heading = msg.hdg / 100.0
    elif kind == "VFR_HUD":
        v.speed = float(msg.groundspeed)
        if "GLOBAL_POSITION_INT" not in v.seen:
            v.heading = float(msg.heading)
    elif kind == "SYS_STATUS":
        v.battery = None if msg.battery_remaining < 0 else int(msg.battery_remaining)
        v.voltage = None if msg.voltage_battery in (0, 65535) else msg.voltage_battery / 1000.0
    elif kind == "BATTERY_STATUS" and "SYS_STATUS" not in v.seen:
        v.battery = None if msg.battery_remaining < 0 else int(msg.battery_remaining)
    elif kind == "MISSION_CURRENT":
        v.mission_seq = int(msg.seq)
        total = getattr(msg, "total", 0)
        if total == 0xFFFF:
            v.mission_count, v.mission_seq = 0, None
        elif total:
            v.mission_count = int(total)
    elif kind == "DISTANCE_SENSOR":
        v.distance_seen = True
        current, lo, hi = msg.current_distance, msg.min_distance, msg.max_distance
        v.distance = current / 100.0 if lo <= current <= hi else None
    elif kind == "HOME_POSITION":
        v.home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude / 1000.0)
    elif kind == "AUTOPILOT_VERSION":
        v.capabilities = int(msg.capabilities)
    elif kind == "STATUSTEXT":
        v.statustexts.append((now, int(msg.severity), str(msg.text)))


class VehicleHandle:
    """Commands, missions and parameters of one vehicle (see the module docstring for the protocols).

    Timeouts and retries are attributes, set from :class:`GroundStation`'s defaults."""

    def __init__(self, gcs: GroundStation, sysid: int) -> None:
        self.gcs = gcs
        self.sysid = sysid
        self.command_timeout = COMMAND_TIMEOUT
        self.command_retries = COMMAND_RETRIES
        self.mission_timeout = MISSION_TIMEOUT
        self.mission_item_timeout = MISSION_ITEM_TIMEOUT
        self.mission_retries = MISSION_RETRIES
        self.param_timeout = PARAM_TIMEOUT
        self.param_retries = PARAM_RETRIES
        self.param_types: dict[str, int] = {}

    @property
    def info(self) -> VehicleInfo:
        return self.gcs.info(self.sysid)

    @property
    def compid(self) -> int:
        return self.info.compid

    def _send(self, build: Callable[[Any], None]) -> None:
        self.gcs._send_to(self.sysid, build)

    def _from_us(self, msg: Any) -> bool:
        """Whether ``msg`` came from this vehicle and is for us (target 0 counts: a broadcast)."""
        if msg.get_srcSystem() != self.sysid:
            return False
        target = getattr(msg, "target_system", 0)
        return target in (0, self.gcs.source_system)

    def _statustext(self, sub: _Subscription, texts: list[str],
                    grace: float = STATUSTEXT_GRACE) -> str | None:
        """The first STATUSTEXT of this exchange, waiting up to ``grace`` s for one."""
        deadline = time.monotonic() + grace
        while not texts and (left := deadline - time.monotonic()) > 0:
            msg = sub.get(left)
            if msg is not None and msg.get_type() == "STATUSTEXT":
                texts.append(str(msg.text))
        return texts[0] if texts else None

    # ---- commands ---------------------------------------------------------------------------------------

    def command(self, command: int, *params: float, use_int: bool = False, timeout: float | None = None,
                retries: int | None = None, frame: int = mavlink.MAV_FRAME_GLOBAL_INT) -> None:
        """Send MAV_CMD ``command`` with up to seven ``params`` and wait for its COMMAND_ACK.

        With ``use_int`` it goes as COMMAND_INT: params 5 and 6 are latitude and longitude in
        degrees (sent as degE7 in x/y, in ``frame``), param 7 the altitude. Raises
        CommandRefused (result name and the vehicle's STATUSTEXT) or NoReply."""
        timeout = self.command_timeout if timeout is None else timeout
        retries = self.command_retries if retries is None else retries
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError(f"a command has at most 7 parameters, got {len(params)}")
        compid = self.compid

        def match(msg: Any) -> bool:
            kind = msg.get_type()
            return self._from_us(msg) and (kind == "STATUSTEXT" or (kind == "COMMAND_ACK"
                                                                  and msg.command == command))

        texts: list[str] = []
        with self.gcs._subscribe(match) as sub:
            for attempt in range(retries + 1):
                self._send(self._command_sender(compid, command, p, attempt, use_int, frame))
                deadline = time.monotonic() + timeout
                while (left := deadline - time.monotonic()) > 0:
                    msg = sub.get(left)
                    if msg is None:
                        break
                    if msg.get_type() == "STATUSTEXT":
                        texts.append(str(msg.text))
                        continue
                    if msg.result == mavlink.MAV_RESULT_ACCEPTED:
                        return
                    if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
                        deadline = time.monotonic() + 3 * timeout
                        continue
                    raise CommandRefused(self.sysid, command, msg.result, self._statustext(sub, texts))
        raise NoReply([self.sysid], f"no COMMAND_ACK for {enum_name('MAV_CMD', command)} after "
                                    f"{retries + 1} tries, {timeout:g} s each")

    def _command_sender(self, compid: int, command: int, p: list[float], attempt: int, use_int: bool,
                        frame: int) -> Callable[[Any], None]:
        def send(mav: Any) -> None:
            if use_int:
                x, y = round(p[4] * 1e7), round(p[5] * 1e7)
                mav.command_int_send(self.sysid, compid, frame, command, 0, 0, p[0], p[1], p[2], p[3], x, y,
                                     p[6])
            else:
                mav.command_long_send(self.sysid, compid, command, min(attempt, 255), *p)
        return send

    def arm(self) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def disarm(self) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)

    def set_mode(self, name: str, confirm: float = MODE_CONFIRM) -> str:
        """DO_SET_MODE to mode ``name`` in the vehicle's own numbers, then wait up to ``confirm`` s
        for a HEARTBEAT in that mode; returns the mode that heartbeat shows.

        Raises CommandRefused or NoReply (as :meth:`command`), ModeNotReached when the heartbeats
        after the ACK show another mode or none arrives."""
        info = self.info
        canonical, main, sub = mode_request(info.mode_style, name, info.type, info.autopilot)
        self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
        seen = self.info.heartbeats
        px4 = info.mode_style is ModeStyle.PX4

        def shows(custom_mode: int) -> bool:  # PX4's low 16 bits are reserved
            return (custom_mode >> 16 == main | sub << 8) if px4 else custom_mode == main
        # Ask for the heartbeat now rather than within the vehicle's next second.
        self._request_message(info.compid, mavlink.MAVLINK_MSG_ID_HEARTBEAT)

        def reached(vs: dict[int, VehicleInfo]) -> bool:
            v = vs[self.sysid]
            return v.heartbeats > seen and shows(v.custom_mode)

        if self.gcs.wait_for(reached, confirm):
            return self.info.mode
        after = self.info
        if after.heartbeats == seen:
            raise ModeNotReached(f"vehicle {self.sysid} accepted mode {canonical}, but sent no HEARTBEAT "
                                 f"within {confirm:g} s to show it")
        raise ModeNotReached(f"vehicle {self.sysid} accepted mode {canonical}, but its HEARTBEAT shows "
                             f"{after.mode}")

    def mission_start(self) -> None:
        """MISSION_START (first to last item); a vehicle that answers UNSUPPORTED -- or a PX4-style
        one that does not answer -- is put in its mission mode instead (what MAVSDK and QGC do)."""
        try:
            self.command(mavlink.MAV_CMD_MISSION_START, 0, 0)
        except CommandRefused as e:
            if e.result != mavlink.MAV_RESULT_UNSUPPORTED:
                raise
            self.set_mode("mission")
        except NoReply:
            if self.info.mode_style is not ModeStyle.PX4:
                raise
            self.set_mode("mission")

    def goto(self, lat: float, lon: float, depth: float) -> None:
        """DO_REPOSITION (COMMAND_INT, MAV_FRAME_GLOBAL_INT) to ``depth`` m below the surface
        (z = -depth), switching to the vehicle's guided mode, at its default speed."""
        self.command(mavlink.MAV_CMD_DO_REPOSITION, -1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0,
                     math.nan, lat, lon, -depth, use_int=True)

    def rtl(self) -> None:
        """NAV_RETURN_TO_LAUNCH; as :meth:`mission_start`, a PX4-style vehicle that does not take it
        is put in AUTO.RTL."""
        try:
            self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        except CommandRefused as e:
            if e.result != mavlink.MAV_RESULT_UNSUPPORTED or self.info.mode_style is not ModeStyle.PX4:
                raise
            self.set_mode("rtl")
        except NoReply:
            if self.info.mode_style is not ModeStyle.PX4:
                raise
            self.set_mode("rtl")

    # ---- missions ---------------------------------------------------------------------------------------

    def _mission_match(self, mission_type: int, kinds: tuple[str, ...]) -> Callable[[Any], bool]:
        def match(msg: Any) -> bool:
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                return msg.get_srcSystem() == self.sysid
            return (kind in kinds and self._from_us(msg)
                    and getattr(msg, "mission_type", 0) == mission_type)
        return match

    def upload_mission(self, items: list[MissionItem], progress: Progress | None = None,
                       mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        """Upload ``items`` (renumbered 0..n-1, exactly one current); raises MissionRefused or NoReply."""
        items = renumber(replace(it, mission_type=mission_type) for it in items)
        n = len(items)
        compid = self.compid
        texts: list[str] = []
        with self.gcs._subscribe(self._mission_match(mission_type, _MISSION_REPLIES)) as sub:
            def send_count(mav: Any) -> None:
                mav.mission_count_send(self.sysid, compid, n, mission_type)

            last: Callable[[Any], None] = send_count
            self._send(last)
            timeout, tries, done = self.mission_timeout, 0, 0
            while True:
                msg = sub.get(timeout)
                if msg is None:
                    tries += 1
                    if tries > self.mission_retries:
                        what = "MISSION_REQUEST" if done == 0 else f"a request after item {done - 1}"
                        raise NoReply([self.sysid], f"no {what} for the mission upload after "
                                                    f"{tries} tries")
                    self._send(last)
                    continue
                kind = msg.get_type()
                if kind == "STATUSTEXT":
                    texts.append(str(msg.text))
                    continue
                if kind == "MISSION_ACK":
                    if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                        if progress is not None:
                            progress(n, n)
                        self.gcs.mission_counts[self.sysid] = n
                        return
                    raise MissionRefused(self.sysid, "upload", msg.type, self._statustext(sub, texts))
                seq = msg.seq
                if not 0 <= seq < n:
                    continue
                tries = 0
                timeout = self.mission_item_timeout
                it = items[seq]
                if kind == "MISSION_REQUEST":
                    last = _float_item_sender(self.sysid, compid, it)
                else:
                    last = _int_item_sender(self.sysid, compid, it)
                self._send(last)
                done = max(done, seq + 1)
                if progress is not None:
                    progress(seq, n)

    def download_mission(self, progress: Progress | None = None,
                         mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> list[MissionItem]:
        """The vehicle's mission; raises MissionRefused or NoReply."""
        compid = self.compid
        texts: list[str] = []
        kinds = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK")
        with self.gcs._subscribe(self._mission_match(mission_type, kinds)) as sub:
            def request_list(mav: Any) -> None:
                mav.mission_request_list_send(self.sysid, compid, mission_type)

            count = self._mission_reply(sub, request_list, "MISSION_COUNT", None, self.mission_timeout, texts,
                                        "download").count
            items: list[MissionItem] = []
            for seq in range(count):
                def request(mav: Any, seq: int = seq) -> None:
                    mav.mission_request_int_send(self.sysid, compid, seq, mission_type)

                msg = self._mission_reply(sub, request, ("MISSION_ITEM_INT", "MISSION_ITEM"), seq,
                                          self.mission_item_timeout, texts, "download")
                items.append(MissionItem.from_message(msg))
                if progress is not None:
                    progress(seq + 1, count)
            if count:
                self._send(lambda mav: mav.mission_ack_send(self.sysid, compid, mavlink.MAV_MISSION_ACCEPTED,
                                                            mission_type))
            if progress is not None and not count:
                progress(0, 0)
        self.gcs.mission_counts[self.sysid] = len(items)
        return items

    def _mission_reply(self, sub: _Subscription, send: Callable[[Any], None], kinds: str | tuple[str, ...],
                       seq: int | None, timeout: float, texts: list[str], what: str) -> Any:
        """Send ``send`` and wait for a reply of ``kinds`` (with ``seq``), resending on timeouts."""
        kinds = (kinds,) if isinstance(kinds, str) else kinds
        for _attempt in range(self.mission_retries + 1):
            self._send(send)
            deadline = time.monotonic() + timeout
            while (left := deadline - time.monotonic()) > 0:
                msg = sub.get(left)
                if msg is None:
                    break
                kind = msg.get_type()
                if kind == "STATUSTEXT":
                    texts.append(str(msg.text))
                elif kind == "MISSION_ACK" and "MISSION_ACK" not in kinds:
                    if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                        raise MissionRefused(self.sysid, what, msg.type, self._statustext(sub, texts))
                elif kind in kinds and (seq is None or msg.seq == seq):
                    return msg
        awaited = "/".join(kinds) + ("" if seq is None else f" {seq}")
        raise NoReply([self.sysid], f"no {awaited} for the mission {what} after {self.mission_retries + 1} "
                                    f"tries, {timeout:g} s each")

    def clear_mission(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        """MISSION_CLEAR_ALL; raises MissionRefused or NoReply."""
        compid = self.compid
        texts: list[str] = []
        with self.gcs._subscribe(self._mission_match(mission_type, ("MISSION_ACK",))) as sub:
            def clear(mav: Any) -> None:
                mav.mission_clear_all_send(self.sysid, compid, mission_type)

            ack = self._mission_reply(sub, clear, "MISSION_ACK", None, self.mission_timeout, texts, "clear")
            if ack.type != mavlink.MAV_MISSION_ACCEPTED:
                raise MissionRefused(self.sysid, "clear", ack.type, self._statustext(sub, texts))
        self.gcs.mission_counts[self.sysid] = 0

    def home(self, timeout: float = 1.0) -> MissionItem | None:
        """The vehicle's home position as a seq-0 item (asked for with REQUEST_MESSAGE when not yet
        heard), or None if it reports none."""
        info = self.info
        if info.home is None:
            with self.gcs._subscribe(lambda m: m.get_type() == "HOME_POSITION" and m.get_srcSystem()
                                     == self.sysid) as sub:
                self._request_message(info.compid, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
                sub.get(timeout)
            info = self.info
        return None if info.home is None else home_item(*info.home)

    # ---- parameters -------------------------------------------------------------------------------------

    def _request_message(self, compid: int, msgid: int) -> None:
        self._send(lambda mav: mav.command_long_send(self.sysid, compid, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                     msgid, 0, 0, 0, 0, 0, 0))

    def _read_index(self, compid: int, index: int) -> Callable[[Any], None]:
        def send(mav: Any) -> None:
            mav.param_request_read_send(self.sysid, compid, b"", index)
        return send

    def bytewise(self) -> bool:
        """Whether integer parameters travel bytewise (see the module docstring)."""
        info = self.info
        if info.capabilities is None:
            with self.gcs._subscribe(lambda m: m.get_type() == "AUTOPILOT_VERSION"
                                     and m.get_srcSystem() == self.sysid) as sub:
                self._request_message(info.compid, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
                sub.get(0.5)
            info = self.info
        caps = info.capabilities or 0
        if caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
            return True
        if caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST:
            return False
        return info.mode_style is ModeStyle.PX4

    def _param_match(self, name: str | None = None) -> Callable[[Any], bool]:
        def match(msg: Any) -> bool:
            if msg.get_srcSystem() != self.sysid:
                return False
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                return True
            return kind == "PARAM_VALUE" and (name is None or _param_id(msg.param_id) == name)
        return match

    def params(self, progress: Progress | None = None) -> dict[str, float]:
        """Every parameter (PARAM_REQUEST_LIST, missing indices asked for again), by name."""
        bytewise = self.bytewise()
        compid = self.compid
        got: dict[int, tuple[str, float, int]] = {}
        count: int | None = None
        with self.gcs._subscribe(self._param_match()) as sub:
            self._send(lambda mav: mav.param_request_list_send(self.sysid, compid))
            rounds = 0
            while count is None or len(got) < count:
                msg = sub.get(self.param_timeout)
                if msg is None:
                    rounds += 1
                    if rounds > self.param_retries:
                        have = f"{len(got)} of {count}" if count is not None else "none"
                        raise NoReply([self.sysid], f"parameter list incomplete ({have}) after "
                                                    f"{rounds} requests")
                    if count is None:
                        self._send(lambda mav: mav.param_request_list_send(self.sysid, compid))
                    else:
                        for index in [i for i in range(count) if i not in got][:64]:
                            self._send(self._read_index(compid, index))
                    continue
                if msg.get_type() != "PARAM_VALUE":
                    continue
                name = _param_id(msg.param_id)
                self.param_types[name] = msg.param_type
                if msg.param_index >= msg.param_count:
                    continue
                count = msg.param_count
                if msg.param_index not in got:
                    rounds = 0
                got[msg.param_index] = (name, decode_param(msg.param_value, msg.param_type, bytewise),
                                        msg.param_type)
                if progress is not None:
                    progress(len(got), count)
        return {name: value for name, value, _t in sorted(got.values())}

    def param_get(self, name: str) -> float:
        """One parameter (PARAM_REQUEST_READ by name); raises ParamError for one the vehicle lacks."""
        if not name or len(name) > 16:
            raise ParamError(f"{name!r} is not a parameter name (1 to 16 characters)")
        bytewise = self.bytewise()
        compid = self.compid
        texts: list[str] = []
        with self.gcs._subscribe(self._param_match(name)) as sub:
            for _attempt in range(self.param_retries + 1):
                self._send(lambda mav: mav.param_request_read_send(self.sysid, compid, name.encode(), -1))
                deadline = time.monotonic() + self.param_timeout
                while (left := deadline - time.monotonic()) > 0:
                    msg = sub.get(left)
                    if msg is None:
                        break
                    if msg.get_type() == "STATUSTEXT":
                        texts.append(str(msg.text))
                        continue
                    self.param_types[name] = msg.param_type
                    return decode_param(msg.param_value, msg.param_type, bytewise)
                said = next((t for t in texts if name in t), None)
                if said is not None:
                    # The vehicle's words only when they say more than that.
                    same = f"no parameter {name}".lower() in said.lower()
                    raise ParamError(f"vehicle {self.sysid} has no parameter {name}"
                                     + ("" if same else f" ({said})"))
        raise ParamError(f"vehicle {self.sysid} did not report parameter {name} after "
                         f"{self.param_retries + 1} requests: no such parameter?")

    def param_set(self, name: str, value: float) -> float:
        """Set a parameter; returns the value the vehicle reports. Raises ParamError when it keeps
        another value (with its STATUSTEXT), NoReply when it does not answer."""
        if not math.isfinite(value):
            raise ParamError(f"{name}: {value} is not a finite number")
        ptype = self.param_types.get(name)
        if ptype is None:
            self.param_get(name)
            ptype = self.param_types[name]
        if ptype in _INT_TYPES and value != int(value):
            kind = short_name("MAV_PARAM_TYPE", ptype, "MAV_PARAM_TYPE_")
            raise ParamError(f"{name} is an integer parameter ({kind}): {value:g} is not an integer")
        bytewise = self.bytewise()
        wire = encode_param(value, ptype, bytewise)
        want = decode_param(wire, ptype, bytewise)
        compid = self.compid
        texts: list[str] = []
        with self.gcs._subscribe(self._param_match(name)) as sub:
            for _attempt in range(self.param_retries + 1):
                self._send(lambda mav: mav.param_set_send(self.sysid, compid, name.encode(), wire, ptype))
                deadline = time.monotonic() + self.param_timeout
                while (left := deadline - time.monotonic()) > 0:
                    msg = sub.get(left)
                    if msg is None:
                        break
                    if msg.get_type() == "STATUSTEXT":
                        texts.append(str(msg.text))
                        continue
                    got = decode_param(msg.param_value, msg.param_type, bytewise)
                    if got == want or f32(got) == f32(want):
                        return got
                    said = self._statustext(sub, texts)
                    raise ParamError(f"vehicle {self.sysid} kept {name} = {got:g}, refusing {value:g}"
                                     + (f" ({said})" if said else ""))
        raise NoReply([self.sysid], f"no PARAM_VALUE for {name} after {self.param_retries + 1} PARAM_SETs")


def _int_item_sender(sysid: int, compid: int, it: MissionItem) -> Callable[[Any], None]:
    def send(mav: Any) -> None:
        mav.mission_item_int_send(sysid, compid, it.seq, it.frame, it.command, it.current, it.autocontinue,
                                  it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
                                  it.mission_type)
    return send


def _float_item_sender(sysid: int, compid: int, it: MissionItem) -> Callable[[Any], None]:
    p = it.params7()

    def send(mav: Any) -> None:
        mav.mission_item_send(sysid, compid, it.seq, it.frame, it.command, it.current, it.autocontinue,
                              it.param1, it.param2, it.param3, it.param4, p[4], p[5], it.z, it.mission_type)
    return send
