"""The evaluation study end to end on a tiny scenario: every part runs, the report says what the
numbers say, and a rerun redoes nothing."""

from __future__ import annotations

from pathlib import Path

import pytest

from lab import study
from lab.study import SENSITIVITY, StudyConfig, run_study, sweep_markdown
from tests.test_sweep import TINY

pytestmark = pytest.mark.slow


def test_sweep_markdown_shows_rates_with_intervals() -> None:
    agg = {"iapf": {"runs": 10, "success_rate": 0.9, "success_rate_ci95": [0.6, 0.98],
                    "stuck_rate": 0.0, "stuck_rate_ci95": [0.0, 0.28], "collision_rate": 0.1,
                    "collision_rate_ci95": [0.02, 0.4], "min_separation_m": None,
                    "min_obstacle_clearance_m": {"p5": 1.0, "p25": 2.0, "p50": 3.0, "p75": 4.0, "p95": 5.0},
                    "time_to_target_s": None}}
    md = sweep_markdown(agg)
    assert "| iapf | 10 | 90.0% [60.0, 98.0] | 0.0% [0.0, 28.0] | 10.0% [2.0, 40.0] |" in md
    assert "| - / - | 1.0 / 3.0 | - |" in md


def test_study_end_to_end_and_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    scenario = tmp_path / "tiny.toml"
    scenario.write_text(TINY)
    # One value per axis keeps the test short; the axes themselves are the shipped ones.
    monkeypatch.setattr(study, "SENSITIVITY", tuple((a, k, v[:2]) for a, k, v in SENSITIVITY))
    cfg = StudyConfig(str(scenario), [0, 1], [0], 2, tmp_path / "study", True, (), traps=["traps/line"])
    report = run_study(cfg)
    text = report.read_text()
    for part in ("## Success and local minima", "## Designed traps", "## Energy function",
                 "## Sensitivity", "traps/line"):
        assert part in text
    for png in ("sweep/sweep_rates.png", "energy.png", "sensitivity.png"):
        assert (cfg.run_dir / png).stat().st_size > 1000
    # 2 seeds x 3 controllers (planned, iapf, apf), then 3 axes x 2 values x 1 seed
    assert len((cfg.run_dir / "sweep" / "runs.csv").read_text().splitlines()) == 1 + 6
    assert "Goal: the planned controller succeeds on at least 99.8%" in text
    tables = sorted((cfg.run_dir / "sensitivity").glob("*/runs.csv"))
    assert len(tables) == 6
    before = {p: p.stat().st_mtime_ns for p in tables}
    run_study(cfg)
    assert {p: p.stat().st_mtime_ns for p in tables} == before  # nothing re-run, nothing rewritten


def _agg(rate: float, collisions: float, p50: float) -> dict[str, object]:
    return {"success_rate": rate, "collision_rate": collisions, "time_to_target_s": {"p50": p50}}


def test_planned_verdict_holds_the_controller_to_its_three_goals() -> None:
    iapf = _agg(0.99, 0.0, 300.0)
    assert "**met** (100.0%" in study.planned_verdict({"planned": _agg(1.0, 0.0, 315.0), "iapf": iapf})
    # one goal missed each: success below 99.8 %, one collision, p50 more than 5 % slower
    for planned in (_agg(0.996, 0.0, 250.0), _agg(1.0, 0.002, 250.0), _agg(1.0, 0.0, 315.5)):
        assert "**not met**" in study.planned_verdict({"planned": planned, "iapf": iapf}), planned
    assert study.planned_verdict({"iapf": iapf}) == "The planned controller: no runs to judge."
    never = {"success_rate": 0.0, "collision_rate": 0.0, "time_to_target_s": None}
    assert "**not met** (0.0%" in study.planned_verdict({"planned": never, "iapf": iapf})
