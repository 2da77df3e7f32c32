"""``cluster_sweep_speedup_2_workers``: a paper-scenario sweep on a Dask cluster of two single-threaded
workers over the same sweep on one, both on this machine in the same run (``python -m bench.run
--only cluster``).

Each measurement gets a fresh ``dask scheduler`` and fresh ``dask worker --nthreads 1`` processes on
loopback, started as a user starts them; the clock runs from the sweep's start (workers connected and
checked) to its last row, so it holds what a worker pays for its first run (loading the compiled
kernels from numba's cache, which a short run here fills first) as a user's sweep does. The load
average beside the figure says how much of the machine the workers had.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from common.scenario import ControllerKind, load_scenario
from fleet.launcher import free_port
from lab.cluster import Cluster
from lab.runner import run_lab
from lab.sweep import make_tasks, run_sweep

DASK = str(Path(sys.executable).with_name("dask"))
START_S = 120.0


def _spawn(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    with open(log, "wb") as out:
        return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)


def _end(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in procs:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def runs_per_minute(workers: int, runs: int, first_seed: int, tmp: Path) -> float:
    """Throughput of one sweep of ``runs`` paper runs (improved field, ideal navigation, as the local
    ``sweep_runs_per_minute``) on a new cluster of ``workers`` single-threaded workers."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [_spawn([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                    tmp / f"scheduler-{workers}.log")]
    try:
        procs += [_spawn([DASK, "worker", address, "--nthreads", "1", "--no-dashboard", "--name", f"w{i}"],
                         tmp / f"worker-{workers}-{i}.log") for i in range(workers)]
        with Cluster(address, connect_timeout=START_S, worker_wait=START_S, min_workers=workers) as cluster:
            tasks = make_tasks("paper", [ControllerKind.IAPF.value],
                               list(range(first_seed, first_seed + runs)), [], True)
            t0 = time.perf_counter()
            run_sweep(tasks, 1, tmp / f"runs-{workers}.csv", progress=False, cluster=cluster)
            return runs / (time.perf_counter() - t0) * 60.0
    finally:
        _end(procs)


def bench_cluster_speedup(runs: int = 10) -> dict[str, float | list[float]]:
    """Runs per minute on one and on two workers (the same seeds), their ratio, and the load average
    over the measurement."""
    paper = load_scenario("paper")
    # Compiles the kernels into numba's cache (after an install), so that no worker compiles them.
    run_lab(replace(paper, sim=replace(paper.sim, duration=1.0)), ideal_nav=True)
    with tempfile.TemporaryDirectory() as tmp:
        one = runs_per_minute(1, runs, 2000, Path(tmp))
        two = runs_per_minute(2, runs, 2000, Path(tmp))
    return {"cluster_sweep_speedup_2_workers": round(two / one, 2),
            "cluster_sweep_runs_per_minute_1_worker": round(one, 1),
            "cluster_sweep_runs_per_minute_2_workers": round(two, 1),
            "cluster_sweep_load_average": [round(x, 2) for x in os.getloadavg()]}
