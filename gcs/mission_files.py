"""Missions as the ground station holds them, and the three file formats it reads and writes.

:class:`~common.mavlink.mission_item.MissionItem` (the vocabulary the vehicle shares) is one
MISSION_ITEM_INT: x/y integers (degE7 for a position in a global frame), z metres up (negative
below the sea surface: depth = -z), parameters 1-4 float32 as they travel; the files hold x/y as
that module converts them (degrees for a global position), so an item read from a file equals
the item downloaded after uploading it.

:class:`MissionPlan` is a mission plus an optional planned home position. The items are numbered
as a non-ArduPilot vehicle stores them: item 0 is the first waypoint. An ArduPilot vehicle keeps
its home position at seq 0, so :meth:`MissionPlan.for_vehicle` puts the home in front for it
(QGroundControl's rule) and :meth:`MissionPlan.from_vehicle` takes it off again.

Formats (:func:`read_mission`, :func:`write_mission`; by content, then by extension):

``.plan``  QGroundControl's JSON: ``fileType: "Plan"``, ``mission.items`` of ``SimpleItem``
           (``command``, ``frame``, seven ``params`` with null for NaN, ``autoContinue``,
           ``doJumpId``) and ``mission.plannedHomePosition`` ``[lat, lon, alt]``. DO_JUMP's
           param 1 names a ``doJumpId``, as QGroundControl writes it. The older SimpleItem form
           QGroundControl also reads -- four ``params`` and ``coordinate`` ``[lat, lon, alt]`` --
           is read too. ``ComplexItem`` (surveys) is refused with its index.
``.waypoints`` (or ``.txt``, ``.wpl``: any file starting ``QGC WPL 110``)  tab-separated
           ``seq current frame command p1 p2 p3 p4 lat lon alt autocontinue``. Line 0 is the
           home position, as QGroundControl reads a 110 file (ArduPilot writes its home there,
           and MAVProxy writes what the vehicle holds); ``keep_seq0=True`` reads it as the first
           item instead (a file written by a tool that numbers the first waypoint 0).
``.csv``   ``lat,lon,depth[,speed]`` per waypoint (``#`` comments): a NAV_WAYPOINT in
           MAV_FRAME_GLOBAL_INT at ``z = -depth``, preceded by a DO_CHANGE_SPEED when the speed
           column changes. An optional header line (its first cell not a number) names the
           columns, in any order (``latitude``, ``longitude``/``lng`` also); any other name is
           refused. Only missions of those two commands can be written as CSV.

What an AUV cannot fly is refused with the item and the reason (:func:`check_flyable`): take-off,
landing, camera and mount commands (:data:`UNFLYABLE`), and a position above the sea surface (z > 0;
the home line of a WPL file, ArduPilot's home on land, is not checked).

A file with nothing but whitespace reads as a mission without items. Writing takes the format
from the extension, which must be ``.plan``, ``.waypoints`` or ``.csv`` (:func:`write_format`).

Every reading error is a :class:`MissionFileError` naming the file and the line (text formats) or
the JSON field (``mission.items[3].params``).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.mission_item import MissionItem, f32

WPL_HEADER = "QGC WPL 110"
FORMATS = ("plan", "wpl", "csv")

CSV_FRAME = mavlink.MAV_FRAME_GLOBAL_INT
_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
_JUMP = mavlink.MAV_CMD_DO_JUMP
#: What a .plan's command and frame must fit (MISSION_ITEM_INT's uint16 command, uint8 frame).
_FIELD_RANGE = {"command": (0, 0xFFFF), "frame": (0, 0xFF)}


class MissionFileError(ValueError):
    """A mission file that cannot be read or written; ``str()`` is one line with the file and where."""


def f32_text(value: float) -> str:
    """The shortest decimal text that reads back as the same float32 (``nan`` for NaN)."""
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    for digits in range(6, 10):
        text = f"{value:.{digits}g}"
        if f32(float(text)) == value:
            return text
    return repr(value)


def waypoint(seq: int, lat: float, lon: float, depth: float, *, frame: int = CSV_FRAME) -> MissionItem:
    """A NAV_WAYPOINT at ``depth`` m below the surface (hold 0 s, the vehicle's acceptance radius,
    heading unchanged)."""
    return MissionItem.from_degrees(seq, frame, _WAYPOINT, [0.0, 0.0, 0.0, math.nan, lat, lon, -depth])


def change_speed(seq: int, speed: float) -> MissionItem:
    """A DO_CHANGE_SPEED to ``speed`` m/s through the water (throttle unchanged)."""
    return MissionItem(seq, mavlink.MAV_FRAME_MISSION, _SPEED, 0, 1, mavlink.SPEED_TYPE_AIRSPEED, speed, -1.0,
                       0.0)


def renumber(items: Iterable[MissionItem]) -> list[MissionItem]:
    """The items with seq 0..n-1 and exactly one ``current`` (the first marked one, else item 0):
    MAVSDK's vehicles refuse an upload without exactly one current item."""
    out = [replace(it, seq=i) for i, it in enumerate(items)]
    marked = next((i for i, it in enumerate(out) if it.current == 1), 0)
    return [replace(it, current=int(i == marked)) for i, it in enumerate(out)]


