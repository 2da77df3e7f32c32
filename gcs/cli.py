"""``shoal-gcs``: drive MAVLink vehicles -- Shoal's fleet or any other -- from a terminal.

Usage (``shoal-gcs --help`` and ``shoal-gcs COMMAND --help`` for every option)::

    shoal-gcs (--connect ENDPOINT ... | --fleet DIR) [--signing-key-file FILE] COMMAND ...
      status [--json]                      one row per vehicle
      watch [--duration S]                 the same, live, with spread and obstacle returns
      mission upload FILE [--sysid N | --all] [--keep-seq0]
      mission download [--sysid N] [--out FILE]
      mission clear | start [--sysid N | --all]
      goto LAT LON DEPTH | arm | disarm | rtl | mode NAME [--sysid N | --all]
      param list | get NAME | set NAME VALUE | save FILE | load FILE [--sysid N] [--json]

Exit status: 0 done; 1 a vehicle unreachable, silent or refusing (the refusal's MAV_RESULT /
MAV_MISSION_RESULT name is printed); 2 a bad argument or a broken file (with its line or field);
130 interrupted. Errors are one line on stderr, ``shoal-gcs: error: ...``.

A command for one vehicle needs ``--sysid N`` unless exactly one vehicle is there; ``--all``
sends it to every vehicle heard, one after the other, and reports each vehicle not heard on a
line of its own (exit 1). With ``--fleet``, a ``--sysid`` the fleet file does not list is a bad
argument. ``mode`` prints the mode the vehicle's HEARTBEAT shows once DO_SET_MODE was accepted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any, NoReturn

from rich.console import Console
from rich.live import Live
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

import gcs  # noqa: F401  (sets MAVLINK20 before pymavlink's mavutil is imported)
from common.cli_args import UsageError, finite  # UsageError: a bad argument found after parsing
from common.mavlink.signing import SigningKeyError, key_from_passphrase_file
from common.shutdown import stopped_by_signals
from gcs.connection import GroundStation
from gcs.errors import EndpointError, GcsError, NoReply, VehicleUnreachable
from gcs.fleet_file import FleetFileError, read_fleet
from gcs.mission_files import MissionFileError, MissionPlan, read_mission, write_format, write_mission
from gcs.modes import ModeError, ModeStyle
from gcs.param_files import ParamFileError, format_value, read_params, write_params
from gcs.status import row, spread, table
from gcs.vehicle import VehicleHandle
from gcs.vehicle_info import VehicleInfo

PROG = "shoal-gcs"
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
TELEMETRY = frozenset({"GLOBAL_POSITION_INT", "SYS_STATUS", "MISSION_CURRENT"})
STATUS_SETTLE = 1.5  # s: how long status waits for the 1 Hz telemetry of every vehicle
WATCH_PERIOD = 0.5  # s between two refreshes of watch


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{PROG}: error: {message} (see '{self.prog} --help')\n")


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text} must be > 0")
    return value


def _sysid(text: str) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 255:
        raise argparse.ArgumentTypeError(f"{text!r} is not a system id (1..255)")
    return int(text)


def _component(text: str) -> int:
    # 0 addresses every component: never a sender's id
    if not text.isdigit() or not 1 <= int(text) <= 255:
        raise argparse.ArgumentTypeError(f"{text!r} is not a component id (1..255)")
    return int(text)


def _count(text: str) -> int:
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r} is not a count (0, 1, 2, ...)")
    return int(text)


def _param_name(text: str) -> str:
    if not 1 <= len(text) <= 16 or not text.isascii():
        raise argparse.ArgumentTypeError(f"{text!r} is not a parameter name (1 to 16 ASCII characters, "
                                         "MAVLink's param_id)")
    return text


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="A MAVLink ground station for Shoal's fleet and any MAVLink vehicle.")
    link = p.add_argument_group("connection")
    where = link.add_mutually_exclusive_group()
    where.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="pymavlink endpoint (repeatable): udpout:127.0.0.1:14561, udpin:0.0.0.0:14550, "
                            "tcp:HOST:PORT")
    where.add_argument("--fleet", metavar="DIR",
                       help="a running fleet's run directory (reads DIR/fleet.json)")
    link.add_argument("--signing-key-file", metavar="FILE",
                      help="sign everything sent with SHA-256 of the passphrase in FILE (MAVProxy's key)")
    link.add_argument("--source-system", type=_sysid, default=255, metavar="N",
                      help="our system id (255)")
    link.add_argument("--source-component", type=_component, default=190, metavar="N",
                      help="our component id (190, MAV_COMP_ID_MISSIONPLANNER)")
    link.add_argument("--timeout", type=_positive, default=5.0, metavar="S",
                      help="s to wait for the vehicles' heartbeats (5)")
    link.add_argument("--ack-timeout", type=_positive, default=1.0, metavar="S",
                      help="s to wait for a COMMAND_ACK or PARAM_VALUE before resending (1)")
    link.add_argument("--retries", type=_count, default=3, metavar="N",
                      help="resends of a command or parameter (3)")
    link.add_argument("--mode-style", choices=("auto", "ardusub", "px4"), default="auto",
                      help="how to read and set modes: detected from each HEARTBEAT (auto), or forced")

    target = _Parser(add_help=False)
    g = target.add_mutually_exclusive_group()
    g.add_argument("--sysid", type=_sysid, metavar="N", help="the vehicle's system id")
    g.add_argument("--all", action="store_true", help="every vehicle, one after the other")
    one = _Parser(add_help=False)
    one.add_argument("--sysid", type=_sysid, metavar="N", help="the vehicle's system id")
    as_json = _Parser(add_help=False)
    as_json.add_argument("--json", action="store_true", help="print JSON")

    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=_Parser)
    s = sub.add_parser("status", parents=[one, as_json], help="one row per vehicle")
    s.set_defaults(run=cmd_status)
    w = sub.add_parser("watch", parents=[one], help="the status table, live; Ctrl-C to stop")
    w.add_argument("--duration", type=_positive, metavar="S", help="stop after S seconds")
    w.set_defaults(run=cmd_watch)

    m = sub.add_parser("mission", help="upload, download, clear or start a mission")
    msub = m.add_subparsers(dest="mission_command", metavar="ACTION", required=True, parser_class=_Parser)
    up = msub.add_parser("upload", parents=[target, as_json], help="upload a .plan, .waypoints or .csv file")
    up.add_argument("file", metavar="FILE")
    up.add_argument("--keep-seq0", action="store_true",
                    help="a QGC WPL file's line 0 is the first item, not the home position")
    up.set_defaults(run=cmd_mission_upload)
    down = msub.add_parser("download", parents=[one],
                           help="download to FILE (format by extension) or print JSON")
    down.add_argument("--out", metavar="FILE", help=".plan, .waypoints or .csv")
    down.set_defaults(run=cmd_mission_download)
    for name, fn, text in (("clear", cmd_mission_clear, "clear the mission"),
                           ("start", cmd_mission_start, "start the mission")):
        msub.add_parser(name, parents=[target], help=text).set_defaults(run=fn)

    go = sub.add_parser("goto", parents=[target], help="go to a point (DO_REPOSITION)")
    go.add_argument("lat", type=finite, metavar="LAT")
    go.add_argument("lon", type=finite, metavar="LON")
    go.add_argument("depth", type=finite, metavar="DEPTH", help="m below the surface")
    go.set_defaults(run=cmd_goto)
    for name, text in (("arm", "arm"), ("disarm", "disarm"), ("rtl", "return to launch")):
        sub.add_parser(name, parents=[target], help=text).set_defaults(run=cmd_simple, action=name)
    mo = sub.add_parser("mode", parents=[target], help="set the flight mode (names in the vehicle's style)")
    mo.add_argument("name", metavar="NAME")
    mo.set_defaults(run=cmd_mode)

    pa = sub.add_parser("param", help="list, get, set, save or load parameters")
    psub = pa.add_subparsers(dest="param_command", metavar="ACTION", required=True, parser_class=_Parser)
    psub.add_parser("list", parents=[one, as_json], help="every parameter").set_defaults(run=cmd_param_list)
    pg = psub.add_parser("get", parents=[one, as_json], help="one parameter")
    pg.add_argument("name", type=_param_name, metavar="NAME")
    pg.set_defaults(run=cmd_param_get)
    ps = psub.add_parser("set", parents=[target, as_json], help="set one parameter")
    ps.add_argument("name", type=_param_name, metavar="NAME")
    ps.add_argument("value", type=finite, metavar="VALUE")
    ps.set_defaults(run=cmd_param_set)
    psave = psub.add_parser("save", parents=[one], help="save every parameter to FILE (MAVProxy format)")
    psave.add_argument("file", metavar="FILE")
    psave.set_defaults(run=cmd_param_save)
    pload = psub.add_parser("load", parents=[target], help="set the parameters of FILE that differ")
    pload.add_argument("file", metavar="FILE")
    pload.set_defaults(run=cmd_param_load)
    return p


# ---- helpers ---------------------------------------------------------------------------------------------


class Session:
    """The ground station of one CLI run and what the arguments say about its vehicles."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        endpoints = list(args.connect)
        self.expected: list[int] | None = None
        # --all: the vehicles not heard, each reported in its turn by for_each
        self.unheard: dict[int, VehicleUnreachable] = {}
        self.silent: VehicleUnreachable | None = None  # --all: connections where no vehicle was heard
        sysid = getattr(args, "sysid", None)
        if args.fleet:
            fleet = read_fleet(args.fleet)
            if all(v.state in ("stopped", "dead") for v in fleet):  # the launcher's last manifest
                raise UsageError(f"--fleet {args.fleet}: that fleet is no longer running (its fleet.json "
                                 "lists no live vehicle)")
            self.expected = [v.sysid for v in fleet]
            endpoints = [v.endpoint for v in fleet]
            if sysid is not None and sysid not in self.expected:
                raise UsageError(f"--sysid {sysid}: the fleet of {args.fleet} has vehicles "
                                 + ", ".join(str(s) for s in self.expected))
        if not endpoints:
            raise UsageError("give --connect ENDPOINT or --fleet DIR")
        key = key_from_passphrase_file(args.signing_key_file) if args.signing_key_file else None
        style = None if args.mode_style == "auto" else ModeStyle(args.mode_style)
        self.gcs = GroundStation(endpoints, signing_key=key, source_system=args.source_system,
                                 source_component=args.source_component, mode_style=style)

    def close(self) -> None:
        self.gcs.close()

    def handle(self, sysid: int) -> VehicleHandle:
        if sysid in self.unheard:
            raise self.unheard[sysid]
        h = self.gcs.vehicle(sysid)
        h.action.timeout = h.param.timeout = self.args.ack_timeout
        h.action.retries = h.param.retries = self.args.retries
        return h

    def discover(self, wanted: list[int] | None = None) -> dict[int, VehicleInfo]:
        return self.gcs.wait_for_vehicles(wanted if wanted is not None else self.expected, self.args.timeout)

    def targets(self, allow_all: bool = True) -> list[int]:
        sysid = getattr(self.args, "sysid", None)
        if sysid is not None:
            self.discover([sysid])
            return [sysid]
        every = getattr(self.args, "all", False)
        try:
            found = self.discover()
        except VehicleUnreachable as e:
            found = self.gcs.vehicles()
            if not (every and found):
                raise
            # --all acts on the vehicles heard; the others are reported one line each.
            detail = f"no heartbeat within {self.args.timeout:g} s"
            self.unheard = {s: self.gcs.unheard([s], detail) for s in e.sysids if s not in found}
            if not e.sysids:
                self.silent = e
            return sorted([*found, *self.unheard])
        if every or len(found) == 1:
            return sorted(found)
        ids = ", ".join(str(s) for s in sorted(found))
        raise UsageError(f"{len(found)} vehicles ({ids}): choose one with --sysid N"
                         + (" or all with --all" if allow_all else ""))


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def emit_json(value: Any) -> None:
    print(json.dumps(_jsonable(value), indent=2, allow_nan=False))


