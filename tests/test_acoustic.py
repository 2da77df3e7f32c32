"""The acoustic medium (``common/acoustic.py``), its ``[comms]`` settings, the neighbour prediction and
ageing (``vehicle/guidance/neighbour_prediction.py``, in the vehicle node), the shipped
``paper_acoustic`` scenario and the ``shoal-lab acoustic`` study's edges. The lab against the process
stack on an acoustic medium is in ``tests/test_process_stack.py``."""

from __future__ import annotations

import itertools
import json
import math
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from common import wire
from common.acoustic import (
    AcousticChannel,
    delivery_step,
    message_lost,
    range_loss_probability,
    range_lost,
    transmits,
)
from common.scenario import Comms, CommsMedium, ScenarioError, load_scenario, parse_scenario
from common.zenoh_config import ZenohSettings
from lab.acoustic_study import (
    AcousticStudyConfig,
    acoustic_markdown,
    cell_overrides,
    parse_values,
    run_acoustic_study,
    study_tasks,
)
from lab.cli import main as lab_main
from lab.runner import run_lab
from vehicle.guidance.neighbour_prediction import NEVER, neighbour_known, predict_positions
from vehicle.mavlink.link import MavlinkSettings
from vehicle.process.node import _SENSORS, VehicleNode

ACOUSTIC = Comms(medium=CommsMedium.ACOUSTIC)


def tdma(period: float, slot: float | None = None, **kw: Any) -> Comms:
    return replace(ACOUSTIC, tdma_period=period, tdma_slot=slot, timeout=3 * period + 1, **kw)


# ------------------------------------------------------------------------------------ TDMA slots


def test_tdma_gives_each_vehicle_its_slot_once_a_cycle_in_id_order() -> None:
    comms = tdma(8.0)  # 4 vehicles: 2 s slots
    sent = {v: [k for k in range(400) if transmits(v, k, comms, 4, 10.0)] for v in range(1, 5)}
    assert sent == {1: [0, 80, 160, 240, 320], 2: [20, 100, 180, 260, 340],
                    3: [40, 120, 200, 280, 360], 4: [60, 140, 220, 300, 380]}
    # an explicit slot shorter than the even share: the slots bunch at the cycle's start
    short = tdma(8.0, 0.5)
    assert [k for k in range(100) if transmits(3, k, short, 4, 10.0)] == [10, 90]


def test_a_cycle_off_the_tick_grid_still_transmits_once_a_cycle() -> None:
    comms = tdma(0.75, 0.25)  # 7.5 ticks a cycle at 10 Hz
    ticks = [k for k in range(1500) if transmits(1, k, comms, 3, 10.0)]
    assert len(ticks) == 200 and ticks[:4] == [0, 8, 15, 23]
    assert all(b - a in (7, 8) for a, b in itertools.pairwise(ticks))


def test_no_cycle_and_the_ideal_medium_transmit_every_tick() -> None:
    assert all(transmits(2, k, ACOUSTIC, 4, 10.0) for k in range(50))
    assert all(transmits(2, k, replace(Comms(), tdma_period=8.0), 4, 10.0) for k in range(50))


# ------------------------------------------------------------------------------------ delay


@pytest.mark.parametrize("latency, r, sound, ticks", [
    (0.0, 0.0, 1500.0, 1),  # never before the next tick
    (0.0, 100.0, 1500.0, 1),  # 0.067 s: within the tick
    (0.2, 1500.0, 1500.0, 12),  # 1.2 s
    (0.3, 0.0, 1500.0, 3),  # on a tick boundary: that tick, not the next
    (0.31, 0.0, 1500.0, 4),
    (0.0, 100.0, 50.0, 20),  # 2 s at 50 m/s
])
def test_delivery_step_is_latency_plus_range_over_sound_speed(latency: float, r: float, sound: float,
                                                              ticks: int) -> None:
    comms = replace(ACOUSTIC, latency=latency, sound_speed=sound)
    assert delivery_step(40, r, comms, 10.0) == 40 + ticks
    assert delivery_step(40, 5000.0, Comms(), 10.0) == 41  # ideal: no delay