def _shift_jumps(items: Sequence[MissionItem], delta: int) -> list[MissionItem]:
    return [replace(it, param1=it.param1 + delta) if it.command == _JUMP else it for it in items]


@dataclass
class MissionPlan:
    """A mission (item 0 = first waypoint) and the planned home position, if known.

    Attributes
    ----------
    items : list of MissionItem
    home : MissionItem or None
        The home position as a NAV_WAYPOINT in MAV_FRAME_GLOBAL (what ArduPilot stores at seq 0).
    """

    items: list[MissionItem] = field(default_factory=list)
    home: MissionItem | None = None

    def for_vehicle(self, autopilot: int) -> list[MissionItem]:
        """The items to upload to a vehicle whose HEARTBEAT says ``autopilot``: with the home at
        seq 0 for ArduPilot (DO_JUMP targets shifted by one), as they are for any other."""
        if autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return renumber(self.items)
        home = self.home or MissionItem(0, mavlink.MAV_FRAME_GLOBAL, _WAYPOINT)
        return renumber([replace(home, current=0), *_shift_jumps(self.items, 1)])

    @classmethod
    def from_vehicle(cls, items: Sequence[MissionItem], autopilot: int,
                     home: MissionItem | None = None) -> MissionPlan:
        """The plan of a downloaded mission: ArduPilot's seq 0 is its home; for any other vehicle
        ``home`` is what it reported (HOME_POSITION), if anything."""
        if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and items:
            rest = [replace(it, seq=i) for i, it in enumerate(items[1:])]
            return cls(_shift_jumps(rest, -1), replace(items[0], seq=0))
        return cls(list(items), home)


def home_item(lat: float, lon: float, alt: float) -> MissionItem:
    """The home position as ArduPilot stores it at seq 0."""
    return MissionItem.from_degrees(0, mavlink.MAV_FRAME_GLOBAL, _WAYPOINT, [0, 0, 0, 0, lat, lon, alt])


# ---- format detection -------------------------------------------------------------------------------

_EXTENSIONS = {".plan": "plan", ".json": "plan", ".waypoints": "wpl", ".wpl": "wpl", ".txt": "wpl",
               ".mission": "wpl", ".csv": "csv"}
_WRITE_EXTENSIONS = {".plan": "plan", ".waypoints": "wpl", ".csv": "csv"}


def format_of(path: Path, text: str | None = None) -> str:
    """``plan``, ``wpl`` or ``csv``: from the content when given (a WPL header or a JSON object),
    else from the extension; raises MissionFileError for neither."""
    if text is not None:
        head = text.lstrip()
        if head.startswith("QGC WPL"):
            return "wpl"
        if head.startswith("{"):
            return "plan"
    fmt = _EXTENSIONS.get(path.suffix.lower())
    if fmt is None:
        raise MissionFileError(f"{path}: unknown mission format {path.suffix!r} "
                               "(use .plan, .waypoints or .csv)")
    return fmt


def write_format(path: Path) -> str:
    """The format :func:`write_mission` writes ``path`` in; raises MissionFileError for an extension
    other than ``.plan``, ``.waypoints`` or ``.csv`` (a ``.txt`` could be anything)."""
    fmt = _WRITE_EXTENSIONS.get(path.suffix.lower())
    if fmt is None:
        what = repr(path.suffix) if path.suffix else "a file without an extension"
        raise MissionFileError(f"{path}: cannot write a mission as {what}: use .plan, .waypoints or .csv")
    return fmt