def _console(stderr: bool = False) -> Console:
    stream = sys.stderr if stderr else sys.stdout
    terminal = stream.isatty()
    return Console(file=stream, width=None if terminal else 200, force_terminal=None,
                   highlight=False, soft_wrap=not terminal)


@contextmanager
def progress_bar(label: str) -> Iterator[Callable[[int, int], None]]:
    """A progress callback drawing a bar on stderr when it is a terminal."""
    console = _console(stderr=True)
    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   console=console, transient=True, disable=not sys.stderr.isatty())
    task = bar.add_task(label, total=None)
    with bar:
        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=max(total, 1))
        yield update


def for_each(session: Session, sysids: list[int], action: Callable[[VehicleHandle], str | None]) -> int:
    """Run ``action`` on each vehicle; prints its line or its error; the exit status."""
    failed = 0
    for sysid in sysids:
        try:
            text = action(session.handle(sysid))
        except ModeError as e:
            raise UsageError(str(e)) from None
        except GcsError as e:
            print(f"{PROG}: error: {e}", file=sys.stderr)
            failed += 1
            continue
        if text:
            print(f"vehicle {sysid}: {text}")
    if session.silent is not None:
        print(f"{PROG}: error: {session.silent}", file=sys.stderr)
        failed += 1
    return EXIT_FAILURE if failed else 0


