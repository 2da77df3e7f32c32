"""Fuzz and cost figures of :mod:`vehicle.mavlink.link` (the MAVLink endpoint's transport).

``python -m bench.fuzz_mavlink --frames 1000000``
    feeds a million random and mutated datagrams (random bytes, fake headers, bit flips, truncated
    frames, wrong CRCs and lengths, unknown flags and message ids, frames signed with another key,
    replays, frames split over two datagrams or packed several to a datagram, good signed and unsigned
    frames) from several client addresses to one signing link's ``parse``, then checks that no
    exception came out, that nothing signed with another key was delivered as signed, and that a valid
    HEARTBEAT from the same address parses again -- also end to end through the link's UDP socket and
    reader thread, which must still be alive. Exit status 0 when all holds. The test suite runs the
    same fuzz with 12,000 datagrams.

``python -m bench.fuzz_mavlink --cost``
    microseconds of CPU (process time, all threads) per message: encode + pack + sendto to one client
    and one target (two datagrams), signed and unsigned, with and without a tlog; receive (reader
    thread + queue + parse) in bursts of 32 datagrams and one at a time; an idle link per second; and
    what a vehicle at 50 messages/s out and 10 in costs per second (budget: 20 ms).

Everything runs on 127.0.0.1.
"""

from __future__ import annotations

import argparse
import hashlib
import random
import socket
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.signing import key_from_passphrase
from vehicle.mavlink.link import Address, MavlinkLink, is_signed

KEY = key_from_passphrase("shoal-fuzz")
OTHER_KEY = key_from_passphrase("not-the-key")
_EPOCH_10US = 1_420_070_400 * 100_000


def signing_now() -> int:
    """Now as a MAVLink 2 signing timestamp (10 us units since 2015-01-01 UTC)."""
    return time.time_ns() // 10_000 - _EPOCH_10US