def read_mission(path: str | Path, *, keep_seq0: bool = False) -> MissionPlan:
    """The mission in ``path`` (format from its content, then its extension)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise MissionFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MissionFileError(f"{path}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    fmt = format_of(path, text)
    if not text.strip():
        return MissionPlan()
    if fmt == "plan":
        return parse_plan(text, str(path))
    if fmt == "wpl":
        return parse_wpl(text, str(path), keep_seq0=keep_seq0)
    return parse_csv(text, str(path))


def write_mission(path: str | Path, plan: MissionPlan, *, vehicle_type: int = mavlink.MAV_TYPE_SUBMARINE,
                  autopilot: int = mavlink.MAV_AUTOPILOT_GENERIC) -> str:
    """Write ``plan`` to ``path`` in the format of its extension; returns the format."""
    path = Path(path)
    fmt = write_format(path)
    if fmt == "plan":
        text = format_plan(plan, vehicle_type=vehicle_type, autopilot=autopilot)
    elif fmt == "wpl":
        text = format_wpl(plan)
    else:
        text = format_csv(plan, str(path))
    try:
        path.write_text(text)
    except OSError as e:
        raise MissionFileError(f"{path}: cannot write: {e.strerror}") from None
    return fmt


# ---- QGroundControl .plan -------------------------------------------------------------------------------


#: Commands no AUV flies (take-off and landing, camera and mount control): a file holding one is
#: refused, naming the item, rather than uploaded to be refused by the vehicle or skipped in silence.
UNFLYABLE = frozenset({
    mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_VTOL_TAKEOFF,
    mavlink.MAV_CMD_NAV_VTOL_LAND, mavlink.MAV_CMD_NAV_TAKEOFF_LOCAL, mavlink.MAV_CMD_NAV_LAND_LOCAL,
    mavlink.MAV_CMD_DO_MOUNT_CONFIGURE, mavlink.MAV_CMD_DO_MOUNT_CONTROL,
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, mavlink.MAV_CMD_DO_SET_ROI,
    mavlink.MAV_CMD_DO_SET_ROI_LOCATION,
    mavlink.MAV_CMD_DO_DIGICAM_CONFIGURE, mavlink.MAV_CMD_DO_DIGICAM_CONTROL,
    mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST, mavlink.MAV_CMD_IMAGE_START_CAPTURE,
    mavlink.MAV_CMD_IMAGE_STOP_CAPTURE, mavlink.MAV_CMD_VIDEO_START_CAPTURE,
    mavlink.MAV_CMD_VIDEO_STOP_CAPTURE,
})


def command_name(command: int) -> str:
    """MAV_CMD's name for ``command`` (``MAV_CMD_`` dropped), or its number."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"command {command}"


def check_flyable(item: MissionItem, where: str) -> None:
    """Refuse (MissionFileError naming ``where``) a command no AUV flies, or a position above the sea
    surface (z > 0: a Shoal vehicle's z is minus its depth)."""
    if item.command in UNFLYABLE:
        raise MissionFileError(f"{where}: {command_name(item.command)} ({item.command}) cannot be flown by "
                               "an underwater vehicle: remove it from the mission")
    if item.is_global and item.z > 0.0:
        raise MissionFileError(f"{where}: {command_name(item.command)} at altitude {item.z:g} m is above the "
                               "sea surface: give positions as z = -depth (0 or below)")


def _number(value: Any, where: str, *, integer: bool = False, nullable: bool = False) -> float:
    if value is None and nullable:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        kind = "an integer" if integer else "a number"
        raise MissionFileError(f"{where}: expected {kind}, got {json.dumps(value)}")
    if integer and value != int(value):
        raise MissionFileError(f"{where}: expected an integer, got {value}")
    return float(value)


