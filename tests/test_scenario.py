"""Scenario loader: the shipped paper scenario, and every kind of broken file naming file and field."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from common.scenario import (
    MAX_WAYPOINTS,
    SCENARIO_DIR,
    ClockMode,
    CommGraph,
    ControllerKind,
    FormationShape,
    ObstacleKind,
    ScenarioError,
    load_scenario,
    parse_scenario,
)

PAPER = SCENARIO_DIR / "paper.toml"

MINIMAL = """\
name = "minimal"

[world]
seafloor_depth = 40.0

[[world.obstacles]]
kind = "sphere"
center = [50.0, 0.0, 5.0]
radius = 3.0

[[vehicles]]
start = [0.0, 0.0, 5.0]

[[vehicles]]
start = [0.0, 10.0, 5.0]

[mission]
waypoints = [[100.0, 5.0, 5.0]]

[controller]
kappa = 0.1
"""


def test_paper_scenario_has_the_papers_numbers() -> None:
    s = load_scenario("paper")
    assert s.source == str(PAPER)
    assert s.n_vehicles == 4
    c = s.controller
    assert c.kind is ControllerKind.IAPF
    assert c.kappa == pytest.approx(0.1)
    assert c.lam == pytest.approx(1.0)
    assert c.gamma == pytest.approx(1.0)
    assert c.threat_k == pytest.approx(0.002)
    assert s.formation.spacing == pytest.approx(10.0)
    assert s.formation.shape is FormationShape.LINE
    assert s.formation.graph is CommGraph.COMPLETE
    goal = s.mission.waypoints[-1]
    assert goal[0] == pytest.approx(300.0)
    assert goal[2] == pytest.approx(5.0)
    for v in s.vehicles:
        n, e, d = v.start
        assert 0.0 <= n <= 50.0
        assert 0.0 <= e <= 140.0
        assert d == pytest.approx(5.0)
    starts_n = [v.start[0] for v in s.vehicles]
    starts_e = [v.start[1] for v in s.vehicles]
    # the starts actually use the paper's box, not a degenerate corner of it
    assert max(starts_n) - min(starts_n) >= 25.0
    assert max(starts_e) - min(starts_e) >= 100.0
    assert s.sim.clock is ClockMode.LOCKSTEP
    assert s.sim.physics_rate / s.sim.control_rate == pytest.approx(5.0)
    assert s.world.random_obstacles is not None
    assert s.world.random_obstacles.kind is ObstacleKind.CYLINDER
    # explicit obstacles: a 2-element cylinder centre gets down = 0
    cyl = [o for o in s.world.obstacles if o.kind is ObstacleKind.CYLINDER]
    assert cyl and cyl[0].center == (150.0, 72.0, 0.0)


def test_load_by_path_and_by_name_agree() -> None:
    assert load_scenario(PAPER) == load_scenario("paper")


def test_minimal_document_fills_defaults() -> None:
    s = parse_scenario(tomllib.loads(MINIMAL), "mem.toml")
    assert s.name == "minimal"
    assert s.n_vehicles == 2
    assert s.world.seafloor_depth == 40.0
    assert s.world.random_obstacles is None
    assert s.controller.kind is ControllerKind.PLANNED  # a file that names no controller
    assert s.mission.acceptance_radius == 5.0
    assert s.vehicles[0].heading == 0.0


def test_heading_is_read_in_degrees() -> None:
    text = MINIMAL.replace('start = [0.0, 10.0, 5.0]', 'start = [0.0, 10.0, 5.0]\nheading_deg = 90.0')
    s = parse_scenario(tomllib.loads(text), "mem.toml")
    assert s.vehicles[1].heading == pytest.approx(math.pi / 2)


def test_with_seed_changes_the_random_obstacle_seed() -> None:
    s = load_scenario("paper")
    assert s.world.random_obstacles is not None
    old = s.world.random_obstacles.seed
    t = s.with_seed(old + 1)
    assert t.world.random_obstacles is not None
    assert t.world.random_obstacles.seed == old + 1
    assert t.sim.seed == old + 1
    assert t.controller.seed == old + 1
    # nothing else moves
    assert t.world.obstacles == s.world.obstacles
    assert t.world.random_obstacles.count == s.world.random_obstacles.count
    assert t.vehicles == s.vehicles
    assert t.mission == s.mission
    # and the original is untouched (frozen dataclasses)
    assert s.world.random_obstacles.seed == old


def test_with_seed_without_random_obstacles() -> None:
    s = parse_scenario(tomllib.loads(MINIMAL), "mem.toml").with_seed(9)
    assert s.world.random_obstacles is None
    assert s.sim.seed == 9


def _write(tmp_path: Path, text: str, name: str = "broken.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _paper_text() -> str:
    return PAPER.read_text()


# (description, transformation of the paper file, dotted field named in the error, words of the reason)
BROKEN: list[tuple[str, str, str, str]] = [
    ("missing mission", "drop_mission", "mission", "required"),
    ("wrong type", 'spacing = 10.0|spacing = "ten"', "formation.spacing", "number"),
    ("negative radius", "radius = 8.0|radius = -8.0", "world.obstacles[0].radius", "> 0"),
    ("typo", "kappa = 0.1|kapa = 0.1", "controller.kapa", "unknown field"),
    ("top-level typo", 'name = "paper"|nmae = "paper"', "nmae", "unknown field"),
    ("bad enum", 'shape = "line"|shape = "diamond"', "formation.shape", "one of"),
    ("bad controller enum", 'kind = "iapf"|kind = "apf2"', "controller.kind", "one of"),
    ("start below seafloor", "start = [0.0, 5.0, 5.0]|start = [0.0, 5.0, 75.0]", "vehicles[0].start",
     "water column"),
    ("goal below seafloor", "waypoints = [[300.0, 70.0, 5.0]]|waypoints = [[300.0, 70.0, 60.0]]",
     "mission.waypoints[0]", "water column"),
    ("short vector", "current = [0.0, 0.0, 0.0]|current = [0.0, 0.0]", "world.current", "3 finite"),
    ("bool as number", "gamma = 1.0|gamma = true", "controller.gamma", "number"),
    ("negative gain", "threat_k = 0.002|threat_k = -0.002", "controller.threat_k", ">= 0"),
    ("random radius order", "radius = [3.0, 8.0]|radius = [8.0, 3.0]", "world.random_obstacles.radius",
     "min <= max"),
    ("sim typo", "duration = 600.0|duraton = 600.0", "sim.duraton", "unknown field"),
    ("rate ratio", "physics_rate = 50.0|physics_rate = 25.0", "sim.physics_rate", "multiple"),
    ("integer count", "count = 6|count = 6.5", "world.random_obstacles.count", "integer"),
    ("too many random obstacles", "count = 6|count = 100000", "world.random_obstacles.count", "<= 1000"),
    ("negative seed", "seed = 5|seed = -1", "world.random_obstacles.seed", ">= 0"),
    ("goal inside an obstacle", "waypoints = [[300.0, 70.0, 5.0]]|waypoints = [[150.0, 72.0, 5.0]]",
     "mission.waypoints[0]", "inside world.obstacles[0]"),
    ("starts on top of each other", "start = [35.0, 50.0, 5.0]|start = [0.5, 5.0, 5.0]", "vehicles[1].start",
     "at least 2 m apart"),
]


def _apply(edit: str) -> str:
    text = _paper_text()
    if edit == "drop_mission":
        head, _, tail = text.partition("[mission]")
        tail = tail[tail.index("[controller]"):]
        return head + tail
    old, new = edit.split("|")
    assert text.count(old) >= 1, f"test fixture out of date: {old!r} not in paper.toml"
    return text.replace(old, new, 1)


@pytest.mark.parametrize(("what", "edit", "dotted", "reason"), BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_file_names_file_and_field(tmp_path: Path, what: str, edit: str, dotted: str,
                                          reason: str) -> None:
    path = _write(tmp_path, _apply(edit))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert err.file == str(path)
    assert err.field == dotted, f"{what}: {err}"
    assert reason in err.reason, f"{what}: {err}"
    msg = str(err)
    assert str(path) in msg and dotted in msg


def test_invalid_toml(tmp_path: Path) -> None:
    path = _write(tmp_path, _paper_text().replace("[formation]", "[formation", 1))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.file == str(path)
    assert "TOML" in info.value.reason
    assert str(path) in str(info.value)


def test_file_that_is_not_utf8_is_named(tmp_path: Path) -> None:
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\xff\xfe name = 1")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.file == str(path) and "UTF-8" in info.value.reason


def test_explicit_start_inside_an_obstacle_is_refused(tmp_path: Path) -> None:
    text = ('name = "inside"\n[world]\nseafloor_depth = 40.0\n'
            '[[world.obstacles]]\nkind = "sphere"\ncenter = [30.0, 0.0, 5.0]\nradius = 4.0\n'
            '[[world.obstacles]]\nkind = "cylinder"\ncenter = [0.0, 0.0]\nradius = 5.0\n'
            '[[vehicles]]\nstart = [0.0, 20.0, 5.0]\n[[vehicles]]\nstart = [1.0, 1.0, 5.0]\n'
            '[mission]\nwaypoints = [[100.0, 0.0, 5.0]]\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, text))
    assert info.value.field == "vehicles[1].start" and "world.obstacles[1]" in info.value.reason
    # beside the sphere, below it: free water
    load_scenario(_write(tmp_path, text.replace("[1.0, 1.0, 5.0]", "[30.0, 0.0, 9.5]")))


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.file == str(path)
    assert "paper" in info.value.reason  # lists the shipped scenarios


def test_section_of_wrong_type(tmp_path: Path) -> None:
    # a top-level key must come before any table header
    text = "formation = 3\n" + _paper_text().replace("[formation]\n", "[ignored_formation]\n", 1)
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == "formation"
    assert "table" in info.value.reason


def test_no_vehicles() -> None:
    data = tomllib.loads(MINIMAL)
    del data["vehicles"]
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "mem.toml")
    assert info.value.field == "vehicles"
    assert info.value.file == "mem.toml"


def test_scenario_error_is_a_value_error_with_parts() -> None:
    err = ScenarioError("f.toml", "a.b", "why")
    assert isinstance(err, ValueError)
    assert str(err) == "f.toml: a.b: why"


@pytest.mark.parametrize(("edit", "dotted"), [
    ("kappa = 0.1|kappa = 0.0", "controller.kappa"),
    ("lambda = 1.0|lambda = 0.0", "controller.lambda"),
    ("kind = \"iapf\"|kind = \"iapf\"\nomega = 0.0", "controller.omega"),
], ids=["kappa", "lambda", "omega"])
def test_zero_divisor_gains_are_rejected(tmp_path: Path, edit: str, dotted: str) -> None:
    path = _write(tmp_path, _apply(edit))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == dotted


def test_dvl_dropout_is_a_probability(tmp_path: Path) -> None:
    path = _write(tmp_path, _paper_text() + "\n[sensors]\ndvl_dropout = 3.0\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == "sensors.dvl_dropout"


def test_too_many_waypoints_are_rejected() -> None:
    data = tomllib.loads(MINIMAL)
    data["mission"]["waypoints"] = [[float(i), 20.0, 5.0] for i in range(MAX_WAYPOINTS)]
    assert len(parse_scenario(data, "mem.toml").mission.waypoints) == MAX_WAYPOINTS
    data["mission"]["waypoints"].append([0.0, 0.0, 5.0])
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "mem.toml")
    assert info.value.field == "mission.waypoints"
    assert "8 bits" in info.value.reason


def test_sonar_faster_than_the_control_rate_is_rejected() -> None:
    data = tomllib.loads(MINIMAL)
    data["sim"] = {"physics_rate": 50.0, "control_rate": 10.0}
    data["sensors"] = {"sonar": {"rate": 10.0}}
    assert parse_scenario(data, "mem.toml").sensors.sonar.rate == 10.0
    data["sensors"]["sonar"]["rate"] = 12.5
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "mem.toml")
    assert info.value.field == "sensors.sonar.rate"
    assert "control_rate" in info.value.reason


def test_comms_has_no_rate_field() -> None:
    data = tomllib.loads(MINIMAL)
    data["comms"] = {"loss_probability": 0.1, "rate": 10.0}
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "mem.toml")
    assert info.value.field == "comms.rate"


def test_paper_scenario_flies_its_own_four_starts_on_the_complete_graph() -> None:
    s = load_scenario("paper")
    assert s.formation.graph is CommGraph.COMPLETE  # named in the file: kept at any fleet size
    assert s.fleet.explicit == s.vehicles
    assert s.with_fleet_size(4) is s
    data = tomllib.loads(_paper_text())
    data["fleet"] = {"count": 4}
    assert parse_scenario(data, str(PAPER), "paper") == s  # [fleet] count = 4 changes nothing


def test_formation_graph_defaults_to_auto_with_degree_4() -> None:
    s = parse_scenario(tomllib.loads(MINIMAL), "mem.toml")
    assert s.formation.graph is CommGraph.AUTO
    assert s.formation.degree == 4
    data = tomllib.loads(MINIMAL)
    data["formation"] = {"graph": "nearest", "degree": 6}
    f = parse_scenario(data, "mem.toml").formation
    assert f.graph is CommGraph.NEAREST and f.degree == 6


def test_fleet_count_generates_starts_and_keeps_the_tables_for_their_own_count() -> None:
    data = tomllib.loads(MINIMAL)
    data["fleet"] = {"count": 6, "start_region": [[-40.0, -30.0], [0.0, 30.0]]}
    s = parse_scenario(data, "mem.toml")
    assert s.n_vehicles == 6
    assert s.fleet.explicit == parse_scenario(tomllib.loads(MINIMAL), "mem.toml").vehicles
    back = s.with_fleet_size(2)
    assert back.vehicles == s.fleet.explicit  # the file's two [[vehicles]] for a fleet of two
    assert s.vehicles[0].start[2] == pytest.approx(5.0)  # the explicit starts' depth by default


def test_fleet_without_vehicle_tables_needs_a_count_and_a_region() -> None:
    data = tomllib.loads(MINIMAL)
    del data["vehicles"]
    data["fleet"] = {"count": 3}
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "mem.toml")
    assert info.value.field == "fleet.start_region"
    assert "required" in info.value.reason
    data["fleet"]["start_region"] = [[0.0, -20.0], [0.0, 20.0]]  # a line of starts is a region too
    s = parse_scenario(data, "mem.toml")
    assert [v.start for v in s.vehicles] == [(0.0, -20.0, 5.0), (0.0, 0.0, 5.0), (0.0, 20.0, 5.0)]


# (description, [fleet] table, dotted field named in the error, words of the reason)
BROKEN_FLEET: list[tuple[str, dict[str, object], str, str]] = [
    ("zero vehicles", {"count": 0}, "fleet.count", "1..64"),
    ("over the wire limit", {"count": 65}, "fleet.count", "1..64"),
    ("fractional count", {"count": 2.5}, "fleet.count", "integer"),
    ("typo", {"count": 3, "start_regoin": [[0, 0], [10, 10]]}, "fleet.start_regoin", "unknown field"),
    ("flat region", {"count": 3, "start_region": [0.0, 0.0, 10.0, 10.0]}, "fleet.start_region",
     "north_min"),
    ("inverted region", {"count": 3, "start_region": [[10.0, 0.0], [0.0, 40.0]]}, "fleet.start_region",
     "south or west"),
    ("region too small", {"count": 9, "start_region": [[0.0, 0.0], [30.0, 30.0]]}, "fleet.start_region",
     "holds at most 4 starts 20 m apart"),
    ("start on an obstacle", {"count": 3, "start_region": [[45.0, -10.0], [55.0, 30.0]]},
     "fleet.start_region", "world.obstacles[0]"),
    ("start below the seafloor", {"count": 3, "start_depth": 45.0}, "fleet.start_depth", "water column"),
]


@pytest.mark.parametrize(("what", "table", "dotted", "reason"), BROKEN_FLEET,
                         ids=[b[0] for b in BROKEN_FLEET])
def test_broken_fleet_names_the_field(what: str, table: dict[str, object], dotted: str, reason: str) -> None:
    data = tomllib.loads(MINIMAL)
    data["fleet"] = table
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "mem.toml")
    assert info.value.field == dotted, f"{what}: {info.value}"
    assert reason in info.value.reason, f"{what}: {info.value}"
    assert info.value.file == "mem.toml"


def test_too_many_vehicle_tables_are_rejected() -> None:
    data = tomllib.loads(MINIMAL)
    data["vehicles"] = [{"start": [0.0, 20.0 * i, 5.0]} for i in range(65)]
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "mem.toml")
    assert info.value.field == "vehicles"
    assert "64" in info.value.reason
    data["vehicles"].pop()
    assert parse_scenario(data, "mem.toml").n_vehicles == 64


@pytest.mark.parametrize("n", [0, 65])
def test_with_fleet_size_bounds(n: int) -> None:
    s = load_scenario("paper")
    with pytest.raises(ScenarioError) as info:
        s.with_fleet_size(n)
    assert info.value.field == "fleet.count"
    assert info.value.file == str(PAPER)


def test_overrides_are_the_command_lines_in_one_place() -> None:
    # shoal-sim, shoal-vehicle, shoal-fleet and shoal-lab apply --vehicles/--seed/--controller/--duration
    # through this one method: every process of a fleet must fly the same scenario from the same flags.
    paper = load_scenario("paper")
    assert paper.with_overrides() is paper
    s = paper.with_overrides(vehicles=6, seed=11, controller=ControllerKind.APF, duration=42.0)
    assert s == paper.with_fleet_size(6).with_seed(11).with_overrides(controller=ControllerKind.APF,
                                                                      duration=42.0)
    assert (s.n_vehicles, s.controller.kind, s.sim.duration) == (6, ControllerKind.APF, 42.0)
    assert s.with_overrides(seed=11) == s  # re-seeding with the same seed changes nothing
