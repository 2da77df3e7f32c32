"""vehicle.mavlink.link: one vehicle's MAVLink 2 endpoint over UDP (real sockets, 127.0.0.1 only)."""

from __future__ import annotations

import hashlib
import importlib
import itertools
import os
import queue
import random
import selectors
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.inbox import drain
from common.mavlink.signing import SigningKeyError, key_from_passphrase, key_from_passphrase_file
from tests.waiting import wait_for
from vehicle.mavlink.link import (
    _MAX_RESCANS,
    COMPONENT_ID,
    MAX_PEERS,
    LinkBindError,
    MavlinkLink,
    addressed_to_us,
    default_port,
    is_signed,
    target_system,
)

LOCAL = "127.0.0.1"
SYSID = 7
WAIT_S = 5.0
ROOT = Path(__file__).resolve().parents[1]


def _bench_fuzz() -> ModuleType:
    """``bench.fuzz_mavlink`` (the fuzz generator and cost probe): ``bench`` is not an installed package,
    so a bare ``pytest`` (unlike ``python -m pytest``) needs the source tree on the path."""
    try:
        return importlib.import_module("bench.fuzz_mavlink")
    except ModuleNotFoundError:
        sys.path.insert(0, str(ROOT))
        return importlib.import_module("bench.fuzz_mavlink")


_fz = _bench_fuzz()
KEY, OTHER_KEY, Fuzzer, _cost, client_mav = _fz.KEY, _fz.OTHER_KEY, _fz.Fuzzer, _fz._cost, _fz.client_mav
fuzz, heartbeat, pack, recover, signing_now = _fz.fuzz, _fz.heartbeat, _fz.pack, _fz.recover, _fz.signing_now
RECOVERY_BOUND = _fz.RECOVERY_BOUND


class Client:
    """A ground station on 127.0.0.1: a UDP socket with its own pymavlink encoder and parser."""

    def __init__(self, key: bytes | None = None, sysid: int = 255, compid: int = 190, link_id: int = 0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOCAL, 0))
        self.address: tuple[str, int] = self.sock.getsockname()
        self.mav = client_mav(sysid, compid, key, link_id)
        self.parser = client_mav(sysid, compid, key, link_id)

    def send_frame(self, frame: bytes, to: tuple[str, int]) -> None:
        self.sock.sendto(frame, to)

    def hello(self, link: MavlinkLink) -> bytes:
        frame = heartbeat(self.mav)
        self.send_frame(frame, link.address)
        return frame

    def datagram(self, timeout: float = WAIT_S) -> bytes:
        self.sock.settimeout(timeout)
        data, _ = self.sock.recvfrom(65535)
        return data

    def messages(self, timeout: float = WAIT_S) -> list[Any]:
        """The messages of the next datagram (parsed by this client's parser)."""
        return [m for m in self.parser.parse_buffer(self.datagram(timeout)) or []
                if m.get_type() != "BAD_DATA"]

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def clients() -> Iterator[Callable[..., Client]]:
    made: list[Client] = []

    def make(**kwargs: Any) -> Client:
        made.append(Client(**kwargs))
        return made[-1]

    yield make
    for c in made:
        c.close()


@pytest.fixture
def links() -> Iterator[Callable[..., MavlinkLink]]:
    made: list[MavlinkLink] = []

    def make(**kwargs: Any) -> MavlinkLink:
        kwargs.setdefault("port", 0)
        kwargs.setdefault("targets", [])
        made.append(MavlinkLink(kwargs.pop("sysid", SYSID), LOCAL, **kwargs))
        return made[-1]

    yield make
    for link in made:
        link.close()


def collect(link: MavlinkLink, until: Callable[[list[tuple[Any, tuple[str, int]]]], bool],
            timeout: float = WAIT_S) -> list[tuple[Any, tuple[str, int]]]:
    """Everything ``link.recv`` delivers until ``until(delivered)`` holds."""
    got: list[tuple[Any, tuple[str, int]]] = []
    deadline = time.monotonic() + timeout
    while not until(got):
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"timed out; got {[(m.get_type(), a) for m, a in got]}")
        got.extend(link.recv(timeout=min(left, 0.1)))
    return got


