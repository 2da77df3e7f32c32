"""Designed traps: every shipped ``common/scenarios/traps/*.toml`` flown by the classic and improved field
and the planned controller.

Each trap is a small scenario built round one known failure of potential-field navigation (an
obstacle on the line to the goal, a concave cup, a gap narrower than the formation, an obstacle on
one wing's track; the header of each file says what it tests). :func:`run_traps` flies each one
with ``apf`` (attraction plus repulsion), ``iapf`` (plus the auxiliary field of eqs. 21-23) and
``planned`` (plus route planning on the sonar map, :mod:`vehicle.guidance.route_guide`) and keeps the
ground-truth outcome of :func:`lab.metrics.summarize`; :func:`traps_markdown` tabulates them side by
side with a verdict derived from those metrics only.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from common.scenario import Controller, ControllerKind, Scenario, load_scenario, shipped_scenarios
from lab.runner import run_lab

#: Controllers compared, classic first: the verdict reads "classic ..., improved ..., planned ...".
CONTROLLERS = (ControllerKind.APF, ControllerKind.IAPF, ControllerKind.PLANNED)

#: ``controller.stall_escape_time`` (s) of the second look at a trap the improved field fails.
ESCAPE_TIME = 10.0


def trap_names() -> list[str]:
    """Shipped trap scenarios, e.g. ``["traps/line", "traps/narrow_gap", ...]``."""
    return [n for n in shipped_scenarios() if n.startswith("traps/")]


def _fly(name: str, scenario: Scenario, label: str, ideal_nav: bool) -> dict[str, object]:
    s = run_lab(scenario, ideal_nav=ideal_nav).summary
    stuck = list(s["stuck"])  # type: ignore[call-overload]
    arrived = list(s["arrived"])  # type: ignore[call-overload]
    return {
        "trap": name,
        "controller": label,
        "success": bool(s["success"]),
        "collisions": int(s["collisions"]),  # type: ignore[call-overload]
        "stuck": any(stuck),
        "arrived": all(arrived),
        "min_obstacle_clearance_m": s["min_obstacle_clearance_m"],
        "time_to_target_s": s["time_to_target_s"],
        "vehicles": len(arrived),
        "n_stuck": sum(stuck),
        "n_arrived": sum(arrived),
        "sim_time_s": s["sim_time_s"],
    }


def run_traps(names: list[str] | None = None, ideal_nav: bool = True,
              controllers: tuple[ControllerKind, ...] = CONTROLLERS, vehicles: int | None = None
              ) -> list[dict[str, object]]:
    """Fly each trap with each controller; one row per (trap, controller), traps in ``names`` order.

    Parameters
    ----------
    names : trap scenario names (default: every shipped ``traps/*``)
    ideal_nav : feed the autopilot the true state, so that an outcome is the field's, not the
        estimator's
    controllers : the controllers to fly
    vehicles : fleet size (None: the trap's own; else the trap scaled as ``--vehicles N`` scales it)

    Returns
    -------
    rows with keys ``trap``, ``controller`` (``"apf"``/``"iapf"``), ``success``, ``collisions``,
    ``stuck`` (any vehicle), ``arrived`` (every vehicle), ``min_obstacle_clearance_m``,
    ``time_to_target_s`` (``None`` if never all arrived), and, for the verdict, ``vehicles``,
    ``n_stuck``, ``n_arrived`` and ``sim_time_s``.
    """
    rows: list[dict[str, object]] = []
    for name in trap_names() if names is None else names:
        base = load_scenario(name).with_overrides(vehicles=vehicles)
        for kind in controllers:
            rows.append(_fly(name, replace(base, controller=replace(base.controller, kind=kind)), kind.value,
                             ideal_nav))
    return rows


def run_escapes(rows: list[dict[str, object]], ideal_nav: bool = True) -> list[dict[str, object]]:
    """Fly again, with the stall escape on (correction 4 of :mod:`vehicle.guidance.autopilot`,
    ``stall_escape_time = ESCAPE_TIME``), every trap of ``rows`` the improved field failed.

    Whether memory gets the vehicles out tells the two kinds of failure apart: a true minimum of the
    field (a vehicle must first move away from the goal, which no force law of the present position
    makes it do) or a passage the field closes whatever the vehicle remembers. Rows as
    :func:`run_traps`, ``controller`` ``"iapf+escape"``.
    """
    out = []
    for row in rows:
        if row["controller"] == ControllerKind.IAPF.value and not row["success"]:
            base = load_scenario(str(row["trap"]))
            c = replace(base.controller, kind=ControllerKind.IAPF, stall_escape_time=ESCAPE_TIME)
            out.append(_fly(str(row["trap"]), replace(base, controller=c), "iapf+escape", ideal_nav))
    return out


def escapes_markdown(escapes: list[dict[str, object]]) -> str:
    """Why the improved field fails each trap it fails, from the second look of :func:`run_escapes`."""
    if not escapes:
        return "The improved field passes every designed trap.\n"
    lines = [f"Each trap the improved field fails, flown again with the stall escape "
             f"(`controller.stall_escape_time = {ESCAPE_TIME:g}`: a vehicle that stays within 3 m of one "
             "spot marks it with a virtual obstacle):", ""]
    for row in escapes:
        scenario = load_scenario(str(row["trap"]))
        if row["success"]:
            why = (f"passes with it (arrives at {row['time_to_target_s']:.0f} s): the trap is a true "
                   "minimum of the field; leaving it takes a move away from the goal, that is memory, "
                   "which the paper's field lacks")
        else:
            c = scenario.controller
            why = (f"fails with it too ({_why(row)}): not a minimum that memory opens but a passage the "
                   f"field closes: the repulsion outweighs the attraction up to {stand_off(c):.0f} m from "
                   f"each surface, and the vehicles keep {c.separation_radius:g} m from each other")
        lines.append(f"* `{row['trap']}` ({scenario.description}): {why}.")
    return "\n".join(lines) + "\n"


def stand_off(c: Controller) -> float:
    """Distance (m) from an obstacle's surface within which one reference point's repulsion (eq. 20,
    corrected) outweighs the far-field attraction ``kappa / lambda^2``: the largest root of
    ``gamma^2 s K d exp(-K d^2 / 2) = kappa / lambda^2``, or 0 if the repulsion never does."""
    d = np.linspace(0.0, c.influence_radius, 4001)
    push = c.gamma**2 * c.repulsion_scale * c.repulsion_k * d * np.exp(-0.5 * c.repulsion_k * d * d)
    above = np.nonzero(push >= c.kappa / c.lam**2)[0]
    return float(d[above[-1]]) if above.size else 0.0


def _why(row: dict[str, object]) -> str:
    """What went wrong in a failed run, from its metrics only."""
    parts = []
    if row["collisions"]:
        parts.append(f"{row['collisions']} collision(s)")
    if row["n_stuck"]:
        parts.append(f"{row['n_stuck']}/{row['vehicles']} stuck")
    if not row["arrived"]:
        parts.append(f"{row['n_arrived']}/{row['vehicles']} arrived in {row['sim_time_s']:.0f} s")
    if not parts:  # every vehicle arrived without a collision, yet no success: not expected
        parts.append("not successful")
    return ", ".join(parts)


def verdict(apf: dict[str, object], iapf: dict[str, object], planned: dict[str, object] | None = None) -> str:
    """One-line comparison of a trap's classic (``apf``) and improved (``iapf``) rows, and of its
    ``planned`` row if there is one."""
    text = _field_verdict(apf, iapf)
    if planned is None:
        return text
    return f"{text}; planned {'passes' if planned['success'] else 'fails: ' + _why(planned)}"


def _field_verdict(apf: dict[str, object], iapf: dict[str, object]) -> str:
    a, i = bool(apf["success"]), bool(iapf["success"])
    if a and i:
        return "both pass"
    if not a and not i:
        return f"both fail: apf {_why(apf)}; iapf {_why(iapf)}"
    if i:
        return ("classic stuck, improved escapes" if apf["stuck"]
                else f"classic fails ({_why(apf)}), improved passes")
    return f"classic passes, improved fails: {_why(iapf)}"


def _cell(value: object, fmt: str = "{:.1f}") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return fmt.format(value)
    return str(value)


def traps_markdown(rows: list[dict[str, object]]) -> str:
    """Markdown table, one line per trap: apf, iapf (and planned, if flown) metrics side by side,
    then the verdict.

    Rows from :func:`run_traps`; a trap missing the apf or iapf row is an error (``KeyError``).
    """
    by_trap: dict[str, dict[str, dict[str, object]]] = {}
    for row in rows:
        by_trap.setdefault(str(row["trap"]), {})[str(row["controller"])] = row
    shown = [k.value for k in CONTROLLERS if any(row["controller"] == k.value for row in rows)]
    cols = ("success", "collisions", "stuck", "arrived", "min_obstacle_clearance_m", "time_to_target_s")
    short = ("ok", "coll", "stuck", "arrived", "clear m", "t s")
    head = ["trap"] + [f"{c} {h}" for c in shown for h in short] + ["verdict"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for trap, by in by_trap.items():
        cells = [trap, *(_cell(by[c][k]) if c in by else "-" for c in shown for k in cols),
                 verdict(by["apf"], by["iapf"], by.get(ControllerKind.PLANNED.value))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
