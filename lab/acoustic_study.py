"""Where the formation stops converging over acoustic links: success rate and final formation error
on a grid of TDMA period against range loss (``shoal-lab acoustic``, and ``shoal-lab study --acoustic``).

Every cell flies the scenario (the paper by default) on the acoustic medium (:mod:`common.acoustic`)
with one TDMA period (s; 0 = every tick) and one 50 %-loss range of the logistic (m; ``inf`` = no
range loss), over the same seeds, with the improved field. The rest of ``[comms]`` is the scenario's
(its latency, sound speed, width, broadcast loss), but for the two settings a cell needs to be
valid: each vehicle's slot is the cycle shared evenly by the fleet, and the neighbour ``timeout`` is
:data:`TIMEOUT_CYCLES` cycles (at least the scenario's own), so that one missed slot is bridged by the
prediction and two in a row are not.

All cells run as one resumable sweep (:func:`lab.sweep.run_sweep`, one progress bar, one
``runs.csv``): rerunning the same command only runs what is missing. Written to ``DIR``:
``acoustic.json`` (the cells), ``acoustic.md`` (the tables) and ``acoustic.png`` (the plot).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from common.scenario import ControllerKind
from lab.overrides import load_with_overrides
from lab.sweep import SweepTask, make_tasks, run_sweep, wilson_interval

if TYPE_CHECKING:  # lab.cluster imports distributed: only a study given a cluster loads it
    from lab.cluster import Cluster

#: The grid measured by default: TDMA periods (s) and 50 %-loss ranges (m). The paper's vehicles
#: start within 150 m of each other and fly 10 m apart: a 50 % range of 750 m (or more) loses almost
#: nothing there (0.03 % at 150 m), so the grid goes down to the formation's own scale.
DEFAULT_PERIODS = (0.0, 2.0, 4.0, 8.0, 16.0)
DEFAULT_RANGES = (math.inf, 750.0, 100.0, 25.0)
#: The neighbour timeout of a cell, in TDMA cycles (the scenario's own timeout if longer).
TIMEOUT_CYCLES = 2.5


@dataclass(frozen=True)
class AcousticStudyConfig:
    scenario: str
    periods: Sequence[float]  # s
    ranges: Sequence[float]  # m, 50 % loss; inf for none
    seeds: Sequence[int]
    jobs: int
    run_dir: Path
    overrides: tuple[str, ...] = ()
    ideal_nav: bool = False
    progress: bool = True
    cluster: Cluster | None = None  # run the cells' tasks there instead of ``jobs`` local processes


def parse_values(spec: str, what: str) -> list[float]:
    """Comma-separated non-negative numbers (``inf`` allowed); raises ValueError naming ``what``."""
    out = []
    for item in spec.split(","):
        try:
            v = float(item)
        except ValueError:
            raise ValueError(f"{what}: {item.strip()!r} is not a number") from None
        if math.isnan(v) or v < 0:
            raise ValueError(f"{what}: {item.strip()!r} must be >= 0")
        out.append(v)
    if not out:
        raise ValueError(f"{what}: no values")
    return out


def _toml(v: float) -> str:
    return "inf" if math.isinf(v) else repr(float(v))


def cell_overrides(cfg: AcousticStudyConfig, period: float, r50: float, n: int,
                   timeout: float) -> list[str]:
    """The ``--set`` items of one cell, after the study's own overrides."""
    out = [*cfg.overrides, 'comms.medium="acoustic"', f"comms.tdma_period={_toml(period)}",
           f"comms.timeout={_toml(max(timeout, TIMEOUT_CYCLES * period))}"]
    if period > 0:
        out.append(f"comms.tdma_slot={_toml(period / n)}")
    out.append(f"comms.loss_range_50={_toml(r50)}")
    return out


def study_tasks(cfg: AcousticStudyConfig) -> list[tuple[float, float, list[SweepTask]]]:
    """Every cell's tasks, as (period, 50 %-range, tasks); validates each cell's scenario once
    (raises :class:`~common.scenario.ScenarioError` or ``OverrideError``, both ValueErrors)."""
    base = load_with_overrides(cfg.scenario, list(cfg.overrides))
    cells = []
    for period in cfg.periods:
        for r50 in cfg.ranges:
            ov = cell_overrides(cfg, period, r50, base.n_vehicles, base.comms.timeout)
            load_with_overrides(cfg.scenario, ov)
            cells.append((period, r50, make_tasks(cfg.scenario, [ControllerKind.IAPF.value], cfg.seeds,
                                                  ov, cfg.ideal_nav)))
    return cells


def _cell(period: float, r50: float, rows: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if not r["error"]]
    k = sum(bool(r["success"]) for r in ok)
    ci = wilson_interval(k, len(ok))
    err = np.array([r["final_formation_error_m"] for r in ok if r["final_formation_error_m"] is not None],
                   dtype=float)
    q = np.percentile(err, [25, 50, 75]).tolist() if err.size else None
    return {"tdma_period_s": period, "loss_range_50_m": None if math.isinf(r50) else r50,
            "runs": len(ok), "errors": len(rows) - len(ok), "successes": k,
            "success_rate": k / len(ok) if ok else None, "success_ci95": list(ci) if ci else None,
            "final_formation_error_m": None if q is None else dict(zip(("p25", "p50", "p75"), q,
                                                                         strict=True))}