# ---- commands --------------------------------------------------------------------------------------------


def _status_rows(session: Session) -> tuple[list[dict[str, Any]], list[int]]:
    sysid = session.args.sysid
    missing: list[int] = []
    try:
        found = session.discover([sysid] if sysid is not None else None)
    except VehicleUnreachable as e:
        if not e.sysids or sysid is not None:
            raise
        missing = e.sysids
        found = session.gcs.vehicles()
        if not found:
            raise
    ids = set(found)

    def complete(vs: dict[int, VehicleInfo]) -> bool:
        return all(vs[s].seen >= TELEMETRY for s in ids if s in vs)

    session.gcs.wait_for(complete, STATUS_SETTLE)
    now = time.monotonic()
    rows = [row(v, now) for s, v in session.gcs.vehicles().items() if s in ids]
    return rows, missing


def cmd_status(session: Session) -> int:
    rows, missing = _status_rows(session)
    if session.args.json:
        emit_json(rows)
    else:
        _console().print(table(rows))
    if missing:
        raise session.gcs.unheard(missing, f"no heartbeat within {session.args.timeout:g} s")
    return 0


def cmd_watch(session: Session) -> int:
    # Ctrl-C (or SIGTERM) sets an event instead of raising KeyboardInterrupt wherever the main thread
    # is: an exception raised inside a lock's internals (the live table's, an event's) can hang the
    # exit. From the start: a SIGTERM while the first look waits for telemetry killed the process.
    with stopped_by_signals() as stop:
        return _watch(session, stop)


