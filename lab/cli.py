"""``shoal-lab``: run scenarios in one process (no Zenoh, no MAVLink) for research.

    shoal-lab run --scenario paper [--controller apf|iapf] [--seed N] [--run-dir DIR] [--ideal-nav]

writes ``DIR/summary.json``, ``DIR/record.npz``, ``DIR/world.json`` and the figures, and prints a table.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from common.scenario import ControllerKind, Scenario, ScenarioError, load_scenario


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shoal-lab", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one scenario in-process and write its report")
    run.add_argument("--scenario", required=True, metavar="NAME|PATH",
                     help="shipped scenario name (e.g. paper, traps/line) or path to a TOML file")
    run.add_argument("--controller", choices=[k.value for k in ControllerKind], default=None,
                     help="override the scenario's [controller] kind (default: the scenario's)")
    run.add_argument("--seed", type=int, default=None,
                     help="re-seed obstacles, sensors and controller (default: the scenario's seeds)")
    run.add_argument("--run-dir", type=Path, default=None,
                     help="output directory (default: runs/lab-<scenario>-<controller>-<seed>)")
    run.add_argument("--ideal-nav", action="store_true",
                     help="feed the autopilot the true state instead of the estimator's")
    run.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    return p


def configure(scenario: Scenario, controller: str | None, seed: int | None) -> Scenario:
    if seed is not None:
        scenario = scenario.with_seed(seed)
    if controller is not None:
        scenario = replace(scenario, controller=replace(scenario.controller, kind=ControllerKind(controller)))
    return scenario


def _print_table(summary: dict[str, object], run_dir: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"shoal-lab: {run_dir}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for k, v in summary.items():
        table.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    Console().print(table)


def cmd_run(args: argparse.Namespace) -> int:
    try:
        scenario = configure(load_scenario(args.scenario), args.controller, args.seed)
    except ScenarioError as exc:
        print(f"shoal-lab: error: {exc}", file=sys.stderr)
        return 2
    from lab.report import write_figures
    from lab.runner import run_lab, save_run

    run_dir = args.run_dir or Path("runs") / (
        f"lab-{scenario.name}-{scenario.controller.kind.value}-{scenario.sim.seed}")
    from rich.progress import Progress

    with Progress(transient=True) as bar:
        task = bar.add_task(f"{scenario.name} ({scenario.controller.kind.value})",
                            total=scenario.sim.duration)
        result = run_lab(scenario, ideal_nav=args.ideal_nav,
                         progress=lambda t, _total: bar.update(task, completed=t))
    save_run(result, run_dir)
    if not args.no_plots:
        write_figures(run_dir, scenario, result.engine.obstacles, result.engine.params.hull_radius,
                      result.record.t, result.record.eta, result.record.nu,
                      result.record.obstacle_in_view)
    _print_table(result.summary, run_dir)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "run":
        return cmd_run(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
