"""The control loop, three ways: in one process (compute limit), lockstep over the bus with the
recorder on (the full system), and real time at 1 kHz (latency and tick timing).

The trajectory is a smooth multi-joint sine sweep the controller follows under computed torque; the
bus runs are real processes (router, recorder, sim, controller) on a private bus, and their figures
come from the recording: step rate from the recorder's receipt times, latency from the sim's own
diagnostics.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench._stats import median_iqr, row
from bench.bus import baseline
from bench.soak import machine_ticks
from shared import config as config_mod
from shared import topics
from shared.bus import Bus
from shared.follow import TrajectoryFollower
from shared.messages import (
    DiagnosticArray,
    Duration,
    Header,
    JointCommand,
    JointState,
    JointTrajectory,
    JointTrajectoryPoint,
    Time,
)
from shared.recording.reader import iter_messages
from shared.robot import RobotModel
from shared.service import settle_heap
from tools.lib.launcher import Launcher
from tools.lib.variants import write_variant

AMPLITUDE_RAD = np.array([0.6, 0.4, -0.4, 0.5, 0.8])
PERIOD_S = 2.0


def sweep(model: RobotModel, duration_s: float, stamp_ns: int = 0, dt_s: float = 0.01) -> JointTrajectory:
    """Joints 1-5 swing as (1 - cos) so the move starts and ends at rest at q = 0."""
    w = 2 * np.pi / PERIOD_S
    n = model.nv
    pts = []
    for t in np.arange(0.0, duration_s + 1e-9, dt_s):
        q, qd, qdd = np.zeros(n), np.zeros(n), np.zeros(n)
        k = min(5, n)
        q[:k] = AMPLITUDE_RAD[:k] * 0.5 * (1 - np.cos(w * t))
        qd[:k] = AMPLITUDE_RAD[:k] * 0.5 * w * np.sin(w * t)
        qdd[:k] = AMPLITUDE_RAD[:k] * 0.5 * w * w * np.cos(w * t)
        pts.append(JointTrajectoryPoint(np.clip(q, model.lower, model.upper), qd, qdd, np.zeros(0),
                                        Duration.from_s(float(t))))
    return JointTrajectory(Header(Time.from_ns(stamp_ns)), list(model.joint_names), pts)


def _loop_parts(duration_s: float) -> tuple[Any, Any, int]:
    """A sim and a controller following the sweep, as the services build them, and the step count."""
    from services.controller.__main__ import make_controller
    from services.sim.__main__ import make_sim
    cfg = config_mod.load()
    sim, ctl = make_sim(cfg), make_controller(cfg)
    ctl.submit(sweep(ctl.model, duration_s))
    settle_heap()   # as the services do before their loop
    return sim, ctl, int(duration_s / cfg.sim.physics_dt_s)


def in_process(duration_s: float) -> float:
    """Steps per second of sim + controller + encode/decode of every message, no bus."""
    sim, ctl, steps = _loop_parts(duration_s)
    t0 = time.perf_counter()
    for _ in range(steps):
        js = JointState.decode(sim.state().encode())
        out = ctl.update(js)
        cmd = JointCommand.decode(out.command.encode())
        if out.state is not None:
            out.state.encode()
        sim.apply(cmd)
        sim.step()
    return steps / (time.perf_counter() - t0)


STAGES = ("sim state + encode", "decode state", "control law step", "encode command", "decode command",
          "sim apply", "physics step")


def stage_costs(duration_s: float) -> dict[str, float]:
    """Median µs of each stage of the in-process loop: where a step's time goes without the bus."""
    sim, ctl, steps = _loop_parts(duration_s)
    clock = time.perf_counter
    t = np.empty((steps, len(STAGES) + 1))
    for k in range(steps):
        t[k, 0] = clock()
        data = sim.state().encode()
        t[k, 1] = clock()
        js = JointState.decode(data)
        t[k, 2] = clock()
        out = ctl.update(js)
        t[k, 3] = clock()
        data = out.command.encode()
        t[k, 4] = clock()
        cmd = JointCommand.decode(data)
        t[k, 5] = clock()
        sim.apply(cmd)
        t[k, 6] = clock()
        sim.step()
        t[k, 7] = clock()
    cost = np.median(np.diff(t, axis=1), axis=0) * 1e6
    return dict(zip(STAGES, cost.tolist(), strict=True))


