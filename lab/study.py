"""The evaluation study: classic versus improved APF over many maps, the designed traps, the energy
check of section 4 and the sensitivity to sonar range, current and communication loss, written up
as ``RUN/report.md`` with its plots.

Every part is resumable through :func:`lab.sweep.run_sweep`'s tables: rerunning the same command
after an interruption only runs what is missing.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from common.scenario import ControllerKind
from lab.acoustic_study import DEFAULT_PERIODS, DEFAULT_RANGES, AcousticStudyConfig, run_acoustic_study
from lab.energy import energy_check, energy_series, plot_energy
from lab.overrides import load_with_overrides
from lab.runner import run_lab
from lab.sweep import aggregate, make_tasks, plot_sweep, run_sweep, wilson_interval, write_json
from lab.traps import escapes_markdown, run_escapes, run_traps, traps_markdown

if TYPE_CHECKING:  # lab.cluster imports distributed: only a study given a cluster loads it
    from lab.cluster import Cluster

#: Sensitivity axes: label, the ``--set`` key, the values tried (the first is the scenario's own).
SENSITIVITY: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("sonar range (m)", "sensors.sonar.max_range", ("80.0", "40.0", "25.0")),
    ("cross current (m/s)", "world.current", ("[0.0, 0.0, 0.0]", "[0.0, 0.3, 0.0]", "[0.0, 0.6, 0.0]")),
    ("comm loss (probability)", "comms.loss_probability", ("0.0", "0.3", "0.6")),
)

SUCCESS_GOAL = 0.98
#: The planned controller's goals on the random maps: success, and time to target p50 against iapf's.
PLANNED_SUCCESS_GOAL = 0.998
PLANNED_TIME_RATIO_GOAL = 1.05


@dataclass(frozen=True)
class StudyConfig:
    scenario: str
    seeds: Sequence[int]
    sensitivity_seeds: Sequence[int]
    jobs: int
    run_dir: Path
    ideal_nav: bool
    overrides: tuple[str, ...]
    traps: Sequence[str] | None = None  # trap scenarios to fly (default: every shipped one)
    acoustic: bool = False  # also the acoustic-link grid (lab.acoustic_study), sensitivity seeds a cell
    cluster: Cluster | None = None  # run the sweeps' tasks there (the traps and energy check stay here)


def _sweep(cfg: StudyConfig, controllers: Sequence[str], seeds: Sequence[int], overrides: Sequence[str],
           out: Path) -> list[dict[str, Any]]:
    out.mkdir(parents=True, exist_ok=True)
    tasks = make_tasks(cfg.scenario, controllers, seeds, overrides, cfg.ideal_nav)
    return run_sweep(tasks, cfg.jobs, out / "runs.csv", cluster=cfg.cluster)


def _rate_cell(stats: dict[str, Any], name: str) -> str:
    rate, ci = stats.get(name), stats.get(f"{name}_ci95")
    if rate is None or ci is None:
        return "-"
    return f"{100 * rate:.1f}% [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def _q(stats: dict[str, Any], name: str, key: str) -> str:
    q = stats.get(name)
    return "-" if not q else f"{q[key]:.1f}"


def sweep_markdown(agg: dict[str, dict[str, Any]]) -> str:
    lines = ["| controller | runs | success [95% CI] | stuck [95% CI] | collision [95% CI] | "
             "min separation p5 / p50 (m) | min clearance p5 / p50 (m) | time to target p50 (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for ctrl, s in agg.items():
        lines.append(
            f"| {ctrl} | {s['runs']} | {_rate_cell(s, 'success_rate')} | {_rate_cell(s, 'stuck_rate')} | "
            f"{_rate_cell(s, 'collision_rate')} | {_q(s, 'min_separation_m', 'p5')} / "
            f"{_q(s, 'min_separation_m', 'p50')} | {_q(s, 'min_obstacle_clearance_m', 'p5')} / "
            f"{_q(s, 'min_obstacle_clearance_m', 'p50')} | {_q(s, 'time_to_target_s', 'p50')} |")
    return "\n".join(lines)


def run_sensitivity(cfg: StudyConfig) -> list[dict[str, Any]]:
    """Success rate of the improved field along each axis of :data:`SENSITIVITY`."""
    out = []
    for label, key, values in SENSITIVITY:
        for value in values:
            slug = f"{key.replace('.', '_')}={value.replace(' ', '')}"
            rows = _sweep(cfg, [ControllerKind.IAPF.value], cfg.sensitivity_seeds,
                          [*cfg.overrides, f"{key}={value}"], cfg.run_dir / "sensitivity" / slug)
            ok = [r for r in rows if not r["error"]]
            k = sum(bool(r["success"]) for r in ok)
            out.append({"axis": label, "key": key, "value": value, "runs": len(ok), "successes": k,
                        "success_rate": k / len(ok) if ok else None,
                        "ci95": wilson_interval(k, len(ok)) if ok else None})
    return out


def plot_sensitivity(rows: list[dict[str, Any]], path: Path) -> None:
    axes_labels = list(dict.fromkeys(r["axis"] for r in rows))
    fig, axes = plt.subplots(1, len(axes_labels), figsize=(4 * len(axes_labels), 3.4), sharey=True)
    for ax, label in zip(np.atleast_1d(axes), axes_labels, strict=True):
        sel = [r for r in rows if r["axis"] == label and r["success_rate"] is not None]
        x = np.arange(len(sel))
        rate = np.array([100 * r["success_rate"] for r in sel])
        lo = np.array([100 * r["ci95"][0] for r in sel])
        hi = np.array([100 * r["ci95"][1] for r in sel])
        ax.errorbar(x, rate, yerr=[rate - lo, hi - rate], fmt="o-", capsize=4)
        ax.set_xticks(x, [r["value"] for r in sel], rotation=15)
        ax.set_title(label)
        ax.set_ylim(0, 105)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("improved-APF success rate (%)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_energy(cfg: StudyConfig) -> dict[str, Any]:
    """The energy check of section 4 on the scenario (improved field), with its plot."""
    scenario = load_with_overrides(cfg.scenario, list(cfg.overrides))
    scenario = replace(scenario, controller=replace(scenario.controller, kind=ControllerKind.IAPF))
    result = run_lab(scenario, ideal_nav=cfg.ideal_nav)
    series = energy_series(scenario, result.engine.obstacles, result.record)
    check = energy_check(series, result.record.obstacle_in_view)
    plot_energy(series, result.record.obstacle_in_view, cfg.run_dir / "energy.png")
    return check


def run_study(cfg: StudyConfig) -> Path:
    """Run every part and write ``report.md``; returns its path."""
    cfg.run_dir.mkdir(parents=True, exist_ok=True)
    controllers = [ControllerKind.PLANNED.value, ControllerKind.IAPF.value, ControllerKind.APF.value]
    rows = _sweep(cfg, controllers, cfg.seeds, cfg.overrides, cfg.run_dir / "sweep")
    agg = aggregate(rows)
    write_json(cfg.run_dir / "sweep" / "sweep.json",
               {"scenario": cfg.scenario, "overrides": list(cfg.overrides), "ideal_nav": cfg.ideal_nav,
                "controllers": agg})
    plot_sweep(rows, cfg.run_dir / "sweep")
    traps = run_traps(list(cfg.traps) if cfg.traps is not None else None, ideal_nav=True)
    escapes = run_escapes(traps, ideal_nav=True)
    energy = run_energy(cfg)
    sens = run_sensitivity(cfg)
    plot_sensitivity(sens, cfg.run_dir / "sensitivity.png")
    (cfg.run_dir / "study.json").write_text(json.dumps(
        {"sweep": agg, "traps": traps, "trap_escapes": escapes,
         "energy": {k: v for k, v in energy.items() if k != "increases"}, "sensitivity": sens},
        indent=2, default=str))
    report = write_report(cfg, agg, traps, energy, sens, rows, escapes)
    if cfg.acoustic:
        out = cfg.run_dir / "acoustic"
        run_acoustic_study(AcousticStudyConfig(cfg.scenario, DEFAULT_PERIODS, DEFAULT_RANGES,
                                               cfg.sensitivity_seeds, cfg.jobs, out, cfg.overrides,
                                               cfg.ideal_nav, cluster=cfg.cluster))
        with report.open("a") as fh:
            fh.write(f"## Acoustic links\n\n{(out / 'acoustic.md').read_text()}\n"
                     "![acoustic](acoustic/acoustic.png)\n")
    return report


def planned_verdict(agg: dict[str, dict[str, Any]]) -> str:
    """The planned controller against its goals on the random maps: at least
    ``PLANNED_SUCCESS_GOAL`` success, no collision, time to target p50 at most
    ``PLANNED_TIME_RATIO_GOAL`` times iapf's."""
    planned, iapf = agg.get(ControllerKind.PLANNED.value, {}), agg.get(ControllerKind.IAPF.value, {})
    rate, collisions = planned.get("success_rate"), planned.get("collision_rate")
    t_p, t_i = (a.get("time_to_target_s") or {} for a in (planned, iapf))
    if rate is None or collisions is None:
        return "The planned controller: no runs to judge."
    timed = "p50" in t_p and "p50" in t_i  # a controller with no success has no time to target
    ratio = t_p["p50"] / t_i["p50"] if timed else math.inf
    met = rate >= PLANNED_SUCCESS_GOAL and collisions == 0 and ratio <= PLANNED_TIME_RATIO_GOAL
    slack = 100 * (PLANNED_TIME_RATIO_GOAL - 1)
    times = (f"p50 {t_p['p50']:.0f} s against {t_i['p50']:.0f} s: {ratio:.2f} times" if timed
             else "no time to target to compare")
    return (f"Goal: the planned controller succeeds on at least {100 * PLANNED_SUCCESS_GOAL:.1f}% of the "
            f"maps, with no collision, its time to target p50 within {slack:.0f}% "
            f"of iapf's -- {'**met**' if met else '**not met**'} ({100 * rate:.1f}%, collisions in "
            f"{100 * collisions:.1f}% of runs, {times}).")