def run_acoustic_study(cfg: AcousticStudyConfig) -> list[dict[str, Any]]:
    """Run (or resume) every cell, then write ``acoustic.json``, ``acoustic.md`` and ``acoustic.png``;
    returns the cells (see :func:`_cell`)."""
    cfg.run_dir.mkdir(parents=True, exist_ok=True)
    cells = study_tasks(cfg)
    every = [t for _, _, tasks in cells for t in tasks]
    rows = run_sweep(every, cfg.jobs, cfg.run_dir / "runs.csv", progress=cfg.progress, cluster=cfg.cluster)
    by_key = {r["key"]: r for r in rows}
    out = [_cell(p, r, [by_key[t.key] for t in tasks if t.key in by_key]) for p, r, tasks in cells]
    (cfg.run_dir / "acoustic.json").write_text(json.dumps(
        {"scenario": cfg.scenario, "overrides": list(cfg.overrides), "seeds": list(cfg.seeds),
         "timeout_cycles": TIMEOUT_CYCLES, "cells": out}, indent=2))
    (cfg.run_dir / "acoustic.md").write_text(acoustic_markdown(out, cfg) + "\n")
    plot_acoustic(out, cfg.run_dir / "acoustic.png")
    return out


def _range_label(r50: float | None) -> str:
    return "no range loss" if r50 is None else f"50 % at {r50:g} m"


def _grid(cells: list[dict[str, Any]]) -> tuple[list[float], list[float | None]]:
    periods = list(dict.fromkeys(c["tdma_period_s"] for c in cells))
    ranges = list(dict.fromkeys(c["loss_range_50_m"] for c in cells))
    return periods, ranges


def _success_text(c: dict[str, Any]) -> str:
    if c["success_rate"] is None:
        return "-"
    lo, hi = c["success_ci95"]
    return f"{100 * c['success_rate']:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"


def _error_text(c: dict[str, Any]) -> str:
    q = c["final_formation_error_m"]
    return "-" if q is None else f"{q['p50']:.2f} [{q['p25']:.2f}, {q['p75']:.2f}]"


def acoustic_markdown(cells: list[dict[str, Any]], cfg: AcousticStudyConfig) -> str:
    """Two tables, TDMA period (rows) against range loss (columns): success rate with its 95 % Wilson
    interval, and the final formation error's median [quartiles]."""
    periods, ranges = _grid(cells)
    at = {(c["tdma_period_s"], c["loss_range_50_m"]): c for c in cells}
    head = "| TDMA period (s) | " + " | ".join(_range_label(r) for r in ranges) + " |"
    rule = "|---|" + "---|" * len(ranges)

    def table(text: Any) -> list[str]:
        return [head, rule, *(f"| {p:g} | " + " | ".join(text(at[(p, r)]) for r in ranges) + " |"
                              for p in periods)]

    n = len(cfg.seeds)
    return "\n".join([
        f"### Acoustic links on `{cfg.scenario}`: {n} seeds a cell, improved field", "",
        f"Neighbour timeout {TIMEOUT_CYCLES:g} cycles; overrides: `{' '.join(cfg.overrides) or 'none'}`. "
        "Period 0 transmits every tick.", "",
        "Success rate [95 % Wilson interval]:", "", *table(_success_text), "",
        "Final formation error, m, median [quartiles]:", "", *table(_error_text)])


def plot_acoustic(cells: list[dict[str, Any]], path: Path) -> None:
    """Success rate (with its Wilson interval) and median final formation error against the TDMA
    period (evenly spaced, one column a period), one line per range-loss setting, nudged sideways
    so that equal values stay apart."""
    periods, ranges = _grid(cells)
    column = {p: i for i, p in enumerate(periods)}
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for m, r in enumerate(ranges):
        sel = [c for c in cells if c["loss_range_50_m"] == r and c["success_rate"] is not None]
        nudge = 0.08 * (m - 0.5 * (len(ranges) - 1))
        x = np.array([column[c["tdma_period_s"]] + nudge for c in sel])
        rate = np.array([100 * c["success_rate"] for c in sel])
        lo = np.array([100 * c["success_ci95"][0] for c in sel])
        hi = np.array([100 * c["success_ci95"][1] for c in sel])
        ax1.errorbar(x, rate, yerr=[rate - lo, hi - rate], fmt="o-", capsize=3, label=_range_label(r))
        err = [(column[c["tdma_period_s"]] + nudge, c["final_formation_error_m"]["p50"]) for c in sel
               if c["final_formation_error_m"] is not None]
        if err:
            ax2.plot(*zip(*err, strict=True), "o-", label=_range_label(r))
    ticks, labels = list(range(len(periods))), [f"{p:g}" for p in periods]
    ax1.set(xlabel="TDMA period (s)", ylabel="success rate (%)", ylim=(0, 105))
    ax2.set(xlabel="TDMA period (s)", ylabel="final formation error, median (m)")
    for ax in (ax1, ax2):
        ax.set_xticks(ticks, labels)
    ax2.set_yscale("log")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
