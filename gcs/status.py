"""The status table: one row per vehicle, as JSON and as a rich table, and the formation's spread."""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from typing import Any

from rich.table import Table

from gcs.vehicle_info import VehicleInfo

EARTH_RADIUS = 6_371_008.8  # m, mean radius
COLUMNS = ("sysid", "type", "mode", "armed", "lat", "lon", "depth", "speed", "heading", "battery", "mission",
           "status", "link")


def _round(v: float | None, digits: int) -> float | None:
    return None if v is None else round(v, digits)


def row(v: VehicleInfo, now: float | None = None) -> dict[str, Any]:
    """The status of one vehicle (units: deg, m, m/s, %, s; None where unknown)."""
    now = time.monotonic() if now is None else now
    text = next((t for _at, sev, t in reversed(v.statustexts) if sev <= 4), None)  # WARNING or worse
    return {
        "sysid": v.sysid, "type": v.type_name, "autopilot": v.autopilot_name, "mode": v.mode,
        "mode_style": v.mode_style.value, "armed": v.armed,
        "lat": _round(v.lat, 7), "lon": _round(v.lon, 7), "depth": _round(v.depth, 2),
        "speed": _round(v.speed, 2), "heading": _round(v.heading, 1), "battery": v.battery,
        "mission_seq": v.mission_seq, "mission_count": v.mission_count,
        "system_status": v.status_name, "failsafe": v.failsafe, "last_warning": text,
        "nearest_obstacle": _round(v.distance, 1) if v.distance_seen else None,
        "link_age": round(v.link_age(now), 2),
    }


def distance(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance, m (haversine)."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS * math.asin(min(1.0, math.sqrt(a)))


def spread(vehicles: Iterable[VehicleInfo]) -> float | None:
    """The formation's spread: the largest horizontal distance between two vehicles with a fix, m
    (None with fewer than two)."""
    fixes = [(v.lat, v.lon) for v in vehicles if v.lat is not None and v.lon is not None]
    if len(fixes) < 2:
        return None
    return max(distance(a[0], a[1], b[0], b[1]) for i, a in enumerate(fixes) for b in fixes[i + 1:])


def _fmt(v: Any, spec: str = "", unit: str = "") -> str:
    if v is None:
        return "-"
    return f"{v:{spec}}{unit}"


def _mission(r: dict[str, Any]) -> str:
    if r["mission_count"] == 0:
        return "none"
    if r["mission_seq"] is None and r["mission_count"] is None:
        return "-"
    return f"{_fmt(r['mission_seq'])}/{_fmt(r['mission_count'])}"


def _status(r: dict[str, Any]) -> str:
    if r["failsafe"]:
        return f"FAILSAFE {r['system_status']}" + (f": {r['last_warning']}" if r["last_warning"] else "")
    return str(r["system_status"])


def table(rows: Sequence[dict[str, Any]], *, watch: bool = False, title: str | None = None) -> Table:
    """The rows as a rich table (``watch`` adds the nearest obstacle return)."""
    t = Table(title=title, title_justify="left", expand=False)
    headers = list(COLUMNS)
    if watch:
        headers.insert(headers.index("status"), "obstacle")
    for h in headers:
        numeric = h in ("sysid", "lat", "lon", "depth", "speed", "heading", "battery", "link", "obstacle")
        t.add_column(h, justify="right" if numeric else "left", no_wrap=True)
    for r in rows:
        depth = None if r["depth"] is None else (0.0 if abs(r["depth"]) < 0.05 else r["depth"])  # no "-0.0"
        heading = None if r["heading"] is None else round(r["heading"]) % 360
        cells = [str(r["sysid"]), r["type"], r["mode"], "yes" if r["armed"] else "no", _fmt(r["lat"], ".6f"),
                 _fmt(r["lon"], ".6f"), _fmt(depth, ".1f", " m"), _fmt(r["speed"], ".2f", " m/s"),
                 _fmt(heading, "d", "°"), _fmt(r["battery"], "d", " %"), _mission(r), _status(r),
                 f"{r['link_age']:.1f} s"]
        if watch:
            obstacle = "none" if r["nearest_obstacle"] is None else f"{r['nearest_obstacle']:.1f} m"
            cells.insert(headers.index("obstacle"), obstacle)
        style = "red" if r["failsafe"] or r["link_age"] > 3.0 else None
        t.add_row(*cells, style=style)
    return t
