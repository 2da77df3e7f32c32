"""``make bench``: the speed figures of the issues, written to ``bench/results.json``.

* ``plant_us_per_vehicle_step_nN``: one RK4 physics step of N vehicles, divided by N (goal <= 5 us at 64)
* ``sonar_ms_per_scan_200_obstacles``: one vehicle's fan against 200 obstacles (goal <= 0.5 ms)
* ``lab_paper_rtf`` / ``lab_paper_rtf_ideal_nav``: real-time factor of the paper scenario in the lab
  runner with the estimators on / with perfect navigation (goals >= 200 / >= 1000)
* ``sweep_runs_per_minute``: paper-scenario sweep throughput with ``os.cpu_count()`` worker processes
  (goal: 500 runs < 10 min)
* ``sonar_ms_per_scan_paper_4_vehicles``: the sonar of the paper scenario's four vehicles, one scan each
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


def bench_lab(ideal_nav: bool, repeats: int = 3) -> float:
    """Real-time factor of the paper scenario in the lab runner: median of ``repeats`` runs after one
    warm-up run (which loads, or on a fresh checkout compiles, the kernels)."""
    scenario = load_scenario("paper")
    rtf = [float(run_lab(scenario, ideal_nav=ideal_nav).summary["real_time_factor"])  # type: ignore[arg-type]
           for _ in range(repeats + 1)]
    return float(np.median(rtf[1:]))


def bench_sweep(runs: int = 60, jobs: int | None = None) -> float:
    """Paper-scenario sweep throughput, runs per minute, in the study's configuration (improved field,
    ideal navigation, the scenario's 50 Hz physics), ``jobs`` worker processes (default:
    ``os.cpu_count()``), worker start-up included."""
    jobs = jobs or os.cpu_count() or 1
    tasks = make_tasks("paper", [ControllerKind.IAPF.value], list(range(1000, 1000 + runs)), [], True)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_sweep(tasks, jobs, Path(tmp) / "runs.csv", progress=False)
        return runs / (time.perf_counter() - t0) * 60.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("bench/results.json"),
                    help="where to write the figures (default: %(default)s)")
    args = ap.parse_args(argv)
    results: dict[str, object] = {}
    for n in (1, 4, 16, 64):
        results[f"plant_us_per_vehicle_step_n{n}"] = round(bench_plant(n), 2)
        print(f"plant n={n}: {results[f'plant_us_per_vehicle_step_n{n}']} us/vehicle-step", flush=True)
    for k, v in bench_sonar().items():
        results[k] = round(v, 4)
        print(f"{k}: {results[k]} ms", flush=True)
    results["lab_paper_rtf"] = round(bench_lab(ideal_nav=False), 1)
    print(f"lab_paper_rtf: {results['lab_paper_rtf']}", flush=True)
    results["lab_paper_rtf_ideal_nav"] = round(bench_lab(ideal_nav=True), 1)
    print(f"lab_paper_rtf_ideal_nav: {results['lab_paper_rtf_ideal_nav']}", flush=True)
    results["sweep_runs_per_minute"] = round(bench_sweep(), 1)
    results["sweep_500_runs_minutes"] = round(500 / float(results["sweep_runs_per_minute"]), 1)  # type: ignore[arg-type]
    print(f"sweep_runs_per_minute: {results['sweep_runs_per_minute']} "
          f"(500 runs in {results['sweep_500_runs_minutes']} min)", flush=True)
    results["machine"] = {"cpu_count": os.cpu_count(),
                          "processor": platform.processor() or platform.machine(),
                          "python": platform.python_version(), "numpy": np.__version__,
                          "date": time.strftime("%Y-%m-%d")}
    args.out.write_text(json.dumps(results, indent=2))
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":  # the sweep's worker processes import this module: keep main() guarded
    raise SystemExit(main())
