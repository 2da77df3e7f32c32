"""Parameter sweeps: one scenario over many seeds and controllers, in parallel worker processes.

A sweep is a list of :class:`SweepTask` (scenario, ``--set`` overrides, controller, seed, ideal-nav
flag). :func:`run_sweep` runs them in a process pool and appends one row per finished run to a CSV
table (``runs.csv``) as soon as it finishes; run again with the same table, it skips every task whose
:attr:`SweepTask.key` is already in the table, so an interrupted sweep (Ctrl-C, ``kill``) resumes where
it stopped. With a :class:`lab.cluster.Cluster` the tasks run on a Dask cluster instead, and this
process still writes every row. :func:`aggregate` reduces the rows to per-controller rates (with 95 %
Wilson intervals) and quantiles (``sweep.json``); :func:`plot_sweep` draws them.

The table's columns are :data:`COLUMNS`; a run that raised has its message in ``error`` and empty
metrics, and counts in ``errors``, not in ``runs``, of the aggregate.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from common.scenario import ControllerKind
from lab.overrides import load_with_overrides, parse_override
from lab.runner import run_lab

if TYPE_CHECKING:  # lab.cluster imports distributed: only a sweep given a cluster loads it
    from lab.cluster import Cluster

#: Metric columns copied from a run's summary (``lab.metrics.summarize``), in table order.
METRICS = (
    "success", "collisions", "min_separation_m", "min_obstacle_clearance_m", "final_formation_error_m",
    "arrived_all", "any_stuck", "time_to_target_s", "sim_time_s", "wall_time_s", "real_time_factor",
    "nav_error_rms_m",
)
#: Columns of ``runs.csv``, in order.
COLUMNS = ("key", "scenario", "controller", "seed", "ideal_nav", "overrides", *METRICS, "error")

_INT = {"seed", "collisions"}
_BOOL = {"ideal_nav", "success", "arrived_all", "any_stuck"}
_STR = {"key", "scenario", "controller", "overrides", "error"}
#: Quantiles reported by :func:`aggregate`.
QUANTILES = (5, 25, 50, 75, 95)
_Z95 = 1.959963984540054


# ------------------------------------------------------------------------------------------ parsing


def parse_seeds(spec: str) -> list[int]:
    """Parse a seed list: inclusive ranges ``A..B`` and single seeds, comma separated.

    Parameters
    ----------
    spec
        e.g. ``"0..9"``, ``"1,5,7"``, ``"0..4,10"``.

    Returns
    -------
    list of int
        The seeds in the order given, duplicates removed (first occurrence kept).

    Raises
    ------
    ValueError
        An empty spec or item, a non-integer, or an empty range (``5..1``).
    """
    seeds: list[int] = []
    if not spec.strip():
        raise ValueError("empty seed list (expected e.g. 0..9 or 1,5,7)")
    for raw in spec.split(","):
        item = raw.strip()
        if not item:
            raise ValueError(f"empty item in seed list {spec!r}")
        lo_s, dots, hi_s = item.partition("..")
        try:
            lo = int(lo_s)
            hi = int(hi_s) if dots else lo
        except ValueError:
            raise ValueError(f"bad seed item {item!r} (expected an integer or A..B)") from None
        if hi < lo:
            raise ValueError(f"empty seed range {item!r} (start > end)")
        seeds.extend(range(lo, hi + 1))
    return list(dict.fromkeys(seeds))


def parse_controllers(spec: str) -> list[str]:
    """Parse a comma-separated list of controller kinds (``apf,iapf``); ``ValueError`` if unknown."""
    known = [k.value for k in ControllerKind]
    kinds = [c.strip().lower() for c in spec.split(",")]
    bad = [c for c in kinds if c not in known]
    if not spec.strip() or bad:
        raise ValueError(f"unknown controller {', '.join(map(repr, bad)) or repr(spec)} "
                         f"(choose from {', '.join(known)})")
    return list(dict.fromkeys(kinds))


# ------------------------------------------------------------------------------------------- tasks


@dataclass(frozen=True)
class SweepTask:
    """One run of a sweep.

    Attributes
    ----------
    scenario
        Shipped scenario name or TOML path, as given (part of the key: keep it the same across a
        resumed sweep).
    overrides
        ``dotted.key=VALUE`` strings applied to the TOML before validation, in order.
    controller
        :class:`~common.scenario.ControllerKind` value (``"apf"``, ``"iapf"``).
    seed
        Passed to :meth:`~common.scenario.Scenario.with_seed`.
    ideal_nav
        Feed the autopilot the true state instead of the estimator's.
    """

    scenario: str
    overrides: tuple[str, ...]
    controller: str
    seed: int
    ideal_nav: bool = False

    @property
    def key(self) -> str:
        """Stable identity of the task (16 hex digits): the same task always has the same key."""
        canon = json.dumps([self.scenario, list(self.overrides), self.controller, self.seed,
                            self.ideal_nav], separators=(",", ":"))
        return hashlib.sha256(canon.encode()).hexdigest()[:16]


def normalise_overrides(overrides: Iterable[str]) -> tuple[str, ...]:
    """Check each override's syntax and write it as ``key=value`` without surrounding blanks."""
    out = []
    for item in overrides:
        parse_override(item)  # raises OverrideError (a ValueError) for a malformed item
        key, _, value = item.partition("=")
        out.append(f"{key.strip()}={value.strip()}")
    return tuple(out)


