"""Fleet benchmarks: the process stack (``shoal-fleet``) measured from outside, as a user runs it.

Every figure comes from real processes on this machine: the launcher started as ``python -m
fleet.cli`` (or, where it needs an option the command line has not got, as a small child process
that calls the launcher the way the command line does), the simulator's ``RUN/sim_stats.json``, the
vehicles' logs, and ``/proc`` of the running children. Each function prints its progress.

* :func:`bench_stack_paper` -- ``stack_paper_rtf``: ``shoal-fleet run --scenario paper`` in lockstep,
  sim time over the simulator's wall time, and what a tick costs (wall and CPU);
* :func:`bench_lockstep_floor` -- ``lockstep_floor_rtf``: the same exchange between five processes
  with no work in them, the ceiling of ``stack_paper_rtf`` for this design on this machine;
* :func:`bench_fleet_realtime` -- one realtime fleet of N vehicles on an open-water scenario (with
  the vehicles flying: armed at start, as ``up`` with a ground station would have them), 60 s of
  sim time at speed 1: tick lateness p50/p99, the vehicles' answer latency, CPU per vehicle, the
  vehicles' proportional set size, and the wall time until ``fleet.json`` listed every vehicle up;
* :func:`bench_realtime_max_vehicles` -- the largest N of a short search that holds real time;
* :func:`bench_up_ready` -- ``shoal-fleet up`` of N vehicles, until ``fleet.json`` lists all up;
* :func:`bench_neighbour_latency` -- one vehicle process's NavState to another's loop, over the
  vehicles' Zenoh settings and inbox, beside a plain zenoh-python round trip in the same run.
"""

from __future__ import annotations

import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable
_CLK = os.sysconf("SC_CLK_TCK")

#: Open water for the realtime fleets: no obstacles, a goal 2 km ahead (nobody arrives within the
#: run), a line abreast of N at 10 m from a start box that holds 64 starts 20 m apart.
OPEN_WATER = """\
name = "bench-open-water"
description = "fleet benchmarks: open water, a far goal"

[world]
origin = { lat = 59.9, lon = 10.7 }
seafloor_depth = 60.0

[formation]
shape = "line"
spacing = 10.0

[fleet]
count = 4
start_region = [[0.0, -80.0], [160.0, 80.0]]
start_depth = 5.0

[mission]
waypoints = [[2000.0, 0.0, 5.0]]

[sim]
duration = 600.0
seed = 1
"""

#: What the paper must fly to through the process stack (the lab's figures, README).
PAPER_FIGURES = {"time_to_target_s": 390.3, "min_separation_m": 5.18, "min_obstacle_clearance_m": 11.191,
                 "final_formation_error_m": 0.284}


def _say(text: str) -> None:
    print(f"  [fleet bench] {text}", flush=True)


def _json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _vehicle_cpu_from_logs(run_dir: Path) -> list[float]:
    """Each vehicle's CPU seconds over its run loop, from its last log line (``... 1.23 s CPU``)."""
    out = []
    for p in sorted((run_dir / "logs").glob("vehicle*.log")):
        m = re.findall(r"([\d.]+) s CPU", p.read_text(errors="replace"))
        if m:
            out.append(float(m[-1]))
    return out


