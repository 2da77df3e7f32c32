"""Mission transfer times against a vehicle: ``python -m gcs.bench --connect ENDPOINT [--items 100]``.

Uploads ``--items`` waypoints (a line north of the vehicle's position, at ``--depth`` m) and
downloads them again, ``--repeat`` times, and prints the median of each in ms; checks the download
equals the upload (but for the current item: a vehicle flying a mission moves it). It replaces the
vehicle's mission (and clears it at the end).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace

import gcs  # noqa: F401
from gcs.connection import GroundStation
from gcs.errors import GcsError
from gcs.mission_files import renumber, waypoint


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gcs.bench", description=__doc__.splitlines()[0])
    p.add_argument("--connect", required=True, metavar="ENDPOINT")
    p.add_argument("--sysid", type=int, default=None)
    p.add_argument("--items", type=int, default=100)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--depth", type=float, default=5.0)
    args = p.parse_args(argv)
    try:
        with GroundStation([args.connect]) as g:
            found = g.wait_for_vehicles(None if args.sysid is None else [args.sysid], timeout=10)
            sysid = args.sysid if args.sysid is not None else min(found)
            h = g.vehicle(sysid)
            g.wait_for(lambda vs: vs[sysid].lat is not None, timeout=2)
            info = h.info
            lat, lon = (info.lat, info.lon) if info.lat is not None and info.lon is not None else (0.0, 0.0)
            items = [waypoint(i, lat + 1e-5 * (i + 1), lon, args.depth) for i in range(args.items)]
            ups, downs = [], []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                h.upload_mission(items)
                t1 = time.perf_counter()
                back = h.download_mission()
                t2 = time.perf_counter()
                sent = [replace(it, current=0) for it in renumber(items)]
                if [replace(it, current=0) for it in back] != sent:
                    print("download differs from the upload", file=sys.stderr)
                    return 1
                ups.append(t1 - t0)
                downs.append(t2 - t1)
            h.clear_mission()
    except GcsError as e:
        print(f"gcs.bench: error: {e}", file=sys.stderr)
        return 1
    print(f"vehicle {sysid} ({info.autopilot_name} {info.type_name}), {args.items} items, median of "
          f"{args.repeat}: upload {statistics.median(ups) * 1e3:.0f} ms, download "
          f"{statistics.median(downs) * 1e3:.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
