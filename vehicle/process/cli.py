"""``shoal-vehicle``: one AUV's navigation, perception and formation autopilot, served over Zenoh."""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

from common.cli_args import Parser, UsageError, directory, port_base, seconds, seed
from common.mavlink.signing import key_from_passphrase_file
from common.scenario import ControllerKind, Scenario, ScenarioError, load_scenario
from common.shutdown import stop_on_signals
from common.zenoh_config import (
    DEFAULT_PEER_LISTEN,
    DEFAULT_SIM_ENDPOINT,
    ZenohSettings,
    add_zenoh_args,
    zenoh_settings_from_args,
)
from vehicle.mavlink.link import DEFAULT_TARGETS, PORT_BASE, LinkBindError, MavlinkSettings


def _host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` as a pair."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"must be HOST:PORT, got {text!r}")
    return host, int(port)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="shoal-vehicle", description=__doc__)
    p.add_argument("--scenario", required=True, metavar="NAME|PATH",
                   help="shipped scenario name (e.g. paper) or path to a TOML file")
    p.add_argument("--id", type=int, required=True, metavar="N", help="vehicle id, 1-based")
    p.add_argument("--vehicles", type=int, default=None, metavar="N",
                   help="fly the scenario with N vehicles (default: the scenario's fleet); give every "
                        "process of the fleet the same N")
    p.add_argument("--controller", choices=[c.value for c in ControllerKind], default=None,
                   help="apf, iapf or planned (default: the scenario's [controller] kind)")
    p.add_argument("--seed", type=seed, default=None,
                   help="re-seed controller and comms loss (default: the scenario's seeds); "
                        "give the simulator the same one")
    p.add_argument("--run-dir", type=directory, default=None,
                   help="append the estimated position per tick to RUN/nav_<id>.bin (default: none)")
    p.add_argument("--sim-timeout", type=seconds, default=1.0, metavar="S",
                   help="s of wall time without a sensor bundle or clock after which the simulator is "
                        "taken as lost: zero thrust until it is back (default: %(default)s)")
    p.add_argument("--first-bundle-timeout", type=seconds, default=120.0, metavar="S",
                   help="s of wall time to wait for the first sensor bundle before giving up with exit "
                        "status 1 (default: %(default)s)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    m = p.add_argument_group("mavlink")
    m.add_argument("--mavlink-port-base", type=port_base, default=PORT_BASE, metavar="N",
                   help="the MAVLink UDP port is N + id (default: %(default)s)")
    m.add_argument("--mavlink-port", type=int, default=None, metavar="PORT",
                   help="the MAVLink UDP port itself, 0 for any free one (default: from --mavlink-port-base)")
    m.add_argument("--mavlink-bind", default="127.0.0.1", metavar="HOST",
                   help="address the MAVLink port listens on (default: %(default)s)")
    m.add_argument("--mavlink-out", action="append", type=_host_port, default=None, metavar="HOST:PORT",
                   help="also send telemetry here, repeatable (default: 127.0.0.1:14550, where "
                        "QGroundControl listens)")
    m.add_argument("--no-mavlink-out", action="store_true", help="send only to clients that spoke to us")
    m.add_argument("--signing-key-file", type=Path, default=None, metavar="FILE",
                   help="MAVLink 2 signing: FILE holds a passphrase, the key is its SHA-256 (as MAVProxy's "
                        "'signing setup'); unsigned commands and writes are then refused")
    m.add_argument("--arm-on-start", action="store_true",
                   help="arm and fly the scenario's mission (AUTO) from the first tick, without a ground "
                        "station (the arming checks apply)")
    add_zenoh_args(p, listen=[DEFAULT_PEER_LISTEN], connect=[DEFAULT_SIM_ENDPOINT], runtime="one")
    return p


@dataclass(frozen=True)
class VehicleConfig:
    """What a ``shoal-vehicle`` command line asks for, checked."""

    args: argparse.Namespace
    scenario: Scenario
    zenoh: ZenohSettings
    mavlink: MavlinkSettings


def configure(argv: list[str] | None) -> VehicleConfig:
    """The vehicle ``argv`` describes, every check of its arguments done and nothing started: the
    fleet launcher asks it of its vehicles' command lines before it starts any.

    Raises
    ------
    UsageError, ScenarioError, ValueError
        With the one-line reason (:class:`~common.mavlink.signing.SigningKeyError` is a ValueError).
    """
    args = build_parser().parse_args(argv)
    scenario = load_scenario(args.scenario).with_overrides(
        vehicles=args.vehicles, seed=args.seed,
        controller=ControllerKind(args.controller) if args.controller else None)
    if not 1 <= args.id <= scenario.n_vehicles:
        raise ValueError(f"--id {args.id} out of range: {scenario.source} has "
                         f"{scenario.n_vehicles} vehicles (ids 1..{scenario.n_vehicles})")
    settings = zenoh_settings_from_args(args)
    key = key_from_passphrase_file(args.signing_key_file) if args.signing_key_file else None
    port = args.mavlink_port if args.mavlink_port is not None else args.mavlink_port_base + args.id
    if not 0 <= port < 65536:
        raise ValueError(f"MAVLink port {port} out of range (0..65535)")
    targets = () if args.no_mavlink_out else tuple(args.mavlink_out or DEFAULT_TARGETS)
    tlog = args.run_dir / f"vehicle-{args.id}.tlog" if args.run_dir is not None else None
    mavlink = MavlinkSettings(args.mavlink_bind, port, targets, key, tlog)
    return VehicleConfig(args, scenario, settings, mavlink)


def main(argv: list[str] | None = None) -> int:
    """Run one vehicle; returns 0 on a clean end, 1 if no simulator showed up, 2 on bad input."""
    try:
        cfg = configure(argv)
    except (UsageError, ScenarioError, ValueError) as exc:
        print(f"shoal-vehicle: error: {exc}", file=sys.stderr)
        return 2
    args, scenario, settings, mavlink = cfg.args, cfg.scenario, cfg.zenoh, cfg.mavlink
    logging.basicConfig(level=args.log_level,
                        format=f"%(asctime)s %(name)s[{args.id}] %(levelname)s %(message)s")
    # Imported late so that --help and argument errors stay fast.
    from vehicle.process.node import VehicleNode  # noqa: PLC0415

    stop = stop_on_signals()
    try:
        session = settings.open()
    except Exception as exc:  # zenoh raises its own ZError for bad endpoints / busy ports
        print(f"shoal-vehicle: error: cannot open Zenoh session: {exc}", file=sys.stderr)
        return 2
    log = logging.getLogger("shoal.vehicle")
    try:
        try:
            node = VehicleNode(scenario, args.id, session, settings.prefix, run_dir=args.run_dir,
                               sim_timeout=args.sim_timeout, mavlink=mavlink, arm_on_start=args.arm_on_start,
                               express=settings.express, direct_callbacks=settings.direct_callbacks)
        except LinkBindError as exc:
            print(f"shoal-vehicle: error: {exc}", file=sys.stderr)
            return 2
        stats = node.run(stop, first_bundle_timeout=args.first_bundle_timeout)
    finally:
        session.close()
    log.info("ended (%s): %d steps, %d payloads dropped, %d comms losses, %.2f s CPU", stats.ended_by,
             stats.steps, stats.dropped_payloads, stats.comms_dropped, stats.cpu_time_s)
    return 1 if stats.ended_by == "no sensor bundle" else 0


if __name__ == "__main__":
    sys.exit(main())