def on_bus(time_mode: str, duration_s: float) -> tuple[dict[str, float], Path]:
    """Run the sweep through real processes, recording everything; returns (figures, recording)."""
    tmp = Path(tempfile.mkdtemp(prefix="mason-bench-"))
    cfg_path = write_variant(tmp, {"run": {"time_mode": time_mode, "name": f"bench-{time_mode}"},
                                   "launch": {"services": ["router", "recorder", "sim", "controller"]}})
    cfg = config_mod.load(cfg_path)
    model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    launcher = Launcher(cfg_path, echo=False)
    wall_s = 0.0
    try:
        launcher.start()
        with Bus(cfg.bus, "bench-probe", announce=False) as probe:
            # a session of its own, closed before the run: the bench must not be a third receiver of
            # every joint state, taking CPU from the loop it measures (the recorder has them all)
            state0 = probe.wait_for(probe.latest(topics.JOINT_STATES), "joint states")
        with Bus(cfg.bus, "bench") as bus:
            follower = TrajectoryFollower(bus, record=False)   # the controller's FollowJointTrajectory action
            traj = sweep(model, duration_s, stamp_ns=state0.header.stamp.ns + 1)
            pids = {name: proc.popen.pid for name, proc in launcher.procs.items()}
            cpu0 = {name: cpu_s(pid) for name, pid in pids.items()}
            t0 = time.monotonic()
            follower.follow(traj, 60 + 3 * duration_s)
            wall_s = time.monotonic() - t0
            cpu_used = {name: cpu_s(pid) - cpu0[name] for name, pid in pids.items()}
    finally:
        launcher.stop()
    assert launcher.recording_path is not None
    figures = {"wall_s": wall_s}
    first: dict[int, int] = {}
    for _, js, log_ns, _ in iter_messages(launcher.recording_path, {topics.JOINT_STATES.key}):
        assert isinstance(js, JointState)
        first.setdefault(js.header.stamp.ns, log_ns)
    stamps = np.array(sorted(first))
    moving = stamps[stamps > traj.header.stamp.ns]
    if len(moving) > 10:
        t_log = np.array([first[s] for s in moving]) * 1e-9
        figures["steps_per_s"] = (len(moving) - 1) / (t_log[-1] - t_log[0])
        figures["sim_s"] = (moving[-1] - moving[0]) * 1e-9
        # where the time goes: each process's CPU time over the run, per step of the loop
        figures |= {f"cpu_us_per_step {name}": used / len(moving) * 1e6 for name, used in cpu_used.items()}
    for _, diag, _, _ in iter_messages(launcher.recording_path, {topics.DIAGNOSTICS.key}):
        assert isinstance(diag, DiagnosticArray)
        for s in diag.status:
            if s.name == "sim":
                figures |= {kv.key: float(kv.value) for kv in s.values if _is_number(kv.value)}
    return figures, launcher.recording_path


