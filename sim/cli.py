"""``shoal-sim``: host every vehicle's plant, the world and the sensors, and serve them over Zenoh."""

from __future__ import annotations

import argparse
import logging
import math
import sys

from common.cli_args import Parser, UsageError, directory, positive, seconds, seed
from common.scenario import ClockMode, ScenarioError, load_scenario
from common.shutdown import stop_on_signals
from common.zenoh_config import DEFAULT_SIM_ENDPOINT, add_zenoh_args, zenoh_settings_from_args
from sim.engine import SimEngine, warm_up
from sim.server import SimServer


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="shoal-sim", description=__doc__)
    p.add_argument("--scenario", required=True, metavar="NAME|PATH",
                   help="shipped scenario name (e.g. paper) or path to a TOML file")
    p.add_argument("--clock", choices=[c.value for c in ClockMode], default=None,
                   help="lockstep or realtime (default: the scenario's [sim] clock)")
    p.add_argument("--speed", type=positive(float), default=None,
                   help="realtime speed factor (default: the scenario's [sim] speed)")
    p.add_argument("--vehicles", type=int, default=None, metavar="N",
                   help="fly the scenario with N vehicles (default: the scenario's fleet); give every "
                        "process of the fleet the same N")
    p.add_argument("--seed", type=seed, default=None,
                   help="re-seed obstacles, sensors and controller (default: the scenario's seeds)")
    p.add_argument("--duration", type=positive(float), default=None,
                   help="sim-time limit in s (default: the scenario's [sim] duration)")
    p.add_argument("--run-dir", type=directory, default=None,
                   help="write the truth log and world here (default: no log)")
    p.add_argument("--start-timeout", type=seconds, default=30.0,
                   help="s to wait for vehicles before declaring the missing ones dead "
                   "(default: %(default)s)")
    p.add_argument("--no-stop-when-arrived", dest="stop_when_arrived", action="store_false",
                   help="keep running after every vehicle reports arrival")
    p.add_argument("--serve", action="store_true",
                   help="run as the fleet's service: until stopped (or --duration; the scenario's "
                        "duration does not apply), not ended by arrival or by the loss of every vehicle")
    p.add_argument("--resume", action="store_true",
                   help="continue the run whose truth log is in --run-dir from its last row, if there "
                        "is one (a restarted simulator); otherwise start afresh")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    add_zenoh_args(p, listen=[DEFAULT_SIM_ENDPOINT], connect=[], runtime="one")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the simulator; 0 when it ends, 2 on bad input."""
    try:
        args = build_parser().parse_args(argv)
    except UsageError as exc:
        print(f"shoal-sim: error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        # A service runs until it is stopped, unless given a duration: not the scenario's.
        duration = math.inf if args.serve and args.duration is None else args.duration
        scenario = load_scenario(args.scenario).with_overrides(vehicles=args.vehicles, seed=args.seed,
                                                               duration=duration)
        settings = zenoh_settings_from_args(args)
    except (ScenarioError, ValueError) as exc:
        print(f"shoal-sim: error: {exc}", file=sys.stderr)
        return 2
    if args.run_dir is not None:
        try:
            args.run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f"shoal-sim: error: --run-dir: {exc}", file=sys.stderr)
            return 2
    stop = stop_on_signals()
    try:
        session = settings.open()
    except Exception as exc:  # zenoh raises its own ZError for bad endpoints / busy ports
        print(f"shoal-sim: error: cannot open Zenoh session: {exc}", file=sys.stderr)
        return 2
    try:
        warm_up(scenario)  # before the token: see warm_up
        server = SimServer(
            SimEngine(scenario), session, prefix=settings.prefix, run_dir=args.run_dir,
            clock=ClockMode(args.clock) if args.clock else None, speed=args.speed,
            start_timeout=args.start_timeout, stop_when_arrived=args.stop_when_arrived,
            serve=args.serve, resume=args.resume, express=settings.express,
            direct_callbacks=settings.direct_callbacks,
        )
        stats = server.run(stop)
    finally:
        session.close()
    logging.getLogger("shoal.sim").info(
        "ended (%s): %d steps, %.1f s sim in %.1f s wall, %d contacts, %d payloads dropped",
        stats.ended_by, stats.steps, stats.sim_time_s, stats.wall_time_s, stats.contacts,
        stats.dropped_payloads)
    return 0


if __name__ == "__main__":
    sys.exit(main())
