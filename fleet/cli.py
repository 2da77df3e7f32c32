"""``shoal-fleet``: run the simulator and every vehicle as processes, then summarise and plot the run."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import NoReturn

from rich.console import Console

from common.scenario import ClockMode, ControllerKind, ScenarioError, resolve_scenario_path
from common.shutdown import stop_on_signals
from fleet.launcher import FleetOptions, run_fleet, summary_table


class UsageError(Exception):
    """A bad command line; reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="shoal-fleet", description=__doc__)
    p.add_argument("--scenario", required=True, metavar="NAME|PATH",
                   help="shipped scenario name (e.g. paper) or path to a TOML file")
    p.add_argument("--controller", choices=[c.value for c in ControllerKind], default=None,
                   help="apf or iapf (default: the scenario's)")
    p.add_argument("--seed", type=int, default=None, help="re-seed every draw (default: the scenario's)")
    p.add_argument("--clock", choices=[c.value for c in ClockMode], default=None,
                   help="lockstep or realtime (default: the scenario's)")
    p.add_argument("--speed", type=float, default=None, help="realtime speed factor")
    p.add_argument("--duration", type=float, default=None, help="sim-time limit, s")
    p.add_argument("--run-dir", type=Path, default=None,
                   help="output directory (default: runs/<scenario>-<timestamp>)")
    p.add_argument("--no-plots", dest="plots", action="store_false", help="skip the PNG figures")
    return p


def default_run_dir(scenario: str) -> Path:
    stem = resolve_scenario_path(scenario).stem
    return Path("runs") / f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}"


def main(argv: list[str] | None = None) -> int:
    """Run the fleet; 0 if every process ended cleanly, 1 on a crash or interruption, 2 on bad input."""
    try:
        args = build_parser().parse_args(argv)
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
    )
    console = Console(stderr=True)
    stop = stop_on_signals()

    def progress(t: float, duration: float) -> None:
        console.print(f"\rsim t = {t:7.1f} / {duration:.0f} s", end="", highlight=False)

    try:
        result = run_fleet(opts, stop=stop, progress=progress if console.is_terminal else None,
                           status=console.print, plots=args.plots)
    except (ScenarioError, ValueError) as exc:
        print(f"shoal-fleet: error: {exc}", file=sys.stderr)
        return 2
    console.print()
    Console().print(summary_table(result.summary, f"{opts.scenario} -> {result.run_dir}"))
    if result.crashed:
        console.print(f"[red]crashed: {', '.join(result.crashed)} (see {result.run_dir / 'logs'})[/red]")
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
