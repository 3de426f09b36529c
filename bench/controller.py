"""One controller step: decode the joint state, run the control law, encode the command — the work the
controller does for every state (issue target: a CTC step under 50 µs including decode/encode).

Two situations: holding a setpoint (the rows without a suffix; what the controller does between
trajectories in real-time mode), and following a trajectory (the reference is sampled from the
trajectory at every step, as during every move)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from bench._stats import row, time_per_call_us
from services.controller.__main__ import make_controller
from services.controller.core import JointController
from services.planner.core import plan_segment
from services.planner.limits import Limits
from services.sim.__main__ import make_sim
from shared import config as config_mod
from shared.laws import LAWS
from shared.messages import Header, JointState, JointTrajectory, Time


def _holding_step(ctl: JointController, data: bytes) -> Callable[[], None]:
    """One step holding a setpoint: the same encoded state every call."""
    def step() -> None:
        out = ctl.update(JointState.decode(data))
        assert out is not None, "the controller answers every joint state"
        out.command.encode()
    return step


def _following_step(ctl: JointController, traj: JointTrajectory, states: list[bytes],
                    period: int) -> Callable[[], None]:
    """One step following `traj`: the next encoded state each call, the move sent anew every `period`."""
    k = [0]

    def step() -> None:
        if k[0] % period == 0:
            ctl.submit(JointTrajectory(Header(Time.from_ns(k[0] * 1_000_000)), traj.joint_names, traj.points))
        out = ctl.update(JointState.decode(states[k[0]]))
        assert out is not None, "the controller answers every joint state"
        out.command.encode()
        k[0] += 1
    return step


def run(quick: bool) -> list[dict]:
    number, repeats = (300, 3) if quick else (3000, 7)
    cfg = config_mod.load()
    cfg.run.time_mode = "realtime"
    sim = make_sim(cfg)
    data = sim.state().encode()
    rows = []
    for law in LAWS:
        cfg.controller.law = law
        ctl = make_controller(cfg)
        med, iqr = time_per_call_us(_holding_step(ctl, data), number, repeats)
        rows.append(row(f"controller step ({law}) incl. decode + encode", med, "µs", iqr,
                        note="target < 50 µs for ctc" if law == "ctc" else ""))
    for law in ("ctc", "adaptive"):
        cfg.controller.law = law
        ctl = make_controller(cfg)
        model = ctl.model
        lim = Limits.for_model(model, cfg.planner.max_velocity, cfg.planner.max_acceleration, cfg.planner.max_jerk)
        q0 = model.vector(cfg.planner.poses["home"], default=model.vector(cfg.robot.initial_position))
        q1 = model.vector(cfg.planner.poses["above_pick"], default=q0)
        traj = plan_segment(model, q0, q1, lim, "time", cfg.planner.sample_period_s, stamp=Time.from_ns(0))
        # one encoded state per millisecond, fed in order as the sim sends them; the move is sent again
        # (a new trajectory, stamped where the last one ended) every `period` states
        period = int(traj.points[-1].time_from_start.s * 1000)
        total = number * repeats + 1
        states = [JointState(Header(Time.from_ns(k * 1_000_000)), list(model.joint_names), q0.copy(),
                             np.zeros(model.nv), np.zeros(model.nv)).encode() for k in range(total)]
        med, iqr = time_per_call_us(_following_step(ctl, traj, states, period), number, repeats)
        rows.append(row(f"controller step ({law}) following a trajectory incl. decode + encode", med, "µs", iqr,
                        note=f"reference sampled from a {len(traj.points)}-point trajectory every step"))
    return rows