def _watch(session: Session, stop: threading.Event) -> int:
    rows, _missing = _status_rows(session)
    wanted = set(session.expected or []) | {r["sysid"] for r in rows}
    if session.args.sysid is not None:
        wanted = {session.args.sysid}
    stop_at = math.inf if session.args.duration is None else time.monotonic() + session.args.duration

    def render() -> Any:
        vs = session.gcs.vehicles()
        now = time.monotonic()
        shown = [v for s, v in vs.items() if s in wanted or session.args.sysid is None]
        rs = [row(v, now) for v in shown]
        sp = spread(shown)
        absent = sorted(wanted - set(vs))
        plural = "s" if len(rs) != 1 else ""
        title = f"{len(rs)} vehicle{plural}, spread " + ("-" if sp is None else f"{sp:.1f} m")
        if absent:
            title += f"; not heard: {', '.join(str(s) for s in absent)}"
        return table(rs, watch=True, title=title)

    console = _console()
    with Live(render(), console=console, refresh_per_second=4, transient=False) as live:
        while not stop.is_set() and time.monotonic() < stop_at:
            stop.wait(min(WATCH_PERIOD, max(stop_at - time.monotonic(), 0.0)))
            live.update(render())
    if not console.is_terminal:
        console.line()
    return 0


def cmd_mission_upload(session: Session) -> int:
    plan = read_mission(session.args.file, keep_seq0=session.args.keep_seq0)
    if not plan.items:  # an upload of nothing would clear every vehicle's mission
        raise UsageError(f"no mission items in {session.args.file}; 'mission clear' clears the mission")
    results = []

    def upload(h: VehicleHandle) -> str:
        items = plan.for_vehicle(h.info.autopilot)
        t0 = time.monotonic()
        with progress_bar(f"vehicle {h.sysid}: upload") as progress:
            h.upload_mission(items, progress)
        dt = time.monotonic() - t0
        results.append({"sysid": h.sysid, "count": len(items), "seconds": round(dt, 3)})
        return f"uploaded {len(items)} items in {dt:.2f} s"

    if session.args.json:
        with suppress_prints():
            status = for_each(session, session.targets(), upload)
        emit_json(results)
        return status
    return for_each(session, session.targets(), upload)


