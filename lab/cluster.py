"""Running a sweep's tasks on a Dask distributed cluster (``shoal-lab sweep|study --cluster``).

The user starts the cluster as Dask documents it (``dask scheduler``, then ``dask worker
tcp://HOST:PORT --nthreads 1`` on each machine, with Shoal installed there). :class:`Cluster`
connects to its scheduler, checks that every worker runs the same Shoal as this client (the same
version, the same source files, the same numerical libraries: otherwise its rows would not be the
local pool's rows), and :meth:`Cluster.rows` runs :func:`lab.sweep.run_task` there, yielding each
row in this process as it arrives so that the client alone writes the table. Each task checks again
on its worker (:func:`run_checked`), so that a worker that joins later cannot slip in other rows.

Dask reruns the task of a worker that dies. A scheduler that goes away ends :meth:`Cluster.rows`
with :class:`ClusterError`; the rows already yielded are the table a rerun resumes.

Only this module imports ``distributed`` (the optional extra ``shoal[cluster]``), and only when a
:class:`Cluster` connects: a vehicle or a local sweep never loads it.
"""

from __future__ import annotations

import functools
import logging
import re
import sys
from collections.abc import Iterator, Sequence
from concurrent.futures import CancelledError
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from lab.sweep import SweepTask, run_task

if TYPE_CHECKING:
    from distributed import Client

#: How long to keep trying to reach the scheduler (s).
CONNECT_TIMEOUT_S = 10.0
#: How long to wait for a first worker at a scheduler that has none yet (s).
WORKER_WAIT_S = 30.0
#: Identity fields that must match between the client and every worker for the rows to be the same.
MATCHED = ("shoal", "source", "python", "numpy", "scipy", "numba", "filterpy")

_ADDRESS = re.compile(r"tcp://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>[0-9]{1,5})")


class ClusterError(RuntimeError):
    """The cluster cannot run the sweep; the message is one line per problem, for the user."""


class WorkerMismatchError(ClusterError):
    """Raised by a task on a worker that does not run the client's Shoal (a worker that joined after
    the check at connect)."""


def parse_address(text: str) -> str:
    """Check a scheduler address: ``tcp://HOST:PORT``, as ``dask scheduler`` prints it.

    Parameters
    ----------
    text
        e.g. ``tcp://10.0.0.5:8786``, ``tcp://localhost:8786``, ``tcp://[::1]:8786``.

    Returns
    -------
    str
        The address without surrounding blanks.

    Raises
    ------
    ValueError
        Not of that form, or a port outside 1..65535.
    """
    address = text.strip()
    match = _ADDRESS.fullmatch(address)
    if match is None or not 1 <= int(match["port"]) <= 65535:
        raise ValueError(f"expected tcp://HOST:PORT (the address `dask scheduler` prints), got {text!r}")
    return address


def shoal_identity() -> dict[str, str]:
    """What Shoal this interpreter runs, as :data:`MATCHED` compares it (runs on each worker).

    Self-contained (standard library only at its top) so that it can be shipped by value to a
    worker where Shoal does not import, and say so instead of failing to unpickle.

    Returns
    -------
    dict of str
        ``error`` (empty when ``lab.sweep`` imports, else the exception in one line) and, when it
        imports: ``shoal`` (the installed distribution's version, or ``not installed`` for a bare
        source tree on ``PYTHONPATH``), ``source`` (sha-256 prefix of the sources the tasks run:
        the ``.py`` and ``.toml`` files of common, sim, vehicle and lab), ``commit`` (the checkout's
        git commit, ``""`` outside a checkout; shown, not compared: ``source`` says more),
        ``python`` and the versions of the numerical libraries.
    """
    import hashlib  # noqa: PLC0415 -- shipped by value: its imports must happen where it runs
    import importlib  # noqa: PLC0415
    import importlib.metadata  # noqa: PLC0415
    import platform  # noqa: PLC0415
    import subprocess  # noqa: PLC0415
    from pathlib import Path  # noqa: PLC0415

    info = {"python": platform.python_version(), "error": ""}
    try:
        sweep = importlib.import_module("lab.sweep")
        for name in ("numpy", "scipy", "numba", "filterpy"):
            info[name] = str(getattr(importlib.import_module(name), "__version__", "?"))
    # Whatever stops the import (a missing package, a broken install) is what the user must read.
    except Exception as exc:
        info["error"] = " ".join(f"{type(exc).__name__}: {exc}".split())
        return info
    try:
        info["shoal"] = importlib.metadata.version("shoal")
    except importlib.metadata.PackageNotFoundError:
        info["shoal"] = "not installed"
    root = Path(str(sweep.__file__)).resolve().parent.parent
    digest = hashlib.sha256()
    for package in ("common", "sim", "vehicle", "lab"):
        for path in sorted([*(root / package).rglob("*.py"), *(root / package).rglob("*.toml")]):
            digest.update(f"{path.relative_to(root).as_posix()}\0".encode())
            digest.update(path.read_bytes())
    info["source"] = digest.hexdigest()[:12]
    try:
        git = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=10", "HEAD"],
                             capture_output=True, text=True, timeout=10, check=False)
        info["commit"] = git.stdout.strip() if git.returncode == 0 else ""
    except (OSError, subprocess.TimeoutExpired):
        info["commit"] = ""
    return info


