"""Sweeps on a Dask cluster: a real ``dask scheduler`` and ``dask worker`` processes on loopback, started
as Dask documents it, with ``shoal-lab sweep --cluster`` run as the user runs it.

The runs are :data:`tests.test_sweep.TINY` cut to 40 s of sim time: about a second each here. The
assertions are on rows and keys (the same rows as the local pool, every task once), never on which
runs succeed.
"""

from __future__ import annotations

import contextlib
import csv
import os
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from fleet.launcher import free_port
from lab import study
from lab.cluster import Cluster, ClusterError, check_workers, parse_address, shoal_identity
from lab.study import StudyConfig, run_study
from lab.sweep import SweepTask, make_tasks, read_table, run_sweep
from tests.test_sweep import TINY
from tests.waiting import wait_for

DASK = str(Path(sys.executable).with_name("dask"))
#: Columns that measure this machine's speed, not the run: they differ between any two runs.
TIMING = {"wall_time_s", "real_time_factor"}
#: Starting processes and importing the stack on a loaded two-core machine (s).
START_S = 120.0
SWEEP_S = 240.0
REGISTER = re.compile(r"Register worker addr: (\S+) name: (\S+)")


class DaskCluster:
    """A scheduler and its workers, each in its own process group, logging into ``logs``."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._start("scheduler", [DASK, "scheduler", "--host", "127.0.0.1", "--port", str(self.port),
                                  "--no-dashboard"])
        wait_for("the scheduler to listen",
                 lambda: f"Scheduler at:     {self.address}" in self.log("scheduler"), START_S)

    def _start(self, name: str, argv: list[str], env: dict[str, str] | None = None,
               cwd: Path | None = None) -> None:
        with open(self.logs / f"{name}.log", "wb") as log:
            self.procs[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL, start_new_session=True,
                                                env=env, cwd=cwd)

    def log(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text(errors="replace")

    def add_worker(self, name: str, python: list[str] | None = None, env: dict[str, str] | None = None,
                   cwd: Path | None = None) -> None:
        """Start ``dask worker ADDRESS --nthreads 1 --name NAME`` (or the same with another interpreter)."""
        cmd = [*python, "-m", "distributed.cli.dask_worker"] if python else [DASK, "worker"]
        self._start(name, [*cmd, self.address, "--nthreads", "1", "--name", name, "--no-dashboard"],
                    env=env, cwd=cwd)

    def workers(self) -> dict[str, str]:
        """``{name: address}`` of the workers the scheduler has registered."""
        return {name: addr for addr, name in REGISTER.findall(self.log("scheduler"))}

    def wait_workers(self, *names: str) -> dict[str, str]:
        wait_for(f"workers {', '.join(names)}", lambda: set(names) <= set(self.workers()), START_S)
        return self.workers()

    def kill(self, name: str) -> None:
        """``kill -9`` a process and its children (a worker's nanny and the worker itself)."""
        proc = self.procs[name]
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)

    def stop(self) -> None:
        for proc in self.procs.values():
            with contextlib.suppress(ProcessLookupError):  # the group may outlive its leader
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)


@pytest.fixture
def clusters(tmp_path: Path) -> Iterator[list[DaskCluster]]:
    """Factory list: append ``DaskCluster(...)`` instances; all are ended at teardown."""
    made: list[DaskCluster] = []
    yield made
    for cluster in made:
        cluster.stop()


def _cluster(clusters: list[DaskCluster], logs: Path, workers: int = 2) -> DaskCluster:
    logs.mkdir(parents=True, exist_ok=True)
    cluster = DaskCluster(logs)
    clusters.append(cluster)
    for i in range(workers):
        cluster.add_worker(f"w{i + 1}")
    cluster.wait_workers(*(f"w{i + 1}" for i in range(workers)))
    return cluster


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY.replace("duration = 80.0", "duration = 40.0"))
    return path


def _sweep_cmd(tiny: Path, seeds: str, run_dir: Path, address: str) -> list[str]:
    return [sys.executable, "-m", "lab.cli", "sweep", "--scenario", str(tiny), "--seeds", seeds,
            "--controller", "iapf,apf", "--run-dir", str(run_dir), "--no-plots", "--cluster", address]


