"""Columnar truth log: one append-only binary file per column plus a JSON schema.

``RUN/truth/schema.json`` names each column's dtype and per-row shape; ``RUN/truth/<column>.bin``
holds the rows back to back. Appending costs O(rows written) -- never a rewrite -- and the buffer is
flushed to the OS at least every ``flush_interval`` seconds of wall time, so killing the simulator
loses at most that much. Contacts go to ``RUN/truth/contacts.csv``, flushed as they happen.
:func:`read_truth` trims a torn last row, so a log cut mid-write still reads.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray

from sim.engine import SimEngine
from sim.world import Contact, Obstacles

SCHEMA_VERSION = 1


class TruthLog:
    """Writer for ``t``, ``step``, ``eta``, ``nu``, ``tau`` of N vehicles per tick.

    ``append=True`` continues an existing log (a restarted simulator resuming its run): every column
    is first cut to the rows all of them hold in full, so a torn last row is not carried on.
    """

    def __init__(self, run_dir: Path, n_vehicles: int, flush_interval: float = 1.0,
                 chunk_rows: int = 512, *, append: bool = False) -> None:
        self.dir = Path(run_dir) / "truth"
        self.dir.mkdir(parents=True, exist_ok=True)
        n = n_vehicles
        self.columns: dict[str, tuple[str, tuple[int, ...]]] = {
            "t": ("<f8", ()),
            "step": ("<i8", ()),
            "eta": ("<f8", (n, 5)),
            "nu": ("<f8", (n, 5)),
            "tau": ("<f8", (n, 5)),
        }
        schema = {
            "version": SCHEMA_VERSION,
            "columns": {k: {"dtype": d, "shape": list(s)} for k, (d, s) in self.columns.items()},
            "units": {"t": "s", "eta": "NED m, rad [x, y, z, theta, psi]",
                      "nu": "body m/s, rad/s [u, v, w, q, r]", "tau": "N, N m [X, Y, Z, M, N]"},
        }
        (self.dir / "schema.json").write_text(json.dumps(schema, indent=2))
        self._buf = {k: np.zeros((chunk_rows, *s), dtype=d) for k, (d, s) in self.columns.items()}
        row_bytes = {k: np.dtype(d).itemsize * int(np.prod(s, dtype=int))
                     for k, (d, s) in self.columns.items()}
        if append:
            whole = min(_size(self.dir / f"{k}.bin") // b for k, b in row_bytes.items())
            for k, b in row_bytes.items():
                path = self.dir / f"{k}.bin"
                with open(path, "ab") as f:
                    f.truncate(whole * b)
        # Long-lived append handles, closed by close(): a context manager cannot span the run.
        mode = "ab" if append else "wb"
        self._files: dict[str, IO[bytes]] = {
            k: open(self.dir / f"{k}.bin", mode) for k in self.columns  # noqa: SIM115
        }
        self._rows = 0
        self._flush_interval = flush_interval
        self._last_flush = time.monotonic()
        contacts = self.dir / "contacts.csv"
        header = not (append and contacts.exists())
        self._contacts_file = open(contacts, "a" if append else "w", newline="")  # noqa: SIM115
        self._contacts = csv.writer(self._contacts_file)
        if header:
            self._contacts.writerow(["t", "kind", "vehicle", "other", "distance_m"])
        self._contacts_file.flush()

    def append(self, step: int, t: float, eta: NDArray[np.float64], nu: NDArray[np.float64],
               tau: NDArray[np.float64]) -> None:
        i = self._rows
        self._buf["t"][i] = t
        self._buf["step"][i] = step
        self._buf["eta"][i] = eta
        self._buf["nu"][i] = nu
        self._buf["tau"][i] = tau
        self._rows += 1
        if self._rows == self._buf["t"].shape[0] or (
            time.monotonic() - self._last_flush >= self._flush_interval
        ):
            self.flush()

    def contacts(self, events: list[Contact]) -> None:
        for e in events:
            self._contacts.writerow([repr(e.t), e.kind.value, e.vehicle + 1,
                                     e.other + 1 if e.other >= 0 else "", f"{e.distance:.3f}"])
        if events:
            self._contacts_file.flush()

    def flush(self) -> None:
        for k, f in self._files.items():
            f.write(self._buf[k][: self._rows].tobytes())
            f.flush()
        self._rows = 0
        self._last_flush = time.monotonic()

    def close(self) -> None:
        self.flush()
        for f in self._files.values():
            f.close()
        self._contacts_file.close()


def read_truth(run_dir: Path) -> dict[str, NDArray[np.generic]]:
    """Load every column of ``RUN/truth``, trimmed to the rows that all columns hold in full."""
    d = Path(run_dir) / "truth"
    schema = json.loads((d / "schema.json").read_text())
    raw = {}
    for name, spec in schema["columns"].items():
        dtype = np.dtype(spec["dtype"])
        shape = tuple(spec["shape"])
        row = dtype.itemsize * int(np.prod(shape, dtype=int))
        data = (d / f"{name}.bin").read_bytes()
        n = len(data) // row
        raw[name] = np.frombuffer(data[: n * row], dtype=dtype).reshape(n, *shape)
    rows = min(a.shape[0] for a in raw.values())
    return {k: v[:rows] for k, v in raw.items()}


def _size(path: Path) -> int:
    return path.stat().st_size if path.exists() else 0


def last_state(run_dir: Path, n_vehicles: int) -> tuple[int, NDArray[np.float64], NDArray[np.float64]] | None:
    """``(step, eta, nu)`` of the last whole row of ``RUN/truth``, or None if there is no usable log
    (none, empty, or of another fleet size)."""
    if not (Path(run_dir) / "truth" / "schema.json").exists():
        return None
    truth = read_truth(run_dir)
    if truth["t"].shape[0] == 0 or truth["eta"].shape[1] != n_vehicles:
        return None
    return int(truth["step"][-1]), truth["eta"][-1].astype(float), truth["nu"][-1].astype(float)


def read_contacts(run_dir: Path) -> list[dict[str, str]]:
    with open(Path(run_dir) / "truth" / "contacts.csv", newline="") as f:
        return list(csv.DictReader(f))


def write_world(run_dir: Path, engine: SimEngine) -> None:
    """``RUN/world.json``: the run's ground-truth obstacles, for evaluation and plots only."""
    world = {
        "scenario": engine.scenario.source,
        "seed": engine.seed,
        "seafloor_depth": engine.scenario.world.seafloor_depth,
        "spheres": engine.spheres.tolist(),
        "cylinders": engine.cylinders.tolist(),
        "hull_radius": engine.params.hull_radius,
    }
    (Path(run_dir) / "world.json").write_text(json.dumps(world, indent=1))


def read_world(run_dir: Path) -> tuple[Obstacles, float]:
    """The obstacles and the hull radius written by :func:`write_world`."""
    world = json.loads((Path(run_dir) / "world.json").read_text())
    obstacles = Obstacles(np.asarray(world["spheres"], dtype=float).reshape(-1, 4),
                          np.asarray(world["cylinders"], dtype=float).reshape(-1, 3))
    return obstacles, float(world["hull_radius"])
