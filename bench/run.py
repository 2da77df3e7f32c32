"""``make bench``: the speed figures of the issues, written to ``bench/results.json``.

* ``plant_us_per_vehicle_step_nN``: one RK4 physics step of N vehicles, divided by N (goal <= 5 us at 64)
* ``sonar_ms_per_scan_200_obstacles``: one vehicle's fan against 200 obstacles (goal <= 0.5 ms)
* ``lab_paper_rtf`` / ``lab_paper_rtf_ideal_nav``: real-time factor of the paper scenario in the lab
  runner with the estimators on / with perfect navigation (goals >= 200 / >= 1000)
* ``lab_paper_rtf_planned`` / ``sweep_runs_per_minute_planned``: the same flown by the planned
  controller, in the same run (goal: within 10 % of iapf's).
* ``sweep_runs_per_minute``: paper-scenario sweep throughput with ``os.cpu_count()`` worker processes
  (goal: 500 runs < 10 min)
* ``sonar_ms_per_scan_paper_4_vehicles``: the sonar of the paper scenario's four vehicles, one scan each

Fleet benchmarks (:mod:`bench.bench_fleet`, real processes, about 10 of the 15 minutes):

* ``stack_paper_rtf``: ``shoal-fleet run --scenario paper`` in lockstep, sim time over the simulator's
  wall time (goal >= 100), with what a tick costs in wall and CPU time; beside it
  ``lockstep_floor_rtf``: the same exchange of one simulator and four vehicle processes over Zenoh
  with no work in them (and ``lockstep_floor_raw_rtf`` with zenoh-python's default settings), the
  ceiling of this design on this machine
* ``fleet_realtime_max_vehicles``: the largest realtime fleet (open water, flying) that holds real time
  with a p99 tick lateness under 20 ms over 60 s (goal >= 32), with lateness, answer latency and CPU
  per vehicle of every fleet flown
* ``vehicle_pss_mib``: proportional set size of a vehicle process in the running 32-vehicle fleet
  (goal <= 100 MiB)
* ``fleet_up_ready_s_n4`` / ``_n32``: ``shoal-fleet up`` until ``fleet.json`` lists every vehicle up
  (goals < 5 s / < 30 s)
* ``zenoh_neighbour_latency_ms_p50`` / ``_p99``: a NavState from one vehicle process to another's loop,
  beside the plain zenoh-python round trip ``zenoh_raw_rtt_ms_*`` of the same run

Planner (:mod:`bench.bench_planner`): ``planner_replan_ms_max``, the worst CPU time of one re-plan
of the planned controller on maps built to be its worst case (goal < 20 ms, inside one 10 Hz tick),
and ``planner_call_ms_max``, of one planner call.

Dask (:mod:`bench.bench_cluster`): ``cluster_sweep_speedup_2_workers``, a paper sweep on a cluster of
two single-threaded ``dask worker`` processes over one, on this machine in the same run (goal >= 1.7
on a quiet machine), with both throughputs and the load average.

MAVLink (:mod:`bench.bench_mavlink`): ``mission_upload_100_s`` (goal < 0.25 s) and
``telemetry_cpu_ms_per_s`` (goal < 20 ms/s) of one vehicle endpoint on loopback.

``python -m bench.run --only stack`` (or ``up``, ``latency``, ``realtime``, ``fleet``, ``plant``,
``sonar``, ``lab``, ``sweep``, ``planner``, ``cluster``, comma-separated) runs a subset and updates
those figures in the file.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import bench_fleet, bench_mavlink
from bench.bench_cluster import bench_cluster_speedup
from bench.bench_planner import bench_planner
from bench.bench_sonar import bench_sonar
from common.auv_model import VehicleParams
from common.scenario import ControllerKind, load_scenario
from lab.runner import run_lab
from lab.sweep import make_tasks, run_sweep
from sim.dynamics import PlantState, rk4_step


def bench_plant(n: int, steps: int = 2000) -> float:
    """Microseconds per vehicle per RK4 step (median of 5 batches)."""
    p = VehicleParams.from_toml()
    rng = np.random.default_rng(0)
    state = PlantState.at_rest(rng.uniform(0, 100, (n, 3)), rng.uniform(-np.pi, np.pi, n))
    state.nu[:, 0] = 1.5
    tau = np.tile([6.0, 0.0, 7.0, 0.0, 0.5], (n, 1))
    cur = np.array([0.2, 0.0, 0.0])
    batches = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(steps):
            rk4_step(p, state, tau, cur, 0.02)
        batches.append((time.perf_counter() - t0) / steps / n * 1e6)
    return float(np.median(batches))


def bench_lab(ideal_nav: bool, repeats: int = 3, controller: ControllerKind = ControllerKind.IAPF) -> float:
    """Real-time factor of the paper scenario in the lab runner, flown by ``controller`` (the paper
    names iapf): median of ``repeats`` runs after one warm-up run (which loads, or on a fresh
    checkout compiles, the kernels)."""
    scenario = load_scenario("paper").with_overrides(controller=controller)
    rtf = [float(run_lab(scenario, ideal_nav=ideal_nav).summary["real_time_factor"])  # type: ignore[arg-type]
           for _ in range(repeats + 1)]
    return float(np.median(rtf[1:]))


def bench_sweep(runs: int = 60, jobs: int | None = None, controller: ControllerKind = ControllerKind.IAPF
                ) -> float:
    """Paper-scenario sweep throughput, runs per minute, in the study's configuration (``controller``,
    ideal navigation, the scenario's 50 Hz physics), ``jobs`` worker processes (default:
    ``os.cpu_count()``), worker start-up included."""
    jobs = jobs or os.cpu_count() or 1
    tasks = make_tasks("paper", [controller.value], list(range(1000, 1000 + runs)), [], True)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_sweep(tasks, jobs, Path(tmp) / "runs.csv", progress=False)
        return runs / (time.perf_counter() - t0) * 60.0


GROUPS = ("plant", "sonar", "lab", "sweep", "planner", "cluster", "mavlink", "stack", "up", "latency",
          "realtime")
#: ``--only fleet``: every fleet benchmark (bench/bench_fleet.py).
FLEET = ("stack", "up", "latency", "realtime")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("bench/results.json"),
                    help="where to write the figures (default: %(default)s); with --only, the figures "
                         "run are updated in it and the others kept")
    ap.add_argument("--only", default=None, metavar="GROUP[,GROUP...]",
                    help=f"run only these: {', '.join(GROUPS)}, or fleet (= {', '.join(FLEET)}) "
                         "(default: all)")
    ap.add_argument("--quick", action="store_true",
                    help="realtime: one fleet of 32 vehicles instead of the search for the largest (and "
                         "no router run)")
    args = ap.parse_args(argv)
    only = set(GROUPS)
    if args.only is not None:
        only = set()
        for name in args.only.split(","):
            g = name.strip()
            if g == "fleet":
                only |= set(FLEET)
            elif g in GROUPS:
                only.add(g)
            else:
                ap.error(f"--only: unknown group {g!r} (choose from {', '.join(GROUPS)}, fleet)")
    results: dict[str, object] = {}
    if args.only is not None and args.out.exists():
        results = json.loads(args.out.read_text())
    if "plant" in only:
        for n in (1, 4, 16, 64):
            results[f"plant_us_per_vehicle_step_n{n}"] = round(bench_plant(n), 2)
            print(f"plant n={n}: {results[f'plant_us_per_vehicle_step_n{n}']} us/vehicle-step", flush=True)
    if "sonar" in only:
        for k, v in bench_sonar().items():
            results[k] = round(v, 4)
            print(f"{k}: {results[k]} ms", flush=True)
    if "lab" in only:
        results["lab_paper_rtf"] = round(bench_lab(ideal_nav=False), 1)
        print(f"lab_paper_rtf: {results['lab_paper_rtf']}", flush=True)
        results["lab_paper_rtf_ideal_nav"] = round(bench_lab(ideal_nav=True), 1)
        print(f"lab_paper_rtf_ideal_nav: {results['lab_paper_rtf_ideal_nav']}", flush=True)
        # The planned controller on the same maps in the same run (goal: within 10 % of iapf's).
        planned = bench_lab(ideal_nav=False, controller=ControllerKind.PLANNED)
        results["lab_paper_rtf_planned"] = round(planned, 1)
        print(f"lab_paper_rtf_planned: {results['lab_paper_rtf_planned']}", flush=True)
    if "sweep" in only:
        results["sweep_runs_per_minute"] = round(bench_sweep(), 1)
        results["sweep_500_runs_minutes"] = round(500 / float(results["sweep_runs_per_minute"]), 1)  # type: ignore[arg-type]
        print(f"sweep_runs_per_minute: {results['sweep_runs_per_minute']} "
              f"(500 runs in {results['sweep_500_runs_minutes']} min)", flush=True)
        results["sweep_runs_per_minute_planned"] = round(bench_sweep(controller=ControllerKind.PLANNED), 1)
        print(f"sweep_runs_per_minute_planned: {results['sweep_runs_per_minute_planned']}", flush=True)
    if "planner" in only:
        results.update(bench_planner())
        print(f"planner_replan_ms_max: {results['planner_replan_ms_max']} ms (one planner call at most "
              f"{results['planner_call_ms_max']} ms)", flush=True)
    if "cluster" in only:
        results.update(bench_cluster_speedup())
        print(f"cluster_sweep_speedup_2_workers: {results['cluster_sweep_speedup_2_workers']} "
              f"({results['cluster_sweep_runs_per_minute_1_worker']} -> "
              f"{results['cluster_sweep_runs_per_minute_2_workers']} runs/min; load average "
              f"{results['cluster_sweep_load_average']})", flush=True)
    if "mavlink" in only:
        results["mission_upload_100_s"] = round(bench_mavlink.bench_mission_upload(), 3)
        results["telemetry_cpu_ms_per_s"] = round(bench_mavlink.bench_telemetry_cpu(), 2)
        print(f"mission_upload_100_s: {results['mission_upload_100_s']}; telemetry_cpu_ms_per_s: "
              f"{results['telemetry_cpu_ms_per_s']}", flush=True)
    if "stack" in only:
        results.update(bench_fleet.bench_stack_paper())
        results.update(bench_fleet.bench_lockstep_floor())
        print(f"stack_paper_rtf: {results['stack_paper_rtf']} (ticking "
              f"{results.get('stack_paper_rtf_ticking')}); the lockstep exchange alone: "
              f"{results.get('lockstep_floor_rtf')} (raw zenoh-python "
              f"{results.get('lockstep_floor_raw_rtf')})", flush=True)
    if "up" in only:
        results["fleet_up_ready_s_n4"] = bench_fleet.bench_up_ready(4)
        print(f"fleet_up_ready_s_n4: {results['fleet_up_ready_s_n4']}", flush=True)
    if "latency" in only:
        results.update(bench_fleet.bench_neighbour_latency())
        print(f"zenoh_neighbour_latency_ms_p50/p99: {results['zenoh_neighbour_latency_ms_p50']} / "
              f"{results['zenoh_neighbour_latency_ms_p99']} (raw round trip p50 "
              f"{results['zenoh_raw_rtt_ms_p50']})", flush=True)
    if "realtime" in only:
        results.update(bench_fleet.bench_realtime_max_vehicles((32,) if args.quick else (32, 48, 64, 24, 16),
                                                               router_at=None if args.quick else 32))
        print(f"fleet_realtime_max_vehicles: {results['fleet_realtime_max_vehicles']}; vehicle_pss_mib: "
              f"{results.get('vehicle_pss_mib')}; fleet_up_ready_s_n32: "
              f"{results.get('fleet_up_ready_s_n32')}", flush=True)
    results["machine"] = {"cpu_count": os.cpu_count(),
                          "processor": platform.processor() or platform.machine(),
                          "model": _cpu_model(),
                          "python": platform.python_version(), "numpy": np.__version__,
                          "load_average_at_end": [round(x, 2) for x in os.getloadavg()],
                          "date": time.strftime("%Y-%m-%d")}
    args.out.write_text(json.dumps(results, indent=2))
    print(f"written {args.out}")
    return 0


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


if __name__ == "__main__":  # the sweep's worker processes import this module: keep main() guarded
    raise SystemExit(main())