def register(link: MavlinkLink, *cs: Client) -> None:
    for c in cs:
        c.hello(link)
    collect(link, lambda _got: set(link.clients()) >= {c.address for c in cs})


def telemetry(link: MavlinkLink) -> Any:
    return link.mav.attitude_encode(1234, 0.1, -0.2, 1.5, 0.0, 0.0, 0.01)


def assert_marker_comes_first(link: MavlinkLink, client: Client) -> None:
    """Nothing reached ``client`` before now: a marker sent to it now is the first datagram it gets
    (one sender's datagrams on loopback arrive in order)."""
    link.send(link.mav.named_value_int_encode(0, b"marker", 7), to=client.address)
    got = client.messages()
    assert [(m.get_type(), getattr(m, "name", None)) for m in got] == [("NAMED_VALUE_INT", "marker")], got


# ---- clients and targets ---------------------------------------------------------------------------


def test_two_clients_at_once_both_receive_telemetry_from_sysid_component_1(links, clients) -> None:
    link = links()
    a, b = clients(), clients()
    register(link, a, b)
    assert link.send(telemetry(link)) == 2
    for c in (a, b):
        (msg,) = c.messages()
        assert msg.get_type() == "ATTITUDE" and msg.time_boot_ms == 1234
        assert (msg.get_srcSystem(), msg.get_srcComponent()) == (SYSID, COMPONENT_ID) == (SYSID, 1)
        assert msg.get_msgbuf()[0] == 0xFD  # MAVLink 2


def test_each_message_is_packed_once_for_all_destinations(links, clients) -> None:
    target = clients()
    link = links(targets=[target.address])
    a, b = clients(), clients()
    register(link, a, b)
    msg = telemetry(link)
    packs = []
    real_pack = msg.pack

    def counting_pack(mav: Any, **kw: Any) -> bytes:
        packs.append(1)
        return real_pack(mav, **kw)

    msg.pack = counting_pack
    assert link.send(msg) == 3
    assert len(packs) == 1
    frames = {c.datagram() for c in (a, b, target)}
    assert len(frames) == 1  # the same bytes (sequence number included) to everyone


def test_outbound_target_receives_without_ever_speaking(links, clients) -> None:
    target = clients()
    link = links(targets=[("localhost", target.address[1])])  # resolved to 127.0.0.1
    assert link.clients() == []
    link.send(link.mav.heartbeat_encode(12, 0, 1, 0, 3))
    (msg,) = target.messages()
    assert msg.get_type() == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_SUBMARINE


def test_target_that_also_speaks_gets_one_copy(links, clients) -> None:
    qgc = clients()
    link = links(targets=[qgc.address])
    register(link, qgc)
    assert link.send(telemetry(link)) == 1
    qgc.datagram()
    assert_marker_comes_first(link, qgc)


def test_send_to_one_client_only(links, clients) -> None:
    link = links()
    a, b = clients(), clients()
    register(link, a, b)
    link.send(telemetry(link), to=a.address)
    a.datagram()
    assert_marker_comes_first(link, b)


def test_silent_client_is_dropped_and_stops_receiving_then_comes_back(links, clients) -> None:
    link = links(client_timeout=0.3)
    a, b = clients(), clients()
    register(link, a, b)

    def a_gone() -> bool:  # b keeps talking, a is silent
        b.hello(link)
        link.recv(timeout=0.02)
        return a.address not in link.clients()

    wait_for("drop of the silent client", a_gone, WAIT_S)
    assert b.address in link.clients()
    assert link.stats.clients_dropped == 1
    assert link.send(telemetry(link)) == 1
    b.datagram()

    register(link, a)  # speaking again makes it a client again
    assert_marker_comes_first(link, a)  # the telemetry sent while it was dropped never went to it
    link.send(telemetry(link))
    a.datagram()


def test_garbage_alone_does_not_make_a_client(links, clients) -> None:
    link = links()
    c = clients()
    c.send_frame(b"\x00hello", link.address)
    wait_for("parse of the garbage", lambda: link.recv() or link.stats.bad_frames, WAIT_S)
    assert link.clients() == []
    assert link.stats.bad_frames == 1


