"""``planner_replan_ms_max``: the worst CPU time of one re-plan of the planned controller.

A re-plan (:meth:`vehicle.guidance.route_guide.RouteGuide.new_plan`) is two planner calls, at the
formation's clearance and at one vehicle's; the bench times it on maps built to be the planner's
worst case -- walls across the whole planning window, each open at alternate ends (A* expands most of
the window), fields of random returns dense enough to leave only narrow channels, and a wall with no
opening at all (the search runs to its expansion cap or exhausts the window). CPU time
(``time.process_time``), so that the figure does not depend on what else the machine runs.
"""

from __future__ import annotations

import time

import numpy as np

from common.scenario import FormationShape
from vehicle.guidance.route_guide import RouteGuide
from vehicle.guidance.route_planner import warm_up
from vehicle.navigation.sonar_map import SonarMap


def _maze(pitch: float = 16.0) -> SonarMap:
    """Walls across the window, open at alternate ends inside it: the route zigzags through them all."""
    m = SonarMap()
    for k, north in enumerate(np.arange(20.0, 200.0, pitch)):
        es = np.arange(-240.0, 240.0, 1.0)
        es = es[es > -60.0] if k % 2 else es[es < 60.0]
        m.add_points(np.column_stack([np.full(es.shape, north), es, np.zeros(es.shape)]))
    return m


def _field(seed: int, count: int = 600) -> SonarMap:
    rng = np.random.default_rng(seed)
    m = SonarMap()
    centres = rng.uniform([10.0, -200.0], [200.0, 200.0], (count, 2))
    a = np.linspace(0.0, 2 * np.pi, 24)
    for c in centres:
        r = rng.uniform(1.0, 4.0)
        m.add_points(np.column_stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a), np.zeros(a.shape)]))
    return m


def _closed() -> SonarMap:
    m = SonarMap()
    es = np.arange(-500.0, 500.0, 1.0)
    m.add_points(np.column_stack([np.full(es.shape, 100.0), es, np.zeros(es.shape)]))
    return m


def bench_planner(repeats: int = 3) -> dict[str, float]:
    """The worst re-plan (ms CPU) over the bench's maps, and the worst single planner call."""
    warm_up()
    maps = [_maze(), _maze(10.0), _closed(), *(_field(s) for s in range(5))]
    guides = [RouteGuide(0, n, FormationShape.LINE, spacing, 5.4, 5.0)
              for n, spacing in ((3, 15.0), (16, 10.0))]
    worst = 0.0
    single = 0.0
    for m in maps:
        for g in guides:
            for _ in range(repeats):
                t0 = time.process_time()
                g.new_plan(m, np.zeros(2), np.array([220.0, 0.0]), 0, 1)
                worst = max(worst, 1e3 * (time.process_time() - t0))
                single = max(single, g.plan_ms_max)
    return {"planner_replan_ms_max": round(worst, 2), "planner_call_ms_max": round(single, 2)}
