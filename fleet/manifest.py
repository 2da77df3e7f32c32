"""``RUN/fleet.json``: what a running fleet is made of, for the tools that plug into it.

Written by the launcher as soon as every child is up and rewritten on every change; replaced
atomically (write, then rename), so a reader never sees half a file::

    {"scenario": ..., "clock": ..., "run_dir": ..., "launcher_pid": ...,
     "sim": {"pid": ..., "state": "running|dead|restarted|stopped", "cmd": [...]},
     "zenoh": {"endpoints": [...], "prefix": ...},
     "vehicles": [{"sysid": 1, "pid": ..., "state": "running|dead|restarted|stopped",
                   "vehicle_state": "waiting|initialising|active|sim_lost|null",
                   "mavlink_port": null, "cmd": [...]}, ...]}

``cmd`` is the argv that starts that process again, unchanged (absolute paths). ``restarted``:
started again by the launcher (``--restart``), or by hand with ``cmd`` and adopted (its ``pid`` is
then the hand-started process's). ``stopped``: stopped with the fleet, in the manifest the
launcher writes last, once no process of the fleet runs.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from enum import Enum
from pathlib import Path

FILE_NAME = "fleet.json"


class ProcessState(Enum):
    RUNNING = "running"
    DEAD = "dead"
    RESTARTED = "restarted"
    STOPPED = "stopped"  # stopped with the fleet: the manifest of a fleet that is no longer up


@dataclass
class ProcessEntry:
    pid: int
    state: str
    cmd: list[str]


@dataclass
class VehicleEntry(ProcessEntry):
    sysid: int
    vehicle_state: str | None = None
    mavlink_port: int | None = None


@dataclass
class Manifest:
    scenario: str
    clock: str
    run_dir: str
    launcher_pid: int
    sim: ProcessEntry
    zenoh: dict[str, object]
    vehicles: list[VehicleEntry]

    def write(self, run_dir: Path) -> Path:
        path = Path(run_dir) / FILE_NAME
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(asdict(self), indent=2))
        os.replace(tmp, path)
        return path


def read_manifest(run_dir: Path) -> dict[str, object]:
    """The manifest of the fleet running in ``run_dir`` (raises OSError / ValueError if unreadable)."""
    data = json.loads((Path(run_dir) / FILE_NAME).read_text())
    if not isinstance(data, dict) or "vehicles" not in data:
        raise ValueError(f"{Path(run_dir) / FILE_NAME}: not a fleet manifest")
    return data
