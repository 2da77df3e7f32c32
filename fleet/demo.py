"""``make demo``: the paper scenario through the full process stack in lockstep, plus a Markdown report.

Usage::

    python -m fleet.demo --run-dir runs/demo [--scenario paper] [--duration S]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rich.console import Console

from common.scenario import ClockMode, ScenarioError
from common.shutdown import stop_on_signals
from fleet.launcher import FleetOptions, FleetResult, run_fleet, summary_table
from fleet.operator import PreparationError

_FIGURES = [
    ("paths.png", "Formation paths over the threat map (Fig. 5)"),
    ("positions.png", "Position states (Fig. 6)"),
    ("velocities.png", "Linear velocities (Fig. 7)"),
    ("attitude.png", "Attitude and angular rates (Fig. 8)"),
    ("formation.png", "Formation error, separations and clearance"),
]


def write_report(result: FleetResult, scenario: str) -> Path:
    """``RUN/report.md``: the summary as a table and every figure written by the run."""
    s = result.summary
    lines = [f"# Shoal demo: `{scenario}` through the process stack (lockstep)", "",
             "| metric | value |", "|---|---|"]
    for key, value in s.items():
        if isinstance(value, dict):
            lines += [f"| {key}.{k} | {_md(v)} |" for k, v in value.items()]
        else:
            lines.append(f"| {key} | {_md(value)} |")
    lines.append("")
    for name, caption in _FIGURES:
        if (result.run_dir / name).exists():
            lines += [f"## {caption}", "", f"![{caption}]({name})", ""]
    lines += ["Logs of every process are in `logs/`; ground truth in `truth/` "
              "(read with `sim.truthlog.read_truth`).", ""]
    path = result.run_dir / "report.md"
    path.write_text("\n".join(lines))
    return path


def _md(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.3f}"
    return "-" if value is None else str(value).replace("|", "\\|")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m fleet.demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run-dir", type=Path, default=Path("runs/demo"))
    p.add_argument("--scenario", default="paper")
    p.add_argument("--duration", type=float, default=None, help="sim-time limit, s (default: the scenario's)")
    args = p.parse_args(argv)
    console = Console()
    stop = stop_on_signals()
    opts = FleetOptions(scenario=args.scenario, run_dir=args.run_dir, clock=ClockMode.LOCKSTEP,
                        duration=args.duration)
    console.print(f"running {args.scenario} (lockstep) into {args.run_dir} ...")
    try:
        result = run_fleet(opts, stop=stop, progress=(lambda t, d: console.print(
            f"\rsim t = {t:7.1f} / {d:.0f} s", end="", highlight=False)) if console.is_terminal else None,
            status=console.print)
    except ScenarioError as exc:
        print(f"fleet.demo: error: {exc}", file=sys.stderr)
        return 2
    except PreparationError as exc:
        print(f"fleet.demo: error: the fleet could not be readied through MAVLink: {exc}", file=sys.stderr)
        return 1
    console.print()
    console.print(summary_table(result.summary, args.scenario))
    report = write_report(result, args.scenario)
    console.print(f"report: {report}")
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