def _cpu_s(pid: int) -> float | None:
    """utime + stime of a live process, s (every thread)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _CLK


def _smaps_mib(pid: int) -> dict[str, float]:
    """``/proc/PID/smaps_rollup`` in MiB: Rss, Pss, private (clean + dirty)."""
    try:
        text = Path(f"/proc/{pid}/smaps_rollup").read_text()
    except OSError:
        return {}
    kb = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[-1] == "kB":
            kb[parts[0].rstrip(":")] = int(parts[1])
    return {"rss": kb.get("Rss", 0) / 1024, "pss": kb.get("Pss", 0) / 1024,
            "private": (kb.get("Private_Clean", 0) + kb.get("Private_Dirty", 0)) / 1024}


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONUNBUFFERED="1")


# ------------------------------------------------------------------------------- lockstep paper


def bench_stack_paper(repeats: int = 1) -> dict[str, Any]:
    """``shoal-fleet run --scenario paper`` in lockstep, ``repeats`` times (kernels compiled first by
    a warm-up of the launcher itself). The median run's figures."""
    runs = []
    for i in range(repeats):
        with tempfile.TemporaryDirectory(prefix="bench-stack-") as tmp:
            run_dir = Path(tmp) / "run"
            _say(f"shoal-fleet run --scenario paper --clock lockstep ({i + 1}/{repeats}) ...")
            t0 = time.monotonic()
            proc = subprocess.run([PY, "-m", "fleet.cli", "run", "--scenario", "paper", "--clock", "lockstep",
                                   "--run-dir", str(run_dir), "--no-plots"], cwd=REPO, env=_env(),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=False)
            launcher_wall = time.monotonic() - t0
            st = _json(run_dir / "sim_stats.json")
            summary = _json(run_dir / "summary.json")
            if proc.returncode != 0 or not st:
                _say(f"run failed (exit {proc.returncode}): {proc.stderr[-2000:]}")
                continue
            vcpu = _vehicle_cpu_from_logs(run_dir)
            steps = max(int(st["steps"]), 1)
            wait = float(st.get("start_wait_s") or 0.0)
            loop = float(st["wall_time_s"]) - wait
            r = {
                "rtf": float(st["sim_time_s"]) / float(st["wall_time_s"]),
                "rtf_ticking": float(st["sim_time_s"]) / loop if loop > 0 else None,
                "start_wait_s": wait,
                "wall_ms_per_tick": loop / steps * 1e3,
                "sim_cpu_ms_per_tick": (float(st["cpu_time_s"]) / steps * 1e3
                                        if "cpu_time_s" in st else None),
                "vehicle_cpu_ms_per_tick": (statistics.mean(vcpu) / steps * 1e3) if vcpu else None,
                "launcher_wall_s": launcher_wall,
                "figures_ok": all(summary.get(k) is not None and abs(float(summary[k]) - v) <= 0.0015
                                  for k, v in PAPER_FIGURES.items()) and bool(summary.get("success")),
                "figures": {k: summary.get(k) for k in PAPER_FIGURES},
            }
            runs.append(r)
            _say(f"  rtf {r['rtf']:.1f} (ticking {r['rtf_ticking']:.1f}), {r['wall_ms_per_tick']:.2f} ms "
                 f"a tick, CPU a tick: sim {r['sim_cpu_ms_per_tick']} ms, vehicle "
                 f"{r['vehicle_cpu_ms_per_tick']} ms; figures "
                 f"{'as the lab' if r['figures_ok'] else 'DIFFER: ' + str(r['figures'])}")
    if not runs:
        return {"stack_paper_rtf": None}
    best = sorted(runs, key=lambda r: r["rtf"])[len(runs) // 2]
    out: dict[str, Any] = {"stack_paper_rtf": round(best["rtf"], 1)}
    for k in ("rtf_ticking", "start_wait_s", "wall_ms_per_tick", "sim_cpu_ms_per_tick",
              "vehicle_cpu_ms_per_tick", "launcher_wall_s"):
        v = best[k]
        out[f"stack_paper_{k}"] = None if v is None else round(v, 3 if "ms" in k else 2)
    out["stack_paper_figures_as_lab"] = best["figures_ok"]
    return out


# ------------------------------------------------------------------------------ realtime fleets

#: The child that runs ``shoal-fleet up`` with the vehicles armed at start (``FleetOptions.arm_on_start``;
#: the command line's ``up`` waits for a ground station to arm them). Older trees lack the option.
_UP_CHILD = """
import dataclasses, sys, threading
from pathlib import Path
from common.scenario import ClockMode
from fleet.launcher import FleetOptions, serve_fleet
n, duration, run_dir, timeout = int(sys.argv[1]), float(sys.argv[2]), Path(sys.argv[3]), float(sys.argv[4])
names = {f.name for f in dataclasses.fields(FleetOptions)}
extra = {k: v for k, v in (("arm_on_start", True), ("mavlink_port_base", 0)) if k in names}
if sys.argv[6] == "router":  # the simulator routes, the vehicles are its clients
    extra.update(extra_sim_args=("--zenoh-mode", "router"), extra_vehicle_args=("--zenoh-mode", "client"))
opts = FleetOptions(scenario=sys.argv[5], run_dir=run_dir, vehicles=n, clock=ClockMode.REALTIME, speed=1.0,
                    duration=duration, start_timeout=timeout, **extra)
serve_fleet(opts, plots=False, ready=lambda fleet: print("READY", flush=True))
"""


def _wait_manifest(run_dir: Path, n: int, proc: subprocess.Popen[bytes], deadline: float) -> dict[str, Any]:
    """The manifest once it lists ``n`` vehicles running (or {} at the deadline / if the launcher died)."""
    while time.monotonic() < deadline and proc.poll() is None:
        m = _json(run_dir / "fleet.json")
        vehicles = m.get("vehicles") or []
        if len(vehicles) == n and all(v.get("state") == "running" for v in vehicles):
            return m
        time.sleep(0.02)
    return {}


def _open_water(tmp: Path) -> Path:
    path = tmp / "open_water.toml"
    path.write_text(OPEN_WATER)
    return path


def bench_fleet_realtime(n: int, seconds: float = 60.0, start_timeout: float = 240.0,
                         topology: str = "peer") -> dict[str, Any]:
    """One realtime fleet of ``n`` flying vehicles for ``seconds`` of sim time (plus a 10 s lead-in),
    measured from outside. Passes (``ok``) if it held real time (the simulator reached the duration
    in about as much wall time), the ticks' p99 lateness is under 20 ms and no vehicle was declared
    dead; ``answers_on_time`` if, besides, at most 1 % of the ticks applied a command older than the
    answer to the last bundle. ``topology``: ``peer`` (the default stack: every process a Zenoh
    peer) or ``router`` (the simulator a Zenoh router, the vehicles its clients)."""
    lead = 10.0
    with tempfile.TemporaryDirectory(prefix=f"bench-rt{n}-") as tmp:
        run_dir = Path(tmp) / "run"
        scenario = _open_water(Path(tmp))
        _say(f"realtime fleet of {n} vehicles ({topology}): starting ...")
        t0 = time.monotonic()
        proc = subprocess.Popen([PY, "-c", _UP_CHILD, str(n), str(seconds + lead), str(run_dir),
                                 str(start_timeout), str(scenario), topology], cwd=REPO, env=_env(),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        out: dict[str, Any] = {"n": n, "topology": topology}
        try:
            m = _wait_manifest(run_dir, n, proc, t0 + start_timeout + 60.0)
            ready = time.monotonic() - t0
            if not m:
                _say(f"  not up after {ready:.0f} s")
                return {"n": n, "ok": False, "why": "not up"}
            out["up_ready_s"] = round(ready, 2)
            pids = [int(v["pid"]) for v in m["vehicles"]]
            sim_pid = int(m["sim"]["pid"])
            _say(f"  up in {ready:.1f} s; flying {seconds:.0f} s ...")
            time.sleep(lead)
            cpu0 = {p: _cpu_s(p) for p in [*pids, sim_pid]}
            w0 = time.monotonic()
            mem: list[dict[str, float]] = []
            while time.monotonic() - w0 < seconds - 5.0 and proc.poll() is None:
                time.sleep(1.0)
                if not mem and time.monotonic() - w0 > seconds / 2:
                    mem = [x for p in pids if (x := _smaps_mib(p))]
            cpu1 = {p: _cpu_s(p) for p in [*pids, sim_pid]}
            window = time.monotonic() - w0
            proc.wait(timeout=seconds + start_timeout)
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    proc.kill()
        st = _json(run_dir / "sim_stats.json")
        per = [(cpu1[p] - cpu0[p]) / window for p in pids
               if cpu0.get(p) is not None and cpu1.get(p) is not None]  # type: ignore[operator]
        sim_cpu = ((cpu1[sim_pid] - cpu0[sim_pid]) / window  # type: ignore[operator]
                   if cpu0.get(sim_pid) is not None and cpu1.get(sim_pid) is not None else None)
        wall = float(st.get("wall_time_s") or 0.0) - float(st.get("start_wait_s") or 0.0)
        sim_t = float(st.get("sim_time_s") or 0.0)
        p50, p99 = st.get("tick_lateness_p50_s"), st.get("tick_lateness_p99_s")
        out.update({
            "sim_time_s": sim_t, "ticking_wall_s": round(wall, 2),
            "held_real_time": bool(sim_t >= seconds + lead - 0.05 and wall <= 1.02 * sim_t + 0.5),
            "tick_lateness_p50_ms": None if p50 is None else round(p50 * 1e3, 2),
            "tick_lateness_p99_ms": None if p99 is None else round(p99 * 1e3, 2),
            "answer_latency_p50_ms": (None if st.get("answer_latency_p50_s") is None
                                      else round(st["answer_latency_p50_s"] * 1e3, 2)),
            "answer_latency_p99_ms": (None if st.get("answer_latency_p99_s") is None
                                      else round(st["answer_latency_p99_s"] * 1e3, 2)),
            "late_answers_pct": (round(100.0 * st["late_answers"] / st["answers_due"], 3)
                                 if st.get("answers_due") else None),
            "dead_vehicles": st.get("dead_vehicles"),
            "vehicle_cpu_pct_mean": round(100 * statistics.mean(per), 2) if per else None,
            "vehicle_cpu_pct_max": round(100 * max(per), 2) if per else None,
            "sim_cpu_pct": None if sim_cpu is None else round(100 * sim_cpu, 1),
            "vehicle_pss_mib": round(statistics.median(x["pss"] for x in mem), 1) if mem else None,
            "vehicle_private_mib": round(statistics.median(x["private"] for x in mem), 1) if mem else None,
            "vehicle_rss_mib": round(statistics.median(x["rss"] for x in mem), 1) if mem else None,
        })
        out["ok"] = bool(out["held_real_time"] and p99 is not None and p99 < 0.020
                         and not st.get("dead_vehicles"))
        late = out["late_answers_pct"]
        out["answers_on_time"] = bool(out["ok"] and late is not None and late <= 1.0)
        _say(f"  {'holds' if out['ok'] else 'does NOT hold'} real time"
             f"{' (answers on time)' if out['answers_on_time'] else ''}: lateness p50 "
             f"{out['tick_lateness_p50_ms']} ms p99 {out['tick_lateness_p99_ms']} ms, answers p50 "
             f"{out['answer_latency_p50_ms']} p99 {out['answer_latency_p99_ms']} ms (late "
             f"{out['late_answers_pct']} %), CPU a vehicle {out['vehicle_cpu_pct_mean']} % (max "
             f"{out['vehicle_cpu_pct_max']} %), sim {out['sim_cpu_pct']} %, PSS a vehicle "
             f"{out['vehicle_pss_mib']} MiB (private {out['vehicle_private_mib']}), dead "
             f"{out['dead_vehicles']}")
        return out


def bench_realtime_max_vehicles(candidates: tuple[int, ...] = (32, 48, 64, 24, 16),
                                seconds: float = 60.0, router_at: int | None = 32) -> dict[str, Any]:
    """The largest N that holds real time, searched from ``candidates[0]``: up through the larger ones
    while they hold, down through the smaller ones (in order) until one holds. Every fleet flown is
    reported; the 32-vehicle one also gives ``vehicle_pss_mib`` and ``fleet_up_ready_s_n32``.
    ``router_at``: also fly that many with the simulator as a Zenoh router (an option, not the
    default stack)."""
    first, larger = candidates[0], sorted(c for c in candidates if c > candidates[0])
    smaller = [c for c in candidates[1:] if c < first]
    flown: dict[int, dict[str, Any]] = {}
    best = 0
    res = flown[first] = bench_fleet_realtime(first, seconds)
    if res.get("ok"):
        best = first
        for c in larger:
            res = flown[c] = bench_fleet_realtime(c, seconds)
            if not res.get("ok"):
                break
            best = c
    else:
        for c in smaller:
            res = flown[c] = bench_fleet_realtime(c, seconds)
            if res.get("ok"):
                best = c
                break
    out: dict[str, Any] = {"fleet_realtime_max_vehicles": best,
                           "fleet_realtime_max_vehicles_answers_on_time": max(
                               [k for k, v in flown.items() if v.get("answers_on_time")], default=0),
                           "fleet_realtime_runs": {str(k): v for k, v in sorted(flown.items())}}
    if router_at:
        out["fleet_realtime_router_run"] = r = bench_fleet_realtime(router_at, seconds, topology="router")
        out[f"fleet_router_n{router_at}_holds"] = r.get("ok")
    r32 = flown.get(32)
    if r32:
        out["vehicle_pss_mib"] = r32.get("vehicle_pss_mib")
        out["vehicle_private_mib"] = r32.get("vehicle_private_mib")
        out["fleet_up_ready_s_n32"] = r32.get("up_ready_s")
        out["fleet_n32_vehicle_cpu_pct"] = r32.get("vehicle_cpu_pct_mean")
        out["fleet_n32_tick_lateness_p50_ms"] = r32.get("tick_lateness_p50_ms")
        out["fleet_n32_tick_lateness_p99_ms"] = r32.get("tick_lateness_p99_ms")
        out["fleet_n32_answer_latency_p99_ms"] = r32.get("answer_latency_p99_ms")
    return out


def bench_up_ready(n: int = 4, repeats: int = 3) -> float | None:
    """``shoal-fleet up --vehicles n`` (realtime, the open-water scenario): wall s from starting the
    command to ``fleet.json`` listing every vehicle running; median of ``repeats``."""
    took = []
    for i in range(repeats):
        with tempfile.TemporaryDirectory(prefix=f"bench-up{n}-") as tmp:
            run_dir = Path(tmp) / "run"
            scenario = _open_water(Path(tmp))
            t0 = time.monotonic()
            ports = ["--mavlink-port-base", "0"] if _has_flag("--mavlink-port-base") else []
            proc = subprocess.Popen([PY, "-m", "fleet.cli", "up", "--scenario", str(scenario), "--vehicles",
                                     str(n), "--clock", "realtime", "--run-dir", str(run_dir), "--no-plots",
                                     *ports], cwd=REPO, env=_env(), stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)
            try:
                m = _wait_manifest(run_dir, n, proc, t0 + 120.0)
                if m:
                    took.append(time.monotonic() - t0)
                    _say(f"shoal-fleet up --vehicles {n} ({i + 1}/{repeats}): fleet.json all up after "
                         f"{took[-1]:.2f} s")
            finally:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    proc.kill()
    return round(statistics.median(took), 2) if took else None


_FLEET_UP_HELP: str | None = None


def _has_flag(flag: str) -> bool:
    global _FLEET_UP_HELP  # noqa: PLW0603 -- asked once per run
    if _FLEET_UP_HELP is None:
        _FLEET_UP_HELP = subprocess.run([PY, "-m", "fleet.cli", "up", "--help"], cwd=REPO, env=_env(),
                                        capture_output=True, text=True, check=False).stdout
    return flag in _FLEET_UP_HELP


# ---------------------------------------------------------------------------- neighbour latency

#: The child scripts' plain zenoh-python session: peer, no scouting, listening or connecting.
_RAW_SESSION = """
def raw_session(endpoint, listen):
    import zenoh
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"'); cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints" if listen else "connect/endpoints", f'["{endpoint}"]')
    return zenoh.open(cfg)
"""

#: One side of the latency pair. ``shoal``: a vehicle's Zenoh settings (the vehicle command line's
#: defaults) and inbox; it publishes encoded NavStates of its own and answers each NavState of its
#: peer after decoding it in its loop. ``raw``: zenoh-python as it comes, echoing bytes.
_LATENCY_CHILD = _RAW_SESSION + """
import sys, time
from common import wire
from common.zenoh_config import ZenohSettings, add_zenoh_args, zenoh_settings_from_args
import argparse
mode, role, endpoint, count = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
END = 4000000000  # the step that ends the pong
me, peer = (1, 2) if role == "ping" else (2, 1)
if mode == "shoal":
    p = argparse.ArgumentParser()
    try:
        add_zenoh_args(p, listen=["tcp/127.0.0.1:0"], connect=[], runtime="one")
    except TypeError:  # a tree without the runtime knob
        add_zenoh_args(p, listen=["tcp/127.0.0.1:0"], connect=[])
    flags = ["--listen", endpoint] if role == "pong" else ["--connect", endpoint]
    settings = zenoh_settings_from_args(p.parse_args(flags))
    session = settings.open()
    try:
        from common.inbox import Inbox
        inbox = Inbox(direct=getattr(settings, "direct_callbacks", True))
        handler, get = inbox.handler, None
    except ImportError:  # a tree with the old inbox: queue.Queue and zenoh-python's own threads
        import queue
        from common.inbox import drain
        q = queue.Queue()
        class _I:
            put = q.put
            def drain(self, handle, timeout): drain(q, handle, timeout)
        inbox = _I()
        handler = lambda fn: fn
    pub = session.declare_publisher(f"bench/nav/{me}")
    def on_nav(sample):
        inbox.put(("nav", str(sample.key_expr), sample.payload.to_bytes()))
    sub = session.declare_subscriber(f"bench/nav/{peer}", handler(on_nav))
    got = []
    def handle(item):
        msg = wire.decode(item[2])
        got.append((time.monotonic(), msg))
    def nav(step):
        return wire.encode(wire.NavState(me, step, time.monotonic(), (1.0, 2.0, 3.0), (0.1, 0.2, 0.3),
                                         (0.0, 5.0, 0.0), 0))
    def recv(timeout):
        deadline = time.monotonic() + timeout
        while not got and time.monotonic() < deadline:
            inbox.drain(handle, deadline - time.monotonic())
        return got.pop(0) if got else None
    send = lambda step: pub.put(nav(step))
else:
    import queue
    session = raw_session(endpoint, listen=role == "pong")
    q = queue.Queue()
    pub = session.declare_publisher(f"bench/raw/{me}")
    sub = session.declare_subscriber(f"bench/raw/{peer}",
                                     lambda s: q.put((time.monotonic(), s.payload.to_bytes())))
    def recv(timeout):
        try:
            return q.get(timeout=timeout)
        except queue.Empty:
            return None
    send = lambda step: pub.put(step.to_bytes(4, "little") + bytes(92))
if role == "pong":
    while True:
        r = recv(30.0)
        if r is None:
            break
        step = r[1].step if mode == "shoal" else int.from_bytes(r[1][:4], "little")
        if step == END:
            break
        send(step)
else:
    time.sleep(1.0)
    for _ in range(100):  # until the peer answers (the link and its subscriptions are up)
        send(0)
        if recv(0.2) is not None:
            break
    while recv(0.2) is not None:
        pass
    one_way, rtt = [], []
    for step in range(1, count + 1):
        t0 = time.monotonic()
        send(step)
        r = recv(2.0)
        if r is None:
            continue
        rtt.append(r[0] - t0)
        if mode == "shoal":
            one_way.append(r[0] - r[1].t)  # the pong's NavState: stamped when it was encoded
        time.sleep(0.002)
    send(END)
    print("RESULT", len(rtt), " ".join(f"{x:.7f}" for x in rtt), "|", " ".join(f"{x:.7f}" for x in one_way))
session.close()
"""


def _latency_pair(mode: str, count: int) -> tuple[list[float], list[float]]:
    from fleet.launcher import free_port  # noqa: PLC0415 -- the launcher's own port picking

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    pong = subprocess.Popen([PY, "-c", _LATENCY_CHILD, mode, "pong", endpoint, str(count)], cwd=REPO,
                            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(0.5)
        ping = subprocess.run([PY, "-c", _LATENCY_CHILD, mode, "ping", endpoint, str(count)], cwd=REPO,
                              env=_env(), capture_output=True, text=True, timeout=300, check=False)
    finally:
        try:
            pong.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pong.kill()
            pong.wait()
    line = next((x for x in ping.stdout.splitlines() if x.startswith("RESULT")), "")
    if not line:
        _say(f"latency pair ({mode}) failed: {ping.stderr[-1500:]}")
        return [], []
    head, _, tail = line.partition("|")
    rtt = [float(x) for x in head.split()[2:]]
    one_way = [float(x) for x in tail.split()]
    return rtt, one_way


def _pct(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q / 100.0 * len(xs)))]


def bench_neighbour_latency(count: int = 2000) -> dict[str, Any]:
    """NavState from one vehicle-like process to another's loop (publish, Zenoh, the vehicles' inbox,
    decode), one way and round trip, beside a plain zenoh-python byte echo; ms."""
    _say(f"neighbour latency: {count} NavStates each way over the vehicles' Zenoh settings ...")
    rtt, one_way = _latency_pair("shoal", count)
    _say(f"raw zenoh-python round trip: {count} echoes ...")
    raw, _ = _latency_pair("raw", count)
    ms = lambda v: None if v is None else round(v * 1e3, 3)  # noqa: E731
    out = {
        "zenoh_neighbour_latency_ms_p50": ms(_pct(one_way, 50)),
        "zenoh_neighbour_latency_ms_p99": ms(_pct(one_way, 99)),
        "zenoh_neighbour_rtt_ms_p50": ms(_pct(rtt, 50)),
        "zenoh_neighbour_rtt_ms_p99": ms(_pct(rtt, 99)),
        "zenoh_raw_rtt_ms_p50": ms(_pct(raw, 50)),
        "zenoh_raw_rtt_ms_p99": ms(_pct(raw, 99)),
    }
    _say(f"  NavState one way p50 {out['zenoh_neighbour_latency_ms_p50']} ms p99 "
         f"{out['zenoh_neighbour_latency_ms_p99']} ms (round trip p50 {out['zenoh_neighbour_rtt_ms_p50']}); "
         f"raw zenoh round trip p50 {out['zenoh_raw_rtt_ms_p50']} ms p99 {out['zenoh_raw_rtt_ms_p99']} ms")
    return out


# ------------------------------------------------------------------------------ lockstep floor

#: One process of the lockstep floor: a ``sim`` that publishes a bundle-sized payload to each of N
#: ``vehicle`` processes and waits for every answer before the next tick, and vehicles that answer at
#: once, doing nothing else -- the lockstep exchange of ``shoal-fleet run`` with no simulation,
#: estimation, control or MAVLink. ``shoal`` settings: the processes' own Zenoh settings (one runtime
#: thread, callbacks in Zenoh's thread) and inbox; ``raw``: zenoh-python as it comes, into a queue.
_FLOOR_CHILD = _RAW_SESSION + """
import json, sys, time, queue
mode, role, endpoint, n, ticks = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
me = int(sys.argv[6]) if role == "vehicle" else 0
BUNDLE, ANSWER, END = 1900, 160, 0xFFFFFFFF  # bytes: a paper bundle with its neighbours, an answer
WARM = min(500, ticks // 4)  # ticks before the timed ones
if mode == "shoal":
    import argparse
    from common.inbox import Inbox
    from common.zenoh_config import add_zenoh_args, zenoh_settings_from_args
    p = argparse.ArgumentParser()
    add_zenoh_args(p, listen=["tcp/127.0.0.1:0"], connect=[], runtime="one")
    settings = zenoh_settings_from_args(p.parse_args(["--listen", endpoint] if role == "sim"
                                                     else ["--connect", endpoint]))
    session = settings.open()
    inbox = Inbox(direct=settings.direct_callbacks)
    handler, put = inbox.handler, inbox.put
    def take(timeout):
        got = []
        inbox.drain(got.append, timeout)
        return got
else:
    session = raw_session(endpoint, listen=role == "sim")
    q = queue.SimpleQueue()
    handler, put = (lambda fn: fn), q.put
    def take(timeout):
        try:
            got = [q.get(timeout=max(timeout, 0.0))]
        except queue.Empty:
            return []
        while True:
            try:
                got.append(q.get_nowait())
            except queue.Empty:
                return got
step_of = lambda payload: int.from_bytes(payload[:4], "little")
if role == "vehicle":
    pub = session.declare_publisher(f"bench/floor/act/{me}")
    sub = session.declare_subscriber(f"bench/floor/sensors/{me}",
                                     handler(lambda s: put(s.payload.to_bytes())))
    last, cpu0, done = -1, None, False
    while not done:
        got = take(30.0)
        done = not got
        for payload in got:
            step = step_of(payload)
            if step == END:
                done = True
                break
            if step != last or step == 0:  # tick 0 is repeated until everybody answers it at once
                last = step
                if step == WARM + 1:  # the timed ticks begin
                    cpu0 = time.process_time()
                pub.put(payload[:4] + bytes(ANSWER - 4))
    if cpu0 is not None:
        print("CPU", time.process_time() - cpu0, flush=True)
else:
    pubs = [session.declare_publisher(f"bench/floor/sensors/{i}") for i in range(1, n + 1)]
    sub = session.declare_subscriber("bench/floor/act/*",
                                     handler(lambda s: put((str(s.key_expr), s.payload.to_bytes()))))
    def tick(step, timeout):
        body = step.to_bytes(4, "little") + bytes(BUNDLE - 4)
        for pub in pubs:
            pub.put(body)
        answered, deadline = set(), time.monotonic() + timeout
        while len(answered) < n and (left := deadline - time.monotonic()) > 0:
            for key, payload in take(left):
                if step_of(payload) == step:
                    answered.add(key)
        return len(answered) == n
    deadline = time.monotonic() + 60.0
    while not tick(0, 0.2):  # until every vehicle's link and subscription are up
        if time.monotonic() > deadline:
            raise SystemExit("vehicles not up")
    for k in range(1, WARM + 1):
        tick(k, 5.0)
    wall0, cpu0 = time.monotonic(), time.process_time()
    for k in range(WARM + 1, WARM + ticks + 1):
        if not tick(k, 5.0):
            raise SystemExit(f"tick {k} unanswered")
    wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    end = END.to_bytes(4, "little")
    for pub in pubs:
        pub.put(end)
    print("RESULT", json.dumps({"wall_s": wall, "cpu_s": cpu, "ticks": ticks}), flush=True)
    time.sleep(0.2)  # the END puts leave before the session closes
session.close()
"""


def _floor_run(mode: str, n: int, ticks: int) -> dict[str, float] | None:
    from fleet.launcher import free_port  # noqa: PLC0415 -- the launcher's own port picking

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim = subprocess.Popen([PY, "-c", _FLOOR_CHILD, mode, "sim", endpoint, str(n), str(ticks)], cwd=REPO,
                           env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    vehicles = [subprocess.Popen([PY, "-c", _FLOOR_CHILD, mode, "vehicle", endpoint, str(n), str(ticks),
                                  str(i)], cwd=REPO, env=_env(), stdout=subprocess.PIPE,
                                 stderr=subprocess.DEVNULL, text=True) for i in range(1, n + 1)]
    try:
        out, err = sim.communicate(timeout=600)
        vcpu = []
        for v in vehicles:
            vout, _ = v.communicate(timeout=60)
            vcpu += [float(x.split()[1]) for x in vout.splitlines() if x.startswith("CPU")]
    finally:
        for proc in (sim, *vehicles):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    line = next((x for x in out.splitlines() if x.startswith("RESULT")), "")
    if not line:
        _say(f"lockstep floor ({mode}) failed: {err[-1500:]}")
        return None
    r = json.loads(line.split(" ", 1)[1])
    return {"ms_per_tick": r["wall_s"] / r["ticks"] * 1e3,
            "sim_cpu_ms_per_tick": r["cpu_s"] / r["ticks"] * 1e3,
            "vehicle_cpu_ms_per_tick": statistics.mean(vcpu) / r["ticks"] * 1e3 if vcpu else float("nan")}


def bench_lockstep_floor(n: int = 4, ticks: int = 4000) -> dict[str, Any]:
    """The fastest a lockstep exchange between one simulator and ``n`` vehicle processes goes over
    zenoh-python on this machine, with no work in any process: the ceiling of ``stack_paper_rtf``
    for the process stack's design (one process per vehicle, Zenoh between them), beside the stack's
    own figure. RTF at the paper's 10 Hz control rate: 100 ms of sim time over the wall time of a tick."""
    out: dict[str, Any] = {}
    for mode in ("shoal", "raw"):
        _say(f"lockstep floor: 1 + {n} processes, {ticks} ticks, {mode} Zenoh settings, no work ...")
        r = _floor_run(mode, n, ticks)
        key = "lockstep_floor" if mode == "shoal" else "lockstep_floor_raw"
        if r is None:
            out[f"{key}_rtf"] = None
            continue
        out[f"{key}_rtf"] = round(100.0 / r["ms_per_tick"], 1)
        out[f"{key}_ms_per_tick"] = round(r["ms_per_tick"], 3)
        out[f"{key}_sim_cpu_ms_per_tick"] = round(r["sim_cpu_ms_per_tick"], 3)
        out[f"{key}_vehicle_cpu_ms_per_tick"] = round(r["vehicle_cpu_ms_per_tick"], 3)
        _say(f"  {r['ms_per_tick']:.3f} ms a tick (RTF ceiling {100.0 / r['ms_per_tick']:.0f}); CPU a tick: "
             f"sim {r['sim_cpu_ms_per_tick']:.3f} ms, vehicle {r['vehicle_cpu_ms_per_tick']:.3f} ms")
    return out


def run_fleet_benchmarks(report: Callable[[str, object], None] | None = None, *, quick: bool = False
                         ) -> dict[str, Any]:
    """Every fleet benchmark, in the order ``make bench`` runs them (about 10 min; ``quick``: one
    realtime fleet of 32 and fewer samples, about 4 min)."""
    results: dict[str, Any] = {}
    results.update(bench_stack_paper())
    results.update(bench_lockstep_floor(ticks=1000 if quick else 4000))
    results["fleet_up_ready_s_n4"] = bench_up_ready(4, repeats=1 if quick else 3)
    results.update(bench_neighbour_latency(500 if quick else 2000))
    results.update(bench_realtime_max_vehicles((32,) if quick else (32, 48, 64, 24, 16),
                                               router_at=None if quick else 32))
    if report is not None:
        for k, v in results.items():
            report(k, v)
    return results


if __name__ == "__main__":
    print(json.dumps(run_fleet_benchmarks(quick="--quick" in sys.argv), indent=2))
