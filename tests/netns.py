"""Two "hosts" on one machine for tests: a pair of Linux network namespaces joined by a veth cable.

::

    from tests.netns import NetnsPair, can_create
    from tests.waiting import wait_for

    reason = can_create()
    if reason:
        pytest.skip(reason)
    with NetnsPair() as net:                    # namespaces shoal-<pid>-<n>-a and -b
        sim = net.run("a", [sys.executable, "-m", "sim.cli", ..., "--listen", net.endpoint("a", 7447)])
        auv = net.run("b", [sys.executable, "-m", "vehicle.process.cli", ...,
                            "--connect", net.endpoint("a", 7447),
                            "--listen", net.endpoint("b", 0)])
        wait_for("the simulator listening", lambda: net.listening("a", 7447), 10.0)
        net.cut()                               # the hosts lose each other ...
        ...
        net.restore()                           # ... and find each other again
    # both namespaces are gone, and every process that was left in them has been killed

Topology: namespace ``a`` holds ``veth0`` with ``<prefix>.1/30``, namespace ``b`` holds ``veth0`` with
``<prefix>.2/30`` (default prefix ``10.213.<pid % 256>.<4 n>``; the addresses exist only inside the
two namespaces, so they can never collide with a real network, and nothing is created in the root
namespace: the veth ends are born inside their namespaces). ``lo`` is up in both, so a process may
also listen on 127.0.0.1 of its own "host".

How the link is cut -- and why that way. Two hosts "losing each other" (a switch or a radio link
between them failing) means packets vanish silently: neither kernel sees its
interface go down, sends still succeed, TCP only notices through missing ACKs and retransmits with
exponential back-off, and the application learns of it through its own timeouts (Zenoh's lease).
:meth:`NetnsPair.cut` therefore puts the ``blackhole`` queueing discipline on the root of both veth
ends (``tc qdisc replace dev veth0 root blackhole``): every packet sent, ARP included, is discarded
while the kernel reports it as transmitted (``NET_XMIT_SUCCESS``), so no socket sees an error.
:meth:`NetnsPair.restore` deletes the qdisc again. The alternatives model other failures:

* ``ip link set veth0 down`` is a cable unplugged at this host: the carrier drops on both ends, the
  connected route disappears, ``connect()`` fails at once with ``ENETUNREACH``;
* a ``pfifo limit 0`` qdisc reports each drop to the sender (``NET_XMIT_DROP``: TCP enters
  congestion recovery instead of seeing silence);
* netem ``loss 100%`` or a netfilter ``DROP`` rule would be as silent, but need kernel modules or
  user-space tools (``sch_netem``, ``nft``/``iptables``) that minimal kernels and images lack;
  ``blackhole`` is built into every kernel with traffic control and ``tc`` ships with ``ip``.

Cleanup: :meth:`NetnsPair.close` (run by the ``with`` block however it ends, and at interpreter exit
for a pair that was never closed) SIGKILLs every process still inside either namespace, waits until
they are gone, and deletes both namespaces; the veth pair goes with them. Namespaces left behind by a
test process that was itself killed are swept the next time a pair is created (their name holds the
pid of the process that made them).

Everything runs ``ip``/``tc`` as root; :func:`can_create` tells a test why it has to skip. No fixed
sleeps: :func:`tests.waiting.wait_for` polls a condition until a deadline.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import itertools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
from collections.abc import Sequence
from typing import Any

from tests.waiting import wait_for

__all__ = ["NetnsError", "NetnsPair", "can_create", "sweep_stale"]

NAME_PREFIX = "shoal-"
DEV = "veth0"
_SIDES = ("a", "b")
_seq = itertools.count()
_STALE = re.compile(rf"^{re.escape(NAME_PREFIX)}(\d+)-\d+-[ab]$")


class NetnsError(RuntimeError):
    """An ``ip``/``tc`` command failed (the message holds the command and its stderr)."""


def _cmd(*argv: str, check: bool = True, timeout: float = 10.0) -> subprocess.CompletedProcess[str]:
    try:
        proc = subprocess.run(list(argv), check=False, capture_output=True, text=True,
                              timeout=timeout, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NetnsError(f"{' '.join(argv)}: {exc}") from exc
    if check and proc.returncode != 0:
        raise NetnsError(f"{' '.join(argv)}: exit {proc.returncode}: {proc.stderr.strip()}")
    return proc


def _namespaces() -> list[str]:
    out = _cmd("ip", "-json", "netns", "list", check=False).stdout.strip()
    try:
        return [entry["name"] for entry in json.loads(out or "[]")]
    except (ValueError, KeyError, TypeError):
        return [line.split()[0] for line in out.splitlines() if line.strip()]


def _pids_in(ns: str) -> list[int]:
    out = _cmd("ip", "netns", "pids", ns, check=False).stdout
    return [int(p) for p in out.split() if p.isdigit()]


def _kill_all_in(ns: str, timeout: float = 10.0) -> None:
    """SIGKILL every process in ``ns`` (again and again: one may fork) until none is left."""

    def empty() -> bool:
        pids = _pids_in(ns)
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        return not pids

    wait_for(f"end of the processes in namespace {ns}", empty, timeout)


def _delete(ns: str) -> None:
    if ns in _namespaces():
        _kill_all_in(ns)
        _cmd("ip", "netns", "delete", ns)


def sweep_stale() -> list[str]:
    """Delete ``shoal-<pid>-*`` namespaces whose creating process no longer exists; returns their names."""
    swept = []
    for ns in _namespaces():
        m = _STALE.match(ns)
        if m is None or _pid_alive(int(m.group(1))):
            continue
        _delete(ns)
        swept.append(ns)
    return swept


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@functools.cache
def can_create() -> str | None:
    """``None`` if this process can build a :class:`NetnsPair` and cut its link, else the reason to skip.

    Checks the platform, root, the ``ip`` and ``tc`` tools, then really builds a pair and puts the
    blackhole qdisc on it (the only reliable test of the kernel and of the sandbox); cached.
    """
    if not sys.platform.startswith("linux"):
        return f"network namespaces need Linux, not {sys.platform}"
    if os.geteuid() != 0:
        return "creating network namespaces needs root (ip netns add)"
    for tool in ("ip", "tc", "ss"):
        if shutil.which(tool) is None:
            return f"'{tool}' (iproute2) not found on PATH"
    try:
        with NetnsPair() as pair:
            pair.cut()
            pair.restore()
    except (NetnsError, TimeoutError) as exc:
        return f"cannot create network namespaces with a veth pair here: {exc}"
    return None


class NetnsPair:
    """Two network namespaces ``a`` and ``b`` joined by a veth pair; see the module docstring.

    Parameters
    ----------
    prefix : str, optional
        The /30 network as ``"A.B.C.D"`` with ``D`` a multiple of 4 (default
        ``10.213.<pid % 256>.<4 * (n % 64)>``); ``a`` gets ``.D+1``, ``b`` gets ``.D+2``.

    Attributes
    ----------
    ns : dict[str, str]
        Namespace name per side, e.g. ``{"a": "shoal-4242-0-a", "b": "shoal-4242-0-b"}``.
    addr : dict[str, str]
        IPv4 address per side.
    """

    def __init__(self, prefix: str | None = None) -> None:
        n = next(_seq)
        pid = os.getpid()
        self.ns = {side: f"{NAME_PREFIX}{pid}-{n}-{side}" for side in _SIDES}
        if prefix is None:
            prefix = f"10.213.{pid % 256}.{4 * (n % 64)}"
        *net, last = prefix.split(".")
        if len(net) != 3 or int(last) % 4:
            raise ValueError(f"prefix must be a /30 network address A.B.C.D with D % 4 == 0, got {prefix!r}")
        base = ".".join(net)
        self.addr = {"a": f"{base}.{int(last) + 1}", "b": f"{base}.{int(last) + 2}"}
        self.dev = DEV
        self._cut: set[str] = set()
        self._open = False
        self._procs: list[subprocess.Popen[Any]] = []

    # ---- life cycle -------------------------------------------------------------------------------

    def __enter__(self) -> NetnsPair:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        try:
            self.close()
        except NetnsError:
            if exc_type is None:
                raise  # else keep the test's own exception: it says more than a failed cleanup

    def open(self) -> NetnsPair:
        """Create both namespaces, the veth pair, the addresses; bring everything up. On any failure
        what was made is torn down and :class:`NetnsError` is raised."""
        sweep_stale()
        self._open = True
        atexit.register(self.close)
        try:
            for side in _SIDES:
                _cmd("ip", "netns", "add", self.ns[side])
            # Both ends are born inside their namespaces: no interface ever shows in the root one.
            _cmd("ip", "link", "add", DEV, "netns", self.ns["a"], "type", "veth",
                 "peer", "name", DEV, "netns", self.ns["b"])
            for side in _SIDES:
                ns = self.ns[side]
                _cmd("ip", "-n", ns, "link", "set", "lo", "up")
                _cmd("ip", "-n", ns, "addr", "add", f"{self.addr[side]}/30", "dev", DEV)
                _cmd("ip", "-n", ns, "link", "set", DEV, "up")
            wait_for(f"{DEV} up in {self.ns['a']} and {self.ns['b']}",
                     lambda: all(self._operstate(s) == "UP" for s in _SIDES), 5.0)
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Kill every process left in either namespace and delete both; idempotent, never raises for
        a namespace already gone."""
        if not self._open:
            return
        self._open = False
        atexit.unregister(self.close)
        errors = []
        for side in _SIDES:
            try:
                _delete(self.ns[side])
            except (NetnsError, TimeoutError) as exc:
                errors.append(str(exc))
        for proc in self._procs:  # reap our children (already SIGKILLed above if they were still in)
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
        self._procs = []
        if errors:
            raise NetnsError("; ".join(errors))

    # ---- processes ---------------------------------------------------------------------------------

    def run(self, side: str, argv: Sequence[str], **popen_kwargs: Any) -> subprocess.Popen[Any]:
        """Start ``argv`` inside namespace ``side`` (``ip netns exec``, which execs ``argv`` itself: the
        returned Popen's pid is the program's, so signals reach it). ``stdin`` defaults to
        ``DEVNULL``; any other keyword goes to :class:`subprocess.Popen` unchanged."""
        popen_kwargs.setdefault("stdin", subprocess.DEVNULL)
        proc = subprocess.Popen(["ip", "netns", "exec", self._name(side), *argv], **popen_kwargs)
        self._procs.append(proc)
        return proc

    def exec(self, side: str, argv: Sequence[str], timeout: float = 10.0) -> subprocess.CompletedProcess[str]:
        """Run a short command in namespace ``side`` and return it (not checked), e.g. ``ss -tn``."""
        return _cmd("ip", "netns", "exec", self._name(side), *argv, check=False, timeout=timeout)

    def pids(self, side: str) -> list[int]:
        """Pids of the processes currently in namespace ``side``."""
        return _pids_in(self._name(side))

    # ---- link --------------------------------------------------------------------------------------

    def cut(self, only: str | None = None) -> None:
        """Silently drop every packet on the link (both directions, or only what side ``only`` sends).

        Idempotent; see the module docstring for why a blackhole qdisc."""
        for side in _SIDES if only is None else (only,):
            _cmd("tc", "-n", self._name(side), "qdisc", "replace", "dev", DEV, "root", "blackhole")
            self._cut.add(side)

    def restore(self) -> None:
        """Undo :meth:`cut`: packets flow again (TCP picks up at its next retransmission)."""
        for side in sorted(self._cut):
            _cmd("tc", "-n", self.ns[side], "qdisc", "del", "dev", DEV, "root")
        self._cut.clear()

    @property
    def is_cut(self) -> bool:
        return bool(self._cut)

    # ---- addresses and sockets ---------------------------------------------------------------------

    def endpoint(self, side: str, port: int, proto: str = "tcp") -> str:
        """A Zenoh locator on side ``side``'s veth address, e.g. ``tcp/10.213.7.1:7447``."""
        return f"{proto}/{self.addr[self._side(side)]}:{port}"

    def listening(self, side: str, port: int) -> bool:
        """Whether some process in namespace ``side`` listens on TCP ``port`` (any address)."""
        out = self.exec(side, ["ss", "-Htln", f"sport = :{port}"]).stdout
        return bool(out.strip())

    def tcp_peers(self, side: str) -> list[tuple[str, str]]:
        """``(local, peer)`` address:port of every established TCP connection in namespace ``side``."""
        out = self.exec(side, ["ss", "-Htn", "state", "established"]).stdout
        rows = []
        for line in out.splitlines():
            parts = line.split()
            if len(parts) >= 4:
                rows.append((parts[-2], parts[-1]))
        return rows

    # ---- internals ---------------------------------------------------------------------------------

    def _side(self, side: str) -> str:
        if side not in _SIDES:
            raise ValueError(f"side must be 'a' or 'b', got {side!r}")
        return side

    def _name(self, side: str) -> str:
        return self.ns[self._side(side)]

    def _operstate(self, side: str) -> str:
        out = _cmd("ip", "-n", self.ns[side], "-json", "link", "show", "dev", DEV).stdout
        try:
            return str(json.loads(out)[0].get("operstate", ""))
        except (ValueError, IndexError, KeyError):
            return ""

    def __repr__(self) -> str:
        state = "cut" if self._cut else "up"
        return (f"NetnsPair({self.ns['a']}={self.addr['a']} <-> {self.ns['b']}={self.addr['b']}, "
                f"link {state}, {'open' if self._open else 'closed'})")