@contextmanager
def suppress_prints() -> Iterator[None]:
    """Send the per-vehicle lines to stderr (stdout carries JSON)."""
    out = sys.stdout
    sys.stdout = sys.stderr
    try:
        yield
    finally:
        sys.stdout = out


def cmd_mission_download(session: Session) -> int:
    out = session.args.out
    if out is not None:
        write_format(Path(out))  # a bad extension is a bad argument: say so before the transfer
    sysid = session.targets(allow_all=False)[0]
    h = session.handle(sysid)
    t0 = time.monotonic()
    with progress_bar(f"vehicle {sysid}: download") as progress:
        items = h.download_mission(progress)
    dt = time.monotonic() - t0
    info = h.info
    if out is None:
        emit_json({"sysid": sysid, "autopilot": info.autopilot, "count": len(items),
                   "items": [it.to_dict() for it in items]})
        return 0
    home = None
    fmt = write_format(Path(out))
    if fmt != "csv" and info.autopilot != 3:
        home = h.home()
    plan = MissionPlan.from_vehicle(items, info.autopilot, home)
    write_mission(out, plan, vehicle_type=info.type, autopilot=info.autopilot)
    print(f"vehicle {sysid}: downloaded {len(items)} items in {dt:.2f} s to {out}")
    return 0


def cmd_mission_clear(session: Session) -> int:
    def clear(h: VehicleHandle) -> str:
        h.clear_mission()
        return "mission cleared"
    return for_each(session, session.targets(), clear)


def cmd_mission_start(session: Session) -> int:
    def start(h: VehicleHandle) -> str:
        h.mission_start()
        return "mission started"
    return for_each(session, session.targets(), start)


def cmd_goto(session: Session) -> int:
    a = session.args
    if not -90 <= a.lat <= 90:
        raise UsageError(f"latitude {a.lat:g} outside [-90, 90]")
    if not -180 <= a.lon <= 180:
        raise UsageError(f"longitude {a.lon:g} outside [-180, 180]")
    if a.depth < 0:
        raise UsageError(f"depth {a.depth:g} must be >= 0 m (below the surface)")

    def go(h: VehicleHandle) -> str:
        h.goto(a.lat, a.lon, a.depth)
        return f"going to {a.lat:.7f}, {a.lon:.7f} at {a.depth:g} m"
    return for_each(session, session.targets(), go)