# ------------------------------------------------------------------------------------ range loss


def test_logistic_loss_is_half_at_its_50_percent_range() -> None:
    comms = replace(ACOUSTIC, loss_range_50=1500.0, loss_range_width=150.0)
    assert range_loss_probability(1500.0, comms) == 0.5
    assert range_loss_probability(1200.0, comms) == pytest.approx(1 / (1 + math.e**2))
    assert range_loss_probability(1800.0, comms) == pytest.approx(1 / (1 + math.e**-2))
    ps = [range_loss_probability(r, comms) for r in np.linspace(0, 5000, 50)]
    assert ps == sorted(ps) and ps[0] < 1e-4 and ps[-1] > 1 - 1e-9
    # the default width is a tenth of the 50 % range
    assert replace(comms, loss_range_width=None).range_width == pytest.approx(150.0)
    # the drawn losses follow the curve: 50 % at r50 within 3 sigma of 4000 draws
    lost = sum(range_lost(7, 1, 2, k, 1500.0, comms) for k in range(4000))
    assert abs(lost / 4000 - 0.5) < 3 * math.sqrt(0.25 / 4000)
    ideal = replace(comms, medium=CommsMedium.IDEAL)
    assert not any(range_lost(7, 1, 2, k, 1500.0, ideal) for k in range(100))


def test_nothing_is_heard_beyond_the_maximum_range() -> None:
    comms = replace(ACOUSTIC, max_range=100.0)
    assert range_loss_probability(100.0, comms) == 0.0
    assert range_loss_probability(100.01, comms) == 1.0
    ch: AcousticChannel[str] = AcousticChannel(comms, 3, 10.0, seed=1)
    pos = np.array([[0.0, 0.0, 5.0], [0.0, 99.0, 5.0], [0.0, 101.0, 5.0]])
    for k in range(20):
        ch.send(1, k, f"m{k}", pos)
    assert [m for _, m in ch.receive(2, 100)] == [f"m{k}" for k in range(20)]
    assert ch.receive(3, 100) == []


def test_channel_delivers_at_the_delivery_step_once_in_step_then_sender_order() -> None:
    comms = replace(ACOUSTIC, latency=0.2, sound_speed=100.0)
    ch: AcousticChannel[str] = AcousticChannel(comms, 3, 10.0, seed=0)
    pos = np.array([[0.0, 0.0, 0.0], [0.0, 20.0, 0.0], [0.0, 40.0, 0.0]])
    ch.send(3, 5, "3@5", pos)  # to 1: 0.2 + 0.4 s = 6 ticks; to 2: 0.4 s = 4 ticks
    ch.send(2, 5, "2@5", pos)  # to 1 and 3: 4 ticks
    ch.send(1, 6, "1@6", pos)  # to 2: 4 ticks
    assert ch.receive(1, 8) == []
    assert ch.receive(1, 9) == [(2, "2@5")]
    assert ch.receive(1, 9) == []  # once
    assert ch.receive(1, 11) == [(3, "3@5")]
    assert ch.receive(2, 20) == [(3, "3@5"), (1, "1@6")]


def test_losses_are_deterministic_by_seed_and_independent_of_arrival_order() -> None:
    comms = replace(ACOUSTIC, loss_range_50=50.0, loss_range_width=10.0)
    pos = np.array([[0.0, 0.0, 0.0], [0.0, 50.0, 0.0], [50.0, 0.0, 0.0]])

    def heard(seed: int, order: list[int]) -> list[tuple[int, str]]:
        ch: AcousticChannel[str] = AcousticChannel(comms, 3, 10.0, seed)
        for k in range(200):
            for s in order:
                ch.send(s, k, f"{s}@{k}", pos)
        return ch.receive(1, 10_000)

    a = heard(3, [2, 3])
    assert a == heard(3, [3, 2])
    assert 60 < len(a) < 340  # about half of 400
    assert a != heard(4, [2, 3])


