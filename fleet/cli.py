"""``shoal-fleet``: run a fleet of simulator and vehicle processes.

    shoal-fleet run --scenario NAME|PATH [...]   fly the scenario to its end, then summarise and plot it
    shoal-fleet up  --scenario NAME|PATH [...]   keep the fleet up (realtime) until Ctrl-C or --duration
    shoal-fleet --list-scenarios                 the shipped scenarios

``shoal-fleet --scenario X`` (no command) is ``shoal-fleet run --scenario X``.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from rich.console import Console

from common.cli_args import Parser, UsageError, directory, port_base, positive, seed
from common.scenario import ClockMode, ControllerKind, ScenarioError, resolve_scenario_path, shipped_scenarios
from common.shutdown import stopped_by_signals
from common.wire import DEFAULT_PREFIX
from common.zenoh_config import key_prefix
from fleet.launcher import (
    Fleet,
    FleetOptions,
    FleetResult,
    fleet_table,
    run_fleet,
    serve_fleet,
    summary_table,
)
from fleet.operator import PreparationError


def _add_fleet_args(p: argparse.ArgumentParser, *, up: bool) -> None:
    p.add_argument("--scenario", required=True, metavar="NAME|PATH",
                   help="shipped scenario name (e.g. paper; see --list-scenarios) or path to a TOML file")
    p.add_argument("--vehicles", type=positive(int), default=None, metavar="N",
                   help="fleet size (default: the scenario's; starts and slots are generated for another N)")
    p.add_argument("--controller", choices=[c.value for c in ControllerKind], default=None,
                   help="apf, iapf or planned (default: the scenario's)")
    p.add_argument("--seed", type=seed, default=None, help="re-seed every draw (default: the scenario's)")
    p.add_argument("--clock", choices=[c.value for c in ClockMode], default=None,
                   help="lockstep or realtime (default: " + ("realtime" if up else "the scenario's") + ")")
    p.add_argument("--speed", type=positive(float), default=None,
                   help="realtime speed factor (default: " + ("1" if up else "the scenario's") + ")")
    p.add_argument("--duration", type=positive(float), default=None, metavar="S",
                   help="sim-time limit, s (default: " + ("none: until Ctrl-C" if up else "the scenario's")
                   + ")")
    p.add_argument("--run-dir", type=directory, default=None,
                   help="output directory (default: runs/<scenario>-<timestamp>)")
    p.add_argument("--prefix", type=key_prefix, default=DEFAULT_PREFIX,
                   help="Zenoh key prefix of this fleet (default: %(default)s)")
    p.add_argument("--mavlink-port-base", type=port_base, default=14560, metavar="N",
                   help="vehicle i's MAVLink UDP port is N + i; 0 for any free ports, listed in fleet.json "
                        "(default: %(default)s)")
    p.add_argument("--mavlink-out", action="append", default=None, metavar="HOST:PORT",
                   help="every vehicle also sends its telemetry here, repeatable (default: 127.0.0.1:14550, "
                        "where QGroundControl listens)")
    p.add_argument("--no-mavlink-out", action="store_true",
                   help="vehicles send telemetry only to the clients that spoke to them")
    p.add_argument("--signing-key-file", type=Path, default=None, metavar="FILE",
                   help="MAVLink 2 signing for every vehicle: FILE holds the passphrase")
    p.add_argument("--restart", action="store_true",
                   help="start a process that dies again with its manifest command")
    p.add_argument("--no-plots", dest="plots", action="store_false", help="skip the PNG figures")


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="shoal-fleet", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--list-scenarios", action="store_true", help="print the shipped scenarios and exit")
    sub = p.add_subparsers(dest="command", parser_class=Parser, metavar="{run,up}")
    _add_fleet_args(sub.add_parser("run", help="fly a scenario to its end, then summarise and plot it"),
                    up=False)
    _add_fleet_args(sub.add_parser("up", help="keep the fleet up until Ctrl-C, SIGTERM or --duration"),
                    up=True)
    return p


def default_run_dir(scenario: str) -> Path:
    stem = resolve_scenario_path(scenario).stem
    return Path("runs") / f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}"


def _argv(argv: list[str] | None) -> list[str]:
    """The old spelling ``shoal-fleet --scenario X`` means ``shoal-fleet run --scenario X``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0].startswith("-") and not {"-h", "--help", "--list-scenarios"} & set(args):
        args.insert(0, "run")
    return args


