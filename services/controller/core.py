"""Joint-space control: trajectory sampling and the follow-a-trajectory state machine.

Pure core: state and trajectory messages in, command and status messages out; no bus, no clock.
The control law (a built-in one of shared/laws.py or a user's class) is built by
services/controller/laws.py from its name. Torques saturate at the joints' effort limits; saturation is
reported per joint.
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.controller.laws import ControlLawLike, Sample, make_law
from shared.config import ControllerConfig
from shared.gains import gains as gain_preset
from shared.laws import LAWS
from shared.messages import (
    ControllerState,
    FollowJointTrajectoryGoal,
    FollowJointTrajectoryResult,
    Header,
    JointCommand,
    JointState,
    JointTolerance,
    JointTrajectory,
    JointTrajectoryPoint,
    Time,
    TrajectoryStatus,
)
from shared.robot import RobotModel

_EMPTY = np.zeros(0)
_EMPTY.flags.writeable = False   # the unused fields of every effort command share it


class TrajectoryError(ValueError):
    """A trajectory the controller refuses; it keeps holding its last safe setpoint."""


# The quintic Hermite basis h00, h10, h20, h01, h11, h21 on s in [0, 1] (rows), by power of s 0-5
# (columns): the weights of the start's q, h qd, h^2 qdd and the end's.
QUINTIC_HERMITE = np.array([[1.0, 0.0, 0.0, -10.0, 15.0, -6.0],
                            [0.0, 1.0, 0.0, -6.0, 8.0, -3.0],
                            [0.0, 0.0, 0.5, -1.5, 1.5, -0.5],
                            [0.0, 0.0, 0.0, 10.0, -15.0, 6.0],
                            [0.0, 0.0, 0.0, -4.0, 7.0, -3.0],
                            [0.0, 0.0, 0.0, 0.5, -1.0, 0.5]])


class TrajectorySampler:
    """Piecewise quintic Hermite through the points (cubic where accelerations are absent)."""

    def __init__(self, t_s: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray):
        self.t_s, self.q, self.qd, self.qdd = t_s, q, qd, qdd
        self.duration_s = float(t_s[-1])
        # Sampled at every control step: the knot times as a list (bisect on it costs a fraction of
        # np.searchsorted's call) and each segment's six Hermite data rows, scaled to s in [0, 1], as
        # one (segments, 6, joints) array, so a sample is one small matrix product.
        self._t = [float(x) for x in t_s]
        h = np.diff(t_s)[:, None]
        self._h = h[:, 0].tolist()
        self._coef = np.stack([q[:-1], qd[:-1] * h, qdd[:-1] * h * h, q[1:], qd[1:] * h, qdd[1:] * h * h], axis=1)
        # the same segments as polynomials in s (segments, powers 0-5, joints): the Hermite basis folded in once
        self._poly = np.einsum("bk,ibj->ikj", QUINTIC_HERMITE, self._coef)

    def point_at(self, t: float) -> int:
        """The point the trajectory heads for at `t`: the end of the segment `t` is in."""
        return min(bisect_right(self._t, t), len(self._t) - 1)

    def sample(self, t: float) -> Sample:
        # before the first point and after the last: hold it at rest; at a knot: its values exactly
        if t < self.t_s[0]:
            return Sample(self.q[0].copy(), np.zeros_like(self.q[0]), np.zeros_like(self.q[0]))
        if t > self.duration_s:
            return Sample(self.q[-1].copy(), np.zeros_like(self.q[-1]), np.zeros_like(self.q[-1]))
        if t == self.t_s[0] or t == self.duration_s:
            k = 0 if t == self.t_s[0] else -1
            return Sample(self.q[k].copy(), self.qd[k].copy(), self.qdd[k].copy())
        i = bisect_right(self._t, t) - 1
        h = self._h[i]
        s = (t - self._t[i]) / h
        # powers of s in [0, 1] and their first two derivatives, scaled to time: one small matrix
        # product with the segment's polynomial gives position, velocity and acceleration
        s2 = s * s
        s3 = s2 * s
        ih = 1.0 / h
        ih2 = ih * ih
        powers = np.array((1.0, s, s2, s3, s3 * s, s3 * s2,
                           0.0, ih, 2.0 * s * ih, 3.0 * s2 * ih, 4.0 * s3 * ih, 5.0 * s3 * s * ih,
                           0.0, 0.0, 2.0 * ih2, 6.0 * s * ih2, 12.0 * s2 * ih2, 20.0 * s3 * ih2)).reshape(3, 6)
        q, qd, qdd = powers @ self._poly[i]
        return Sample(q, qd, qdd)


def check_trajectory(traj: JointTrajectory, model: RobotModel) -> TrajectorySampler:
    """A sampler for `traj` in the model's joint order, or TrajectoryError naming what is wrong."""
    names = traj.joint_names
    unknown = [n for n in names if n not in model.index]
    if unknown:
        raise TrajectoryError(f"trajectory names joint(s) {unknown} the model lacks; it has {model.joint_names}")
    if len(set(names)) != len(names):
        raise TrajectoryError(f"trajectory names a joint twice: {names}")
    if set(names) != set(model.joint_names):
        missing = sorted(set(model.joint_names) - set(names))
        raise TrajectoryError(f"trajectory leaves out joint(s) {missing}")
    if not traj.points:
        raise TrajectoryError("trajectory has no points")
    order = [names.index(n) for n in model.joint_names]
    n = len(names)
    t = np.array([p.time_from_start.s for p in traj.points])
    if np.any(np.diff(t) <= 0):
        raise TrajectoryError("trajectory point times must increase strictly")
    # Checked as whole (points, joints) arrays: a long trajectory (a minute at 100 Hz) is checked in
    # a few ms while the loop runs; only a point found wrong is looked at again for its message.
    fields = {}
    for field in ("positions", "velocities", "accelerations"):
        arrs = [getattr(p, field) for p in traj.points]
        lengths = [len(a) for a in arrs]
        if field != "positions" and 0 in lengths:
            if field == "velocities":
                raise TrajectoryError(f"point {lengths.index(0)} has no velocities")
            arrs = [np.zeros(n) if m == 0 else a for a, m in zip(arrs, lengths, strict=True)]
            lengths = [len(a) for a in arrs]
        wrong = next((k for k, m in enumerate(lengths) if m != n), None)
        if wrong is not None:
            raise TrajectoryError(f"point {wrong} {field} has {lengths[wrong]} values for {n} joints")
        values = np.array(arrs, float)
        finite = np.isfinite(values)
        if not finite.all():
            k = int(np.flatnonzero(~finite.all(axis=1))[0])
            bad = [names[i] for i in np.flatnonzero(~finite[k])]
            raise TrajectoryError(f"point {k} {field} is not finite for joint(s) {bad}")
        fields[field] = values[:, order]
    q = fields["positions"]
    tol = 1e-6
    outside = ((q < model.lower - tol) | (q > model.upper + tol)).any(axis=1)
    if outside.any():
        k = int(np.flatnonzero(outside)[0])
        raise TrajectoryError(f"point {k}: {'; '.join(model.limit_violations(q[k], tol=tol))}")
    return TrajectorySampler(t, q, fields["velocities"], fields["accelerations"])