def parse_plan(text: str, name: str = "<plan>") -> MissionPlan:
    """A QGroundControl ``.plan`` document."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise MissionFileError(f"{name}: line {e.lineno}: not JSON: {e.msg}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise MissionFileError(f"{name}: fileType: expected \"Plan\" (a QGroundControl plan)")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise MissionFileError(f"{name}: mission: missing or not an object")
    raw_items = mission.get("items")
    if not isinstance(raw_items, list):
        raise MissionFileError(f"{name}: mission.items: missing or not a list")
    entries: list[tuple[int, int, int, list[float], int, int | None]] = []
    for i, raw in enumerate(raw_items):
        where = f"{name}: mission.items[{i}]"
        if not isinstance(raw, dict):
            raise MissionFileError(f"{where}: not an object")
        kind = raw.get("type")
        if kind == "ComplexItem":
            raise MissionFileError(f"{where}: a ComplexItem ({raw.get('complexItemType', '?')}) cannot be "
                                   "flown as is: convert it to waypoints in QGroundControl")
        if kind != "SimpleItem":
            raise MissionFileError(f"{where}.type: expected \"SimpleItem\", got {json.dumps(kind)}")
        command = int(_number(raw.get("command"), f"{where}.command", integer=True))
        frame = int(_number(raw.get("frame"), f"{where}.frame", integer=True))
        for key, value in (("command", command), ("frame", frame)):
            lo, hi = _FIELD_RANGE[key]
            if not lo <= value <= hi:
                raise MissionFileError(f"{where}.{key}: expected {lo}..{hi}, got {value}")
        params = raw.get("params")
        coordinate = raw.get("coordinate")
        if coordinate is not None:
            # The older SimpleItem form QGroundControl still reads (its own test plans use it):
            # params 1-4, and x/y/z as "coordinate" [lat, lon, alt].
            if not isinstance(params, list) or len(params) != 4:
                raise MissionFileError(f"{where}.params: expected a list of 4 numbers with \"coordinate\" "
                                       "(null for none)")
            if not isinstance(coordinate, list) or len(coordinate) != 3:
                raise MissionFileError(f"{where}.coordinate: expected [lat, lon, alt]")
            p = [_number(v, f"{where}.params[{k}]", nullable=True) for k, v in enumerate(params)]
            p += [_number(v, f"{where}.coordinate[{k}]") for k, v in enumerate(coordinate)]
        elif not isinstance(params, list) or len(params) != 7:
            raise MissionFileError(f"{where}.params: expected a list of 7 numbers (null for none), or 4 "
                                   "with a \"coordinate\"")
        else:
            p = [_number(v, f"{where}.params[{k}]", nullable=True) for k, v in enumerate(params)]
        auto = raw.get("autoContinue", True)
        if not isinstance(auto, bool):
            raise MissionFileError(f"{where}.autoContinue: expected true or false")
        jump_id = raw.get("doJumpId")
        jid = None if jump_id is None else int(_number(jump_id, f"{where}.doJumpId", integer=True))
        entries.append((i, frame, command, p, int(auto), jid))
    by_jump_id = {jid: i for i, _f, _c, _p, _a, jid in entries if jid is not None}
    items = []
    for i, frame, command, raw_params, auto, _jid in entries:
        p = raw_params
        if command == _JUMP:
            target = by_jump_id.get(int(p[0]))
            if target is None:
                raise MissionFileError(f"{name}: mission.items[{i}].params[0]: DO_JUMP to doJumpId "
                                       f"{p[0]:g}, which no item has")
            p = [float(target), *p[1:]]
        try:
            item = MissionItem.from_degrees(i, frame, command, p, autocontinue=auto)
        except ValueError as e:
            raise MissionFileError(f"{name}: mission.items[{i}].params: {e}") from None
        check_flyable(item, f"{name}: mission.items[{i}]")
        items.append(item)
    home = None
    hp = mission.get("plannedHomePosition")
    if hp is not None:
        if not isinstance(hp, list) or len(hp) != 3:
            raise MissionFileError(f"{name}: mission.plannedHomePosition: expected [lat, lon, alt]")
        lat, lon, alt = (_number(v, f"{name}: mission.plannedHomePosition[{k}]") for k, v in enumerate(hp))
        home = home_item(lat, lon, alt)
    return MissionPlan(items, home)


def _json_number(v: float) -> float | int | None:
    """A float32 value for JSON: null for NaN, an int when integral, else its shortest text."""
    if math.isnan(v):
        return None
    if math.isinf(v):
        return v
    if v == int(v) and abs(v) < 2**53:
        return int(v)
    return float(f32_text(v))


def format_plan(plan: MissionPlan, *, vehicle_type: int = mavlink.MAV_TYPE_SUBMARINE,
                autopilot: int = mavlink.MAV_AUTOPILOT_GENERIC) -> str:
    """``plan`` as a QGroundControl ``.plan`` document (doJumpId = index + 1, as QGroundControl)."""
    out = []
    for i, it in enumerate(plan.items):
        p = it.params7()
        if it.command == _JUMP:
            p[0] = p[0] + 1  # a seq -> that item's doJumpId
        params = [_json_number(v) if k not in (4, 5) or not it.is_global else
                  (None if math.isnan(v) else round(v, 7)) for k, v in enumerate(p)]
        out.append({"autoContinue": bool(it.autocontinue), "command": it.command, "doJumpId": i + 1,
                    "frame": it.frame, "params": params, "type": "SimpleItem"})
    if plan.home is not None:
        home = [round(plan.home.lat, 7), round(plan.home.lon, 7), _json_number(plan.home.z)]
    else:
        first = next((it for it in plan.items if it.is_global and it.has_location), None)
        home = [round(first.lat, 7), round(first.lon, 7), 0] if first else [0, 0, 0]
    doc = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "shoal-gcs",
        "mission": {"cruiseSpeed": 1.5, "firmwareType": autopilot, "globalPlanAltitudeMode": 1,
                    "hoverSpeed": 1.0, "items": out, "plannedHomePosition": home,
                    "vehicleType": vehicle_type, "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    return json.dumps(doc, indent=4) + "\n"


# ---- QGC WPL 110 ------------------------------------------------------------------------------------------


def parse_wpl(text: str, name: str = "<wpl>", *, keep_seq0: bool = False) -> MissionPlan:
    """A ``QGC WPL 110`` file; line 0 is the home position unless ``keep_seq0``."""
    lines = text.splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        raise MissionFileError(f"{name}: line 1: expected the header {WPL_HEADER!r}")
    items: list[MissionItem] = []
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cols = line.split("\t") if "\t" in line else line.split()
        cols = [c.strip() for c in cols]
        if len(cols) != 12:
            raise MissionFileError(f"{name}: line {lineno}: expected 12 tab-separated columns "
                                   f"(seq current frame command p1 p2 p3 p4 lat lon alt autocontinue), "
                                   f"got {len(cols)}")
        try:
            seq, current, frame, command = (int(c) for c in cols[:4])
        except ValueError:
            raise MissionFileError(f"{name}: line {lineno}: seq, current, frame and command must be "
                                   "integers") from None
        try:
            p = [float(c) for c in cols[4:11]]
        except ValueError as e:
            raise MissionFileError(f"{name}: line {lineno}: {e}") from None
        try:
            auto = int(float(cols[11]))
        except ValueError:
            raise MissionFileError(f"{name}: line {lineno}: autocontinue must be 0 or 1") from None
        if seq != len(items):
            raise MissionFileError(f"{name}: line {lineno}: seq {seq}, expected {len(items)}")
        try:
            item = MissionItem.from_degrees(seq, frame, command, p, current=current, autocontinue=auto)
        except ValueError as e:
            raise MissionFileError(f"{name}: line {lineno}: {e}") from None
        if seq > 0 or keep_seq0:  # line 0 is the home (ArduPilot's: its altitude is the ground's)
            check_flyable(item, f"{name}: line {lineno} (seq {seq})")
        items.append(item)
    if keep_seq0 or not items:
        return MissionPlan(items)
    rest = [replace(it, seq=i) for i, it in enumerate(items[1:])]
    if any(it.command == _JUMP and it.param1 < 1 for it in rest):
        raise MissionFileError(f"{name}: a DO_JUMP targets seq 0, the home position")
    return MissionPlan(_shift_jumps(rest, -1), items[0])


def _wpl_line(it: MissionItem) -> str:
    p = it.params7()
    xy = [f"{v:.8f}" if it.is_global else f32_text(v) for v in p[4:6]]
    cols = [str(it.seq), str(it.current), str(it.frame), str(it.command), *(f32_text(v) for v in p[:4]), *xy,
            f32_text(p[6]), str(it.autocontinue)]
    return "\t".join(cols)


def format_wpl(plan: MissionPlan) -> str:
    """``plan`` as ``QGC WPL 110`` (home at line 0: the plan's, else zeros; the items from seq 1)."""
    home = plan.home or MissionItem(0, mavlink.MAV_FRAME_GLOBAL, _WAYPOINT)
    items = [replace(home, seq=0, current=0), *(replace(it, seq=i + 1) for i, it in
                                                enumerate(_shift_jumps(plan.items, 1)))]
    return "\n".join([WPL_HEADER, *(_wpl_line(it) for it in items)]) + "\n"


# ---- CSV lat,lon,depth[,speed] ----------------------------------------------------------------------------


CSV_COLUMNS = ("lat", "lon", "depth", "speed")
CSV_HEADER = "lat,lon,depth[,speed]"
_CSV_NAMES = {"lat": "lat", "latitude": "lat", "lon": "lon", "longitude": "lon", "lng": "lon",
              "depth": "depth", "speed": "speed"}


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _csv_header(cells: list[str], where: str) -> tuple[str, ...]:
    """The columns a CSV header line names, in its order; MissionFileError for any other name."""
    columns = []
    for cell in cells:
        column = _CSV_NAMES.get(cell.lower())
        if column is None:
            raise MissionFileError(f"{where}: unknown column {cell!r} in the header: expected {CSV_HEADER} "
                                   "(in any order)")
        if column in columns:
            raise MissionFileError(f"{where}: column {column!r} twice in the header")
        columns.append(column)
    absent = [c for c in CSV_COLUMNS[:3] if c not in columns]
    if absent:
        raise MissionFileError(f"{where}: the header has no {', '.join(absent)} column: expected "
                               f"{CSV_HEADER} (in any order)")
    return tuple(columns)


def parse_csv(text: str, name: str = "<csv>") -> MissionPlan:
    """Waypoints from ``lat,lon,depth[,speed]`` rows (see the module docstring)."""
    items: list[MissionItem] = []
    speed: float | None = None
    rows = csv.reader(io.StringIO(text))
    columns: tuple[str, ...] = CSV_COLUMNS
    expected = CSV_HEADER
    first_data = True
    for lineno, row in enumerate(rows, start=1):
        cells = [c.strip() for c in row]
        if not cells or not any(cells) or cells[0].startswith("#"):
            continue
        if first_data and not _is_number(cells[0]):
            first_data = False
            named = _csv_header(cells, f"{name}: line {lineno}")
            if named != CSV_COLUMNS[:len(named)]:  # in the usual order the speed column stays optional
                columns, expected = named, ",".join(named)
            continue
        first_data = False
        while cells and cells[-1] == "" and len(cells) > 3:
            cells.pop()
        # A row may leave out the trailing cells of the optional speed column only.
        if len(cells) > len(columns) or any(c != "speed" for c in columns[len(cells):]):
            raise MissionFileError(f"{name}: line {lineno}: expected {expected}, got {len(cells)} fields")
        value = dict(zip(columns, cells, strict=False))
        try:
            lat, lon, depth = (float(value[c]) for c in CSV_COLUMNS[:3])
            row_speed = float(value["speed"]) if value.get("speed") else None
        except ValueError as e:
            raise MissionFileError(f"{name}: line {lineno}: {e}") from None
        if not -90.0 <= lat <= 90.0:
            raise MissionFileError(f"{name}: line {lineno}: latitude {lat} outside [-90, 90]")
        if not -180.0 <= lon <= 180.0:
            raise MissionFileError(f"{name}: line {lineno}: longitude {lon} outside [-180, 180]")
        if not (math.isfinite(depth) and depth >= 0.0):
            raise MissionFileError(f"{name}: line {lineno}: depth {depth} must be >= 0 m (below the surface)")
        if row_speed is not None:
            if not (math.isfinite(row_speed) and row_speed > 0.0):
                raise MissionFileError(f"{name}: line {lineno}: speed {row_speed} must be > 0 m/s")
            try:
                if speed is None or f32(row_speed) != f32(speed):
                    items.append(change_speed(len(items), row_speed))
                    speed = row_speed
            except ValueError as e:  # beyond float32, or beyond a mission's uint16 seq
                raise MissionFileError(f"{name}: line {lineno}: speed {row_speed:g}: {e}") from None
        try:
            items.append(waypoint(len(items), lat, lon, depth))
        except ValueError as e:  # more items than a mission's uint16 seq holds
            raise MissionFileError(f"{name}: line {lineno}: {e}") from None
    return MissionPlan(items)


def format_csv(plan: MissionPlan, name: str = "<csv>") -> str:
    """``plan`` as ``lat,lon,depth,speed`` rows (speed empty until a DO_CHANGE_SPEED sets one)."""
    lines = ["lat,lon,depth,speed"]
    speed = ""
    for it in plan.items:
        if it.command == _SPEED:
            speed = f32_text(it.param2) if it.param2 > 0 else speed
            continue
        defaults = (it.param1 == it.param2 == it.param3 == 0.0
                    and (math.isnan(it.param4) or it.param4 == 0.0))
        if it.command != _WAYPOINT or not it.is_global or not defaults:
            entry = mavlink.enums["MAV_CMD"].get(it.command)
            what = entry.name if entry is not None else f"command {it.command}"
            raise MissionFileError(f"{name}: item {it.seq} ({what}, frame {it.frame}, params "
                                   f"{it.param1:g} {it.param2:g} {it.param3:g} {it.param4:g}) has no CSV "
                                   "form: write .plan or .waypoints")
        lines.append(f"{it.lat:.7f},{it.lon:.7f},{f32_text(-it.z if it.z else 0.0)},{speed}")
    return "\n".join(lines) + "\n"