def cmd_simple(session: Session) -> int:
    action = session.args.action

    def run(h: VehicleHandle) -> str:
        if action == "arm":
            h.arm()
            return "armed"
        if action == "disarm":
            h.disarm()
            return "disarmed"
        h.rtl()
        return "returning to launch"
    return for_each(session, session.targets(), run)


def cmd_mode(session: Session) -> int:
    def run(h: VehicleHandle) -> str:
        return f"accepted; heartbeat shows mode {h.set_mode(session.args.name)}"
    return for_each(session, session.targets(), run)


def _is_int(h: VehicleHandle, name: str) -> bool:
    return h.param.types.get(name, 9) not in (9, 10)  # REAL32, REAL64


def cmd_param_list(session: Session) -> int:
    h = session.handle(session.targets(allow_all=False)[0])
    with progress_bar(f"vehicle {h.sysid}: parameters") as progress:
        values = h.params(progress)
    if session.args.json:
        emit_json(values)
    else:
        for name, value in values.items():
            print(f"{name:<16.16s} {format_value(value, _is_int(h, name))}")
    return 0


def cmd_param_get(session: Session) -> int:
    h = session.handle(session.targets(allow_all=False)[0])
    value = h.param_get(session.args.name)
    if session.args.json:
        emit_json({session.args.name: value})
    else:
        print(f"{session.args.name:<16.16s} {format_value(value, _is_int(h, session.args.name))}")
    return 0


def cmd_param_set(session: Session) -> int:
    a = session.args
    results: dict[int, float] = {}

    def run(h: VehicleHandle) -> str:
        value = h.param_set(a.name, a.value)
        results[h.sysid] = value
        return f"{a.name} = {format_value(value, _is_int(h, a.name))}"

    if a.json:
        with suppress_prints():
            status = for_each(session, session.targets(), run)
        emit_json({str(k): {a.name: v} for k, v in results.items()})
        return status
    return for_each(session, session.targets(), run)


def cmd_param_save(session: Session) -> int:
    h = session.handle(session.targets(allow_all=False)[0])
    with progress_bar(f"vehicle {h.sysid}: parameters") as progress:
        values = h.params(progress)
    n = write_params(session.args.file, values, {k for k in values if _is_int(h, k)})
    print(f"vehicle {h.sysid}: saved {n} parameters to {session.args.file}")
    return 0


def cmd_param_load(session: Session) -> int:
    wanted = read_params(session.args.file)

    def load(h: VehicleHandle) -> str:
        with progress_bar(f"vehicle {h.sysid}: parameters") as progress:
            current = h.params(progress)
        changed, unknown = 0, []
        for name, value in wanted.items():
            if name not in current:
                unknown.append(name)
                continue
            if abs(current[name] - value) <= 1e-6 * max(1.0, abs(value)):
                continue
            h.param_set(name, value)
            changed += 1
        for name in unknown:
            print(f"{PROG}: warning: vehicle {h.sysid} has no parameter {name} (skipped)", file=sys.stderr)
        return (f"loaded {len(wanted) - len(unknown)} parameters from {session.args.file} (changed {changed}"
                + (f", {len(unknown)} unknown" if unknown else "") + ")")
    return for_each(session, session.targets(), load)


# ---- entry ------------------------------------------------------------------------------------------------

_USAGE_ERRORS = (UsageError, MissionFileError, ParamFileError, FleetFileError, SigningKeyError, ModeError,
                 EndpointError)


def main(argv: list[str] | None = None) -> int:
    """Run ``shoal-gcs`` with ``argv``; the exit status."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code) if isinstance(e.code, int) else (0 if e.code is None else EXIT_USAGE)
    session = None
    try:
        session = Session(args)
        return int(args.run(session))
    except _USAGE_ERRORS as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except (GcsError, NoReply) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        if args.command == "watch":  # Ctrl-C is how watch ends, even before the table is up
            return 0
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if session is not None:
            with suppress(Exception):
                session.close()


if __name__ == "__main__":
    sys.exit(main())
