"""Numbers from a recording: duration, tracking error per joint, energy (the demos' report).

Reads only the MCAP file, so the figures are those of what was really on the bus.
Energy is the positive mechanical work the actuators did, the integral of sum(max(tau_i qd_i, 0)) dt
over the recorded joint states: braking does not give energy back to these servos.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared import messages, topics
from shared.recording.reader import iter_messages


@dataclass
class JointStats:
    rms_error: float   # rad or m
    max_error: float


@dataclass
class RunSummary:
    duration_s: float                   # simulated time covered by the joint states
    joint_names: list[str]
    tracking: dict[str, JointStats]
    positive_work_j: float
    net_work_j: float
    counts: dict[str, int]

    def table(self) -> str:
        lines = [f"{'joint':<16}{'RMS error':>14}{'max error':>14}"]
        for n in self.joint_names:
            s = self.tracking.get(n)
            if s:
                unit = "mm" if n.startswith("gripper") else "mrad"
                lines.append(f"{n:<16}{s.rms_error * 1e3:>11.3f} {unit:<3}{s.max_error * 1e3:>10.3f} {unit}")
        return "\n".join(lines)


def summarize_run(path: str | Path) -> RunSummary:
    counts: dict[str, int] = defaultdict(int)
    t_js: list[int] = []
    power: list[float] = []
    errors: list[np.ndarray] = []
    names: list[str] = []
    for key, msg, _, _ in iter_messages(path, {topics.JOINT_STATES.key, topics.CONTROLLER_STATE.key}):
        counts[key] += 1
        if key == topics.JOINT_STATES.key:
            js: messages.JointState = msg
            t_js.append(js.header.stamp.ns)
            power.append(float(np.dot(js.effort, js.velocity)) if len(js.effort) == len(js.velocity) else 0.0)
            names = names or list(js.name)
        else:
            cs: messages.ControllerState = msg
            errors.append(np.asarray(cs.error.positions))
            names = list(cs.joint_names)
    t: np.ndarray = np.array(t_js, dtype=np.int64)
    # lockstep re-sends a state while it waits: count each stamp once
    if len(t):
        keep = np.r_[True, np.diff(t) > 0]
        t, p = t[keep] * 1e-9, np.array(power)[keep]
    else:
        p = np.zeros(0)
    dt = np.diff(t) if len(t) > 1 else np.zeros(0)
    # zero-order hold: the torque of state k acts until state k+1
    pos_work = float(np.sum(np.maximum(p[:-1], 0) * dt)) if len(dt) else 0.0
    net_work = float(np.sum(p[:-1] * dt)) if len(dt) else 0.0
    tracking = {}
    if errors:
        e = np.vstack(errors)
        for i, n in enumerate(names):
            tracking[n] = JointStats(float(np.sqrt(np.mean(e[:, i] ** 2))), float(np.max(np.abs(e[:, i]))))
    return RunSummary(float(t[-1] - t[0]) if len(t) > 1 else 0.0, names, tracking, pos_work, net_work, dict(counts))