@functools.cache
def _own_identity() -> dict[str, str]:
    return shoal_identity()


def run_checked(task: SweepTask, expected: dict[str, str]) -> dict[str, Any]:
    """:func:`lab.sweep.run_task` on a worker, once this worker is known to run the client's Shoal.

    Parameters
    ----------
    task
        The run.
    expected
        :func:`shoal_identity` of the client.

    Returns
    -------
    dict
        The task's row.

    Raises
    ------
    WorkerMismatchError
        This worker runs another Shoal (checked once per worker process); the message names it.
    """
    from distributed import get_worker  # noqa: PLC0415 -- runs on a worker, where it is installed

    worker = get_worker()
    problems = check_workers({worker.address: _own_identity()}, expected,
                             {worker.address: str(worker.name)})
    if problems:
        raise WorkerMismatchError(problems[0])
    return run_task(task)


def _describe(info: dict[str, str]) -> str:
    commit = f", commit {info['commit']}" if info.get("commit") else ""
    return f"Shoal {info.get('shoal')} (source {info.get('source')}{commit})"


def check_workers(identities: dict[str, dict[str, str]], local: dict[str, str],
                  names: dict[str, str]) -> list[str]:
    """The problems of the workers' identities against this client's, one line per worker.

    Parameters
    ----------
    identities
        ``{worker address: shoal_identity() there}``.
    local
        :func:`shoal_identity` of this process.
    names
        ``{worker address: worker name}`` (Dask's ``--name``; the address when unnamed).

    Returns
    -------
    list of str
        Empty when every worker can run the tasks and produce this client's rows.
    """
    problems = []
    for address in sorted(identities):
        info = identities[address]
        who = address if names.get(address, address) == address else f"{address} ({names[address]})"
        if info["error"]:
            problems.append(f"worker {who} cannot import Shoal ({info['error']}): install this Shoal "
                            "there (pip install -e . of this checkout)")
            continue
        differ = [k for k in MATCHED if info.get(k) != local.get(k)]
        if differ:
            detail = ", ".join(f"{k} {info.get(k)} here {local.get(k)}" for k in differ)
            problems.append(f"worker {who} runs {_describe(info)}, not this client's {_describe(local)} "
                            f"({detail}): install the same version on every worker")
    return problems


def _worker_facts(dask_worker: Any) -> tuple[str, int]:
    """A worker's Dask name and thread count (``Client.run`` passes the worker as ``dask_worker``)."""
    return str(dask_worker.name), int(dask_worker.state.nthreads)


def _quiet_distributed() -> None:
    """Silence distributed's loggers: once the scheduler is gone and the user told so in one line, the
    client's reconnection attempts and their cancellation at close log only tracebacks of that."""
    for name in ["distributed", *logging.root.manager.loggerDict]:
        if name.startswith("distributed"):
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)


@dataclass(frozen=True)
class WorkerInfo:
    """One worker that passed the check: its address, Dask name and thread count."""

    address: str
    name: str
    nthreads: int