def make_tasks(scenario: str, controllers: Sequence[str], seeds: Sequence[int],
               overrides: Iterable[str] = (), ideal_nav: bool = False) -> list[SweepTask]:
    """The tasks of a sweep: every controller for every seed (seed-major order).

    Parameters
    ----------
    scenario
        Shipped scenario name or TOML path.
    controllers
        Controller kind values.
    seeds
        Seeds, e.g. from :func:`parse_seeds`.
    overrides
        ``--set`` strings, normalised with :func:`normalise_overrides`.
    ideal_nav
        Run every task with ideal navigation.

    Returns
    -------
    list of SweepTask
    """
    ov = normalise_overrides(overrides)
    return [SweepTask(scenario, ov, c, s, ideal_nav) for s in seeds for c in controllers]


def _base_row(task: SweepTask) -> dict[str, Any]:
    return {"key": task.key, "scenario": task.scenario, "controller": task.controller, "seed": task.seed,
            "ideal_nav": task.ideal_nav, "overrides": "; ".join(task.overrides)}


def _one_line(text: str) -> str:
    return " ".join(text.split())


def run_task(task: SweepTask) -> dict[str, Any]:
    """Run one task (in a worker process) and return its table row.

    Parameters
    ----------
    task
        The run to do.

    Returns
    -------
    dict
        One value per :data:`COLUMNS`; ``error`` is ``""`` for a run that completed, else the
        exception's type and message with the metrics ``None``.
    """
    row = _base_row(task)
    try:
        sc = load_with_overrides(task.scenario, task.overrides).with_seed(task.seed)
        sc = replace(sc, controller=replace(sc.controller, kind=ControllerKind(task.controller)))
        s = run_lab(sc, ideal_nav=task.ideal_nav).summary
    # Any failure of one run (a bad override, a numerical blow-up in one seed) is a data point of the
    # sweep, recorded in the row, not a reason to lose the other runs; Ctrl-C is not an Exception.
    except Exception as exc:
        row.update(dict.fromkeys(METRICS))
        row["error"] = _one_line(f"{type(exc).__name__}: {exc}")[:500]
        return row
    row.update({k: s[k] for k in METRICS if k in s})
    row["arrived_all"] = all(cast(list[bool], s["arrived"]))
    row["any_stuck"] = any(cast(list[bool], s["stuck"]))
    row["error"] = ""
    return row


# ------------------------------------------------------------------------------------------- table


