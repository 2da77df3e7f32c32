"""One place that turns command-line flags into a Zenoh session configuration.

Every Shoal process (simulator, vehicles, fleet launcher, tests) uses it, so they all speak the same
dialect: peer mode, explicit endpoints, multicast scouting off unless asked for. Endpoints are Zenoh
locators such as ``tcp/127.0.0.1:7447``; give ``--connect`` several times to reach several peers or a
router, and ``--listen`` so that peers gossiped to you can connect back.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass, field

import zenoh

from common.wire import DEFAULT_PREFIX

DEFAULT_SIM_ENDPOINT = "tcp/127.0.0.1:7447"
#: Peers listen on loopback with an OS-chosen port unless told otherwise: never on every interface.
DEFAULT_PEER_LISTEN = "tcp/127.0.0.1:0"
#: Zenoh's thread pools (``ZENOH_RUNTIME``, RON) folded into one runtime with one worker thread: the
#: thread that is woken by a socket reads it, runs the callback and writes what is sent. Zenoh's
#: default (rx with 2 workers, and tx, net, acceptor and app runtimes of their own) wakes two to
#: three threads per received message, and on a 2-core VM a wake-up costs more than the message.
SINGLE_THREAD_RUNTIME = ("(rx: (worker_threads: 1), acc: (handover: rx), net: (handover: rx), "
                         "tx: (handover: rx), app: (handover: rx))")


@dataclass(frozen=True)
class ZenohSettings:
    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    prefix: str = DEFAULT_PREFIX
    extra: tuple[tuple[str, str], ...] = field(default=())
    #: Publish the per-tick messages (sensor bundles, clock, NavState, commands) as express messages:
    #: each sent on its own at once instead of batched with what follows it on the same link.
    express: bool = False
    #: Run subscriber callbacks in Zenoh's receiving thread, not in a Python thread of zenoh-python's
    #: (see :mod:`common.inbox`).
    direct_callbacks: bool = True
    #: ``ZENOH_RUNTIME`` for this process (see :data:`SINGLE_THREAD_RUNTIME`); None: Zenoh's default.
    #: Process-wide and read when the first session opens; a ZENOH_RUNTIME in the environment wins.
    runtime: str | None = None

    def config(self) -> zenoh.Config:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        for key, value in self.extra:
            cfg.insert_json5(key, value)
        return cfg

    def open(self) -> zenoh.Session:
        if self.runtime and "ZENOH_RUNTIME" not in os.environ:
            os.environ["ZENOH_RUNTIME"] = self.runtime
        return zenoh.open(self.config())


def key_prefix(text: str) -> str:
    """An argparse type: a fleet's key prefix, one or more ``/``-separated chunks with no wildcard.

    Every key of the fleet is ``PREFIX/...``: a wildcard (``*``, ``$*``) would make the processes
    publish to a pattern, and ``?`` or ``#`` start a selector's parameters or are reserved."""
    bad = sorted(set(text) & set("*$?#"))
    if bad:
        raise argparse.ArgumentTypeError(f"must not contain {' '.join(bad)}, got {text!r}")
    try:
        zenoh.KeyExpr(f"{text}/sim")
    except Exception:  # zenoh's ZError
        raise argparse.ArgumentTypeError(
            f"must be chunks separated by single '/', with none empty, got {text!r}") from None
    return text


def zenoh_runtime(text: str) -> str:
    """An argparse type: ``one``, ``default`` or a ``ZENOH_RUNTIME`` value, a RON map such as
    ``(rx: (worker_threads: 1))``. Only its brackets are checked: Zenoh panics on a value it cannot
    parse, with a Rust backtrace, when the first session opens."""
    if text in ("one", "default"):
        return text
    depth = 0
    for ch in text:
        depth += {"(": 1, ")": -1}.get(ch, 0)
        if depth < 0:
            break
    if not (text.startswith("(") and text.endswith(")")) or depth != 0:
        raise argparse.ArgumentTypeError(f"must be one, default or a RON map in balanced parentheses such as "
                                         f"'(rx: (worker_threads: 1))', got {text!r}")
    return text


def add_zenoh_args(parser: argparse.ArgumentParser, *, listen: list[str], connect: list[str],
                   runtime: str = "default") -> None:
    """Add the Zenoh flags, with this process's default endpoints and Zenoh runtime (``one`` or
    ``default``, see ``--zenoh-runtime``) shown in ``--help``."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh-mode", choices=["peer", "client", "router"], default="peer",
                   help="Zenoh session mode (default: %(default)s). A simulator in 'router' mode with "
                        "its vehicles as 'client's carries every vehicle's traffic on one link per "
                        "vehicle, batched: less CPU per message (README, fleet benchmarks), but the "
                        "vehicles then need the simulator up to reach anyone")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", default=None,
                   help=f"endpoint to listen on, repeatable (default: {' '.join(listen) or 'none'})")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", default=None,
                   help=f"endpoint to connect to, repeatable (default: {' '.join(connect) or 'none'})")
    g.add_argument("--multicast-scouting", action="store_true",
                   help="enable Zenoh multicast scouting (default: off)")
    g.add_argument("--prefix", type=key_prefix, default=DEFAULT_PREFIX,
                   help="key-expression prefix of this fleet (default: %(default)s)")
    g.add_argument("--zenoh-config", action="append", metavar="KEY=JSON5", default=[],
                   help="extra Zenoh configuration entry, e.g. 'transport/shared_memory/enabled=false'")
    g.add_argument("--zenoh-express", action="store_true",
                   help="publish the per-tick messages as Zenoh express messages, unbatched (default: off)")
    g.add_argument("--zenoh-indirect-callbacks", dest="zenoh_direct_callbacks", action="store_false",
                   help="run Zenoh callbacks in zenoh-python's own Python threads instead of Zenoh's "
                        "receiving threads (default: receiving threads)")
    g.add_argument("--zenoh-runtime", metavar="one|default|RON", default=runtime, type=zenoh_runtime,
                   help="Zenoh's thread pools: 'one' worker thread for all, Zenoh's 'default', or a "
                        "ZENOH_RUNTIME value (default: %(default)s; a ZENOH_RUNTIME environment "
                        "variable wins)")
    parser.set_defaults(_zenoh_listen_default=listen, _zenoh_connect_default=connect)


def zenoh_settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    """Build :class:`ZenohSettings` from parsed flags; raises ``ValueError`` on a bad ``--zenoh-config``."""
    extra = []
    for item in args.zenoh_config:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--zenoh-config expects KEY=JSON5, got {item!r}")
        extra.append((key, value))
    return ZenohSettings(
        mode=args.zenoh_mode,
        listen=tuple(args.listen if args.listen is not None else args._zenoh_listen_default),
        connect=tuple(args.connect if args.connect is not None else args._zenoh_connect_default),
        multicast_scouting=args.multicast_scouting,
        prefix=args.prefix,
        extra=tuple(extra),
        express=args.zenoh_express,
        direct_callbacks=args.zenoh_direct_callbacks,
        runtime={"one": SINGLE_THREAD_RUNTIME, "default": None}.get(args.zenoh_runtime, args.zenoh_runtime),
    )
