"""A MAVLink ground station's connections: discovery and telemetry of every vehicle on them.

Threads
    One reader per connection waits on its socket, parses what arrives under the connection's
    lock and puts the messages on one queue; one dispatcher takes them off, keeps each vehicle's
    :class:`~gcs.vehicle_info.VehicleInfo` and hands copies to the exchanges waiting for them
    (subscriptions); one thread sends the GCS HEARTBEAT (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) at
    1 Hz on every connection. pymavlink connections are not thread-safe, so every send and every
    parse on a connection holds its lock (the signing clock is shared by both).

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
    in such heartbeats is reported as :class:`~gcs.errors.SigningMismatch`, not as silent.

The protocols -- commands, missions, parameters -- are :mod:`gcs.command_protocol`,
:mod:`gcs.mission_protocol` and :mod:`gcs.param_protocol`, reached through
:meth:`GroundStation.vehicle` (a :class:`~gcs.vehicle.VehicleHandle`); their exchanges are tested
exactly in ``tests/test_gcs_*.py``.
"""

from __future__ import annotations

import contextlib
import os
import queue
import select
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from gcs.errors import EndpointError, SigningMismatch, VehicleUnreachable
from gcs.modes import ModeStyle, detect_style
from gcs.statustext import StatusTextAssembler
from gcs.vehicle import VehicleHandle
from gcs.vehicle_info import HEARTBEAT_PERIOD, VehicleInfo, fold

LISTEN_SETTLE = 1.2 * HEARTBEAT_PERIOD  # s of more listening on a listening connection
ENDPOINT_KINDS = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")

_LISTENING = ("udpin", "udp", "tcpin")
_SIGNING_EPOCH = 1_420_070_400  # 2015-01-01 UTC


class Subscription:
    """The messages one exchange waits for, queued by the dispatcher as they arrive."""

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
        self._subs: list[Subscription] = []
        self._inbox: queue.Queue[tuple[_Link, Any] | None] = queue.Queue()
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()  # wakes the readers' select() on close
        self._links: list[_Link] = []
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
                fold(v, kind, msg, now)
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

    # ---- what a vehicle's channel uses (gcs.channel.Station) ----------------------------------------------

    @contextlib.contextmanager
    def subscribe(self, match: Callable[[Any], bool]) -> Iterator[Subscription]:
        """The messages ``match`` selects, while the ``with`` block runs."""
        sub = Subscription(match)
        with self._lock:
            self._subs.append(sub)
        try:
            yield sub
        finally:
            with self._lock:
                self._subs.remove(sub)

    def send_to(self, sysid: int, build: Callable[[Any], None]) -> None:
        """``build(mav)`` on the connection vehicle ``sysid`` was last heard on."""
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