def _encode(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return _one_line(str(value))


def _decode(col: str, text: str) -> Any:
    if col in _STR:
        return text
    if text == "":
        return None
    if col in _BOOL:
        if text not in ("True", "False"):
            raise ValueError(f"{col}: not a boolean: {text!r}")
        return text == "True"
    if col in _INT:
        return int(text)
    return float(text)


def read_table(path: Path, *, repair: bool = False) -> list[dict[str, Any]]:
    """Read a sweep table, dropping a torn last line and malformed rows.

    Parameters
    ----------
    path
        ``runs.csv``; a missing or empty file is an empty table.
    repair
        Rewrite the file (atomically) without the dropped lines, so rows can be appended to it.

    Returns
    -------
    list of dict
        Rows with typed values (``bool``, ``int``, ``float``, ``None`` for an empty cell), in file
        order, the first row of each key only.

    Raises
    ------
    ValueError
        The file's header is not :data:`COLUMNS` (a table of another format: use another run dir).
    """
    if not path.exists():
        return []
    header = ",".join(COLUMNS)
    text = path.read_text(encoding="utf-8")
    lines = text.split("\n")
    tail = lines.pop()  # "" when the text ends with a newline, else a torn last line
    if not lines:  # no complete line: an empty file or a header cut short by a kill
        if not header.startswith(tail):
            raise ValueError(f"{path}: not a sweep table ({tail[:80]!r}); use another run directory")
        if repair:
            _rewrite(path, [])
        return []
    if lines[0] != header:
        raise ValueError(f"{path}: header is not a sweep table ({lines[0][:80]!r}); "
                         "use another run directory")
    body = lines[1:]
    rows: list[dict[str, Any]] = []
    seen: set[str] = set()
    dropped = tail != ""
    for values in csv.reader(body):
        try:
            if len(values) != len(COLUMNS):
                raise ValueError("wrong number of fields")
            row = {c: _decode(c, v) for c, v in zip(COLUMNS, values, strict=True)}
        except ValueError:
            dropped = True
            continue
        if row["key"] in seen:
            dropped = True
            continue
        seen.add(row["key"])
        rows.append(row)
    if repair and dropped:
        _rewrite(path, rows)
    return rows


def _format(row: dict[str, Any]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_encode(row.get(c)) for c in COLUMNS])
    return buf.getvalue()


def _rewrite(path: Path, rows: list[dict[str, Any]]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8", newline="") as fh:
        fh.write(",".join(COLUMNS) + "\n")
        fh.writelines(_format(r) for r in rows)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _worker_init(parent: int) -> None:
    # Ctrl-C reaches the whole process group; the parent alone decides what to do with it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="watch-parent").start()


def _watch_parent(parent: int) -> None:
    """End this worker once its parent is gone (``kill -9``): an orphan would idle forever."""
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel pending futures and end the workers now (their running tasks are rerun on resume)."""
    # No public API for the workers before Python 3.14 (terminate_workers); shutdown() forgets them.
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=5)


def run_sweep(
    tasks: Sequence[SweepTask],
    jobs: int,
    table_path: Path,
    progress: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    cluster: Cluster | None = None,
) -> list[dict[str, Any]]:
    """Run the tasks not yet in the table, appending each finished row to it immediately.

    Parameters
    ----------
    tasks
        The sweep (e.g. :func:`make_tasks`).
    jobs
        Worker processes (``>= 1``); ``1`` runs the tasks in this process.
    table_path
        CSV table (``runs.csv``), created with its header if missing; tasks whose key it holds are
        skipped, a torn last line (a killed writer) is dropped and rerun.
    progress
        Show a rich progress bar (runs done / total, ETA).
    on_row
        Called in this process with each new row as it is written.
    cluster
        Run the tasks on this Dask cluster instead of ``jobs`` local processes (``jobs`` is then
        unused); the rows are the same and this process still writes them.

    Returns
    -------
    list of dict
        One row per task, in task order (earlier rows from the table, new rows from the runs).

    Raises
    ------
    KeyboardInterrupt
        On Ctrl-C (or SIGTERM, while this runs in the main thread): pending runs are cancelled, the
        workers ended, and the table holds every row finished so far (complete lines only).
    ValueError
        ``jobs < 1``, or the table exists with a different header.
    lab.cluster.ClusterError
        With ``cluster``: its scheduler went away, or some tasks could not be run there; the table
        holds every row finished so far.

    Notes
    -----
    Workers are *spawned* (not forked: the progress bar runs a thread), so a script calling this with
    ``jobs > 1`` needs the ``if __name__ == "__main__":`` guard; ``shoal-lab`` and pytest have it.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    table_path.parent.mkdir(parents=True, exist_ok=True)
    done = {r["key"]: r for r in read_table(table_path, repair=True)}
    if not table_path.exists():
        _rewrite(table_path, [])
    todo = [t for t in tasks if t.key not in done]
    todo = list({t.key: t for t in todo}.values())  # a task listed twice runs once

    restore = None
    if threading.current_thread() is threading.main_thread():
        restore = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        with open(table_path, "a", encoding="utf-8", newline="") as table:

            def record(row: dict[str, Any]) -> None:
                table.write(_format(row))
                table.flush()
                done[row["key"]] = row
                if on_row is not None:
                    on_row(row)

            _execute(todo, jobs, record, progress, total=len(tasks), already=len(tasks) - len(todo),
                     cluster=cluster)
    finally:
        if restore is not None:
            signal.signal(signal.SIGTERM, restore)
    return [done[t.key] for t in tasks]


def _execute(todo: list[SweepTask], jobs: int, record: Callable[[dict[str, Any]], None], progress: bool,
             total: int, already: int, cluster: Cluster | None = None) -> None:
    bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[status]}"), TimeElapsedColumn(), TextColumn("ETA"),
                   TimeRemainingColumn(), disable=not progress, transient=False)
    counts = {"ok": 0, "err": 0}

    with bar:
        handle = bar.add_task("sweep", total=total, completed=already, status="")

        def finished(row: dict[str, Any]) -> None:
            record(row)
            counts["err" if row["error"] else "ok"] += 1
            bar.update(handle, advance=1, status=f"{counts['ok']} new, {counts['err']} errors")

        if cluster is not None:
            for row in cluster.rows(todo):
                finished(row)
            return
        if jobs == 1 or len(todo) <= 1:
            for task in todo:
                finished(run_task(task))
            return
        pool = ProcessPoolExecutor(max_workers=min(jobs, len(todo)), initializer=_worker_init,
                                   initargs=(os.getpid(),),
                                   mp_context=multiprocessing.get_context("spawn"))
        try:
            pending: set[Future[dict[str, Any]]] = {pool.submit(run_task, t) for t in todo}
            while pending:
                ready, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in ready:
                    finished(fut.result())
        except BaseException:
            _stop_pool(pool)
            raise
        pool.shutdown(wait=True)


