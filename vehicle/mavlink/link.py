"""The transport of one vehicle's MAVLink 2 endpoint: one UDP socket, its clients, its outbound targets.

No message semantics live here (those are the caller's): the link sends what it is given, framed as
system ``sysid``, component 1 (MAV_COMP_ID_AUTOPILOT1), MAVLink 2, with pymavlink's generated
``common`` dialect, and hands back every well-formed message it receives.

Sockets and peers
    One UDP server socket per vehicle, bound to the caller's ``host`` and ``port``
    (:func:`default_port`: 14560 + sysid; IPv4). Any number of clients: an address becomes a client
    with its first well-formed message and stops being one after ``client_timeout`` s without one.
    Outbound ``targets`` (default 127.0.0.1:14550, where QGroundControl listens) receive everything
    :meth:`MavlinkLink.send` broadcasts whether they have spoken or not (a target that is also a
    client gets each message once). A message is packed once, then sent to each destination.

Receiving without blocking the caller's loop
    A background thread only reads datagrams and puts ``(tag, address, data)`` on a queue -- the
    caller's ``inbox`` (anything with ``put(item)``, so that a vehicle loop waits on one queue for
    Zenoh and MAVLink alike, as :mod:`common.inbox` drains it) or the link's own (:meth:`recv`). The
    loop then calls :meth:`MavlinkLink.parse` ``(address, data)``. Each address has its own pymavlink
    parser (``robust_parsing``), so frames of different clients never interleave and a frame split
    over several datagrams is put back together; after a frame it rejects, the parser looks for the
    next one from the byte after that frame's start, so garbage never puts it out of step for good.
    Malformed frames, bad CRCs, unknown message ids and truncated data are dropped and counted
    (:attr:`LinkStats.bad_frames`); neither
    :meth:`parse` nor the thread ever raises on what arrives (fuzzed in the tests; a million datagrams:
    ``python -m bench.fuzz_mavlink --frames 1000000``). The thread sleeps in a selector between
    datagrams: an idle link costs no CPU. :meth:`send` and :meth:`parse` may be called from any
    thread (a lock orders them).

Addressing
    The link does not filter on ``target_system``: the caller does, with :func:`addressed_to_us`
    (``target_system`` 0 or our id; a message without target fields is a broadcast).

Signing (MAVLink 2, ``signing_key``: 32 bytes, e.g.
:func:`common.mavlink.signing.key_from_passphrase_file`, the key that MAVProxy's ``signing setup
PASSPHRASE`` derives)
    Everything sent is signed: link id ``link_id``, timestamp in 10 us units since 2015-01-01 UTC,
    never behind the wall clock, one more per message. On reception pymavlink's rules apply -- per
    (link id, system, component) stream a timestamp not newer than the last is a replay, a new stream
    over a minute behind our clock is stale -- with one hardening: the signature is verified before
    the stream's timestamp is updated (as the C library's ``mavlink_signature_check`` does), so a
    forged frame -- or one whose signature block was damaged on the way -- cannot push a stream's
    timestamp ahead and lock its owner out (stock pymavlink 2.4 records the timestamp first). The
    stream table is shared by all clients' parsers, so a frame replayed from another address is a
    replay too. A signed frame that fails (other key, replayed, stale) is dropped and counted
    (:attr:`LinkStats.bad_signatures`; pymavlink also logs replays and stale streams at INFO on its
    logger ``pymavlink.dialects.v20.common``). An unsigned message is delivered, marked unsigned
    (:func:`is_signed` is False) -- unless ``accept_unsigned(msgid)`` says no -- so the caller can
    refuse unsigned commands, parameter writes and mission writes while still answering e.g. a
    HEARTBEAT. Without a key nothing is signed and :func:`is_signed` is always False.
    SETUP_SIGNING carries the key in clear: the link never forwards or re-broadcasts anything it
    receives (it is one endpoint, not a router); a caller that acts on SETUP_SIGNING must only accept
    it signed, or over a trusted link, and must never echo it.

Telemetry log (``tlog_path``)
    Every message sent and every message received (as delivered by :meth:`parse`) is appended in the
    standard .tlog format that ``pymavlink.mavutil.mavlink_connection(path)`` and mavlogdump read: 8
    bytes big-endian microseconds since the Unix epoch (the two low bits 0, as mavutil writes them:
    readers take them for a link number), then the raw frame. Timestamps strictly increase. The file
    is buffered and flushed every :data:`TLOG_FLUSH_INTERVAL` s -- by the caller's writes or, when
    the caller is idle, by the reader thread -- so a killed process loses less than one second of it.

Cost (``python -m bench.fuzz_mavlink --cost``): about 10-15 us of CPU to encode, pack, sign and send a
message to two destinations, 15-30 us to receive and parse one.

Not set: nothing global. pymavlink's ``MAV_IGNORE_CRC`` environment variable (which makes it accept
corrupted frames) is refused at construction.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import hmac
import queue
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

Address = tuple[str, int]

PORT_BASE = 14560  #: a vehicle's default port is PORT_BASE + sysid
DEFAULT_TARGETS: tuple[Address, ...] = (("127.0.0.1", 14550),)  # QGroundControl's UDP port
DEFAULT_CLIENT_TIMEOUT = 15.0  # s without a well-formed message before a client is dropped
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
DEFAULT_TAG = "mavlink"
TLOG_FLUSH_INTERVAL = 0.5  # s between a tlog write and its flush at the latest: < 1 s lost on a kill
MAX_PEERS = 64  # addresses with a parser; beyond that the longest silent one is forgotten

_SIGNING_EPOCH_10US = 1_420_070_400 * 100_000  # 2015-01-01T00:00:00Z in 10 us units since 1970
_INVALID_SIGNATURE = "Invalid signature"  # pymavlink's MAVError text for a refused signature
_BAD_PREFIX = "Bad prefix"  # pymavlink's reason for a run of bytes before a magic byte
_FRAMED_REASONS = (_INVALID_SIGNATURE, _BAD_PREFIX)  # rejected data that is not to be rescanned
_MAGIC = (mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2)
_MAX_RESCANS = 32  # rejected frames rescanned per datagram (a decode each)
_MAX_DATAGRAM = 65535
_TLOG_STAMP = struct.Struct(">Q")


@dataclass(frozen=True)
class MavlinkSettings:
    """Where a vehicle's MAVLink endpoint listens and sends (``shoal-vehicle --mavlink-*``)."""

    host: str = "127.0.0.1"
    port: int | None = None  # None: default_port(sysid); 0: any free port
    targets: tuple[Address, ...] = DEFAULT_TARGETS
    signing_key: bytes | None = None
    tlog: Path | None = None