def test_parsers_are_bounded(links) -> None:
    link = links()
    for port in range(MAX_PEERS * 2):
        link.parse((LOCAL, 20000 + port), b"\xfd\x09")  # a partial frame per address
    assert len(link._peers) == MAX_PEERS


# ---- receiving ----------------------------------------------------------------------------------------


def test_interleaved_partial_frames_from_two_clients_both_parse(links, clients) -> None:
    link = links()
    a, b = clients(sysid=201), clients(sysid=202)
    fa = pack(a.mav, a.mav.command_long_encode(SYSID, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    fb = pack(b.mav, b.mav.statustext_encode(6, b"hello from b"))
    for i in range(3):  # a's first third, b's first third, a's second third, ...
        a.send_frame(fa[i * len(fa) // 3:(i + 1) * len(fa) // 3], link.address)
        b.send_frame(fb[i * len(fb) // 3:(i + 1) * len(fb) // 3], link.address)
    got = collect(link, lambda g: len(g) == 2)
    by_addr = {addr: m for m, addr in got}
    assert by_addr[a.address].get_type() == "COMMAND_LONG" and by_addr[a.address].command == 400
    assert by_addr[b.address].text == "hello from b"
    assert link.stats.bad_frames == 0


def test_several_frames_in_one_datagram_and_split_across_datagrams(links) -> None:
    link = links()
    mav = client_mav(200)
    frames = b"".join(heartbeat(mav) for _ in range(3))
    assert [m.get_type() for m in link.parse((LOCAL, 1), frames[:50])] == ["HEARTBEAT", "HEARTBEAT"]
    assert [m.get_type() for m in link.parse((LOCAL, 1), frames[50:])] == ["HEARTBEAT"]


def test_a_parser_out_of_step_finds_the_next_frame_when_every_frame_holds_a_magic_byte(links) -> None:
    """The CI failure of 2026-12-19. A signing timestamp whose byte 3 is 0xFD (for 167 s every 11.9 h)
    put a magic byte at offset 25 of every signed HEARTBEAT, and the bytes after it there, read as a
    length, carried stock pymavlink's robust parser to offset 25 of a later frame, for ever: once
    garbage had put the parser out of step, it never parsed another frame. Here the same trap is laid
    without a clock: custom_mode puts 0xFD, then a "length" of 21, at offset 10 of 21-byte frames."""
    link = links()
    mav = client_mav(201)
    frames = [pack(mav, mav.heartbeat_encode(6, 8, 0, 0x15FD, 0)) for _ in range(21)]
    assert all(len(f) == 21 and f[10:12] == b"\xfd\x15" for f in frames)
    assert link.parse((LOCAL, 1), frames[0][:15]) == []  # a truncated frame: the parser is now mid-frame
    got = [m.get_type() for f in frames[1:] for m in link.parse((LOCAL, 1), f)]
    assert got == ["HEARTBEAT"] * 20  # none lost: the truncated frame's bytes were rescanned
    # dropped: the truncated frame (bad CRC), the run of bytes after its magic, the bogus frame at
    # offset 10 (message id 0x0806, unknown) and the run after its magic; then the parser is in step
    assert link.stats.bad_frames == 4 and link.stats.unknown_ids == 1


def test_a_rejected_frame_followed_by_a_frame_keeps_its_boundary(links) -> None:
    """A frame of a message outside the dialect, or one damaged on the way, whose payload holds a
    magic byte: the frame after it in the datagram parses at once (rescanning inside the rejected
    one would find a bogus frame there that holds it up)."""
    link = links()
    mav = client_mav(202)
    payload = bytes([0x00, 0x00, 0xFD, 0xC8, 0x01, 0x02])  # 0xFD, then a "length" of 200
    header = bytes([0xFD, len(payload), 0, 0, 7, 202, 190]) + (60_000).to_bytes(3, "little")
    foreign = header + payload + b"\x12\x34"  # id 60000: not in the common dialect
    damaged = bytearray(pack(mav, mav.statustext_encode(6, b"\xfd\xc8 ok")))
    damaged[-1] ^= 0xFF  # its CRC
    for bad in (foreign, bytes(damaged)):
        got = link.parse((LOCAL, 2), bad + heartbeat(mav))
        assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert link.stats.unknown_ids == 1 and link.stats.bad_frames == 2


def test_rescanning_a_datagram_of_magic_bytes_is_bounded(links) -> None:
    """64 KB of 0xFD: every byte a candidate frame start. The link drops it with at most
    ``_MAX_RESCANS`` decodes more than stock pymavlink's robust parser (cross-checked against one)."""
    link = links()
    data = b"\xfd" * 65_000
    stock = mavlink.MAVLink(None)
    stock.robust_parsing = True
    stock_bad = len(stock.parse_buffer(data) or [])
    assert link.parse((LOCAL, 3), data) == []
    assert stock_bad <= link.stats.bad_frames <= stock_bad + 2 * _MAX_RESCANS


def test_callers_inbox_gets_tagged_datagrams_next_to_its_own_items(links, clients) -> None:
    inbox: queue.Queue[tuple[str, Any, Any]] = queue.Queue()
    inbox.put(("nav", "shoal/nav/2", b"zenoh payload"))
    link = links(inbox=inbox, tag="mav")
    c = clients()
    c.hello(link)
    got: list[tuple[str, Any]] = []

    def handle(item: tuple[str, Any, Any]) -> None:
        tag, address, data = item
        if tag == "mav":
            got.extend((m.get_type(), address) for m in link.parse(address, data))
        else:
            got.append((tag, address))

    def both() -> bool:
        drain(inbox, handle, 0.05)
        return len(got) == 2

    wait_for("both items", both, WAIT_S)
    assert got == [("nav", "shoal/nav/2"), ("HEARTBEAT", c.address)]
    with pytest.raises(RuntimeError, match="parse"):
        link.recv()


def _trap_clock() -> Callable[[], int]:
    """A signing clock whose byte 3 reads 0xFD, ahead of now (the timestamps CI met on 2026-12-19)."""
    now = signing_now()
    stamp = (now & ~0xFFFF_FFFF) | 0xFD << 24
    stamp += (1 << 32) if stamp < now else 0
    start = time.monotonic_ns()
    return lambda: stamp + (time.monotonic_ns() - start) // 10_000


@pytest.mark.parametrize("clock", ["now", "byte 3 0xFD"])
def test_fuzz_garbage_is_dropped_counted_and_valid_frames_parse_after_it(links, monkeypatch, clock) -> None:
    """12,000 random and mutated datagrams from four addresses (``bench.fuzz_mavlink``); the million:
    ``python -m bench.fuzz_mavlink --frames 1000000``. The frames' signing timestamps come from the
    wall clock, or from one that puts a stray magic byte in every signed frame."""
    if clock != "now":
        monkeypatch.setattr(_fz, "signing_now", _trap_clock())
    link = links(signing_key=KEY)
    t0 = time.perf_counter()
    res = fuzz(link, 12_000, seed=1)
    assert time.perf_counter() - t0 < 10.0
    assert res.exceptions == 0 and link.stats.parser_errors == 0
    assert res.forged_as_signed == 0  # nothing signed with another key, or replayed, passes as signed
    assert link.stats.bad_frames > 4000 and link.stats.unknown_ids > 300
    assert link.stats.bad_signatures > 500  # other key and replays
    assert res.delivered > 1000 and res.delivered_signed > 500  # good frames amid the garbage
    assert max(res.recovery) <= RECOVERY_BOUND  # 17: what a bogus frame's header held waits in it
    mav = client_mav(199, 190, KEY, link_id=2)
    for k in range(4):
        assert recover(link, (LOCAL, 40000 + k), mav) == 1


def test_fuzz_through_the_socket_does_not_stop_the_reader_thread(links, clients) -> None:
    link = links(signing_key=KEY)
    c = clients()
    fuzzer = Fuzzer(random.Random(5))
    sent = 0

    def all_read(_got: object) -> bool:
        return link.stats.datagrams_in >= sent

    for _batch in range(40):  # in batches, so that loopback never overflows the socket's buffer
        for _ in range(50):
            c.send_frame(fuzzer(), link.address)
            sent += 1
        collect(link, all_read)
    link.recv()  # what is still queued
    assert link._thread.is_alive() and link.stats.receive_errors == 0 and link.stats.parser_errors == 0
    assert link.stats.bad_frames > 500
    mav = client_mav(198, 190, KEY, link_id=2)

    def heartbeat_back() -> bool:
        c.send_frame(heartbeat(mav), link.address)
        return any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 198 for m, _ in link.recv(0.1))

    wait_for("a heartbeat parsed after the fuzz", heartbeat_back, WAIT_S)


# ---- addressing ------------------------------------------------------------------------------------


def test_addressed_to_us() -> None:
    mav = client_mav()
    for target, expected in ((0, True), (SYSID, True), (SYSID + 1, False)):
        cmd = mav.command_long_encode(target, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        assert target_system(cmd) == target
        assert addressed_to_us(cmd, SYSID) is expected
    hb = mav.heartbeat_encode(6, 8, 0, 0, 0)
    assert target_system(hb) is None and addressed_to_us(hb, SYSID)


# ---- signing ---------------------------------------------------------------------------------------


def test_signing_key_from_passphrase_file_matches_mavproxy(tmp_path: Path) -> None:
    # MAVProxy's passphrase_to_key: hashlib.sha256(passphrase.encode('ascii')).digest(), the passphrase
    # being one word of a stripped command line.
    expected = hashlib.sha256(b"correct-horse").digest()
    assert key_from_passphrase("correct-horse") == expected
    f = tmp_path / "passphrase"
    f.write_text("  correct-horse\r\n")
    assert key_from_passphrase_file(f) == expected
    assert len(expected) == 32

    with pytest.raises(SigningKeyError, match=r"missing.*does not exist"):
        key_from_passphrase_file(tmp_path / "missing")
    f.write_text("\n \n")
    with pytest.raises(SigningKeyError, match="is empty"):
        key_from_passphrase_file(f)
    f.write_text("two words\n")
    with pytest.raises(SigningKeyError, match="whitespace"):
        key_from_passphrase_file(f)
    f.write_text("clé\n", encoding="utf-8")
    with pytest.raises(SigningKeyError, match="ASCII"):
        key_from_passphrase_file(f)


def test_signed_message_with_the_key_is_accepted_as_signed(links, clients) -> None:
    link = links(signing_key=KEY)
    c = clients(key=KEY, link_id=4)
    c.hello(link)
    ((msg, addr),) = collect(link, lambda g: len(g) == 1)
    assert addr == c.address and is_signed(msg) and msg.get_link_id() == 4


def test_unsigned_message_is_delivered_marked_unsigned(links, clients) -> None:
    link = links(signing_key=KEY)
    c = clients()
    c.hello(link)
    ((msg, _addr),) = collect(link, lambda g: len(g) == 1)
    assert msg.get_type() == "HEARTBEAT" and not is_signed(msg)


def test_accept_unsigned_can_refuse_unsigned_messages(links) -> None:
    link = links(signing_key=KEY, accept_unsigned=lambda msgid: msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT)
    plain = client_mav(201)
    cmd = pack(plain, plain.command_long_encode(SYSID, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert link.parse((LOCAL, 1), cmd) == []
    assert link.stats.unsigned_rejected == 1
    assert [m.get_type() for m in link.parse((LOCAL, 1), heartbeat(plain))] == ["HEARTBEAT"]
    signed = client_mav(202, 190, KEY)
    cmd = pack(signed, signed.command_long_encode(SYSID, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    (msg,) = link.parse((LOCAL, 2), cmd)
    assert is_signed(msg)


def test_message_signed_with_another_key_is_rejected(links, clients) -> None:
    link = links(signing_key=KEY)
    c = clients(key=OTHER_KEY)
    c.hello(link)
    wait_for("the bad signature counted", lambda: link.recv() or link.stats.bad_signatures, WAIT_S)
    assert link.stats.bad_signatures == 1 and link.stats.messages_in == 0
    assert link.clients() == []


def test_replayed_and_stale_signatures_are_rejected(links, clients) -> None:
    link = links(signing_key=KEY)
    c, eve = clients(key=KEY), clients()
    frame = c.hello(link)
    collect(link, lambda g: len(g) == 1)
    c.send_frame(frame, link.address)  # the same frame again: its timestamp is not newer
    eve.send_frame(frame, link.address)  # ... nor from another address
    wait_for("two replays refused", lambda: link.recv() or link.stats.bad_signatures == 2, WAIT_S)
    assert link.stats.messages_in == 1

    old = client_mav(210, 190, KEY)
    old.signing.timestamp = signing_now() - 2 * 60 * 100_000  # a new stream two minutes behind
    assert link.parse((LOCAL, 3), heartbeat(old)) == []
    assert link.stats.bad_signatures == 3
    recent = client_mav(211, 190, KEY)
    recent.signing.timestamp = signing_now() - 30 * 100_000  # within the minute: accepted
    (msg,) = link.parse((LOCAL, 3), heartbeat(recent))
    assert is_signed(msg)


def test_a_forged_frame_does_not_push_a_streams_timestamp_ahead(links) -> None:
    link = links(signing_key=KEY)
    genuine = client_mav(220, 190, KEY, link_id=1)
    assert is_signed(link.parse((LOCAL, 1), heartbeat(genuine))[0])
    forger = client_mav(220, 190, OTHER_KEY, link_id=1)  # same stream, a timestamp an hour ahead
    forger.signing.timestamp = signing_now() + 3600 * 100_000
    assert link.parse((LOCAL, 2), heartbeat(forger)) == []
    (msg,) = link.parse((LOCAL, 1), heartbeat(genuine))  # the genuine stream carries on
    assert is_signed(msg)


def test_sent_messages_are_signed_and_verify_with_pymavlink(links, clients) -> None:
    link = links(signing_key=KEY, link_id=9)
    good, wrong = clients(key=KEY), clients()
    register(link, good, wrong)
    wrong.parser = client_mav(key=OTHER_KEY)
    before = signing_now()
    for _ in range(3):
        link.send(telemetry(link))
    stamps = []
    for _ in range(3):
        (msg,) = good.messages()
        assert is_signed(msg) and msg.get_link_id() == 9
        stamps.append(int.from_bytes(msg.get_msgbuf()[-12:-6], "little"))
    assert stamps == sorted(set(stamps)) and before <= stamps[0] <= signing_now() + 1000
    for _ in range(3):  # a client with another key refuses them
        assert wrong.messages() == []
    assert wrong.parser.signing.badsig_count == 3


def test_without_a_key_nothing_is_signed_or_marked_signed(links, clients) -> None:
    link = links()
    c = clients(key=KEY)
    c.hello(link)
    ((msg, _addr),) = collect(link, lambda g: len(g) == 1)
    assert not is_signed(msg)
    link.send(telemetry(link))
    assert not c.datagram()[2] & mavlink.MAVLINK_IFLAG_SIGNED


# ---- telemetry log -------------------------------------------------------------------------------------


def read_tlog(path: Path, monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Every message of a .tlog as pymavlink's mavutil reads it (its global dialect restored after)."""
    monkeypatch.setenv("MAVLINK20", "1")
    monkeypatch.setattr(mavutil, "mavlink", mavutil.mavlink)
    monkeypatch.setattr(mavutil, "current_dialect", mavutil.current_dialect)
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    try:
        while (msg := log.recv_msg()) is not None:
            out.append(msg)
    finally:
        log.close()
    return out


def test_tlog_holds_both_directions_with_increasing_timestamps(links, clients, tmp_path, monkeypatch) -> None:
    path = tmp_path / "vehicle.tlog"
    link = links(signing_key=KEY, tlog_path=path)
    c = clients(key=KEY, sysid=250)
    register(link, c)
    for _ in range(3):
        link.send(telemetry(link))
        c.hello(link)
        collect(link, lambda g: len(g) == 1)
    t_close = time.time()
    link.close()
    msgs = read_tlog(path, monkeypatch)
    assert [(m.get_type(), m.get_srcSystem()) for m in msgs] == (
        [("HEARTBEAT", 250)] + [("ATTITUDE", SYSID), ("HEARTBEAT", 250)] * 3)
    stamps = [m._timestamp for m in msgs]
    assert all(a < b for a, b in itertools.pairwise(stamps))
    assert t_close - 60 < stamps[0] and stamps[-1] <= t_close + 1e-3


_LOGGING_CHILD = """
import sys
from vehicle.mavlink.link import MavlinkLink
link = MavlinkLink(5, "127.0.0.1", 0, targets=[], tlog_path=sys.argv[1])
for _ in range(10):
    link.send(link.mav.heartbeat_encode(12, 0, 1, 0, 4))
print("sent", flush=True)
sys.stdin.read()
"""


def test_killed_process_has_flushed_its_tlog_within_a_second(tmp_path, monkeypatch) -> None:
    path = tmp_path / "killed.tlog"
    record = 8 + 21  # stamp + an unsigned HEARTBEAT frame
    child = subprocess.Popen([sys.executable, "-c", _LOGGING_CHILD, str(path)], cwd=ROOT,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=dict(os.environ))
    try:
        assert child.stdout is not None
        with selectors.DefaultSelector() as sel:
            sel.register(child.stdout, selectors.EVENT_READ)
            assert sel.select(timeout=60.0), "the child did not start"
        assert child.stdout.readline() == b"sent\n"
        sent = time.monotonic()
        assert path.stat().st_size < 10 * record  # still in the buffer
        wait_for("the flush", lambda: path.stat().st_size == 10 * record, 1.0, interval=0.005)
        flushed = time.monotonic() - sent
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        for stream in (child.stdin, child.stdout):
            if stream is not None:
                stream.close()
    assert flushed < 1.0
    msgs = read_tlog(path, monkeypatch)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] * 10 and msgs[0].get_srcSystem() == 5
    stamp = struct.unpack(">Q", path.read_bytes()[:8])[0]
    assert stamp % 4 == 0  # mavutil takes the two low bits for a link number


# ---- cost, lifetime, errors ----------------------------------------------------------------------------


def test_cost_per_message_is_small() -> None:
    """Budget: < 20 ms of CPU per second per vehicle at ~50 messages/s out; measured by
    ``python -m bench.fuzz_mavlink --cost`` at ~10-40 us per message. Generous bounds here (CI)."""
    encode_send, pack_send, receive = _cost(signing=True, n=1000)
    assert pack_send < 200.0 and encode_send < 200.0
    assert receive < 300.0
    assert 50 * encode_send + 10 * receive < 20_000


def test_port_in_use_is_one_clear_line() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.bind((LOCAL, 0))
        port = squatter.getsockname()[1]
        with pytest.raises(LinkBindError) as info:
            MavlinkLink(3, LOCAL, port, targets=[])
    assert isinstance(info.value, OSError)
    assert str(info.value) == f"cannot open MAVLink UDP port {LOCAL}:{port}: already in use"


def test_default_port_and_arguments() -> None:
    assert default_port(1) == 14561 and default_port(12) == 14572
    with pytest.raises(ValueError, match="system id"):
        MavlinkLink(0, LOCAL, 0, targets=[])
    with pytest.raises(ValueError, match="32 bytes"):
        MavlinkLink(1, LOCAL, 0, targets=[], signing_key=b"short")


def test_close_joins_the_thread_closes_everything_and_is_idempotent(tmp_path) -> None:
    link = MavlinkLink(4, LOCAL, 0, targets=[], tlog_path=tmp_path / "x.tlog")
    link.send(link.mav.heartbeat_encode(12, 0, 1, 0, 4))
    link.close()
    assert not link._thread.is_alive() and link._sock.fileno() == -1 and link.closed
    assert (tmp_path / "x.tlog").stat().st_size == 8 + 21  # flushed on close
    link.close()
    with pytest.raises(RuntimeError, match="closed"):
        link.send(link.mav.heartbeat_encode(12, 0, 1, 0, 4))
    with pytest.raises(RuntimeError, match="_encode"):
        link.mav.heartbeat_send(12, 0, 1, 0, 4)