def _start_sweep(cmd: list[str], out: Path) -> subprocess.Popen[str]:
    with open(out / "stdout.txt", "w") as stdout, open(out / "stderr.txt", "w") as stderr:
        return subprocess.Popen(cmd, stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL, text=True)


def _edited_copy(tmp_path: Path) -> Path:
    """Another version of Shoal: a copy of the sources with one line added (put it first on PYTHONPATH)."""
    other = tmp_path / "other"
    root = Path(__file__).resolve().parent.parent
    for package in ("common", "sim", "vehicle", "lab"):
        shutil.copytree(root / package, other / package, ignore=shutil.ignore_patterns("__pycache__"))
    with open(other / "lab" / "runner.py", "a", encoding="utf-8") as fh:
        fh.write("# a local change\n")
    return other


def _keys_in_file(table: Path) -> list[str]:
    """Every key of the table's complete lines, duplicates kept (``read_table`` drops them)."""
    with open(table, newline="", encoding="utf-8") as fh:
        return [row[0] for row in list(csv.reader(fh))[1:] if row]


def _rows_in(table: Path) -> int:
    return len(read_table(table)) if table.exists() else 0


# ---------------------------------------------------------------------------------- no cluster needed


@pytest.mark.parametrize("text", ["tcp://127.0.0.1:8786", "tcp://localhost:8786", " tcp://[::1]:8786 ",
                                  "tcp://sched-1.lab.example:1"])
def test_parse_address_takes_what_dask_scheduler_prints(text: str) -> None:
    assert parse_address(text) == text.strip()


@pytest.mark.parametrize("text", ["127.0.0.1:8786", "tcp://127.0.0.1", "tcp://:8786", "udp://h:1",
                                  "tcp://h:0", "tcp://h:65536", "tcp://h:port", "tls://h:8786", ""])
def test_parse_address_refuses_the_rest(text: str) -> None:
    with pytest.raises(ValueError, match=r"expected tcp://HOST:PORT"):
        parse_address(text)


def test_check_workers_names_every_worker_that_differs() -> None:
    here = shoal_identity()
    assert not here["error"] and here["source"]
    other = {**here, "source": "0123456789ab", "commit": "feedface00"}
    lines = check_workers({"tcp://10.0.0.2:1": here, "tcp://10.0.0.3:1": other,
                           "tcp://10.0.0.4:1": {"python": here["python"],
                                                "error": "ModuleNotFoundError: No module named 'lab'"}},
                          here, {"tcp://10.0.0.3:1": "gpu-box", "tcp://10.0.0.4:1": "tcp://10.0.0.4:1"})
    assert len(lines) == 2
    assert lines[0].startswith("worker tcp://10.0.0.3:1 (gpu-box) runs Shoal")
    assert "source 0123456789ab" in lines[0]
    assert lines[1].startswith("worker tcp://10.0.0.4:1 cannot import Shoal (ModuleNotFoundError")


def test_a_local_sweep_and_a_vehicle_never_load_distributed(tiny: Path, tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "import lab.cli, lab.study, vehicle.process.cli\n"
        "from lab.sweep import make_tasks, run_sweep\n"
        f"rows = run_sweep(make_tasks({str(tiny)!r}, ['iapf'], [0]), 1, Path({str(tmp_path / 'r.csv')!r}),"
        " progress=False)\n"
        "assert len(rows) == 1 and not rows[0]['error'], rows\n"
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in ('distributed', 'dask'))\n"
        "assert not loaded, loaded\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=SWEEP_S,
                          check=False)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize(("value", "expect"), [
    ("localhost:8786", "--cluster: expected tcp://HOST:PORT"),
    ("tcp://127.0.0.1:99999", "--cluster: expected tcp://HOST:PORT"),
    (None, "--cluster: cannot reach the Dask scheduler at tcp://127.0.0.1:"),
])
@pytest.mark.slow
def test_bad_cluster_values_are_one_line_and_exit_2(value: str | None, expect: str, tiny: Path,
                                                     tmp_path: Path) -> None:
    address = value or f"tcp://127.0.0.1:{free_port()}"  # nothing listens there
    proc = subprocess.run(_sweep_cmd(tiny, "0..1", tmp_path / "run", address), capture_output=True,
                          text=True, timeout=START_S, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"shoal-lab: error: {expect}"), proc.stderr
    assert not (tmp_path / "run" / "runs.csv").exists()


