"""Sweeps: seed lists, ``--set`` overrides, the resumable run table, the aggregate and the CLI.

The runs use a tiny scenario (one vehicle, a 60 m route, two random obstacles, 80 s of sim time at a
20 Hz physics rate): well under a second each. Assertions are on the bookkeeping (rows, keys, counts,
files), never on which runs succeed, so tuning the autopilot does not break them.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest

from common.scenario import ScenarioError
from lab import sweep
from lab.cli import main
from lab.overrides import OverrideError, apply_overrides, load_with_overrides, parse_override
from lab.sweep import (
    COLUMNS,
    SweepTask,
    aggregate,
    make_tasks,
    parse_controllers,
    parse_seeds,
    plot_sweep,
    read_table,
    run_sweep,
    run_task,
    wilson_interval,
)

TINY = """\
name = "tiny"

[world]
seafloor_depth = 40.0

[world.random_obstacles]
count = 2
seed = 1
region = [[20.0, -15.0], [45.0, 15.0]]
radius = [2.0, 3.0]
kind = "cylinder"
clearance = 6.0

[[vehicles]]
start = [0.0, 0.0, 5.0]

[mission]
waypoints = [[60.0, 0.0, 5.0]]

[sensors.sonar]
beams = 16
layers = 2
max_range = 40.0