def client_mav(sysid: int = 255, compid: int = 190, key: bytes | None = None, link_id: int = 0) -> Any:
    """A client-side pymavlink encoder/parser, signing with ``key`` (timestamps from now)."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_now()
    return mav


def pack(mav: Any, msg: Any) -> bytes:
    """``msg`` framed by ``mav`` (advancing its sequence number)."""
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)


def heartbeat(mav: Any) -> bytes:
    return pack(mav, mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))


def _sample_message(mav: Any, rng: random.Random) -> Any:
    kind = rng.randrange(6)
    if kind == 0:
        return mav.heartbeat_encode(6, 8, 0, 0, 0)
    if kind == 1:
        return mav.command_long_encode(1, 1, 400, rng.randrange(4), 1.0, 0, 0, 0, 0, 0, 0)
    if kind == 2:
        return mav.param_set_encode(1, 1, b"MAV_MODE_ENC", rng.random(), mavlink.MAV_PARAM_TYPE_REAL32)
    if kind == 3:
        return mav.mission_item_int_encode(1, 1, rng.randrange(100), 6, 16, 0, 1, 0, 0, 0, 0,
                                           rng.randrange(-900_000_000, 900_000_000),
                                           rng.randrange(-1_800_000_000, 1_800_000_000), -5.0, 0)
    if kind == 4:
        return mav.statustext_encode(6, bytes(rng.randrange(32, 127) for _ in range(rng.randrange(1, 50))))
    return mav.request_data_stream_encode(1, 1, 0, 4, 1)


@dataclass
class Fuzzer:
    """Datagrams for the fuzz: a mix of garbage, damaged frames and good frames."""

    rng: random.Random
    sysid: int = 255  # of the good frames' streams: one per fuzzer, or their timestamps would collide
    ours: Any = field(init=False)  # signs with KEY
    other: Any = field(init=False)  # signs with OTHER_KEY
    plain: Any = field(init=False)  # does not sign
    _signed_sent: list[bytes] = field(init=False, default_factory=list)
    _pending: list[bytes] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        self.ours = client_mav(self.sysid, 190, KEY, link_id=1)
        self.other = client_mav(self.sysid, 191, OTHER_KEY, link_id=1)
        self.plain = client_mav(self.sysid, 192)

    def good(self) -> bytes:
        mav = self.ours if self.rng.random() < 0.5 else self.plain
        self.ours.signing.timestamp = max(self.ours.signing.timestamp, signing_now())
        frame = pack(mav, _sample_message(mav, self.rng))
        if mav is self.ours:
            self._signed_sent.append(frame)
            del self._signed_sent[:-64]
        return frame

    def __call__(self) -> bytes:
        """The next datagram."""
        if self._pending:  # the second half of a split frame
            return self._pending.pop()
        rng = self.rng
        kind = rng.randrange(14)
        if kind == 0:
            return rng.randbytes(rng.randrange(1, 300))
        if kind == 1:  # looks like the start of a frame
            return bytes([rng.choice((0xFD, 0xFE))]) + rng.randbytes(rng.randrange(0, 300))
        if kind == 11:  # another key
            return pack(self.other, _sample_message(self.other, rng))
        if kind == 12 and self._signed_sent:  # a replay of a frame already accepted
            return rng.choice(self._signed_sent)
        frame = bytearray(self.good())
        if kind == 2:  # bit flips
            for _ in range(rng.randrange(1, 5)):
                frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        elif kind == 3:  # truncated
            del frame[rng.randrange(1, len(frame)):]
        elif kind == 4:  # wrong CRC
            crc_at = len(frame) - (15 if frame[2] & 1 else 2)
            frame[crc_at] ^= rng.randrange(1, 256)
        elif kind == 5:  # wrong length byte
            frame[1] = rng.randrange(256)
        elif kind == 6:  # unknown incompat flags
            frame[2] |= rng.randrange(1, 128) << 1
        elif kind == 7:  # a message id outside the dialect (header otherwise sound, CRC wrong)
            frame[7:10] = rng.randrange(60_000, 1 << 24).to_bytes(3, "little")
        elif kind == 8:  # split over two datagrams
            cut = rng.randrange(1, len(frame))
            self._pending.append(bytes(frame[cut:]))
            del frame[cut:]
        elif kind == 9:  # several frames with garbage between
            frame += rng.randbytes(rng.randrange(0, 20)) + self.good()
        return bytes(frame)  # kinds 10, 13 (and 12 before any signed frame): a good frame


@dataclass
class FuzzResult:
    datagrams: int
    delivered: int
    delivered_signed: int
    exceptions: int
    forged_as_signed: int  # delivered as signed but not signed with KEY: must be 0
    recovery: list[int]  # per address: heartbeats fed before one parsed again
    stats: Any


def _signed_with(frame: bytes | bytearray, key: bytes) -> bool:
    return bool(frame[2] & 1) and hashlib.sha256(key + bytes(frame[:-6])).digest()[:6] == bytes(frame[-6:])


#: Signed HEARTBEATs (34 bytes) fed after garbage before one parses, at most: the parser may hold a
#: bogus frame whose header claims up to 280 bytes, and rescanning it may find another inside it that
#: claims up to 280 more; the heartbeats that fill them wait in them until they fail, then parse.
RECOVERY_BOUND = (280 + 280) // 34 + 1


def recover(link: MavlinkLink, address: Address, mav: Any, limit: int = 64) -> int:
    """Feed HEARTBEATs from ``address`` until one parses; how many it took (``limit + 1``: never;
    :data:`RECOVERY_BOUND` at most)."""
    for n in range(1, limit + 1):
        if any(m.get_type() == "HEARTBEAT" for m in link.parse(address, heartbeat(mav))):
            return n
    return limit + 1


def fuzz(link: MavlinkLink, datagrams: int, seed: int = 0, addresses: int = 4,
         progress: bool = False) -> FuzzResult:
    """Feed ``datagrams`` fuzz datagrams to ``link.parse`` from ``addresses`` client addresses."""
    rng = random.Random(seed)
    fuzzers = [Fuzzer(random.Random(rng.random()), 250 - i) for i in range(addresses)]
    addrs = [("127.0.0.1", 40000 + i) for i in range(addresses)]
    delivered = signed = exceptions = forged = 0
    step = max(datagrams // 20, 1)
    for i in range(datagrams):
        j = rng.randrange(addresses)
        try:
            msgs = link.parse(addrs[j], fuzzers[j]())
        except Exception:
            exceptions += 1
            continue
        delivered += len(msgs)
        for m in msgs:
            if is_signed(m):
                signed += 1
                forged += not _signed_with(m.get_msgbuf(), KEY)
        if progress and (i + 1) % step == 0:
            print(f"  {i + 1:>9} datagrams, {link.stats.bad_frames} bad frames", file=sys.stderr)
    recovery = [recover(link, a, client_mav(200 + k, 190, KEY, link_id=2)) for k, a in enumerate(addrs)]
    return FuzzResult(datagrams, delivered, signed, exceptions, forged, recovery, link.stats)


def _udp_heartbeat_roundtrip(link: MavlinkLink, timeout: float = 5.0) -> bool:
    """A HEARTBEAT sent to the link's socket comes out of its reader thread and parses."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.sendto(heartbeat(client_mav(250, 190, KEY, link_id=3)), link.address)
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            if any(m.get_type() == "HEARTBEAT" for m, _a in link.recv(timeout=left)):
                return True
    return False


# ---- cost ---------------------------------------------------------------------------------------------


def _telemetry(link: MavlinkLink, i: int) -> Any:
    mav = link.mav
    k = i % 5
    if k == 0:
        return mav.heartbeat_encode(12, 0, 129, 3, 4)
    if k == 1:
        return mav.attitude_encode(i, 0.01, -0.02, 1.5, 0.0, 0.0, 0.01)
    if k == 2:
        return mav.global_position_int_encode(i, 473_977_420, 85_455_940, -5000, -5000, 150, 3, 0, 9000)
    if k == 3:
        return mav.vfr_hud_encode(1.5, 1.5, 90, 40, -5.0, 0.0)
    return mav.sys_status_encode(0, 0, 0, 100, 16_000, 300, 80, 0, 0, 0, 0, 0, 0)