# --------------------------------------------------------------------------------------- aggregate


def wilson_interval(k: int, n: int, z: float = _Z95) -> tuple[float, float] | None:
    """Wilson score interval of a binomial proportion ``k / n``; ``None`` for ``n == 0``."""
    if n == 0:
        return None
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def _quantiles(values: Iterable[Any]) -> dict[str, float] | None:
    arr = np.array([v for v in values if v is not None], dtype=float)
    arr = arr[np.isfinite(arr)]
    if arr.size == 0:
        return None
    q = np.percentile(arr, QUANTILES)
    return {f"p{p}": float(v) for p, v in zip(QUANTILES, q, strict=True)}


def _rate(flags: list[bool]) -> tuple[float | None, list[float] | None]:
    n, k = len(flags), int(sum(flags))
    ci = wilson_interval(k, n)
    return (k / n if n else None), (list(ci) if ci is not None else None)


def aggregate(rows: Iterable[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per-controller statistics of a sweep's rows.

    Parameters
    ----------
    rows
        Table rows (:func:`run_task`, :func:`read_table`).

    Returns
    -------
    dict
        ``{controller: stats}`` in order of first appearance. ``stats`` has ``runs`` (rows without an
        error), ``errors``, ``successes``; ``success_rate``, ``stuck_rate`` (any vehicle stuck),
        ``collision_rate`` (any collision), each ``None`` without runs, with ``<name>_ci95`` the 95 %
        Wilson interval ``[lo, hi]``; ``min_separation_m``, ``min_obstacle_clearance_m`` and
        ``time_to_target_s`` (successful runs only) as ``{"p5", "p25", "p50", "p75", "p95"}`` or
        ``None`` without finite values.
    """
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(r["controller"], []).append(r)
    out: dict[str, dict[str, Any]] = {}
    for ctrl, group in groups.items():
        ok = [r for r in group if not r["error"]]
        stats: dict[str, Any] = {"runs": len(ok), "errors": len(group) - len(ok),
                                 "successes": sum(bool(r["success"]) for r in ok)}
        for name, flags in (("success_rate", [bool(r["success"]) for r in ok]),
                            ("stuck_rate", [bool(r["any_stuck"]) for r in ok]),
                            ("collision_rate", [(r["collisions"] or 0) > 0 for r in ok])):
            stats[name], stats[f"{name}_ci95"] = _rate(flags)
        stats["min_separation_m"] = _quantiles(r["min_separation_m"] for r in ok)
        stats["min_obstacle_clearance_m"] = _quantiles(r["min_obstacle_clearance_m"] for r in ok)
        stats["time_to_target_s"] = _quantiles(r["time_to_target_s"] for r in ok if r["success"])
        out[ctrl] = stats
    return out


def write_json(path: Path, doc: dict[str, Any]) -> None:
    """Write ``doc`` as indented JSON, atomically (a temporary file renamed over ``path``)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------------- plots


def plot_sweep(rows: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """Figures of a sweep: ``sweep_rates.png``, ``sweep_separation.png``, ``sweep_time.png``.

    Parameters
    ----------
    rows
        Table rows of the sweep.
    out_dir
        Directory the PNGs are written to (created if missing).

    Returns
    -------
    list of Path
        The three files written.
    """
    # Imported here: worker processes import this module and never plot.
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    out_dir.mkdir(parents=True, exist_ok=True)
    agg = aggregate(rows)
    ctrls = list(agg)
    ok = [r for r in rows if not r["error"]]
    x = np.arange(len(ctrls))
    paths = [out_dir / "sweep_rates.png", out_dir / "sweep_separation.png", out_dir / "sweep_time.png"]

    # Rates with their Wilson intervals.
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(ctrls), 4))
    width = 0.38
    for j, (name, label) in enumerate((("success_rate", "success"), ("stuck_rate", "stuck"))):
        vals = np.array([agg[c][name] if agg[c][name] is not None else np.nan for c in ctrls])
        ci = np.array([agg[c][f"{name}_ci95"] or [np.nan, np.nan] for c in ctrls]).reshape(-1, 2)
        err = np.clip(np.stack([vals - ci[:, 0], ci[:, 1] - vals]), 0, None)
        ax.bar(x + (j - 0.5) * width, np.nan_to_num(vals), width, yerr=err, capsize=4, label=label,
               color=f"C{2 if j == 0 else 3}")
    ax.set_xticks(x, [f"{c}\n(n={agg[c]['runs']})" for c in ctrls])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("fraction of runs (95 % Wilson CI)")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("success and stuck rate")
    fig.tight_layout()
    fig.savefig(paths[0], dpi=100)
    plt.close(fig)

    # Minimum separation and obstacle clearance histograms, shared bins per panel.
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, col, label in ((axes[0], "min_separation_m", "min vehicle separation (m)"),
                           (axes[1], "min_obstacle_clearance_m", "min obstacle clearance (m)")):
        data = {c: _finite([r[col] for r in ok if r["controller"] == c]) for c in ctrls}
        every = np.concatenate([v for v in data.values()]) if data else np.zeros(0)
        if every.size == 0:
            ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center", color="0.4")
        else:
            bins = np.histogram_bin_edges(every, bins=min(30, max(5, every.size // 2)))
            for i, c in enumerate(ctrls):
                if data[c].size:
                    ax.hist(data[c], bins=bins, alpha=0.55, color=f"C{i}", label=c)
            ax.legend(fontsize=8)
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(paths[1], dpi=100)
    plt.close(fig)

    # Time to target of the successful runs: box plot plus the runs themselves.
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(ctrls), 4))
    times = [_finite([r["time_to_target_s"] for r in ok if r["controller"] == c and r["success"]])
             for c in ctrls]
    rng = np.random.default_rng(0)
    for i, t in enumerate(times):
        if t.size:
            ax.boxplot([t], positions=[i], widths=0.5, showfliers=False)
            ax.plot(i + rng.uniform(-0.12, 0.12, t.size), t, ".", color=f"C{i}", alpha=0.7)
    ax.set_xticks(x, [f"{c}\n({t.size} successful)" for c, t in zip(ctrls, times, strict=True)])
    ax.set_xlim(-0.6, len(ctrls) - 0.4)
    ax.set_ylabel("time to target (s)")
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("time to target, successful runs")
    fig.tight_layout()
    fig.savefig(paths[2], dpi=100)
    plt.close(fig)
    return paths


def _finite(values: Iterable[Any]) -> NDArray[np.float64]:
    arr = np.array([v for v in values if v is not None], dtype=float)
    return arr[np.isfinite(arr)]