# ------------------------------------------------------------------------------------ [comms]


def _paper() -> dict[str, Any]:
    with open(Path("common/scenarios/paper.toml").resolve(), "rb") as fh:
        return tomllib.load(fh)


def test_comms_defaults_are_the_ideal_medium() -> None:
    sc = parse_scenario(_paper())
    assert sc.comms == Comms()
    assert sc.comms.medium is CommsMedium.IDEAL and sc.comms.tdma_period == 0.0
    assert math.isinf(sc.comms.loss_range_50) and math.isinf(sc.comms.max_range)


@pytest.mark.parametrize("comms, field, needle", [
    ({"medium": "smoke"}, "comms.medium", "must be one of 'ideal', 'acoustic'"),
    ({"tdma_period": 8.0}, "comms.tdma_period", 'applies only with medium = "acoustic"'),
    ({"medium": "acoustic", "latency": -0.1}, "comms.latency", "must be >= 0.0"),
    ({"medium": "acoustic", "latency": math.nan}, "comms.latency", "must be a finite number"),
    ({"medium": "acoustic", "sound_speed": 0.0}, "comms.sound_speed", "must be > 0"),
    ({"medium": "acoustic", "tdma_period": -8.0}, "comms.tdma_period", "must be >= 0.0"),
    ({"medium": "acoustic", "tdma_period": 8.0, "tdma_slot": 9.0, "timeout": 20.0}, "comms.tdma_slot",
     "longer than the tdma_period"),
    ({"medium": "acoustic", "tdma_period": 8.0, "tdma_slot": 3.0, "timeout": 20.0}, "comms.tdma_slot",
     "4 slots of 3 s do not fit in the 8 s tdma_period"),
    ({"medium": "acoustic", "tdma_period": 8.0}, "comms.timeout", "must be longer than the tdma_period"),
    ({"medium": "acoustic", "loss_range_50": -1.0}, "comms.loss_range_50", "must be > 0"),
    ({"medium": "acoustic", "max_range": -math.inf}, "comms.max_range", "must be a finite number"),
    ({"medium": "acoustic", "loss_range_width": 0.0}, "comms.loss_range_width", "must be > 0"),
    ({"medium": "acoustic", "tdma": 8.0}, "comms.tdma", "unknown field"),
])
def test_bad_comms_settings_are_refused_naming_the_field(comms: dict[str, Any], field: str,
                                                         needle: str) -> None:
    data = _paper()
    data["comms"] = comms
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "paper.toml")
    assert info.value.field == field and needle in info.value.reason, str(info.value)
    assert "\n" not in str(info.value)


def test_a_fleet_that_outgrows_the_explicit_slots_is_refused() -> None:
    data = _paper()
    data["comms"] = {"medium": "acoustic", "tdma_period": 8.0, "tdma_slot": 2.0, "timeout": 20.0}
    sc = parse_scenario(data, "paper.toml")
    with pytest.raises(ScenarioError, match="5 slots of 2 s do not fit"):
        sc.with_fleet_size(5)
    # the even share follows the fleet size
    del data["comms"]["tdma_slot"]
    assert parse_scenario(data).with_fleet_size(16).n_vehicles == 16


# ------------------------------------------------------------------------------------ prediction


def test_known_until_the_timeout_and_not_after_a_lost_message() -> None:
    msg = np.array([9, 9, 5, NEVER, 9])
    lost = np.array([NEVER, 7, 7, NEVER, 10])
    assert neighbour_known(msg, lost, 10, 20).tolist() == [True, True, False, False, False]
    assert neighbour_known(msg[:1], lost[:1], 30, 20).tolist() == [True]  # 20 ticks beyond the exchange
    assert neighbour_known(msg[:1], lost[:1], 31, 20).tolist() == [False]