def write_report(cfg: StudyConfig, agg: dict[str, dict[str, Any]], traps: list[dict[str, object]],
                 energy: dict[str, Any], sens: list[dict[str, Any]], rows: list[dict[str, Any]],
                 escapes: list[dict[str, object]] | None = None) -> Path:
    iapf = agg.get(ControllerKind.IAPF.value, {})
    rate = iapf.get("success_rate")
    met = rate is not None and rate >= SUCCESS_GOAL
    rate_txt = "-" if rate is None else f"{100 * rate:.1f}%"
    failures = [r for r in rows if r["controller"] == ControllerKind.IAPF.value and not r["success"]
                and not r["error"]]
    fail_seeds = ", ".join(str(r["seed"]) for r in failures[:20]) or "none"
    escaped = [t for t in {str(r["trap"]) for r in traps}
               if any(r["trap"] == t and r["controller"] == "apf" and r["stuck"] for r in traps)]
    escaped_ok = [t for t in escaped
                  if any(r["trap"] == t and r["controller"] == "iapf" and r["success"] for r in traps)]
    seeds = f"{min(cfg.seeds)}..{max(cfg.seeds)}" if cfg.seeds else "-"
    lines = [
        f"# Shoal evaluation: classic and improved APF, and the planned controller, on `{cfg.scenario}`", "",
        f"{len(cfg.seeds)} seeded obstacle fields (seeds {seeds}), three controllers; "
        f"{'ideal navigation' if cfg.ideal_nav else 'estimators on'}; overrides: "
        f"`{' '.join(cfg.overrides) or 'none'}`. Tables: `sweep/runs.csv`, `sweep/sweep.json`, "
        "`study.json`.", "",
        "## Success and local minima", "", sweep_markdown(agg), "",
        f"Goal: the improved field succeeds on at least {100 * SUCCESS_GOAL:.0f}% of the maps -- "
        + (f"**met** ({rate_txt})." if met else
           f"**not met** ({rate_txt}). "
           f"Failed seeds (first 20): {fail_seeds}; rerun one with "
           f"`shoal-lab run --scenario {cfg.scenario} --seed N` to see its paths."),
        "", planned_verdict(agg),
        "", "![rates](sweep/sweep_rates.png)", "", "![separation](sweep/sweep_separation.png)", "",
        "![time](sweep/sweep_time.png)", "",
        "## Designed traps", "", traps_markdown(traps), "",
        f"Traps where the classic field gets stuck: {', '.join(sorted(escaped)) or 'none'}; of those the "
        f"improved field escapes: {', '.join(sorted(escaped_ok)) or 'none'}"
        + ("." if set(escaped) == set(escaped_ok) else
           f"; it does not escape {', '.join(sorted(set(escaped) - set(escaped_ok)))} (see the verdicts)."),
        "", "### Why the improved field fails where it does", "", escapes_markdown(escapes or []),
        "", "## Energy function (section 4, eqs. 34-36)", "", energy["verdict"], "",
        "![energy](energy.png)", "",
        "## Sensitivity (improved field)", "",
        "| axis | value | runs | success [95% CI] |", "|---|---|---|---|",
        *[f"| {r['axis']} | {r['value']} | {r['runs']} | "
          + ("-" if r["success_rate"] is None else
             f"{100 * r['success_rate']:.1f}% [{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}]") + " |"
          for r in sens],
        "", "![sensitivity](sensitivity.png)", "",
    ]
    path = cfg.run_dir / "report.md"
    path.write_text("\n".join(lines))
    return path