def default_port(sysid: int) -> int:
    """The UDP port of vehicle ``sysid``'s MAVLink endpoint unless told otherwise: 14560 + sysid."""
    return PORT_BASE + sysid


class Inbox(Protocol):
    """Where the reader thread puts datagrams: anything with ``put(item)`` -- a :class:`queue.Queue`,
    a :class:`queue.SimpleQueue`, the vehicle loop's inbox."""

    def put(self, item: Any, /) -> None: ...


class LinkBindError(OSError):
    """The link's UDP port could not be opened; ``str()`` is one line naming the address and why."""

    def __str__(self) -> str:
        return str(self.strerror)


# ---- message helpers ----------------------------------------------------------------------------------


def is_signed(msg: Any) -> bool:
    """Whether ``msg`` arrived signed with our key, fresh and not replayed (pymavlink's ``_signed``).

    Always False on a link without a signing key (nothing can be verified there)."""
    return bool(getattr(msg, "_signed", False))


def target_system(msg: Any) -> int | None:
    """``msg``'s ``target_system`` field, or None for a message without one (a broadcast)."""
    value = getattr(msg, "target_system", None)
    return None if value is None else int(value)


def addressed_to_us(msg: Any, sysid: int) -> bool:
    """Whether ``msg`` is for system ``sysid``: its ``target_system`` is 0 (broadcast) or ``sysid``,
    or it has no target fields. The link does not filter; its caller does, with this."""
    target = target_system(msg)
    return target is None or target in (0, sysid)


# ---- the link ---------------------------------------------------------------------------------------


@dataclass
class LinkStats:
    """Counters of one link (plain ints, updated without locks: a snapshot may be a little stale)."""

    datagrams_in: int = 0
    bytes_in: int = 0
    messages_in: int = 0  #: delivered by parse()
    #: dropped: garbage run, bad CRC, bad length or flags, truncated, unknown id (a bogus frame found
    #: in garbage, and the run rescanned after it, count one each)
    bad_frames: int = 0
    unknown_ids: int = 0  #: of bad_frames: well-framed but a message id outside the common dialect
    bad_signatures: int = 0  #: signed but with another key, replayed or stale: dropped
    unsigned_rejected: int = 0  #: unsigned and refused by accept_unsigned: dropped
    parser_errors: int = 0  #: exceptions out of pymavlink's parser (the peer's parser is then reset)
    messages_out: int = 0
    datagrams_out: int = 0
    send_errors: int = 0
    receive_errors: int = 0
    clients_dropped: int = 0  #: clients forgotten after client_timeout s of silence


