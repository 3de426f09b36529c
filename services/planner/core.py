"""Motion planning in joint space: rest-to-rest segments through waypoints, under the servo limits.

Pure core. Every profile returns the same `JointTrajectory` (points every `sample_period_s` with
positions, velocities and accelerations), so the controller cannot tell them apart:
  time     Ruckig: time-optimal, jerk-limited, within velocity/acceleration/jerk limits
  minjerk  a 5th-order rest-to-rest polynomial, stretched until it meets the same limits
  energy   the thesis's chapter 4 energy optimisation (services.planner.energy): 7th-order
           polynomials within the same limits and the servos' efforts, over `duration_s` or the
           duration it finds cheapest
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from services.planner.limits import Limits, PlanningError
from shared.messages import Duration, Header, JointTrajectory, JointTrajectoryPoint, Time
from shared.robot import RobotModel

PROFILES = ("time", "minjerk", "energy")

# at(t) -> (q, qd, qdd) along one planned segment, t in s from its start
SegmentSampler = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]


def check_goal(model: RobotModel, q: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(q)):
        raise PlanningError(f"{what}: not finite for joint(s) {[model.joint_names[i] for i in np.flatnonzero(~np.isfinite(q))]}")
    bad = model.limit_violations(q)
    if bad:
        raise PlanningError(f"{what}: " + "; ".join(bad))


def _ruckig(q0: np.ndarray, q1: np.ndarray, lim: Limits) -> tuple[float, SegmentSampler]:
    n = len(q0)
    inp = InputParameter(n)
    inp.current_position, inp.target_position = q0.tolist(), q1.tolist()
    inp.current_velocity = inp.current_acceleration = [0.0] * n
    inp.target_velocity = inp.target_acceleration = [0.0] * n
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = lim.velocity.tolist(), lim.acceleration.tolist(), lim.jerk.tolist()
    traj = Trajectory(n)
    result = Ruckig(n).calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise PlanningError(f"ruckig could not plan the segment: {result}")

    def at(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, v, a = traj.at_time(t)
        return np.array(p), np.array(v), np.array(a)

    return traj.duration, at


def _minjerk(q0: np.ndarray, q1: np.ndarray, lim: Limits) -> tuple[float, SegmentSampler]:
    d = q1 - q0
    # Peaks of the quintic s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: s' 15/8, s'' 10/sqrt(3), s''' 60.
    with np.errstate(divide="ignore", invalid="ignore"):
        T = max(np.max(np.abs(d) * 15 / 8 / lim.velocity),
                np.max(np.sqrt(np.abs(d) * 10 / np.sqrt(3) / lim.acceleration)),
                np.max(np.cbrt(np.abs(d) * 60 / lim.jerk)), 1e-3)

    def at(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = min(max(t / T, 0.0), 1.0)
        pos = 10 * s**3 - 15 * s**4 + 6 * s**5
        vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2
        return q0 + d * pos, d * vel, d * acc

    return float(T), at


def plan_segment(model: RobotModel, q0: np.ndarray, q1: np.ndarray, lim: Limits, profile: str = "time",
                 sample_period_s: float = 0.01, stamp: Time | None = None,
                 duration_s: float | None = None) -> JointTrajectory:
    """A rest-to-rest trajectory from q0 to q1, sampled every `sample_period_s` and at its end.

    `duration_s` fixes the duration of an "energy" segment (the other profiles find their own).
    """
    check_goal(model, q1, "target")
    if duration_s is not None and profile != "energy":
        raise PlanningError(f"duration_s applies to the energy profile only, not {profile!r}")
    if profile == "time":
        duration, at = _ruckig(q0, q1, lim)
    elif profile == "minjerk":
        duration, at = _minjerk(q0, q1, lim)
    elif profile == "energy":
        # imported here: it loads Pinocchio and SciPy, which the other profiles do without
        from services.planner.energy import energy_segment
        duration, at = energy_segment(model, np.asarray(q0, float), np.asarray(q1, float), lim, duration_s)
    else:
        raise PlanningError(f"unknown profile {profile!r}; known: {PROFILES}")
    n_steps = max(1, int(np.ceil(duration / sample_period_s - 1e-9)))
    times = np.minimum(np.arange(n_steps + 1) * sample_period_s, duration)
    points = []
    for t in times:
        p, v, a = at(float(t))
        points.append(JointTrajectoryPoint(p, v, a, np.zeros(0), Duration.from_s(float(t))))
    # the first point may repeat t=0 for very short moves; keep times strictly increasing
    if len(points) > 1 and points[-1].time_from_start.s <= points[-2].time_from_start.s:
        points.pop(-2)
    return JointTrajectory(Header(stamp or Time()), list(model.joint_names), points)


def resolve_waypoints(model: RobotModel, poses: dict[str, dict[str, float]], sequences: dict[str, list[str]],
                      named_sequence: str, joint_names: list[str], waypoints: list[np.ndarray],
                      start: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The list of (label, joint vector) a goal asks for, each checked against the limits.

    A pose that leaves joints out keeps them where the previous waypoint put them.
    """
    out: list[tuple[str, np.ndarray]] = []
    if named_sequence:
        if named_sequence not in sequences:
            raise PlanningError(f"unknown sequence {named_sequence!r}; known: {sorted(sequences)}")
        for name in sequences[named_sequence]:
            if name not in poses:
                raise PlanningError(f"pose {name!r} of sequence {named_sequence!r} is not defined; known: {sorted(poses)}")
            try:
                out.append((name, model.vector(poses[name], default=out[-1][1] if out else start)))
            except ValueError as exc:
                raise PlanningError(f"pose {name!r}: {exc}") from None
    else:
        unknown = [n for n in joint_names if n not in model.index]
        if unknown:
            raise PlanningError(f"goal names joint(s) {unknown} the model lacks; it has {model.joint_names}")
        for k, w in enumerate(waypoints):
            if len(w) != len(joint_names):
                raise PlanningError(f"waypoint {k} has {len(w)} positions for {len(joint_names)} joints")
            prev = out[-1][1] if out else start
            out.append((f"waypoint {k}", model.vector(dict(zip(joint_names, map(float, w))), default=prev)))
    if not out:
        raise PlanningError("goal has no waypoints and no named sequence")
    for label, q in out:
        check_goal(model, q, label)
    return out
