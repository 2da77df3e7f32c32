"""``shoal-lab``: run scenarios in one process (no Zenoh, no MAVLink) for research.

    shoal-lab run --scenario paper [--controller apf|iapf] [--seed N] [--vehicles N] [--run-dir DIR]
                  [--ideal-nav] [--set KEY=VALUE ...]

writes ``DIR/summary.json``, ``DIR/record.npz``, ``DIR/world.json`` and the figures, and prints a table.

    shoal-lab sweep --scenario paper --seeds 0..99 [--controller apf,iapf] [--jobs N] [--run-dir DIR]
                    [--ideal-nav] [--set KEY=VALUE ...] [--cluster tcp://HOST:PORT]

runs every controller for every seed in parallel, appending to ``DIR/runs.csv`` (rerun the same
command to resume an interrupted sweep), and writes ``DIR/sweep.json`` and ``DIR/sweep_*.png``.
With ``--cluster`` the runs go to the workers of a running Dask scheduler instead of local processes.

    shoal-lab study [--scenario paper] [--seeds 0..499] [--sensitivity-seeds 0..19] [--jobs N]
                    [--run-dir DIR] [--ideal-nav] [--set KEY=VALUE ...] [--cluster tcp://HOST:PORT]

runs the evaluation study -- the apf/iapf sweep, the designed traps, the energy check of section 4,
the sensitivity to sonar range, cross current and comms loss -- into ``DIR`` (default ``runs/study``;
finished runs there are not redone) and writes ``DIR/report.md`` with its plots; ``--acoustic`` adds
the acoustic-link grid below, with the sensitivity seeds.

    shoal-lab acoustic [--scenario paper] [--periods 0,2,4,8,16] [--ranges inf,750,100,25]
                       [--seeds 0..9] [--jobs N] [--run-dir DIR] [--set KEY=VALUE ...]

flies the scenario over acoustic links for every TDMA period (s) and 50 %-loss range (m) and writes
``DIR/acoustic.md`` (success rate with Wilson intervals and final formation error, period against
range loss), ``DIR/acoustic.json`` and ``DIR/acoustic.png`` (default ``runs/acoustic``; resumable).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.progress import Progress
from rich.table import Table

from common.cli_args import directory, seed
from common.scenario import ControllerKind, Scenario, ScenarioError
from lab.acoustic_study import AcousticStudyConfig, parse_values, run_acoustic_study
from lab.cluster import Cluster, ClusterError
from lab.overrides import load_with_overrides
from lab.report import write_figures
from lab.runner import run_lab, save_run
from lab.study import StudyConfig, run_study
from lab.sweep import (
    aggregate,
    make_tasks,
    normalise_overrides,
    parse_controllers,
    parse_seeds,
    plot_sweep,
    run_sweep,
    write_json,
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="shoal-lab", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one scenario in-process and write its report")
    run.add_argument("--scenario", required=True, metavar="NAME|PATH",
                     help="shipped scenario name (e.g. paper, traps/line) or path to a TOML file")
    run.add_argument("--controller", choices=[k.value for k in ControllerKind], default=None,
                     help="override the scenario's [controller] kind (default: the scenario's)")
    run.add_argument("--seed", type=seed, default=None,
                     help="re-seed obstacles, sensors and controller (default: the scenario's seeds)")
    run.add_argument("--vehicles", type=int, default=None, metavar="N",
                     help="fly N vehicles (1..64): the scenario's own starts if it has N, else starts "
                          "generated in its [fleet] start region (default: the scenario's fleet)")
    run.add_argument("--run-dir", type=directory, default=None,
                     help="output directory (default: runs/lab-<scenario>-<controller>-<seed>[-<N>v])")
    _add_ideal_nav(run)
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override a scenario field, repeatable (e.g. controller.stall_escape_time=10)")
    run.add_argument("--no-plots", action="store_true", help="skip the PNG figures")

    kinds = ",".join(k.value for k in ControllerKind)
    cpus = os.cpu_count() or 1
    sw = sub.add_parser("sweep", help="run a scenario over many seeds and controllers in parallel")
    sw.add_argument("--scenario", required=True, metavar="NAME|PATH",
                    help="shipped scenario name (e.g. paper, traps/line) or path to a TOML file")
    sw.add_argument("--seeds", required=True, metavar="A..B[,C,...]",
                    help="seeds: inclusive ranges and single seeds, comma separated (e.g. 0..99, 1,5,7)")
    sw.add_argument("--controller", default=kinds, metavar="KIND[,KIND]",
                    help=f"comma-separated controller kinds (default: {kinds})")
    sw.add_argument("--jobs", type=int, default=cpus, metavar="N",
                    help=f"worker processes; 1 runs in this process (default: {cpus}, the CPU count)")
    sw.add_argument("--run-dir", type=directory, default=None, metavar="DIR",
                    help="output directory; an existing runs.csv there is resumed "
                         "(default: runs/sweep-<scenario name>)")
    _add_ideal_nav(sw)
    sw.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario field, VALUE in TOML syntax, repeatable "
                         "(e.g. sensors.sonar.max_range=40, world.current=[0.3,0,0])")
    sw.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    _add_cluster(sw)

    st = sub.add_parser("study", help="the evaluation study: sweep, traps, energy check, sensitivity, report")
    st.add_argument("--scenario", default="paper", metavar="NAME|PATH",
                    help="scenario to sweep (default: %(default)s)")
    st.add_argument("--seeds", default="0..499", metavar="A..B[,C,...]",
                    help="seeds of the planned/iapf/apf sweep (default: %(default)s)")
    st.add_argument("--sensitivity-seeds", default="0..19", metavar="A..B[,C,...]",
                    help="seeds per sensitivity point (default: %(default)s)")
    _add_jobs(st, cpus)
    st.add_argument("--run-dir", type=directory, default=Path("runs/study"), metavar="DIR",
                    help="output directory; finished runs there are not redone (default: %(default)s)")
    _add_ideal_nav(st)
    st.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario field for every run, repeatable (e.g. sim.physics_rate=10)")
    st.add_argument("--acoustic", action="store_true",
                    help="also the acoustic-link grid of `shoal-lab acoustic`, with the sensitivity seeds")
    _add_cluster(st)

    ac = sub.add_parser("acoustic", help="success and formation error over acoustic links: TDMA period "
                                         "against range loss")
    ac.add_argument("--scenario", default="paper", metavar="NAME|PATH",
                    help="scenario to fly (default: %(default)s)")
    ac.add_argument("--periods", default="0,2,4,8,16", metavar="S[,S...]",
                    help="TDMA periods, s; 0 transmits every tick (default: %(default)s)")
    ac.add_argument("--ranges", default="inf,750,100,25", metavar="M[,M...]",
                    help="ranges of 50 %% loss, m; inf for none (default: %(default)s)")
    ac.add_argument("--seeds", default="0..9", metavar="A..B[,C,...]",
                    help="seeds of every cell (default: %(default)s)")
    _add_jobs(ac, cpus)
    ac.add_argument("--run-dir", type=directory, default=Path("runs/acoustic"), metavar="DIR",
                    help="output directory; finished runs there are not redone (default: %(default)s)")
    _add_ideal_nav(ac)
    ac.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario field for every run, repeatable")
    _add_cluster(ac)
    return p


def _add_ideal_nav(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ideal-nav", action="store_true",
                        help="feed the autopilot the true state instead of the estimator's")


def _add_jobs(parser: argparse.ArgumentParser, cpus: int) -> None:
    parser.add_argument("--jobs", type=int, default=cpus, metavar="N",
                        help=f"worker processes (default: {cpus}, the CPU count)")


def _add_cluster(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cluster", default=None, metavar="tcp://HOST:PORT",
                        help="run the sweep's tasks on the workers of this Dask scheduler (started with "
                             "`dask scheduler`, workers with `dask worker tcp://HOST:PORT --nthreads 1`, "
                             "each with this Shoal installed) instead of --jobs local processes")


def _connect(stack: contextlib.ExitStack, address: str | None) -> Cluster | None:
    """The cluster of ``--cluster`` (closed with ``stack``), its notes said on stderr; ``None`` without.

    Raises ``ValueError`` (a malformed address) or ``ClusterError`` (unreachable, no worker, a worker
    without this Shoal), each a message for the user."""
    if address is None:
        return None
    cluster = stack.enter_context(Cluster(address))
    for line in cluster.notes():
        print(f"shoal-lab: {line}", file=sys.stderr)
    return cluster


def _cluster_failed(exc: ClusterError, resume: str) -> int:
    for line in str(exc).splitlines():
        print(f"shoal-lab: error: {line}", file=sys.stderr)
    print(f"shoal-lab: {resume}", file=sys.stderr)
    return 1


def configure(scenario: Scenario, controller: str | None, seed: int | None) -> Scenario:
    return scenario.with_overrides(seed=seed, controller=ControllerKind(controller) if controller else None)


def _prepare_kernels(scenario: Scenario, ideal_nav: bool) -> None:
    """Compile (first run after an install) or load the numba kernels before the runs, saying so on
    stderr as ``shoal-fleet`` does: a silent first compile looks like a hang, and a sweep's workers
    then load the kernels from the cache instead of all compiling them at once."""
    print("shoal-lab: preparing the compiled kernels (the first run after an install compiles them, ~15 s)",
          file=sys.stderr)
    # numba compiles a kernel at its first call: a second of a throwaway run makes the calls a whole run
    # makes (all of them on the paper scenario) and leaves no state behind for the real runs.
    run_lab(replace(scenario, sim=replace(scenario.sim, duration=1.0)), ideal_nav=ideal_nav)


def _print_table(summary: dict[str, object], run_dir: Path) -> None:
    table = Table(title=f"shoal-lab: {run_dir}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for k, v in summary.items():
        table.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    Console().print(table)


def cmd_run(args: argparse.Namespace) -> int:
    try:
        scenario = configure(load_with_overrides(args.scenario, args.overrides), args.controller, args.seed)
        if args.vehicles is not None:
            scenario = scenario.with_fleet_size(args.vehicles)
    except (ScenarioError, ValueError) as exc:
        print(f"shoal-lab: error: {exc}", file=sys.stderr)
        return 2
    fleet = "" if args.vehicles is None else f"-{scenario.n_vehicles}v"
    run_dir = args.run_dir or Path("runs") / (
        f"lab-{scenario.name}-{scenario.controller.kind.value}-{scenario.sim.seed}{fleet}")
    try:  # before the run, not after it
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"shoal-lab: error: --run-dir: {exc}", file=sys.stderr)
        return 2
    _prepare_kernels(scenario, args.ideal_nav)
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


def _fmt_rate(stats: dict[str, object], name: str) -> str:
    rate, ci = stats[name], stats[f"{name}_ci95"]
    if not isinstance(rate, float) or not isinstance(ci, list):
        return "-"
    return f"{rate:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"


def _fmt_q(stats: dict[str, object], name: str) -> str:
    q = stats[name]
    if not isinstance(q, dict):
        return "-"
    return f"{q['p50']:.1f} [{q['p5']:.1f}, {q['p95']:.1f}]"


def _print_sweep_table(agg: dict[str, dict[str, object]], title: str) -> None:
    """One column per controller: rates with 95 % Wilson intervals, medians with [p5, p95]."""
    table = Table(title=title, caption=escape("rates: value [95 % Wilson CI]; metres and seconds: "
                                              "median [p5, p95]; time: successful runs only"))
    table.add_column("metric", no_wrap=True)
    for ctrl in agg:
        table.add_column(ctrl, justify="right")
    lines: list[tuple[str, Callable[[dict[str, object]], str]]] = [
        ("runs (errors)", lambda st: f"{st['runs']} ({st['errors']})"),
        ("success rate", lambda st: _fmt_rate(st, "success_rate")),
        ("stuck rate", lambda st: _fmt_rate(st, "stuck_rate")),
        ("collision rate", lambda st: _fmt_rate(st, "collision_rate")),
        ("min separation (m)", lambda st: _fmt_q(st, "min_separation_m")),
        ("min clearance (m)", lambda st: _fmt_q(st, "min_obstacle_clearance_m")),
        ("time to target (s)", lambda st: _fmt_q(st, "time_to_target_s")),
    ]
    for label, cell in lines:
        table.add_row(label, *(cell(st) for st in agg.values()))
    Console().print(table)


def cmd_sweep(args: argparse.Namespace) -> int:
    def fail(msg: str) -> int:
        print(f"shoal-lab: error: {msg}", file=sys.stderr)
        return 2

    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        return fail(f"--seeds: {exc}")
    try:
        controllers = parse_controllers(args.controller)
    except ValueError as exc:
        return fail(f"--controller: {exc}")
    if args.jobs < 1:
        return fail(f"--jobs: must be >= 1, got {args.jobs}")
    try:
        # Validate the file and the overrides here, once, rather than in every worker.
        scenario = load_with_overrides(args.scenario, args.overrides)
        tasks = make_tasks(args.scenario, controllers, seeds, args.overrides, args.ideal_nav)
    except ValueError as exc:  # ScenarioError and OverrideError are ValueErrors
        return fail(str(exc))
    run_dir = args.run_dir or Path("runs") / f"sweep-{scenario.name}"
    table = run_dir / "runs.csv"
    with contextlib.ExitStack() as stack:
        try:
            cluster = _connect(stack, args.cluster)
        except (ValueError, ClusterError) as exc:
            return fail(f"--cluster: {exc}".replace("\n", "\nshoal-lab: error: --cluster: "))
        if cluster is None:  # a cluster's workers compile their own kernels at their first run
            _prepare_kernels(scenario, args.ideal_nav)
        try:
            rows = run_sweep(tasks, args.jobs, table, progress=True, cluster=cluster)
        except KeyboardInterrupt:
            print(f"shoal-lab: interrupted; finished runs are in {table}, rerun the same command to resume",
                  file=sys.stderr)
            return 130
        except ClusterError as exc:
            return _cluster_failed(exc, f"finished runs are in {table}; rerun the same command against a "
                                        "running cluster (or without --cluster) to complete it")
        except (ValueError, OSError) as exc:
            return fail(str(exc))
    agg = aggregate(rows)
    write_json(run_dir / "sweep.json", {
        "scenario": args.scenario, "scenario_name": scenario.name, "seeds": seeds,
        "controllers_run": controllers, "overrides": list(tasks[0].overrides) if tasks else [],
        "ideal_nav": args.ideal_nav, "tasks": len(tasks), "table": str(table), "controllers": agg,
    })
    if not args.no_plots:
        plot_sweep(rows, run_dir)
    _print_sweep_table(agg, f"shoal-lab sweep: {run_dir} ({len(rows)} runs)")
    return 0


def cmd_study(args: argparse.Namespace) -> int:
    try:
        seeds = parse_seeds(args.seeds)
        sens_seeds = parse_seeds(args.sensitivity_seeds)
        scenario = load_with_overrides(args.scenario, args.overrides)
        overrides = normalise_overrides(args.overrides)
    except ValueError as exc:
        print(f"shoal-lab: error: {exc}", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print(f"shoal-lab: error: --jobs: must be >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        try:
            cluster = _connect(stack, args.cluster)
        except (ValueError, ClusterError) as exc:
            msg = f"--cluster: {exc}".replace("\n", "\nshoal-lab: error: --cluster: ")
            print(f"shoal-lab: error: {msg}", file=sys.stderr)
            return 2
        cfg = StudyConfig(args.scenario, seeds, sens_seeds, args.jobs, args.run_dir, args.ideal_nav,
                          overrides, cluster=cluster, acoustic=args.acoustic)
        _prepare_kernels(scenario, args.ideal_nav)  # the traps and the energy check run here
        try:
            report = run_study(cfg)
        except KeyboardInterrupt:
            print(f"shoal-lab: interrupted; rerun the same command to resume in {args.run_dir}",
                  file=sys.stderr)
            return 130
        except ClusterError as exc:
            return _cluster_failed(exc, f"finished runs are in {args.run_dir}; rerun the same command "
                                        "against a running cluster (or without --cluster) to complete it")
    Console().print(f"report: {report}")
    return 0


def cmd_acoustic(args: argparse.Namespace) -> int:
    try:
        cfg = AcousticStudyConfig(args.scenario, parse_values(args.periods, "--periods"),
                                  parse_values(args.ranges, "--ranges"), parse_seeds(args.seeds), args.jobs,
                                  args.run_dir, normalise_overrides(args.overrides), args.ideal_nav)
        if args.jobs < 1:
            raise ValueError(f"--jobs: must be >= 1, got {args.jobs}")
        scenario = load_with_overrides(args.scenario, args.overrides)
    except ValueError as exc:
        print(f"shoal-lab: error: {exc}", file=sys.stderr)
        return 2
    with contextlib.ExitStack() as stack:
        try:
            cluster = _connect(stack, args.cluster)
        except (ValueError, ClusterError) as exc:
            msg = f"--cluster: {exc}".replace("\n", "\nshoal-lab: error: --cluster: ")
            print(f"shoal-lab: error: {msg}", file=sys.stderr)
            return 2
        if cluster is None:  # a cluster's workers compile their own kernels at their first run
            _prepare_kernels(scenario, args.ideal_nav)
        try:
            run_acoustic_study(replace(cfg, cluster=cluster))
        except KeyboardInterrupt:
            print(f"shoal-lab: interrupted; rerun the same command to resume in {args.run_dir}",
                  file=sys.stderr)
            return 130
        except ClusterError as exc:
            return _cluster_failed(exc, f"finished runs are in {args.run_dir}; rerun the same command "
                                        "against a running cluster (or without --cluster) to complete it")
        except ValueError as exc:  # a cell the scenario cannot fly (e.g. a slot its fleet does not fit)
            print(f"shoal-lab: error: {exc}", file=sys.stderr)
            return 2
    print((args.run_dir / "acoustic.md").read_text())
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "run":
        return cmd_run(args)
    if args.command == "sweep":
        return cmd_sweep(args)
    if args.command == "study":
        return cmd_study(args)
    if args.command == "acoustic":
        return cmd_acoustic(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