class _NoFile:
    """The sender's ``file``: pymavlink's ``*_send`` helpers would bypass the link."""

    def write(self, buf: bytes) -> None:
        raise RuntimeError("build messages with link.mav.<name>_encode(...) and send them with link.send()")


class _Parser(mavlink.MAVLink):  # type: ignore[misc]
    """pymavlink's parser, verifying a signature before it updates the stream's timestamp, and
    looking for the next frame inside a frame it rejects.

    pymavlink's robust parser (like the C library's) drops the whole of a frame it rejects: as many
    bytes as that frame's length byte claims. When the frame was not one -- a stray magic byte in
    garbage or inside another frame -- the next real frames are swallowed, and the parser can stay
    out of step for good: a byte that is the same in every frame of a stream (a high byte of the
    signing timestamp, which stays 0xFD for 167 s every 11.9 h) reads as a magic byte whose "length"
    carries the parser to the same place in a later frame, every time. So when a rejected frame
    ends neither where a frame starts (a magic byte) nor where the data received ends (a datagram
    holds whole frames), parsing resumes one byte after its magic byte, and a real frame further on
    then parses. A frame that does end there keeps its boundary: a frame damaged on the way, or of
    a message outside our dialect, is dropped without holding up the frames after it. So is a frame
    whose CRC held but whose signature failed: it was a frame. Rescanning costs a decode for each
    candidate start, so a datagram gets :data:`_MAX_RESCANS` of them; after that, pymavlink's rule.
    """

    buf: bytearray  # pymavlink's: bytes received, parsed up to buf_index
    buf_index: int

    def __init__(self, signing: Any) -> None:
        super().__init__(None)
        self.robust_parsing = True
        self.signing = signing  # shared by every peer: one stream table, one clock
        self.sig_failed = False
        self._rescans = _MAX_RESCANS

    def parse_buffer(self, data: bytes | bytearray) -> Any:
        self._rescans = _MAX_RESCANS  # a budget per datagram
        return super().parse_buffer(data)

    def parse_char(self, c: bytes | bytearray) -> Any:
        buf = self.buf  # pymavlink swaps in a new buffer once it has parsed all of this one
        m = super().parse_char(c)
        if (self._rescans > 0 and self.buf is buf and self.buf_index < len(buf)
                and buf[self.buf_index] not in _MAGIC
                and (isinstance(m, mavlink.MAVLink_unknown)
                     or (isinstance(m, mavlink.MAVLink_bad_data) and m.reason not in _FRAMED_REASONS))):
            self._rescans -= 1
            self.buf_index -= len(m.get_msgbuf()) - 1  # back to the byte after the rejected magic
        return m

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        digest = hashlib.sha256(self.signing.secret_key)
        digest.update(msgbuf[:-6])
        ok = hmac.compare_digest(digest.digest()[:6], bytes(msgbuf[-6:]))
        ok = ok and bool(super().check_signature(msgbuf, srcSystem, srcComponent))
        self.sig_failed = not ok
        return ok


@dataclass
class _Peer:
    parser: _Parser
    heard: float  # monotonic time of the latest datagram
    valid: float | None = None  # ... of the latest well-formed message: a client while recent


