"""Encode and decode cost per message type, for realistically filled messages."""

from __future__ import annotations

import functools

import numpy as np

from bench._stats import row, time_per_call_us
from services.controller.__main__ import make_controller
from services.sim.__main__ import make_sim
from shared import config as config_mod
from shared.messages import Message


def samples() -> dict[str, Message]:
    cfg = config_mod.load()
    cfg.run.time_mode = "realtime"
    sim, ctl = make_sim(cfg), make_controller(cfg)
    js = sim.state()
    out = ctl.update(js)
    assert out is not None and out.state is not None, "the first joint state gets a command and a controller state"
    from services.planner.core import plan_segment
    from services.planner.limits import Limits
    lim = Limits.for_model(ctl.model, 2.26, 8.0, 80.0)
    q1 = ctl.model.vector(cfg.planner.poses["above_pick"], default=np.zeros(ctl.model.nv))
    traj = plan_segment(ctl.model, np.zeros(ctl.model.nv), q1, lim)
    return {"JointState": js, "JointCommand": out.command, "ControllerState": out.state,
            f"JointTrajectory ({len(traj.points)} points)": traj}


def run(quick: bool) -> list[dict]:
    number, repeats = (200, 3) if quick else (2000, 7)
    rows = []
    for name, msg in samples().items():
        data = msg.encode()
        cls = type(msg)
        n = number if len(data) < 2000 else max(10, number // 50)
        enc, enc_s = time_per_call_us(msg.encode, n, repeats)
        dec, dec_s = time_per_call_us(functools.partial(cls.decode, data), n, repeats)
        rows.append(row(f"encode {name}", enc, "µs", enc_s, note=f"{len(data)} bytes"))
        rows.append(row(f"decode {name}", dec, "µs", dec_s, note=f"{len(data)} bytes"))
    return rows