# -------------------------------------------------------------------------------------- real clusters


@pytest.mark.slow
def test_cluster_rows_are_the_local_pools_rows(clusters: list[DaskCluster], tiny: Path,
                                               tmp_path: Path) -> None:
    cluster = _cluster(clusters, tmp_path / "logs")
    local = run_sweep(make_tasks(str(tiny), ["iapf", "apf"], range(4)), 1, tmp_path / "local.csv",
                      progress=False)
    proc = subprocess.run(_sweep_cmd(tiny, "0..3", tmp_path / "dask", cluster.address), capture_output=True,
                          text=True, timeout=SWEEP_S, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "2 Dask workers (2 threads)" in proc.stderr
    remote = {r["key"]: r for r in read_table(tmp_path / "dask" / "runs.csv")}
    assert sorted(remote) == sorted(r["key"] for r in local)
    for row in local:
        assert not row["error"]
        same = {k: v for k, v in row.items() if k not in TIMING}
        assert {k: v for k, v in remote[row["key"]].items() if k not in TIMING} == same
    assert (tmp_path / "dask" / "sweep.json").exists()


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_loses_no_row(clusters: list[DaskCluster], tiny: Path,
                                                tmp_path: Path) -> None:
    cluster = _cluster(clusters, tmp_path / "logs")
    run_dir = tmp_path / "run"
    tasks = make_tasks(str(tiny), ["iapf", "apf"], range(8))
    sweep = _start_sweep(_sweep_cmd(tiny, "0..7", run_dir, cluster.address), tmp_path)
    try:
        wait_for("the first rows", lambda: _rows_in(run_dir / "runs.csv") >= 2 or sweep.poll() is not None,
                 SWEEP_S)
        assert sweep.poll() is None, (tmp_path / "stderr.txt").read_text()
        cluster.kill("w1")
        assert sweep.wait(timeout=SWEEP_S) == 0, (tmp_path / "stderr.txt").read_text()
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
    keys = _keys_in_file(run_dir / "runs.csv")
    assert sorted(keys) == sorted(t.key for t in tasks)  # every task, each once
    assert all(not r["error"] for r in read_table(run_dir / "runs.csv"))
    assert "Remove worker" in cluster.log("scheduler")  # the scheduler saw it go


@pytest.mark.slow
def test_a_lost_scheduler_ends_in_one_line_and_a_rerun_completes(clusters: list[DaskCluster], tiny: Path,
                                                                  tmp_path: Path) -> None:
    first = _cluster(clusters, tmp_path / "logs1")
    run_dir = tmp_path / "run"
    tasks = make_tasks(str(tiny), ["iapf", "apf"], range(8))
    sweep = _start_sweep(_sweep_cmd(tiny, "0..7", run_dir, first.address), tmp_path)
    try:
        wait_for("the first rows", lambda: _rows_in(run_dir / "runs.csv") >= 2 or sweep.poll() is not None,
                 SWEEP_S)
        assert sweep.poll() is None, (tmp_path / "stderr.txt").read_text()
        first.kill("scheduler")
        code = sweep.wait(timeout=START_S)
    finally:
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()
    err = (tmp_path / "stderr.txt").read_text()
    assert code == 1, err
    errors = [line for line in err.splitlines() if line.startswith("shoal-lab: error:")]
    assert errors == [f"shoal-lab: error: lost the Dask scheduler at {first.address}"], err
    assert "Traceback" not in err
    done = _keys_in_file(run_dir / "runs.csv")
    assert 2 <= len(done) < len(tasks) and len(set(done)) == len(done)

    second = _cluster(clusters, tmp_path / "logs2", workers=1)
    proc = subprocess.run(_sweep_cmd(tiny, "0..7", run_dir, second.address), capture_output=True, text=True,
                          timeout=SWEEP_S, check=False)
    assert proc.returncode == 0, proc.stderr
    keys = _keys_in_file(run_dir / "runs.csv")
    assert sorted(keys) == sorted(t.key for t in tasks)
    assert keys[:len(done)] == done  # the first run's rows kept, the rest appended


@pytest.mark.slow
def test_workers_without_this_shoal_are_named(clusters: list[DaskCluster], tiny: Path,
                                              tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    cluster = DaskCluster(logs)
    clusters.append(cluster)
    cluster.add_worker("good")
    # No Shoal: the venv's interpreter without its site hook (which holds the editable install of Shoal),
    # its site-packages on PYTHONPATH for distributed, started in a directory without Shoal's packages.
    bare = tmp_path / "bare"
    bare.mkdir()
    cluster.add_worker("noshoal", python=[sys.executable, "-S"],
                       env={**os.environ, "PYTHONPATH": sysconfig.get_paths()["purelib"]}, cwd=bare)
    cluster.add_worker("edited", env={**os.environ, "PYTHONPATH": str(_edited_copy(tmp_path))}, cwd=bare)
    workers = cluster.wait_workers("good", "noshoal", "edited")

    proc = subprocess.run(_sweep_cmd(tiny, "0..1", tmp_path / "run", cluster.address), capture_output=True,
                          text=True, timeout=START_S, check=False)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 2, proc.stderr
    noshoal = next(line for line in lines if workers["noshoal"] in line)
    assert "(noshoal) cannot import Shoal (ModuleNotFoundError: No module named 'lab')" in noshoal
    edited = next(line for line in lines if workers["edited"] in line)
    assert "(edited) runs Shoal" in edited and "source" in edited
    assert workers["good"] not in proc.stderr
    assert not (tmp_path / "run" / "runs.csv").exists()



@pytest.mark.slow
def test_a_study_runs_its_sweeps_on_the_cluster(clusters: list[DaskCluster], tiny: Path, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    cluster = _cluster(clusters, tmp_path / "logs")
    monkeypatch.setattr(study, "SENSITIVITY", tuple((a, k, v[:1]) for a, k, v in study.SENSITIVITY))
    sent: list[str] = []
    rows = Cluster.rows

    def counted(self: Cluster, tasks: Sequence[SweepTask]) -> Iterator[dict[str, Any]]:
        sent.extend(t.key for t in tasks)
        return rows(self, tasks)

    monkeypatch.setattr(Cluster, "rows", counted)
    with Cluster(cluster.address) as dask:
        cfg = StudyConfig(str(tiny), [0, 1], [2], 2, tmp_path / "study", True, (), traps=["traps/line"],
                          cluster=dask)
        assert "## Sensitivity" in run_study(cfg).read_text()
    sweep_rows = read_table(cfg.run_dir / "sweep" / "runs.csv")
    assert sorted(r["key"] for r in sweep_rows) == sorted(
        t.key for t in make_tasks(str(tiny), ["planned", "iapf", "apf"], [0, 1], (), True))
    tables = sorted((cfg.run_dir / "sensitivity").glob("*/runs.csv"))
    assert [len(read_table(t)) for t in tables] == [1, 1, 1]
    every = [r["key"] for t in tables for r in read_table(t)] + [r["key"] for r in sweep_rows]
    assert sorted(sent) == sorted(every)  # every run of the study's sweeps went to the cluster


@pytest.mark.slow
def test_a_worker_of_another_shoal_joining_later_stops_the_sweep(clusters: list[DaskCluster], tiny: Path,
                                                                 tmp_path: Path) -> None:
    cluster = _cluster(clusters, tmp_path / "logs", workers=1)
    with Cluster(cluster.address) as dask:
        assert [w.name for w in dask.workers] == ["w1"]
        cluster.add_worker("edited", env={**os.environ, "PYTHONPATH": str(_edited_copy(tmp_path))},
                           cwd=tmp_path)
        address = cluster.wait_workers("edited")["edited"]
        cluster.kill("w1")  # the runs can only go to the unchecked worker now
        with pytest.raises(ClusterError, match=re.escape(f"worker {address} (edited) runs Shoal")):
            run_sweep(make_tasks(str(tiny), ["iapf"], range(2)), 1, tmp_path / "runs.csv", progress=False,
                      cluster=dask)
    assert read_table(tmp_path / "runs.csv") == []  # no row of the other Shoal
