"""Scenario outcomes through the lab runner (the same estimator, perception and autopilot classes the
vehicle processes run), with the thresholds of the autopilot issue."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from common.scenario import ControllerKind, load_scenario
from lab.metrics import time_series
from lab.runner import run_lab

pytestmark = pytest.mark.slow


def _kind(name: str, kind: ControllerKind):  # type: ignore[no-untyped-def]
    sc = load_scenario(name)
    return replace(sc, controller=replace(sc.controller, kind=kind))


@pytest.fixture(scope="module")
def paper_run():  # type: ignore[no-untyped-def]
    return run_lab(load_scenario("paper"))


def test_paper_scenario_meets_the_issue_thresholds(paper_run) -> None:  # type: ignore[no-untyped-def]
    s = paper_run.summary
    assert s["collisions"] == 0
    assert all(s["arrived"])
    assert s["success"] is True
    assert s["final_formation_error_m"] < 0.5
    assert s["min_obstacle_clearance_m"] > 2.0
    assert s["min_separation_m"] > 3.0
    assert s["nav_error_rms_m"] < 2.0  # estimator on: the autopilot flew on sensors, not truth


def test_paper_formation_splits_in_the_obstacle_field_and_reforms(paper_run) -> None:  # type: ignore[no-untyped-def]
    r = paper_run
    rec = r.record
    ts = time_series(r.engine.scenario, r.engine.obstacles, r.engine.params.hull_radius, rec.t, rec.eta)
    in_field = rec.obstacle_in_view.any(axis=1)
    last_obstacle = np.nonzero(in_field)[0].max()
    first = np.nonzero(in_field)[0].min()
    # Inside the field the shape opens up (the vehicles pass obstacles on different sides: its
    # error grows from its running minimum by metres), and after the last obstacle it re-forms.
    running_min = np.minimum.accumulate(ts.formation_error[first:last_obstacle + 1])
    split = ts.formation_error[first:last_obstacle + 1] - running_min
    assert split.max() > 2.0
    after = ts.formation_error[last_obstacle:]
    assert after[-1] < 0.5


def test_designed_trap_stops_the_classic_field_and_not_the_improved_one() -> None:
    apf = run_lab(_kind("traps/line", ControllerKind.APF), ideal_nav=True).summary
    iapf = run_lab(_kind("traps/line", ControllerKind.IAPF), ideal_nav=True).summary
    assert apf["stuck"] == [True] and apf["arrived"] == [False] and apf["collisions"] == 0
    assert iapf["success"] is True and iapf["stuck"] == [False]