class _Tlog:
    """Buffered .tlog appender; every call with the link's lock held.

    ``due`` is None while everything written is on disk, else the monotonic time by which it must be:
    the caller's next write flushes when it is past, and the reader thread wakes for it when the caller
    writes no more (``on_dirty`` wakes that thread as the first unflushed record is written)."""

    def __init__(self, path: Path, on_dirty: Callable[[], None]) -> None:
        self._file: IO[bytes] = open(path, "ab", buffering=1 << 16)  # noqa: SIM115
        self._on_dirty = on_dirty
        self._last_us = 0
        self._flushed = time.monotonic()
        self.due: float | None = None

    def write(self, frame: bytes | bytearray, now: float) -> None:
        us = (time.time_ns() // 1000) & ~3
        if us <= self._last_us:
            us = self._last_us + 4
        self._last_us = us
        self._file.write(_TLOG_STAMP.pack(us) + frame)
        if self.due is None:
            self.due = max(now, self._flushed + TLOG_FLUSH_INTERVAL)
            if self.due > now:
                self._on_dirty()
        self.flush_if_due(now)

    def flush_if_due(self, now: float) -> None:
        if self.due is not None and now >= self.due:
            self._file.flush()
            self.due = None
            self._flushed = now

    def close(self) -> None:
        self._file.close()


class MavlinkLink:
    """One vehicle's MAVLink endpoint (see the module docstring).

    Parameters
    ----------
    sysid : int
        This vehicle's system id (1..255), the ``srcSystem`` of everything sent.
    host, port : str, int or None
        Where the UDP socket binds (IPv4). ``port`` None: :func:`default_port`; 0: any free port
        (read :attr:`address`). A port in use raises :class:`LinkBindError`.
    targets : iterable of (host, port)
        Outbound destinations that receive every broadcast (default 127.0.0.1:14550).
    client_timeout : float
        s without a well-formed message after which a client is dropped.
    inbox, tag : :class:`Inbox` (e.g. a queue.Queue) or None, str
        Where the reader thread puts ``(tag, (host, port), data)``; None: the link's own queue,
        read by :meth:`recv`.
    signing_key : bytes or None
        32-byte MAVLink 2 signing key (:func:`common.mavlink.signing.key_from_passphrase_file`);
        None: no signing.
    link_id : int
        The link id in our signatures.
    accept_unsigned : callable(msgid) -> bool, optional
        With a key, whether an unsigned message of that id is delivered (marked unsigned); default
        all are, and the caller refuses by :func:`is_signed`.
    tlog_path : path or None
        Telemetry log to append to.
    """

    def __init__(self, sysid: int, host: str = "127.0.0.1", port: int | None = None, *,
                 targets: Iterable[Address] = DEFAULT_TARGETS,
                 client_timeout: float = DEFAULT_CLIENT_TIMEOUT,
                 inbox: Inbox | None = None, tag: str = DEFAULT_TAG,
                 signing_key: bytes | None = None, link_id: int = 0,
                 accept_unsigned: Callable[[int], bool] | None = None,
                 tlog_path: str | Path | None = None) -> None:
        if not 1 <= sysid <= 255:
            raise ValueError(f"system id {sysid} is not in 1..255")
        if client_timeout <= 0:
            raise ValueError(f"client_timeout {client_timeout} is not positive")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"a MAVLink 2 signing key has 32 bytes, not {len(signing_key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"link id {link_id} is not in 0..255")
        if mavlink.MAVLINK_IGNORE_CRC:
            raise RuntimeError("MAV_IGNORE_CRC is set in the environment: pymavlink would accept corrupted "
                               "frames")
        self.sysid = sysid
        self.client_timeout = float(client_timeout)
        self.stats = LinkStats()
        self._tag = tag
        self._queue: queue.Queue[tuple[str, Address, bytes]] | None = None  # the link's own, for recv()
        if inbox is None:
            self._queue = queue.Queue()
            inbox = self._queue
        self.inbox: Inbox = inbox
        self._accept_unsigned = accept_unsigned
        self._lock = threading.Lock()
        self._closed = False
        self._stop = threading.Event()

        self._signing = mavlink.MAVLinkSigning()
        if signing_key is not None:
            self._signing.secret_key = bytes(signing_key)
            self._signing.sign_outgoing = True
            self._signing.link_id = link_id
            self._signing.allow_unsigned_callback = self._allow_unsigned
            self._advance_signing_clock()
        #: The encoder: build messages with ``link.mav.<name>_encode(...)``, send with :meth:`send`.
        self.mav = mavlink.MAVLink(_NoFile(), srcSystem=sysid, srcComponent=COMPONENT_ID)
        self.mav.signing = self._signing
        self._peers: dict[Address, _Peer] = {}
        self._targets = [_resolve(h, p) for h, p in targets]
        self._next_prune = 0.0

        port = default_port(sysid) if port is None else port
        self._sock = _bind(host, port)
        self._sock.setblocking(False)  # a full send buffer drops (send_errors), never blocks the caller
        self.address: Address = self._sock.getsockname()[:2]
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        try:
            self._tlog = None if tlog_path is None else _Tlog(Path(tlog_path), self._wake)
        except BaseException:
            self._close_sockets()
            raise
        self._thread = threading.Thread(target=self._read_loop, name=f"mavlink-link-{sysid}", daemon=True)
        self._thread.start()

    # ---- sending ------------------------------------------------------------------------------------

    def send(self, msg: Any, to: Address | None = None) -> int:
        """Pack ``msg`` once (MAVLink 2, signed with a key) and send it to ``to``, or with None to every
        live client and every outbound target. Returns how many datagrams went out; a destination the
        kernel refuses is counted in ``stats.send_errors``, never raised."""
        with self._lock:
            if self._closed:
                raise RuntimeError("the MAVLink link is closed")
            if self._signing.sign_outgoing:
                self._advance_signing_clock()
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            dests = self._destinations() if to is None else (to,)
            sent = 0
            for dest in dests:
                try:
                    self._sock.sendto(buf, dest)
                    sent += 1
                except OSError:
                    self.stats.send_errors += 1
            self.stats.messages_out += 1
            self.stats.datagrams_out += sent
            if self._tlog is not None:
                self._tlog.write(buf, time.monotonic())
        return sent

    def set_signing_key(self, key: bytes) -> None:
        """Sign and verify with ``key`` (32 bytes) from now on: a key rotation (SETUP_SIGNING over a
        link signed with the current key). Only on a link that signs already."""
        if len(key) != 32:
            raise ValueError(f"a MAVLink 2 signing key has 32 bytes, not {len(key)}")
        with self._lock:
            if self._signing.secret_key is None:
                raise RuntimeError("this link does not sign: it has no key to rotate")
            self._signing.secret_key = bytes(key)

    def clients(self) -> list[Address]:
        """The addresses that sent a well-formed message within the last ``client_timeout`` s."""
        with self._lock:
            self._prune(time.monotonic(), force=True)
            return [a for a, p in self._peers.items() if p.valid is not None]

    # ---- receiving ----------------------------------------------------------------------------------

    def parse(self, address: Address, data: bytes) -> list[Any]:
        """The messages completed by datagram ``data`` from ``address`` (with its earlier partial
        frames), in order; what is malformed is dropped and counted. Never raises on ``data``.

        A well-formed message makes ``address`` a client (or keeps it one). Messages are delivered
        whatever their ``target_system`` (filter with :func:`addressed_to_us`) and, with signing,
        unsigned ones too (check :func:`is_signed`)."""
        out: list[Any] = []
        with self._lock:
            now = time.monotonic()
            self._prune(now)
            peer = self._peers.get(address)
            if peer is None:
                peer = self._add_peer(address, now)
            peer.heard = now
            if self._signing.secret_key is not None:
                self._advance_signing_clock()
            try:
                msgs = peer.parser.parse_buffer(data) or ()
            except Exception:
                # pymavlink's robust parser is not meant to raise; if it does, its state is unknown
                self.stats.parser_errors += 1
                self.stats.bad_frames += 1
                peer.parser = _Parser(self._signing)
                msgs = ()
            for m in msgs:
                if isinstance(m, mavlink.MAVLink_bad_data):
                    if m.reason != _INVALID_SIGNATURE:  # those are counted by _allow_unsigned
                        self.stats.bad_frames += 1
                elif isinstance(m, mavlink.MAVLink_unknown):
                    self.stats.bad_frames += 1
                    self.stats.unknown_ids += 1
                else:
                    out.append(m)
            if out:
                peer.valid = now
                self.stats.messages_in += len(out)
                if self._tlog is not None:
                    for m in out:
                        self._tlog.write(m.get_msgbuf(), now)
        return out

    def recv(self, timeout: float = 0.0) -> list[tuple[Any, Address]]:
        """With the link's own queue: wait up to ``timeout`` s for a datagram, then parse it and every
        datagram already queued; ``(message, address)`` pairs in arrival order."""
        q = self._queue
        if q is None:
            raise RuntimeError("this link's datagrams go to the caller's inbox: call parse() on them")
        out: list[tuple[Any, Address]] = []
        try:
            item = q.get(timeout=timeout) if timeout > 0 else q.get_nowait()
        except queue.Empty:
            return out
        while True:
            _tag, address, data = item
            out.extend((m, address) for m in self.parse(address, data))
            try:
                item = q.get_nowait()
            except queue.Empty:
                return out

    # ---- lifetime -----------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop and join the reader thread, close the socket and the tlog (flushed). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self._wake()
        self._thread.join()
        self._close_sockets()
        with self._lock:
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> MavlinkLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- internals ----------------------------------------------------------------------------------

    def _read_loop(self) -> None:
        """The reader thread: datagrams onto the inbox; the tlog's flush when the caller writes no more.

        It sleeps in the selector until a datagram, a wake-up or the tlog's flush is due: an idle link
        costs no CPU."""
        sock, put, tag, stats, stop = self._sock, self.inbox.put, self._tag, self.stats, self._stop
        with selectors.DefaultSelector() as selector:
            selector.register(sock, selectors.EVENT_READ)
            selector.register(self._wake_r, selectors.EVENT_READ)
            while not stop.is_set():
                try:
                    tlog = self._tlog
                    due = None if tlog is None else tlog.due
                    timeout = None if due is None else max(due - time.monotonic(), 0.0)
                    for key, _events in selector.select(timeout):
                        if key.fileobj is self._wake_r:
                            with contextlib.suppress(BlockingIOError):
                                self._wake_r.recv(4096)
                            continue
                        while not stop.is_set():  # everything the kernel holds, then select again
                            try:
                                data, address = sock.recvfrom(_MAX_DATAGRAM)
                            except BlockingIOError:
                                break
                            if data:  # an empty datagram carries nothing
                                put((tag, address[:2], data))
                            stats.datagrams_in += 1  # after the put: counted means queued
                            stats.bytes_in += len(data)
                    if tlog is not None and tlog.due is not None:
                        with self._lock:
                            if self._tlog is not None:
                                self._tlog.flush_if_due(time.monotonic())
                except Exception:  # never let the thread die; back off a little on a persistent error
                    stats.receive_errors += 1
                    if stop.wait(0.05):
                        break

    def _wake(self) -> None:
        """Get the reader thread out of its selector (to stop, or to time the tlog's flush)."""
        with contextlib.suppress(OSError):  # BlockingIOError: a wake-up is pending already
            self._wake_w.send(b"\0")

    def _close_sockets(self) -> None:
        for sock in (self._sock, self._wake_r, self._wake_w):
            sock.close()

    def _allow_unsigned(self, parser: _Parser, msgid: int) -> bool:
        """pymavlink's ``allow_unsigned_callback``: also called for a signed frame that failed."""
        if parser.sig_failed:
            parser.sig_failed = False
            self.stats.bad_signatures += 1
            return False
        if self._accept_unsigned is None or self._accept_unsigned(msgid):
            return True
        self.stats.unsigned_rejected += 1
        return False

    def _advance_signing_clock(self) -> None:
        """Keep the signing timestamp (ours and the staleness reference) at least the wall clock."""
        now = time.time_ns() // 10_000 - _SIGNING_EPOCH_10US
        self._signing.timestamp = max(self._signing.timestamp, now)

    def _add_peer(self, address: Address, now: float) -> _Peer:
        if len(self._peers) >= MAX_PEERS:
            oldest = min(self._peers, key=lambda a: self._peers[a].heard)
            self._forget(oldest)
        peer = _Peer(_Parser(self._signing), now)
        self._peers[address] = peer
        return peer

    def _forget(self, address: Address) -> None:
        peer = self._peers.pop(address)
        if peer.valid is not None:
            self.stats.clients_dropped += 1

    def _prune(self, now: float, force: bool = False) -> None:
        """Drop clients (and parsers) silent for ``client_timeout`` s; at most every 0.1 s unless forced."""
        if not force and now < self._next_prune:
            return
        self._next_prune = now + 0.1
        limit = now - self.client_timeout
        for address in [a for a, p in self._peers.items() if p.heard < limit]:
            self._forget(address)
        for peer in self._peers.values():
            if peer.valid is not None and peer.valid < limit:  # heard, but nothing well-formed
                peer.valid = None
                self.stats.clients_dropped += 1

    def _destinations(self) -> list[Address]:
        self._prune(time.monotonic())
        dests = list(self._targets)
        dests.extend(a for a, p in self._peers.items() if p.valid is not None and a not in self._targets)
        return dests


def _resolve(host: str, port: int) -> Address:
    """A target as the numeric address its replies come from, so that it is not sent to twice."""
    info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    return str(info[0][4][0]), int(info[0][4][1])


def _bind(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        why = "already in use" if e.errno == errno.EADDRINUSE else (e.strerror or str(e))
        raise LinkBindError(e.errno, f"cannot open MAVLink UDP port {host}:{port}: {why}") from e
    return sock