def main(argv: list[str] | None = None) -> int:
    """0 if every process ended cleanly (``up``: stopped cleanly, whatever died before and was
    reported), 1 on a crash or an interruption of ``run``, 2 on bad input."""
    try:
        args = build_parser().parse_args(_argv(argv))
        if args.list_scenarios:
            print("\n".join(shipped_scenarios()))
            return 0
        if args.command is None:
            raise UsageError("give a command: run or up (see --help)")
    except UsageError as exc:
        print(f"shoal-fleet: error: {exc}", file=sys.stderr)
        return 2
    opts = FleetOptions(
        scenario=args.scenario,
        run_dir=args.run_dir or default_run_dir(args.scenario),
        controller=ControllerKind(args.controller) if args.controller else None,
        seed=args.seed,
        clock=ClockMode(args.clock) if args.clock else None,
        speed=args.speed,
        duration=args.duration,
        vehicles=args.vehicles,
        prefix=args.prefix,
        restart=args.restart,
        mavlink_port_base=args.mavlink_port_base,
        mavlink_out=() if args.no_mavlink_out else tuple(args.mavlink_out) if args.mavlink_out else None,
        signing_key_file=args.signing_key_file,
    )
    console = Console(stderr=True)
    try:
        with stopped_by_signals() as stop:  # the caller's handlers back after (main runs in-process too)
            if args.command == "up":
                result = _up(opts, console, stop, args.plots)
            else:
                result = _run(opts, console, stop, args.plots)
    except (ScenarioError, ValueError) as exc:
        print(f"shoal-fleet: error: {exc}", file=sys.stderr)
        return 2
    except PreparationError as exc:
        print(f"shoal-fleet: error: the fleet could not be readied through MAVLink: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # the run directory could not be made or written (/proc/x, a full disk)
        print(f"shoal-fleet: error: {exc}", file=sys.stderr)
        return 1
    Console().print(summary_table(result.summary, f"{opts.scenario} -> {result.run_dir}"))
    if result.crashed:
        console.print(f"[red]crashed: {', '.join(result.crashed)} (see {result.run_dir / 'logs'})[/red]")
    elif result.died:
        console.print(f"[yellow]died during the run, not started again: {', '.join(result.died)} "
                      f"(see {result.run_dir / 'logs'})[/yellow]")
    return 0 if result.ok else 1


def _printer(console: Console) -> Callable[[str], None]:
    """Lines of text onto ``console`` as they are: not wrapped (a terminal wraps them if need be), not
    highlighted."""
    return lambda line: console.print(line, soft_wrap=True, highlight=False)


def _run(opts: FleetOptions, console: Console, stop: threading.Event, plots: bool) -> FleetResult:
    def progress(t: float, duration: float) -> None:
        console.print(f"\rsim t = {t:7.1f} / {duration:.0f} s", end="", highlight=False)

    def report(line: str) -> None:
        console.print(("\n" if console.is_terminal else "") + line, highlight=False)

    result = run_fleet(opts, stop=stop, progress=progress if console.is_terminal else None,
                       status=_printer(console), report=report, plots=plots)
    console.print()
    return result


def _up(opts: FleetOptions, console: Console, stop: threading.Event, plots: bool) -> FleetResult:
    def ready(fleet: Fleet) -> None:
        console.print(fleet_table(fleet.manifest(), f"fleet up: {fleet.run_dir / 'fleet.json'}"))
        console.print(f"zenoh: {fleet.endpoint} (prefix {opts.prefix});  Ctrl-C stops the fleet",
                      highlight=False)

    return serve_fleet(opts, stop=stop, status=_printer(console), report=_printer(console), ready=ready,
                       plots=plots)


if __name__ == "__main__":
    sys.exit(main())
