"""A vehicle's parameters: the values a ground station lists, reads and sets (MAVLink PARAM_*).

Each parameter has an ArduPilot-style name of at most 16 characters, a MAVLink type (REAL32 or
INT32), a default taken from the scenario, and a range; a set outside the range, or of an unknown
name, is refused (the caller answers with the old value and a STATUSTEXT). Values that differ from
the defaults are kept in ``RUN/params-<sysid>.json``, so a vehicle restarted in the same run keeps
them. What a parameter does is applied by the vehicle through :attr:`ParamTable.on_change`; this
module only keeps the table.

A parameter with an ArduSub name means what it means in ArduSub: ``FS_GCS_ENABLE`` 0 disabled,
1 warn only, 2 disarm, 3 enter depth hold, 4 enter surface; ``FS_BATT_ENABLE`` 0 disabled, 1 warn
only, 2 disarm, 3 enter surface; ``BATT_CAPACITY`` in mAh (the simulated pack's energy is that
charge at its nominal voltage, :data:`BATT_NOMINAL_V`); ``FS_EKF_THRESH`` on ArduSub's variance
scale (0 disabled, 0.6 strict, 0.8 default, 1.0 relaxed). Where Shoal's meaning has no ArduSub
counterpart the name is Shoal's own, ``SH_...``: ``SH_EKF_SIGMA``, the position 1-sigma (m) above
which the estimator failsafe fires (and below half of which arming is allowed).

Earlier versions (a params file without ``"_format": 2``) named the sigma ``FS_EKF_THRESH``, kept
``BATT_CAPACITY`` in Wh and numbered the failsafe actions 0 off, 1 warn, 2 hold, 3 surface. Such a
file is read and converted (:data:`FORMAT`); :attr:`ParamTable.converted` says what changed, one line
per parameter, for the vehicle to announce (STATUSTEXT) and the file is rewritten.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from common.scenario import FormationShape, Scenario

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32

FORMAT = 2  #: the params file format written; files without it are converted (module docstring)
BATT_NOMINAL_V = 29.6  #: V, the pack's nominal voltage: mid-way between empty and full (battery.py)


def capacity_wh(mah: float) -> float:
    """The energy of a ``BATT_CAPACITY`` of ``mah`` mAh at :data:`BATT_NOMINAL_V`, Wh."""
    return mah * BATT_NOMINAL_V / 1000.0


#: Formation shapes by their parameter value (FORM_SHAPE).
SHAPES = (FormationShape.LINE, FormationShape.COLUMN, FormationShape.WEDGE)


@dataclass(frozen=True)
class ParamSpec:
    name: str  # <= 16 characters
    kind: int  # REAL32 or INT32
    default: float
    lo: float
    hi: float
    doc: str  # meaning and unit

    def accepts(self, value: float) -> bool:
        if not math.isfinite(value) or not self.lo <= value <= self.hi:
            return False
        return self.kind != INT32 or value == int(value)


def vehicle_params(scenario: Scenario) -> list[ParamSpec]:
    """The parameter table of a vehicle of ``scenario``, defaults from the scenario."""
    c, f = scenario.controller, scenario.formation
    r = REAL32
    specs = [
        ParamSpec("APF_KAPPA", r, c.kappa, 1e-4, 10.0, "attractive coefficient kappa, eq. 25, m/s^2"),
        ParamSpec("APF_LAMBDA", r, c.lam, 1e-3, 100.0, "lambda of eq. 25, m"),
        ParamSpec("APF_GAMMA", r, c.gamma, 0.0, 100.0, "repulsive coefficient gamma, eq. 19"),
        ParamSpec("APF_REP_K", r, c.repulsion_k, 0.0, 10.0, "repulsion intensity K, eq. 19, 1/m^2"),
        ParamSpec("APF_INFL_RAD", r, c.influence_radius, 1.0, 200.0, "influence radius d, eq. 19, m"),
        ParamSpec("APF_AUX_K", r, c.k_o, 0.0, 10.0, "auxiliary-field gain k_o, eq. 21"),
        ParamSpec("CNS_KP", r, c.k_p, 0.0, 10.0, "consensus position gain K_1, eq. 33, 1/s^2"),
        ParamSpec("CNS_KV", r, c.k_v, 0.0, 10.0, "consensus velocity gain K_2, eq. 33, 1/s"),
        ParamSpec("CTL_SPEED", r, c.cruise_speed, 0.1, 3.0, "cruise speed, m/s"),
        ParamSpec("CTL_SPEED_MAX", r, c.max_speed, 0.1, 3.0, "largest commanded speed, m/s"),
        ParamSpec("CTL_SEP_RAD", r, c.separation_radius, 0.0, 50.0, "neighbour repulsion range, m"),
        ParamSpec("FORM_SHAPE", INT32, float(SHAPES.index(f.shape)), 0, len(SHAPES) - 1,
                  "formation shape: 0 line, 1 column, 2 wedge"),
        ParamSpec("FORM_SPACING", r, f.spacing, 1.0, 200.0, "formation spacing, m"),
        ParamSpec("FS_GCS_ENABLE", INT32, 0, 0, 4,
                  "ground-station loss (ArduSub): 0 off, 1 warn, 2 disarm, 3 depth hold, 4 surface"),
        ParamSpec("FS_GCS_TIMEOUT", r, 5.0, 0.5, 600.0, "s without a ground-station heartbeat"),
        ParamSpec("FS_BATT_ENABLE", INT32, 3, 0, 3,
                  "low battery (ArduSub): 0 off, 1 warn, 2 disarm, 3 surface"),
        ParamSpec("FS_EKF_THRESH", r, 0.8, 0.0, 1.0,
                  "EKF failsafe (ArduSub scale): velocity and position variance at or above which it "
                  "surfaces; 0 off"),
        ParamSpec("SH_EKF_SIGMA", r, 10.0, 0.5, 1000.0,
                  "estimator divergence: position 1-sigma above which the vehicle surfaces, m"),
        ParamSpec("BATT_CAPACITY", r, 1000.0 * 1000.0 / BATT_NOMINAL_V, 10.0, 1e7,
                  "battery capacity, mAh (at BATT_NOMINAL_V)"),
        ParamSpec("BATT_LOW_PCT", r, 15.0, 0.0, 100.0, "low-battery failsafe threshold, %"),
        ParamSpec("BATT_HOTEL_W", r, 15.0, 0.0, 1000.0, "electrical load besides propulsion, W"),
        ParamSpec("MIS_AUTOSTART", INT32, 0, 0, 1,
                  "1: start the mission (AUTO) as soon as the vehicle is armed with one loaded"),
        ParamSpec("MAV_MODE_ENC", INT32, 0, 0, 1, "HEARTBEAT custom_mode spelling: 0 ArduSub, 1 PX4"),
        ParamSpec("SR_POSITION", r, 10.0, 0.0, 50.0, "GLOBAL/LOCAL_POSITION rate, Hz"),
        ParamSpec("SR_ATTITUDE", r, 10.0, 0.0, 50.0, "ATTITUDE rate, Hz"),
        ParamSpec("SR_EXTRA", r, 2.0, 0.0, 50.0, "VFR_HUD, NAV_CONTROLLER_OUTPUT, pressure, range rate, Hz"),
        ParamSpec("SR_STATUS", r, 1.0, 0.0, 50.0, "SYS_STATUS, BATTERY, MISSION_CURRENT rate, Hz"),
    ]
    return specs


class ParamTable:
    """Names, values and persistence of a vehicle's parameters (order fixed: ``param_index``)."""

    def __init__(self, specs: list[ParamSpec], path: Path | None = None) -> None:
        self.specs = specs
        self.index = {s.name: i for i, s in enumerate(specs)}
        self.values = [float(s.default) for s in specs]
        self.path = path
        self.on_change: Callable[[str, float], None] | None = None
        #: What converting an earlier version's file changed, one line a parameter (module docstring).
        self.converted: list[str] = []
        if path is not None and path.exists():
            self._load(path)

    def _load(self, path: Path) -> None:
        """Values saved by an earlier process of this vehicle; unknown or invalid entries are skipped."""
        try:
            saved = json.loads(path.read_text())
        except (OSError, ValueError):
            return
        if not isinstance(saved, dict):
            return
        if saved.pop("_format", None) != FORMAT:
            saved = self._convert(saved)
        for name, value in saved.items():
            i = self.index.get(name)
            if i is not None and isinstance(value, int | float) and self.specs[i].accepts(float(value)):
                self.values[i] = float(value)
        if self.converted:
            self._save()

    def _convert(self, saved: dict[str, object]) -> dict[str, object]:
        """An earlier version's values in today's names and units (module docstring)."""
        out = dict(saved)
        old_actions = {2: (3, "depth hold (ArduSub has no position hold)"), 3: (4, "surface")}
        sigma = out.pop("FS_EKF_THRESH", None)
        if isinstance(sigma, int | float):
            out["SH_EKF_SIGMA"] = sigma
            self.converted.append(f"FS_EKF_THRESH {sigma:g} m is now SH_EKF_SIGMA "
                                  "(FS_EKF_THRESH is ArduSub's variance)")
        wh = out.get("BATT_CAPACITY")
        if isinstance(wh, int | float):
            out["BATT_CAPACITY"] = round(wh * 1000.0 / BATT_NOMINAL_V, 1)
            self.converted.append(f"BATT_CAPACITY {wh:g} Wh is now {out['BATT_CAPACITY']:g} mAh")
        gcs = out.get("FS_GCS_ENABLE")
        if gcs in old_actions:
            new, what = old_actions[int(gcs)]  # type: ignore[arg-type]
            out["FS_GCS_ENABLE"] = new
            self.converted.append(f"FS_GCS_ENABLE {gcs} is now {new}: {what}")
        batt = out.get("FS_BATT_ENABLE")
        if batt == 2:  # hold: ArduSub's battery failsafe holds nowhere; surfacing is the safe one
            out["FS_BATT_ENABLE"] = 3
            self.converted.append("FS_BATT_ENABLE 2 (hold) is now 3: surface (ArduSub's 2 disarms)")
        return out

    def __len__(self) -> int:
        return len(self.specs)

    def get(self, name: str) -> float:
        return self.values[self.index[name]]

    def set(self, name: str, value: float) -> str | None:
        """Set ``name``; None on success, else why it was refused (the value is then unchanged)."""
        i = self.index.get(name)
        if i is None:
            return f"unknown parameter {name}"
        spec = self.specs[i]
        if not spec.accepts(value):
            kind = "an integer" if spec.kind == INT32 else "a number"
            return f"{name} must be {kind} in [{spec.lo:g}, {spec.hi:g}], got {value:g}"
        if self.values[i] != value:
            self.values[i] = float(value)
            self._save()
            if self.on_change is not None:
                self.on_change(name, float(value))
        return None

    def _save(self) -> None:
        if self.path is None:
            return
        changed: dict[str, float] = {"_format": FORMAT}
        changed.update({s.name: v for s, v in zip(self.specs, self.values, strict=True) if v != s.default})
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(changed, indent=1))
        os.replace(tmp, self.path)