def cpu_s(pid: int) -> float:
    """User + system CPU time of a process so far (s), from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


MIN_LATE_FOR_RATIO = 5   # late ticks of the bare tick below which a ratio to it means nothing


def run(quick: bool) -> list[dict]:
    rows = []
    rates = [in_process(0.5 if quick else 3.0) for _ in range(1 if quick else 3)]
    med, iqr = median_iqr(rates)
    rows.append(row("in-process loop (sim + CTC + codecs)", med, "steps/s", iqr, "1 kHz real time", med / 1000.0,
                    f"ratio = real-time factor; {1e6 / med:.0f} µs per step"))
    stages = stage_costs(0.5 if quick else 3.0)
    rows.append(row("in-process step, sum of stage medians", sum(stages.values()), "µs", None,
                    "25x real time (40 µs per step)", sum(stages.values()) / 40.0,
                    "; ".join(f"{k} {v:.1f}" for k, v in stages.items())))
    # the bus baseline right before each lockstep run, so both see the same machine
    pairs = [(1.0 / baseline(quick)[0], on_bus("lockstep", 1.0 if quick else 8.0)[0]) for _ in range(1 if quick else 3)]
    med, iqr = median_iqr([f["steps_per_s"] for _, f in pairs])
    ratio = float(np.median([f["steps_per_s"] / rate for rate, f in pairs]))
    bus_rate = float(np.median([rate for rate, _ in pairs]))
    rows.append(row("lockstep loop over the bus (sim + CTC + recorder)", med, "steps/s", iqr,
                    f"bus ping-pong rate ({bus_rate:,.0f}/s)", ratio, f"real-time factor {med / 1000:.2f}"))
    names = sorted({k for _, f in pairs for k in f if k.startswith("cpu_us_per_step ")})
    cpu = {k.split(" ", 1)[1]: float(np.median([f.get(k, np.nan) for _, f in pairs])) for k in names}
    rows.append(row("lockstep loop: CPU time per step, all processes", sum(cpu.values()), "µs", None, None, None,
                    "; ".join(f"{k} {v:.0f}" for k, v in sorted(cpu.items(), key=lambda kv: -kv[1]))
                    + f"; the machine has 2 cores, so at most {2e6 / med:.0f} µs of CPU fit in one step's wall time"))
    # the machine's own 1 kHz tick (no bus, no work, the sim's scheduling) right before, as the baseline
    bare = machine_ticks(2.0 if quick else 10.0, config_mod.load().run.realtime_priority)
    rows.append(row("real-time 1 kHz: the machine's own tick, late ticks", 100 * bare["late_fraction"], "%",
                    note=f"a bare process sleeping to 1 ms deadlines, {'SCHED_FIFO' if bare['realtime'] else 'normal'}:"
                         f" {bare['late_ticks']:.0f} of {bare['ticks']:.0f} late, max period "
                         f"{bare['period_max_us']:.0f} µs"))
    rt, _ = on_bus("realtime", 3.0 if quick else 60.0)
    rows.append(row("real-time 1 kHz: state-to-command latency p50", rt.get("latency_p50_us", float("nan")), "µs"))
    rows.append(row("real-time 1 kHz: state-to-command latency p99", rt.get("latency_p99_us", float("nan")), "µs",
                    note="goal ≤ 1000 µs"))
    rows.append(row("real-time 1 kHz: state-to-command latency max", rt.get("latency_max_us", float("nan")), "µs"))
    # a ratio to the bare tick only where its late ticks are enough to divide by (0 or 1 late tick is luck)
    meaningful = bare["late_ticks"] >= MIN_LATE_FOR_RATIO
    rows.append(row("real-time 1 kHz: late ticks", 100 * rt.get("late_fraction", float("nan")), "%", None,
                    "the machine's own tick" if meaningful else None,
                    rt.get("late_fraction", float("nan")) / bare["late_fraction"] if meaningful else None,
                    note=f"{rt.get('late_ticks', 0):.0f} of {rt.get('ticks', 0):.0f} ticks started > 0.5 ms late; "
                         "goal ≤ 0.5 %"
                         + ("" if meaningful else f"; no ratio: the machine's own tick had {bare['late_ticks']:.0f} "
                                                  f"late (fewer than {MIN_LATE_FOR_RATIO})")))
    rows.append(row("real-time 1 kHz: period jitter (std)", rt.get("period_jitter_us", float("nan")), "µs",
                    note=f"max period {rt.get('period_max_us', float('nan')):.0f} µs"))
    return rows