def test_prediction_is_constant_velocity_beyond_the_exchange_tick() -> None:
    pos = np.array([[10.0, 0.0, 5.0], [0.0, 20.0, 5.0], [1.0, 1.0, 1.0]])
    vel = np.array([[1.0, 0.5, 0.0], [0.0, -2.0, 0.1], [3.0, 3.0, 3.0]])
    out = predict_positions(pos, vel, np.array([9, 4, NEVER]), 10, 0.1)
    assert out[0].tolist() == pos[0].tolist()  # one tick old: the message as is
    np.testing.assert_allclose(out[1], [0.0, 20.0 - 2.0 * 0.5, 5.0 + 0.1 * 0.5])
    assert out[2].tolist() == pos[2].tolist()  # never heard: untouched
    assert pos[1].tolist() == [0.0, 20.0, 5.0]  # a new array
    # per receiver (R, N, 3) as the lab has it
    stacked = predict_positions(np.stack([pos, pos]), np.stack([vel, vel]),
                                np.array([[9, 4, NEVER], [4, 9, NEVER]]), 10, 0.1)
    np.testing.assert_array_equal(stacked[0], out)
    np.testing.assert_allclose(stacked[1, 0], [10.5, 0.25, 5.0])


@pytest.fixture
def acoustic_node(pair_scenario: Callable[..., Path]) -> Iterator[VehicleNode]:
    path = pair_scenario()
    path.write_text(path.read_text() + '\n[comms]\nmedium = "acoustic"\ntdma_period = 1.0\ntimeout = 3.0\n'
                    "loss_probability = 0.5\n")
    session = ZenohSettings(listen=("tcp/127.0.0.1:0",)).open()
    n = VehicleNode(load_scenario(path), 1, session, mavlink=MavlinkSettings(port=0, targets=()))
    try:
        yield n
    finally:
        n.close()
        session.close()


def _relay(node: VehicleNode, tick: int, *states: wire.NavState) -> None:
    empty = {k: wire.empty_samples(wire.Sample[k.upper()])
             for k in ("imu", "dvl", "depth", "ahrs", "gps", "usbl")}
    bundle = wire.SensorBundle(1, tick, tick * 0.1, neighbours=states, **empty)
    node._handle((_SENSORS, wire.key_sensors(1), wire.encode(bundle)))


def _state(step: int) -> wire.NavState:
    return wire.NavState(2, step, step * 0.1, (5.0, 10.0, 5.0), (1.0, -0.5, 0.0), (0.0, 5.0, 0.0))


def test_the_node_predicts_a_delayed_neighbour_and_ages_it_out(acoustic_node: VehicleNode) -> None:
    seed = acoustic_node.scenario.sim.seed
    slots = range(5, 800, 10)  # vehicle 2's: the second half of each 1 s cycle
    s = next(k for k in slots if not message_lost(seed, 2, k, 0.5))
    lost = next(k for k in slots if k > s and message_lost(seed, 2, k, 0.5))
    later = next(k for k in slots if k > lost and not message_lost(seed, 2, k, 0.5))
    _relay(acoustic_node, s + 4, _state(s))  # heard 4 ticks after it was sent
    assert not acoustic_node._fleet_view(s + 3).known[1]  # not yet in the water for this tick
    view = acoustic_node._fleet_view(s + 9)
    assert view.known[1]
    np.testing.assert_allclose(view.position[1], [5.0 + 0.8, 10.0 - 0.4, 5.0])  # 8 ticks beyond one
    assert tuple(view.velocity[1]) == (1.0, -0.5, 0.0)
    assert acoustic_node._fleet_view(s + 31).known[1]  # 3 s timeout: 30 ticks beyond the exchange
    assert not acoustic_node._fleet_view(s + 32).known[1]
    # a message known lost (the shared hash) drops the neighbour until the next one is heard
    _relay(acoustic_node, lost + 1, _state(lost))
    assert not acoustic_node._fleet_view(lost + 2).known[1]
    _relay(acoustic_node, later + 1, _state(later))
    assert acoustic_node._fleet_view(later + 1).known[1]