def _cost(signing: bool, n: int, batch: int = 32, tlog: Path | None = None) -> tuple[float, float, float]:
    """(encode + pack + sendto, pack + sendto, receive) in us of CPU per message, to one client and one
    target; received in bursts of ``batch`` datagrams (1: one at a time, a reader wake-up each)."""
    key = KEY if signing else None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
        sink.bind(("127.0.0.1", 0))
        client.bind(("127.0.0.1", 0))
        with MavlinkLink(1, port=0, targets=[sink.getsockname()], signing_key=key, tlog_path=tlog) as link:
            mav = client_mav(255, 190, key)
            client.sendto(heartbeat(mav), link.address)
            deadline = time.monotonic() + 5.0
            while not link.clients() and time.monotonic() < deadline:
                link.recv(timeout=0.1)
            assert link.clients(), "the client was not registered"
            msgs = [_telemetry(link, i) for i in range(n)]
            t0 = time.thread_time()
            for msg in msgs:
                link.send(msg)
            pack_send = (time.thread_time() - t0) / n * 1e6
            t0 = time.thread_time()
            for i in range(n):
                link.send(_telemetry(link, i))
            encode_send = (time.thread_time() - t0) / n * 1e6
            frames = [heartbeat(mav) if i % 2 else pack(mav, _sample_message(mav, random.Random(i)))
                      for i in range(n)]
            got = sending = 0.0
            p0 = time.process_time()
            for start in range(0, n, batch):
                t0 = time.thread_time()
                for frame in frames[start:start + batch]:
                    client.sendto(frame, link.address)
                sending += time.thread_time() - t0
                want = min(batch, n - start)
                done = 0
                while done < want:
                    got_now = link.recv(timeout=2.0)
                    if not got_now:
                        raise RuntimeError("datagrams lost on loopback")
                    done += len(got_now)
                got += done
            receive = (time.process_time() - p0 - sending) / got * 1e6
    return encode_send, pack_send, receive


def _idle_thread_cost(seconds: float = 2.0) -> float:
    """us of CPU per second of an idle link (its reader thread waking to look at the stop flag)."""
    with MavlinkLink(1, port=0, targets=[]):
        stop = threading.Event()
        p0 = time.process_time()
        stop.wait(seconds)
        return (time.process_time() - p0) / seconds * 1e6


def cost(n: int = 20_000) -> dict[str, float]:
    out: dict[str, float] = {}
    for signing in (False, True):
        tag = "signed" if signing else "unsigned"
        enc, snd, rcv = _cost(signing, n)
        out[f"encode_pack_sendto_us_{tag}"] = enc
        out[f"pack_sendto_us_{tag}"] = snd
        out[f"receive_us_{tag}_bursts_of_32"] = rcv
    out["receive_us_signed_one_at_a_time"] = _cost(True, n // 4, batch=1)[2]
    with tempfile.TemporaryDirectory() as tmp:
        enc, _snd, rcv = _cost(True, n, tlog=Path(tmp) / "cost.tlog")
    out["encode_pack_sendto_us_signed_tlog"] = enc
    out["receive_us_signed_tlog_bursts_of_32"] = rcv
    out["idle_us_per_s"] = _idle_thread_cost()
    out["vehicle_ms_per_s_50_out_10_in_signed_tlog"] = (
        50 * out["encode_pack_sendto_us_signed_tlog"]
        + 10 * max(out["receive_us_signed_one_at_a_time"], out["receive_us_signed_tlog_bursts_of_32"])
        + out["idle_us_per_s"]) / 1e3
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.fuzz_mavlink", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1_000_000, help="fuzz datagrams (default 1,000,000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cost", action="store_true", help="measure us per message instead of fuzzing")
    ap.add_argument("--messages", type=int, default=20_000, help="messages per cost figure")
    args = ap.parse_args(argv)
    if args.cost:
        for name, value in cost(args.messages).items():
            print(f"{name:40s} {value:8.1f}")
        return 0
    with MavlinkLink(1, port=0, targets=[], signing_key=KEY) as link:
        t0 = time.perf_counter()
        res = fuzz(link, args.frames, args.seed, progress=True)
        elapsed = time.perf_counter() - t0
        udp_ok = _udp_heartbeat_roundtrip(link)
        thread_alive = link._thread.is_alive()
    s = res.stats
    print(f"{res.datagrams} datagrams in {elapsed:.1f} s ({res.datagrams / elapsed:,.0f}/s): "
          f"{res.delivered} messages delivered ({res.delivered_signed} signed), {s.bad_frames} bad frames "
          f"({s.unknown_ids} unknown ids), {s.bad_signatures} bad signatures, {s.parser_errors} parser "
          f"errors, {res.exceptions} exceptions, {res.forged_as_signed} forged delivered as signed")
    print(f"heartbeats needed to parse again, per address: {res.recovery}; "
          f"end-to-end UDP heartbeat: {'ok' if udp_ok else 'FAILED'}; reader thread alive: {thread_alive}")
    ok = (res.exceptions == 0 and s.parser_errors == 0 and res.forged_as_signed == 0 and udp_ok
          and thread_alive and max(res.recovery) <= RECOVERY_BOUND)
    print("OK" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
