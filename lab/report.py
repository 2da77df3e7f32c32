"""Figures of one run, written into its run directory (shared by the lab runner and the fleet)."""

from __future__ import annotations

from pathlib import Path

from common.auv_model import BoolArray, FloatArray
from common.scenario import Scenario
from lab.metrics import time_series
from lab.plots import plot_formation, plot_paths, plot_states
from sim.world import Obstacles


def write_figures(run_dir: Path, scenario: Scenario, obstacles: Obstacles, hull_radius: float,
                  t: FloatArray, eta: FloatArray, nu: FloatArray,
                  in_view: BoolArray | None = None) -> list[Path]:
    """paths.png (Fig. 5), positions/velocities/attitude.png (Figs. 6-8) and formation.png."""
    run_dir.mkdir(parents=True, exist_ok=True)
    plot_paths(run_dir / "paths.png", scenario, obstacles, t, eta,
               title=f"{scenario.name} ({scenario.controller.kind.value}): paths over the threat map")
    out = [run_dir / "paths.png", *plot_states(run_dir, t, eta, nu)]
    plot_formation(run_dir / "formation.png", time_series(scenario, obstacles, hull_radius, t, eta),
                   in_view)
    out.append(run_dir / "formation.png")
    return out