def from_start(traj: JointTrajectory, js: JointState) -> JointTrajectory:
    """`traj` with a first point at time 0: the measured positions of its joints, at rest."""
    n = len(traj.joint_names)
    missing = [j for j in traj.joint_names if j not in js.name]
    if missing:
        raise TrajectoryError(f"joint state lacks joint(s) {missing} the trajectory names")
    q = np.array([js.position[js.name.index(j)] for j in traj.joint_names], float)
    first = JointTrajectoryPoint(q, np.zeros(n), np.zeros(n) if len(traj.points[0].accelerations) else np.zeros(0))
    return JointTrajectory(traj.header, traj.joint_names, [first, *traj.points])


@dataclass(frozen=True)
class Tolerances:
    """How closely a trajectory must be followed, per joint in the model's order (inf: unchecked);
    control_msgs' FollowJointTrajectory tolerances once resolved. None: the controller's settings
    (controller.settle_tolerance_rad, settle_velocity_rad_s, settle_timeout_s; no path check)."""
    path_position: np.ndarray | None = None
    path_velocity: np.ndarray | None = None
    goal_position: np.ndarray | None = None
    goal_velocity: np.ndarray | None = None
    goal_time_s: float | None = None


def _resolve(tols: list[JointTolerance], model: RobotModel, what: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    """control_msgs' rule per value: > 0 that tolerance, 0 the controller's default, < 0 none."""
    if not tols:
        return None, None
    pos, vel = np.full(model.nv, np.nan), np.full(model.nv, np.nan)
    for t in tols:
        if t.name not in model.index:
            raise TrajectoryError(f"{what} names joint {t.name!r} the model lacks; it has {model.joint_names}")
        i = model.joint_names.index(t.name)
        for arr, v in ((pos, t.position), (vel, t.velocity)):
            arr[i] = v if v > 0 else np.inf if v < 0 else np.nan   # nan: the default, filled in by the core
    return pos, vel


def goal_tolerances(goal: FollowJointTrajectoryGoal, model: RobotModel) -> Tolerances:
    """The tolerances of a FollowJointTrajectory goal; TrajectoryError for what the arm cannot do."""
    if goal.multi_dof_trajectory.points or goal.multi_dof_trajectory.joint_names:
        raise TrajectoryError("multi-DOF trajectories are not supported: the arm has no multi-DOF joint")
    path_p, path_v = _resolve(goal.path_tolerance, model, "path_tolerance")
    goal_p, goal_v = _resolve(goal.goal_tolerance, model, "goal_tolerance")
    t = goal.goal_time_tolerance.s
    return Tolerances(path_p, path_v, goal_p, goal_v, t if t > 0 else None)


@dataclass
class _Running:
    sampler: TrajectorySampler
    stamp: Time
    tag: str                       # the goal it belongs to (the action's goal id), for its statuses
    path_pos: np.ndarray
    path_vel: np.ndarray
    goal_pos: np.ndarray
    goal_vel: np.ndarray
    goal_time_s: float
    checks_path: bool = False      # any finite path tolerance: checked every step while it runs
    added_points: int = 0          # points put before the goal's own (a first point from the measured state)


@dataclass(frozen=True)
class Prepared:
    """A trajectory checked and ready to run (`run`), or why it is refused (`reason`, `code`)."""
    traj: JointTrajectory
    tag: str
    run: _Running | None
    reason: str = ""
    code: int = 0


@dataclass
class ControlOutput:
    command: JointCommand
    state: ControllerState | None       # published every `state_every` steps
    status: TrajectoryStatus | None     # published when the state of the trajectory changes
    tag: str = ""                       # the goal the running trajectory belongs to
    point: int = 0                      # with `state`: the goal's trajectory point it heads for


class JointController:
    """Follows the last accepted trajectory with one control law; holds the last setpoint otherwise."""

    LAWS = tuple(LAWS)   # the built-in names; a "module:Class" spec names a user's law

    def __init__(self, model: RobotModel, law: str = "ctc", gains: str = "kp2",
                 kp: list[float] | None = None, kd: list[float] | None = None, *,
                 state_every: int = 10, settle_tolerance_rad: float = 0.02, settle_timeout_s: float = 1.0,
                 settle_velocity_rad_s: float = 0.03, settle_dwell_s: float = 0.03,
                 pause_when_idle: bool = False, resume_gap_s: float = 0.05, config: ControllerConfig | None = None,
                 output: str = "effort"):
        """`law` is a name `make_law` resolves (ConfigError when it cannot); `config` carries the law's own
        settings (`law_settings` of the built-in laws, a user law's `params`)."""
        self.model, self.law = model, law
        if output not in ("effort", "position"):
            raise ValueError(f"controller output must be 'effort' or 'position', not {output!r}")
        # effort: the law's torques (MODE_EFFORT); position: the reference itself (MODE_POSITION), for
        # servos that close their own position loop (the AX-12A) and cannot take a torque
        self.output = output
        self.kp, self.kd = gain_preset(gains, model.nv, kp, kd, prismatic=[not a for a in model.angular])
        self.control_law: ControlLawLike = make_law(law, model, self.kp, self.kd, config)
        self._law_reset = getattr(self.control_law, "reset", None)
        self._law_diagnostics = getattr(self.control_law, "diagnostics", None)
        self.state_every = state_every
        self.settle_tol, self.settle_timeout_s = settle_tolerance_rad, settle_timeout_s
        self.settle_vel = settle_velocity_rad_s
        self.settle_dwell_ns = int(settle_dwell_s * 1e9)
        self._calm_since_ns: int | None = None   # since when the arm has been within both bounds
        self.pause_when_idle = pause_when_idle   # lockstep: no command while idle, so time stands still
        self.steps = 0
        self.setpoint: np.ndarray | None = None  # held when no trajectory runs
        self._traj: _Running | None = None
        self._t0_ns = 0
        self._pending: tuple[JointTrajectory, _Running] | None = None
        # every status with the goal it is about, in order, for the shell to pass on (take_events)
        self._events: list[tuple[str, TrajectoryStatus]] = []
        self.saturated_steps = 0
        self._names: list[str] = []
        self._rehome = False          # take the next measured position as the setpoint
        self.gap_ns = int(resume_gap_s * 1e9)   # a longer silence between states pauses the trajectory
        self.gaps = 0
        self._last_t_ns: int | None = None
        self._dt_ns = 1 << 62                   # smallest state period seen
        self.locked = ""              # why trajectories are refused (e-stop), empty when they are not
        self._order: np.ndarray | None = None   # state index of each model joint; None: the same order
        # Built once rather than every step: the name list every command and state carries (shared by
        # them: read it, do not mutate it), the effort bounds, and the reference while holding.
        self._joint_names = list(model.joint_names)
        self._effort_lo, self._effort_hi = -model.effort_max, model.effort_max.copy()
        self._hold_ref: Sample | None = None

    @property
    def idle(self) -> bool:
        return self._traj is None and self._pending is None

    def _event(self, tag: str, status: TrajectoryStatus) -> TrajectoryStatus:
        status.goal_id = tag
        self._events.append((tag, status))
        return status

    def take_events(self) -> Sequence[tuple[str, TrajectoryStatus]]:
        """The statuses since the last call, each with the goal it is about, oldest first (called
        every step: no new list when there are none)."""
        if not self._events:
            return ()
        out, self._events = self._events, []
        return out

    def _end(self, state: int, reason: str, code: int) -> TrajectoryStatus | None:
        """End the running and the pending trajectory and hold where the arm is at the next state;
        the last status, or None when nothing was running."""
        if self._law_reset is not None:
            self._law_reset()
        last = None
        for _, run in ((None, self._traj), self._pending or (None, None)):
            if run is not None:
                last = self._event(run.tag, TrajectoryStatus(Header(), run.stamp, state, 0.0, reason, "", code))
        self._traj = self._pending = None
        self._rehome = True
        return last

    def abort(self, reason: str) -> TrajectoryStatus | None:
        """Drop the running or pending trajectory and hold where the arm is at the next state.
        Returns the ABORTED status to publish, or None when nothing was running."""
        return self._end(TrajectoryStatus.ABORTED, reason, FollowJointTrajectoryResult.PATH_TOLERANCE_VIOLATED)

    def cancel(self, tag: str) -> TrajectoryStatus | None:
        """Stop goal `tag`'s trajectory and hold where the arm is (CANCELED); None when it is not
        the running or the pending one."""
        ours = [run for run in (self._traj, self._pending[1] if self._pending else None) if run is not None]
        if not any(run.tag == tag for run in ours):
            return None
        return self._end(TrajectoryStatus.CANCELED, "canceled", FollowJointTrajectoryResult.SUCCESSFUL)

    def prepare(self, traj: JointTrajectory, tolerances: Tolerances | None = None, tag: str = "",
                start: JointState | None = None) -> Prepared:
        """Check `traj` and build what running it takes, changing nothing: a shell can do this, the
        costly part of a long trajectory, outside the lock its control loop takes. With `start`
        (where the arm is), a trajectory whose first point lies ahead in time is begun from there,
        at rest, as joint_trajectory_controller does (`ros2 action send_goal` with one point), not
        by a jump."""
        added = 0
        if start is not None and traj.points and traj.points[0].time_from_start.s > 0:
            try:
                traj, added = from_start(traj, start), 1
            except TrajectoryError as exc:
                return Prepared(traj, tag, None, str(exc), FollowJointTrajectoryResult.INVALID_JOINTS)
        try:
            sampler = check_trajectory(traj, self.model)
        except TrajectoryError as exc:
            joints = "joint" in str(exc) and ("lacks" in str(exc) or "leaves out" in str(exc) or "twice" in str(exc))
            return Prepared(traj, tag, None, str(exc), FollowJointTrajectoryResult.INVALID_JOINTS if joints
                            else FollowJointTrajectoryResult.INVALID_GOAL)
        tol = tolerances or Tolerances()
        n = self.model.nv

        def filled(arr: np.ndarray | None, default: float) -> np.ndarray:
            out = np.full(n, default) if arr is None else arr.copy()
            out[np.isnan(out)] = default
            return out

        path_pos, path_vel = filled(tol.path_position, np.inf), filled(tol.path_velocity, np.inf)
        run = _Running(sampler, traj.header.stamp, tag, path_pos, path_vel,
                       filled(tol.goal_position, self.settle_tol), filled(tol.goal_velocity, self.settle_vel),
                       self.settle_timeout_s if tol.goal_time_s is None else tol.goal_time_s,
                       bool(np.isfinite(path_pos).any() or np.isfinite(path_vel).any()), added)
        return Prepared(traj, tag, run)

    def submit(self, traj: JointTrajectory | Prepared, tolerances: Tolerances | None = None, tag: str = "",
               start: JointState | None = None) -> TrajectoryStatus | None:
        """Queue a trajectory (or one `prepare` made) to start at the next state, in place of any
        that runs (which ends ABORTED, preempted); returns a REJECTED status if it is refused."""
        p = traj if isinstance(traj, Prepared) else self.prepare(traj, tolerances, tag, start)
        if self.locked:
            p = Prepared(p.traj, p.tag, None, f"refused: {self.locked}", FollowJointTrajectoryResult.INVALID_GOAL)
        if p.run is None:
            stamp = p.traj.header.stamp
            return self._event(p.tag, TrajectoryStatus(Header(stamp), stamp, TrajectoryStatus.REJECTED, 0.0,
                                                        p.reason, "", p.code))
        if self._pending is not None:
            old = self._pending[1]
            self._event(old.tag, TrajectoryStatus(Header(), old.stamp, TrajectoryStatus.ABORTED, 0.0,
                                                  "replaced by a newer goal before it started", "",
                                                  FollowJointTrajectoryResult.INVALID_GOAL))
        self._pending = (p.traj, p.run)
        return None

    def law_torque(self, q: np.ndarray, v: np.ndarray, ref: Sample) -> np.ndarray:
        """The law's unsaturated torque for state (q, v) and reference `ref`."""
        return self.control_law.torque(q, v, ref)

    def law_diagnostics(self) -> dict[str, str]:
        """The law's own diagnostics (the adaptive law's payload estimate), as strings."""
        if self._law_diagnostics is None:
            return {}
        return {str(k): str(v) for k, v in self._law_diagnostics().items()}

    def check_state(self, js: JointState) -> None:
        """Raise TrajectoryError unless `js` has every model joint, equal lengths and finite values."""
        n = len(js.name)
        if len(js.position) != n or len(js.velocity) != n:
            raise TrajectoryError(f"joint state has {n} names, {len(js.position)} positions, "
                                  f"{len(js.velocity)} velocities: wrong lengths")
        missing = sorted(set(self.model.joint_names) - set(js.name))
        if missing:
            raise TrajectoryError(f"joint state lacks joint(s) {missing}")
        if not (np.all(np.isfinite(js.position)) and np.all(np.isfinite(js.velocity))):
            raise TrajectoryError("joint state is not finite")

    def _arm_error(self, perr: np.ndarray) -> float:
        """The largest error over the revolute joints, rad: a gripper's metres are not comparable."""
        arm = perr[self.model.angular]
        return float(np.max(arm if len(arm) else perr))

    def _path_violation(self, run: _Running, ref: Sample, q: np.ndarray, v: np.ndarray, t: float) -> str:
        """What breaks the running goal's path tolerances now, or empty."""
        perr, verr = np.abs(ref.q - q), np.abs(ref.qd - v)
        bad = np.flatnonzero((perr > run.path_pos) | (verr > run.path_vel))
        if not bad.size:
            return ""
        j = int(bad[0])
        return (f"path tolerance of {self.model.joint_names[j]} violated at {t:.3f} s: error {perr[j]:.4f} "
                f"(tolerance {run.path_pos[j]:g}), {verr[j]:.4f}/s (tolerance {run.path_vel[j]:g})")

    def update(self, js: JointState) -> ControlOutput | None:
        """The command answering joint state `js` (None: idle in lockstep, send nothing)."""
        if js.name != self._names:
            missing = sorted(set(self.model.joint_names) - set(js.name))
            if missing:
                raise TrajectoryError(f"joint state lacks joint(s) {missing}")
            self._names = list(js.name)
            order = [js.name.index(n) for n in self.model.joint_names]
            self._order = None if order == list(range(len(order))) else np.array(order)
        if self._order is None:
            q, v = js.position, js.velocity   # read only, never stored: the state's own arrays will do
        else:
            q, v = js.position[self._order], js.velocity[self._order]
        t_ns = js.header.stamp.ns
        status = None
        if (self._traj is not None and self._last_t_ns is not None and self._dt_ns < self.gap_ns
                and t_ns - self._last_t_ns > self.gap_ns):
            # States stopped coming (a cut link, a stalled sim) while the arm held: carry on along the
            # trajectory from where it was rather than jump to where the clock says it should be.
            self._t0_ns += t_ns - self._last_t_ns - self._dt_ns
            self.gaps += 1
        if self._last_t_ns is not None and t_ns > self._last_t_ns:
            self._dt_ns = min(self._dt_ns, t_ns - self._last_t_ns)
        self._last_t_ns = t_ns
        if self._pending is not None:
            traj, run = self._pending
            self._pending = None
            if self._traj is not None:   # preempted, as joint_trajectory_controller does
                old = self._traj
                self._event(old.tag, TrajectoryStatus(Header(Time.from_ns(t_ns)), old.stamp,
                                                      TrajectoryStatus.ABORTED, 0.0, "preempted by a newer goal", "",
                                                      FollowJointTrajectoryResult.INVALID_GOAL))
            self._traj = run
            self._t0_ns = max(traj.header.stamp.ns, t_ns)   # a late trajectory starts now, whole
            self._calm_since_ns = None
            status = self._event(run.tag, TrajectoryStatus(
                Header(Time.from_ns(t_ns)), run.stamp, TrajectoryStatus.EXECUTING, 0.0,
                f"following {len(traj.points)} points over {run.sampler.duration_s:.2f} s"))
        if self.setpoint is None or self._rehome:
            self.setpoint, self._rehome = q.copy(), False
        if self._traj is not None:
            run = self._traj
            t = (t_ns - self._t0_ns) * 1e-9
            ref = run.sampler.sample(t)
            if t < run.sampler.duration_s:
                # the goal's path tolerances, while the trajectory runs (none set: no cost per step)
                bad = self._path_violation(run, ref, q, v, t) if run.checks_path else ""
                if bad:
                    status = self._event(run.tag, TrajectoryStatus(
                        Header(Time.from_ns(t_ns)), run.stamp, TrajectoryStatus.ABORTED,
                        self._arm_error(np.abs(ref.q - q)), bad, "",
                        FollowJointTrajectoryResult.PATH_TOLERANCE_VIOLATED))
                    self._traj, self._rehome = None, True   # hold where the arm is
            else:
                perr, verr_j = np.abs(ref.q - q), np.abs(ref.qd - v)
                err, verr = self._arm_error(perr), float(np.max(verr_j))
                # at rest, not just passing through: a brake that ends on the point while the arm
                # still turns has not stopped it, nor has a wrist whose velocity chatters through
                # zero (stick-slip under a brick), so both bounds must hold for settle_dwell_s
                self.setpoint = ref.q
                if np.all(perr < run.goal_pos) and np.all(verr_j < run.goal_vel):
                    if self._calm_since_ns is None:
                        self._calm_since_ns = t_ns
                else:
                    self._calm_since_ns = None
                settled = self._calm_since_ns is not None and t_ns - self._calm_since_ns >= self.settle_dwell_ns
                if settled or t >= run.sampler.duration_s + run.goal_time_s:
                    state = TrajectoryStatus.SUCCEEDED if settled else TrajectoryStatus.ABORTED
                    msg = "reached the last point" if settled else (
                        f"error {err:.4f} rad, {verr:.4f} rad/s still above the goal tolerance "
                        f"({float(np.min(run.goal_pos)):g} rad, {float(np.min(run.goal_vel)):g} rad/s at the tightest) "
                        f"{run.goal_time_s:g} s after the end")
                    code = (FollowJointTrajectoryResult.SUCCESSFUL if settled
                            else FollowJointTrajectoryResult.GOAL_TOLERANCE_VIOLATED)
                    status = self._event(run.tag, TrajectoryStatus(Header(Time.from_ns(t_ns)), run.stamp, state, err,
                                                                   msg, "", code))
                    self._traj = None
        else:
            if self._hold_ref is None or self._hold_ref.q is not self.setpoint:
                self._hold_ref = Sample(self.setpoint, np.zeros(self.model.nv), np.zeros(self.model.nv))
            ref = self._hold_ref
        if self._traj is None and self.pause_when_idle and status is None:
            return None
        ref.stamp_ns = t_ns
        tau_raw = self.control_law.torque(q, v, ref)
        # minimum/maximum: np.clip's argument handling costs more than the clipping of six numbers
        tau = np.minimum(np.maximum(tau_raw, self._effort_lo), self._effort_hi)
        saturated = (np.abs(tau_raw) > self._effort_hi).tolist()
        if True in saturated:
            self.saturated_steps += 1
        header = Header(js.header.stamp)
        if self.output == "position":   # the reference position and velocity (the servo's moving speed)
            cmd = JointCommand(header, JointCommand.MODE_POSITION, self._joint_names, ref.q, ref.qd, _EMPTY)
        else:
            cmd = JointCommand(header, JointCommand.MODE_EFFORT, self._joint_names, _EMPTY, _EMPTY, tau)
        cs = None
        if self.steps % self.state_every == 0 or status is not None:
            cs = ControllerState(header, self.law, self._joint_names,
                                 JointTrajectoryPoint(ref.q, ref.qd, ref.qdd),
                                 JointTrajectoryPoint(q.copy(), v.copy()),
                                 JointTrajectoryPoint(ref.q - q, ref.qd - v),
                                 tau, saturated)
        self.steps += 1
        if self._traj is None:
            return ControlOutput(cmd, cs, status)
        run = self._traj
        point = max(run.sampler.point_at((t_ns - self._t0_ns) * 1e-9) - run.added_points, 0) if cs is not None else 0
        return ControlOutput(cmd, cs, status, run.tag, point)