class Cluster:
    """A connection to a Dask scheduler whose workers all run this client's Shoal.

    Parameters
    ----------
    address
        ``tcp://HOST:PORT`` of the scheduler (:func:`parse_address`).
    connect_timeout
        Seconds to keep trying to reach it.
    worker_wait
        Seconds to wait for ``min_workers`` workers.
    min_workers
        Workers to wait for before the check (the ones that join later are checked by their tasks).

    Raises
    ------
    ClusterError
        The scheduler cannot be reached, has no worker, or a worker cannot run the tasks (one line
        per such worker, naming it).
    ValueError
        A malformed address.
    """

    def __init__(self, address: str, connect_timeout: float = CONNECT_TIMEOUT_S,
                 worker_wait: float = WORKER_WAIT_S, min_workers: int = 1) -> None:
        self.address = parse_address(address)
        try:
            from distributed import Client  # noqa: PLC0415 -- the optional extra, loaded by --cluster only
        except ImportError as exc:
            raise ClusterError(f"a cluster needs dask distributed ({exc}): pip install 'shoal[cluster]'") \
                from None
        try:
            self._client: Client = Client(self.address, timeout=connect_timeout, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"cannot reach the Dask scheduler at {self.address} "
                               f"({' '.join(str(exc).split())})") from None
        try:
            self.workers = self._check(worker_wait, min_workers)
        except BaseException:
            self.close()
            raise

    def _check(self, worker_wait: float, min_workers: int) -> list[WorkerInfo]:
        try:
            self._client.wait_for_workers(min_workers, timeout=worker_wait)
        except TimeoutError:
            raise ClusterError(f"the Dask scheduler at {self.address} has fewer than {min_workers} "
                               f"worker{'s' if min_workers > 1 else ''} (waited {worker_wait:.0f} s): start "
                               f"some with `dask worker {self.address} --nthreads 1`") from None
        import cloudpickle  # noqa: PLC0415 -- a dependency of distributed

        # Shipped by value: a worker without Shoal could not unpickle a reference to this module.
        module = sys.modules[__name__]
        cloudpickle.register_pickle_by_value(module)
        try:
            identities: dict[str, dict[str, str]] = self._client.run(shoal_identity)
            facts: dict[str, tuple[str, int]] = self._client.run(_worker_facts)
        finally:
            cloudpickle.unregister_pickle_by_value(module)
        names = {a: facts[a][0] if a in facts else a for a in identities}
        problems = check_workers(identities, _own_identity(), names)
        if problems:
            raise ClusterError("\n".join(problems))
        return [WorkerInfo(a, names[a], facts[a][1] if a in facts else 1) for a in sorted(identities)]

    def notes(self) -> list[str]:
        """What to tell the user about the workers (one line each): how many, and any that run more
        than one thread (CPU-bound runs in threads of one interpreter share its lock)."""
        threads = sum(w.nthreads for w in self.workers)
        count = f"{len(self.workers)} Dask worker{'s' if len(self.workers) != 1 else ''}"
        out = [f"{count} ({threads} threads) at {self.address} run {_describe(_own_identity())}"]
        out += [f"note: worker {w.address} runs {w.nthreads} threads, which share one Python interpreter; "
                "start workers with --nthreads 1 (--nworkers N for N per machine)"
                for w in self.workers if w.nthreads > 1]
        return out

    def rows(self, tasks: Sequence[SweepTask]) -> Iterator[dict[str, Any]]:
        """Run the tasks on the workers and yield each row as it arrives (in completion order).

        Parameters
        ----------
        tasks
            Tasks with distinct keys.

        Yields
        ------
        dict
            :func:`lab.sweep.run_task`'s row of one task.

        Raises
        ------
        ClusterError
            The scheduler went away, or a worker that joined later runs another Shoal (the rows
            yielded so far are all there is, and all good); or some tasks could not be run (a task
            whose workers kept dying: Dask's ``KilledWorker``), raised once every other task has
            been yielded.
        """
        from distributed import as_completed  # noqa: PLC0415

        client = self._client
        futures = client.map(run_checked, list(tasks), expected=_own_identity(),
                             key=[f"shoal-run-{t.key}" for t in tasks], pure=False)
        failed: list[str] = []
        try:
            for future in as_completed(futures, loop=client.loop):
                try:
                    row: dict[str, Any] = future.result()
                except CancelledError:  # distributed's FutureCancelledError is one
                    if client.status != "running":
                        _quiet_distributed()
                        raise ClusterError(f"lost the Dask scheduler at {self.address}") from None
                    failed.append(f"{future.key}: cancelled")
                except WorkerMismatchError as exc:
                    raise ClusterError(f"{exc}; stopped the sweep") from None
                # A task that raised on the cluster (run_task itself records a run's own failure in
                # its row): Dask's KilledWorker, a worker that could not unpickle it.
                except Exception as exc:
                    failed.append(" ".join(f"{type(exc).__name__}: {exc}".split()))
                else:
                    yield row
                future.release()
        finally:
            if client.status == "running":
                client.cancel(futures)
        if failed:
            raise ClusterError(f"{len(failed)} runs could not be run on the cluster "
                               f"(first: {failed[0][:300]})")

    def close(self) -> None:
        """Disconnect from the scheduler (the cluster itself keeps running)."""
        self._client.close(timeout=5)

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