# ------------------------------------------------------------------------------------ scenario, study


@pytest.mark.slow
def test_paper_acoustic_loads_and_converges() -> None:
    sc = load_scenario("paper_acoustic")
    assert sc.comms.medium is CommsMedium.ACOUSTIC and sc.comms.tdma_period == 8.0
    slots = [k for k in range(200) if transmits(3, k, sc.comms, sc.n_vehicles, sc.sim.control_rate)]
    assert slots == [40, 120]
    result = run_lab(sc)
    s = result.summary
    assert s["success"] and s["collisions"] == 0, s
    assert s["final_formation_error_m"] < 1.0, s  # type: ignore[operator]


def test_study_cells_are_valid_scenarios_and_bad_grids_one_line_errors(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = AcousticStudyConfig("paper_acoustic", [0.0, 16.0], [math.inf, 750.0], [0, 1], 1, tmp_path)
    cells = study_tasks(cfg)
    assert [(p, r) for p, r, _ in cells] == [(0.0, math.inf), (0.0, 750.0), (16.0, math.inf), (16.0, 750.0)]
    assert all(len(t) == 2 for _, _, t in cells)
    assert len({t.key for _, _, ts in cells for t in ts}) == 8
    ov = cell_overrides(cfg, 16.0, 750.0, 4, 20.0)
    assert "comms.tdma_slot=4.0" in ov and "comms.timeout=40.0" in ov and "comms.loss_range_50=750.0" in ov
    with pytest.raises(ValueError, match="--periods: '-2' must be >= 0"):
        parse_values("0,-2", "--periods")
    assert lab_main(["acoustic", "--periods", "0,x", "--run-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--periods: 'x' is not a number" in err
    md = acoustic_markdown([{"tdma_period_s": 8.0, "loss_range_50_m": None, "success_rate": 0.5,
                             "success_ci95": [0.2, 0.8],
                             "final_formation_error_m": {"p25": 0.1, "p50": 0.2, "p75": 0.3}}], cfg)
    assert "| 8 | 50% [20, 80] |" in md and "| 8 | 0.20 [0.10, 0.30] |" in md


@pytest.mark.slow
def test_study_writes_its_table_and_plot_and_resumes(tmp_path: Path,
                                                    pair_scenario: Callable[..., Path]) -> None:
    path = pair_scenario(duration=15.0)
    cfg = AcousticStudyConfig(str(path), [0.0, 2.0], [math.inf, 8.0], [0], 1, tmp_path / "out",
                              progress=False)
    cells = run_acoustic_study(cfg)
    assert [(c["tdma_period_s"], c["loss_range_50_m"]) for c in cells] == [(0.0, None), (0.0, 8.0),
                                                                              (2.0, None), (2.0, 8.0)]
    assert all(c["runs"] == 1 and c["errors"] == 0 and c["success_ci95"] is not None for c in cells)
    # a 50 % range inside the pair's 10 m spacing changes the flight
    errors = [c["final_formation_error_m"]["p50"] for c in cells]
    assert errors[0] != errors[1] and errors[2] != errors[3]
    md = (tmp_path / "out" / "acoustic.md").read_text()
    assert "| TDMA period (s) | no range loss | 50 % at 8 m |" in md
    assert (tmp_path / "out" / "acoustic.png").stat().st_size > 0
    doc = json.loads((tmp_path / "out" / "acoustic.json").read_text())
    assert doc["cells"] == cells
    # rerun: every row is in runs.csv already, nothing is flown again
    table = (tmp_path / "out" / "runs.csv").read_text()
    assert run_acoustic_study(cfg) == cells
    assert (tmp_path / "out" / "runs.csv").read_text() == table