[sim]
duration = 80.0
physics_rate = 20.0
seed = 1
"""


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


# ------------------------------------------------------------------------------------------- seeds


@pytest.mark.parametrize(("spec", "seeds"), [
    ("0..3", [0, 1, 2, 3]),
    ("1,5,7", [1, 5, 7]),
    ("0..2,10", [0, 1, 2, 10]),
    (" 4 ", [4]),
    ("3..3", [3]),
    ("-2..0", [-2, -1, 0]),
    ("1..3,2", [1, 2, 3]),  # duplicates run once
])
def test_parse_seeds(spec: str, seeds: list[int]) -> None:
    assert parse_seeds(spec) == seeds


@pytest.mark.parametrize(("spec", "match"), [
    ("5..1", "empty seed range"), ("", "empty seed list"), ("1,,2", "empty item"), ("a", "bad seed"),
    ("1..", "bad seed"), ("..3", "bad seed"), ("1.5", "bad seed"), ("1..2..3", "bad seed"),
])
def test_parse_seeds_rejects(spec: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_seeds(spec)


def test_parse_controllers() -> None:
    assert parse_controllers("apf,iapf") == ["apf", "iapf"]
    assert parse_controllers(" IAPF ") == ["iapf"]
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        parse_controllers("apf,pid")
    with pytest.raises(ValueError, match="unknown controller"):
        parse_controllers("")


# --------------------------------------------------------------------------------------- overrides


def test_apply_overrides_sets_nested_values_on_a_copy() -> None:
    data: dict[str, Any] = {"sensors": {"sonar": {"max_range": 80.0}},
                            "world": {"obstacles": [{"radius": 3}]}}
    out = apply_overrides(data, ["sensors.sonar.max_range=40", "world.current=[0.3,0,0]",
                                 "comms.loss_probability = 0.2", "controller.kind=apf",
                                 'formation.shape="wedge"', "world.obstacles.0.radius=5.5"])
    assert out["sensors"]["sonar"]["max_range"] == 40
    assert out["world"]["current"] == [0.3, 0, 0]
    assert out["comms"] == {"loss_probability": 0.2}
    assert out["controller"]["kind"] == "apf"  # a bare word is a string
    assert out["formation"]["shape"] == "wedge"
    assert out["world"]["obstacles"][0]["radius"] == 5.5
    assert data == {"sensors": {"sonar": {"max_range": 80.0}}, "world": {"obstacles": [{"radius": 3}]}}
    assert apply_overrides({}, ["a.b=1", "a.b=2"]) == {"a": {"b": 2}}  # the last one wins


@pytest.mark.parametrize(("item", "match"), [
    ("sensors.sonar.max_range", "expected KEY=VALUE"),
    ("=3", "empty key"),
    ("a..b=1", "malformed key"),
    ("a b=1", "malformed key"),
    ("a.b=", "empty value"),
    ("a.b=4O", "not a TOML value"),
    ("a.b=[1, 2", "not a TOML value"),
])
def test_parse_override_rejects_malformed_items(item: str, match: str) -> None:
    with pytest.raises(OverrideError, match=match):
        parse_override(item)


@pytest.mark.parametrize(("item", "match"), [
    ("world.seafloor_depth.max=1", "is a value"),
    ("world.current.x=1", "index it with an integer"),
    ("world.obstacles.3.radius=1", "no index 3"),
])
def test_apply_overrides_rejects_paths_that_do_not_fit(item: str, match: str) -> None:
    data = {"world": {"seafloor_depth": 40, "current": [0, 0, 0], "obstacles": [{"radius": 3}]}}
    with pytest.raises(ValueError, match=match):
        apply_overrides(data, [item])


def test_load_with_overrides_validates_like_a_file(tiny: Path) -> None:
    sc = load_with_overrides(tiny, ["sensors.sonar.max_range=25", "world.current=[0.3,0,0]",
                                    "comms.loss_probability=0.2"])
    assert sc.sensors.sonar.max_range == 25.0
    assert sc.world.current == (0.3, 0.0, 0.0)
    assert sc.comms.loss_probability == 0.2
    assert sc.source == str(tiny)
    with pytest.raises(ScenarioError) as exc:
        load_with_overrides(tiny, ["sensors.sonar.max_range=-4"])
    assert exc.value.file == str(tiny) and exc.value.field == "sensors.sonar.max_range"
    with pytest.raises(ScenarioError) as exc:
        load_with_overrides(tiny, ["comms.loss_probabilty=0.2"])  # a typo is an unknown field
    assert exc.value.field == "comms.loss_probabilty" and "unknown field" in str(exc.value)
    with pytest.raises(ScenarioError, match="no such file"):
        load_with_overrides(tiny.with_name("missing.toml"))


# ------------------------------------------------------------------------------- tasks and the table


def test_task_key_is_stable_and_distinguishes_tasks() -> None:
    t = SweepTask("paper", ("comms.loss_probability=0.2",), "apf", 3, False)
    assert t.key == SweepTask("paper", ("comms.loss_probability=0.2",), "apf", 3, False).key
    assert t.key == "e394acf8ae00768d"  # pinned: a changed key would orphan every existing runs.csv
    others = [SweepTask("paper", (), "apf", 3),
              SweepTask("paper", ("comms.loss_probability=0.2",), "iapf", 3),
              SweepTask("paper", ("comms.loss_probability=0.2",), "apf", 4),
              SweepTask("paper", ("comms.loss_probability=0.2",), "apf", 3, True),
              SweepTask("traps/line", ("comms.loss_probability=0.2",), "apf", 3)]
    assert len({t.key, *(o.key for o in others)}) == 6
    # Blanks around '=' do not make a different task.
    assert make_tasks("paper", ["apf"], [3], ["comms.loss_probability = 0.2"])[0].key == t.key


def test_run_task_records_a_failing_run_as_an_error_row(tiny: Path) -> None:
    row = run_task(SweepTask(str(tiny), ("sensors.sonar.max_range=-1",), "apf", 0))
    assert set(row) == set(COLUMNS)
    assert "ScenarioError" in row["error"] and "sensors.sonar.max_range" in row["error"]
    assert row["success"] is None and row["seed"] == 0


def _table_lines(path: Path) -> list[list[str]]:
    text = path.read_text()
    assert text.endswith("\n")
    return list(csv.reader(text.splitlines()))


@pytest.mark.slow
def test_sweep_resumes_without_rerunning_and_survives_a_torn_line(tiny: Path, tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[str, int]] = []
    real = sweep.run_task

    def counting(task: SweepTask) -> dict[str, Any]:
        calls.append((task.controller, task.seed))
        return real(task)

    monkeypatch.setattr(sweep, "run_task", counting)  # jobs=1 runs in this process, through the global
    tasks = make_tasks(str(tiny), ["apf", "iapf"], [0, 1])
    table = tmp_path / "out" / "runs.csv"
    first = run_sweep(tasks, 1, table, progress=False)
    assert len(calls) == 4 and len(first) == 4
    assert [r["key"] for r in first] == [t.key for t in tasks]
    assert all(r["error"] == "" for r in first)
    lines = _table_lines(table)
    assert lines[0] == list(COLUMNS) and len(lines) == 5

    # Rerun: nothing runs, the rows come back from the table with the same values and types.
    mtime = table.stat().st_mtime_ns
    again = run_sweep(tasks, 1, table, progress=False)
    assert len(calls) == 4
    assert again == first
    assert table.stat().st_mtime_ns == mtime and len(_table_lines(table)) == 5

    # A kill while writing the third row: the table ends mid-line.
    text = table.read_text()
    third = text.index("\n", text.index("\n", text.index("\n") + 1) + 1) + 1  # start of row 3
    table.write_text(text[: third + 20])
    assert len(read_table(table)) == 2
    resumed = run_sweep(tasks, 1, table, progress=False)
    assert calls[4:] == [(tasks[2].controller, tasks[2].seed), (tasks[3].controller, tasks[3].seed)]
    assert [r["key"] for r in resumed] == [t.key for t in tasks]
    lines = _table_lines(table)
    assert len(lines) == 5 and all(len(line) == len(COLUMNS) for line in lines)
    assert len({line[0] for line in lines[1:]}) == 4
    assert resumed[:2] == first[:2]


def test_read_table_handles_torn_header_and_rejects_foreign_tables(tmp_path: Path) -> None:
    path = tmp_path / "runs.csv"
    path.write_text("key,scen")  # killed while writing the header
    assert read_table(path, repair=True) == []
    assert path.read_text() == ",".join(COLUMNS) + "\n"
    path.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(ValueError, match="not a sweep table"):
        read_table(path)


# --------------------------------------------------------------------------------------- aggregate


def _row(ctrl: str, seed: int, success: bool, stuck: bool = False, collisions: int = 0,
         clearance: float | None = 5.0, time: float | None = 60.0, error: str = "") -> dict[str, Any]:
    row: dict[str, Any] = dict.fromkeys(COLUMNS)
    row.update(key=f"{ctrl}{seed}", scenario="s", controller=ctrl, seed=seed, ideal_nav=False, overrides="",
               success=success, any_stuck=stuck, collisions=collisions, min_separation_m=None,
               min_obstacle_clearance_m=clearance, time_to_target_s=time, error=error)
    if error:
        row.update(dict.fromkeys(sweep.METRICS))
    return row


def test_wilson_interval() -> None:
    lo, hi = wilson_interval(2, 4)  # type: ignore[misc]
    assert lo == pytest.approx(0.1500, abs=1e-4) and hi == pytest.approx(0.8500, abs=1e-4)
    lo, hi = wilson_interval(0, 4)  # type: ignore[misc]
    assert lo == 0.0 and hi == pytest.approx(0.4899, abs=1e-4)
    lo, hi = wilson_interval(10, 10)  # type: ignore[misc]
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.7225, abs=1e-4)
    assert wilson_interval(0, 0) is None


def test_aggregate_counts_rates_and_quantiles() -> None:
    rows = [_row("apf", 0, True, time=50.0), _row("apf", 1, False, stuck=True, time=None),
            _row("apf", 2, False, collisions=2, time=90.0), _row("apf", 3, True, time=70.0),
            _row("apf", 4, False, error="RuntimeError: boom"),
            _row("iapf", 0, True, clearance=None)]
    agg = aggregate(rows)
    assert list(agg) == ["apf", "iapf"]
    a = agg["apf"]
    assert (a["runs"], a["errors"], a["successes"]) == (4, 1, 2)
    assert a["success_rate"] == 0.5 and a["stuck_rate"] == 0.25 and a["collision_rate"] == 0.25
    assert a["success_rate_ci95"] == pytest.approx([0.1500, 0.8500], abs=1e-4)
    assert a["time_to_target_s"]["p50"] == 60.0  # successful runs only: 50 and 70
    assert a["time_to_target_s"]["p5"] == pytest.approx(51.0)
    assert a["min_obstacle_clearance_m"]["p50"] == 5.0
    assert a["min_separation_m"] is None  # one vehicle
    assert agg["iapf"]["min_obstacle_clearance_m"] is None
    json.dumps(agg)  # JSON-ready


def test_plot_sweep_writes_three_figures(tmp_path: Path) -> None:
    rows = [_row("apf", s, s % 2 == 0, stuck=s == 1, clearance=4.0 + s) for s in range(6)]
    rows += [_row("iapf", s, True, clearance=6.0 + s) for s in range(6)]
    paths = plot_sweep(rows, tmp_path / "figs")
    assert [p.name for p in paths] == ["sweep_rates.png", "sweep_separation.png", "sweep_time.png"]
    assert all(p.stat().st_size > 5000 for p in paths)


# --------------------------------------------------------------------------------------------- CLI


@pytest.mark.slow
def test_cli_sweep_in_parallel_writes_table_json_and_figures(tiny: Path, tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    argv = ["sweep", "--scenario", str(tiny), "--seeds", "0..3", "--controller", "apf,iapf", "--jobs", "2",
            "--run-dir", str(out), "--set", "comms.loss_probability=0.1"]
    assert main(argv) == 0
    rows = read_table(out / "runs.csv")
    assert len(rows) == 8 and all(r["error"] == "" for r in rows)
    assert sorted((r["controller"], r["seed"]) for r in rows) == [(c, s) for c in ("apf", "iapf")
                                                                   for s in range(4)]
    assert {r["overrides"] for r in rows} == {"comms.loss_probability=0.1"}
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["tasks"] == 8 and doc["seeds"] == [0, 1, 2, 3]
    for ctrl in ("apf", "iapf"):
        st = doc["controllers"][ctrl]
        assert st["runs"] == 4 and st["errors"] == 0
        assert st["successes"] == sum(r["success"] for r in rows if r["controller"] == ctrl)
        assert len(st["success_rate_ci95"]) == 2
    for name in ("sweep_rates.png", "sweep_separation.png", "sweep_time.png"):
        assert (out / name).stat().st_size > 0


@pytest.mark.parametrize(("extra", "match"), [
    (["--seeds", "5..1"], "--seeds: empty seed range"),
    (["--seeds", "0..1", "--controller", "apf,pid"], "--controller: unknown controller 'pid'"),
    (["--seeds", "0..1", "--jobs", "0"], "--jobs: must be >= 1"),
    (["--seeds", "0..1", "--set", "sensors.sonar.max_range=-4"], "sensors.sonar.max_range: must be > 0"),
    (["--seeds", "0..1", "--set", "oops"], "expected KEY=VALUE"),
])
def test_cli_sweep_rejects_bad_values_with_one_line(tiny: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str], extra: list[str],
                                                    match: str) -> None:
    out = tmp_path / "sweep"
    assert main(["sweep", "--scenario", str(tiny), "--run-dir", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("shoal-lab: error: ") and match in err and err.count("\n") == 1
    assert not out.exists()
