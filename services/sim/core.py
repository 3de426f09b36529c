"""The simulated arm: MuJoCo physics behind the same interface the servo bridge offers.

Pure core: apply a command, step, read the state. No bus, no threads, no wall clock; simulated
time is an integer count of nanoseconds, so two runs with the same commands are bit-identical.
Built with a wall specification, the scene also holds bricks and a feeder (`self.bricks`,
services/sim/bricks.py), stepped with the arm.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from services.sim.bricks import BrickWorld
from services.sim.perturb import (
    PLAY_SUFFIX,
    MeasurementPath,
    Perturbation,
    apply_to_model,
    edit_spec,
)
from shared.brake import Brake
from shared.messages import Header, JointCommand, JointState, Time
from shared.robot import urdf_joints
from shared.scene import BRICK_PREFIX, Payload, build_model
from shared.wall import WallSpec


def servo_torque(tau: np.ndarray, v: np.ndarray, q: np.ndarray, effort_max: np.ndarray,
                 velocity_max: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The torque a servo can really give, the one place the sim limits effort.

    A DC motor driven by a voltage within its supply: tau = k (V - k_e w) / R. Written with the stall
    torque tau_s and the no-load speed w_0 (the URDF velocity limit: 59 rpm for the AX-12A), the
    back-EMF is b w with b = tau_s / w_0, and tau = clip(tau_cmd + b w, -tau_s, tau_s) - b w: full
    torque at rest, none left to drive with at w_0, braking beyond it; never more than tau_s either
    way (the servo's torque limit). At a joint limit, torque that pushes further is not given, as the
    servo's angle limit refuses it.
    """
    # clip as two ufuncs (np.clip's argument handling costs more than both) and one cheap test for
    # the rare case at a limit: this runs every physics step
    back_emf = effort_max / velocity_max * v
    lo = -effort_max
    out: np.ndarray = np.minimum(np.maximum(tau + back_emf, lo), effort_max)
    out -= back_emf
    np.minimum(np.maximum(out, lo, out=out), effort_max, out=out)
    if (q >= upper).any() or (q <= lower).any():
        out[((q >= upper) & (out > 0)) | ((q <= lower) & (out < 0))] = 0.0
    return out


ServoConstants = list[tuple[float, float, float, float, float]]


def servo_constants(effort_max: np.ndarray, velocity_max: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray) -> ServoConstants:
    """Per joint (b = tau_s / w_0, tau_s, -tau_s, lower, upper) as floats, for `servo_torque_of`."""
    return list(zip((effort_max / velocity_max).tolist(), effort_max.tolist(), (-effort_max).tolist(),
                    lower.tolist(), upper.tolist(), strict=True))


def servo_torque_of(tau: list[float], v: list[float], q: list[float], consts: ServoConstants) -> list[float]:
    """`servo_torque` joint by joint on floats, the same operations in the same order, so the same
    bits (tests/test_sim_core.py): for six joints a dozen numpy calls cost more than the arithmetic."""
    out = []
    for t, w, x, (b, hi, lo, lower, upper) in zip(tau, v, q, consts, strict=True):
        back_emf = b * w
        # clipped by comparisons, which leave a NaN as it is, as np.maximum/np.minimum do
        e = t + back_emf
        if e < lo:
            e = lo
        elif e > hi:
            e = hi
        e -= back_emf
        if e < lo:
            e = lo
        elif e > hi:
            e = hi
        if (x >= upper and e > 0) or (x <= lower and e < 0):
            e = 0.0
        out.append(e)
    return out


BRAKE_EFFORT_SHARE = 0.5   # of a joint's effort limit spent on braking it in a safe stop (the rest: gravity, reactions)


class CommandError(ValueError):
    """A command the sim refuses; the previous command (or a hold) stays in force."""


def _as_slice(adr: np.ndarray) -> np.ndarray | slice:
    """`adr` as a slice when it is a run of consecutive addresses, else itself."""
    if len(adr) and np.array_equal(adr, np.arange(adr[0], adr[0] + len(adr))):
        return slice(int(adr[0]), int(adr[0]) + len(adr))
    return adr


class _Addresses:
    """An index array kept with the same addresses as a slice (in `sel`) where they run in order (the
    usual case): a slice costs a third of fancy indexing and is read or written several times a step."""

    def __init__(self, sel: str):
        self.sel = sel

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = "_" + name + "_array"

    def __get__(self, obj: object, owner: type | None = None) -> np.ndarray:
        adr: np.ndarray = getattr(obj, self.name)
        return adr

    def __set__(self, obj: object, adr: np.ndarray) -> None:
        setattr(obj, self.name, adr)
        setattr(obj, self.sel, _as_slice(adr))


class Simulator:
    def __init__(self, urdf_path: str | Path, *, physics_dt_s: float = 0.001, table: bool = True,
                 servo_compliance_rad: float = 0.164, servo_compliance_m: float = 0.002,
                 servo_damping: float = 0.1, initial_position: dict[str, float] | None = None,
                 armature: dict[str, float] | None = None, wall: WallSpec | None = None,
                 payload: Payload | None = None, perturbation: Perturbation | None = None):
        # `payload`: a mass the arm holds that only the sim knows (shared.scene.Payload);
        # `perturbation`: the arm made unlike the controller's model (services/sim/perturb.py)
        actuated = [j for j in urdf_joints(Path(urdf_path)) if j.mimic_of is None]
        self.joint_names = [j.name for j in actuated]
        p = None if perturbation is None or perturbation.nominal else perturbation
        if p is not None:
            p.check(physics_dt_s)
        self.perturbation = p
        arm = [j.name for j in actuated if j.type in ("revolute", "continuous")]
        self.model = build_model(urdf_path, table=table, timestep_s=physics_dt_s, armature=armature, wall=wall,
                                 payload=payload, edit=None if p is None else (lambda spec: edit_spec(spec, p, arm)))
        jids = [self.model.joint(n).id for n in self.joint_names]
        self._qadr = np.array([self.model.jnt_qposadr[j] for j in jids])
        self._vadr = np.array([self.model.jnt_dofadr[j] for j in jids])
        self._act = np.array([self.model.actuator(n).id for n in self.joint_names])
        self._play: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None   # (joint index, qpos adr, dof adr)
        self._meter: MeasurementPath | None = None
        if p is not None:
            bricks = [b for b in range(self.model.nbody) if self.model.body(b).name.startswith(BRICK_PREFIX)]
            apply_to_model(self.model, p, arm, list(self._act), bricks)
            if p.backlash_rad > 0:
                pj = [self.model.joint(n + PLAY_SUFFIX).id for n in arm]
                self._play = (np.array([self.joint_names.index(n) for n in arm]),
                              self.model.jnt_qposadr[pj].copy(), self.model.jnt_dofadr[pj].copy())
        self.data = mujoco.MjData(self.model)
        self.effort_max = self.model.actuator_ctrlrange[self._act, 1].copy()   # N m or N
        self.lower = self.model.jnt_range[jids, 0].copy()
        self.upper = self.model.jnt_range[jids, 1].copy()
        self.velocity_max = np.array([j.velocity_max for j in actuated])   # rad/s (m/s): no-load speed
        self.dt_ns = round(physics_dt_s * 1e9)
        band = np.array([servo_compliance_m if j.type == "prismatic" else servo_compliance_rad for j in actuated])
        self.servo_kp = self.effort_max / band    # N m/rad (N/m): full effort at the edge of the band
        self.servo_kd = servo_damping
        self._servo = servo_constants(self.effort_max, self.velocity_max, self.lower, self.upper)
        self.step_count = 0
        self.effort = np.zeros(len(self.joint_names))   # what was really applied, after saturation
        self._hold: Brake | None = None     # the safe stop under way, from when the hold began
        self._hold_damping = np.zeros(0)
        self._tau_cmd = np.zeros(len(self.joint_names))                   # effort mode: N m or N
        self._goal: tuple[np.ndarray, np.ndarray] | None = None           # position mode: (q, qd)
        self._effort_step = -1       # the step whose starting state self.effort was worked out for
        self._start_at(initial_position)
        self.bricks = BrickWorld(self.model, self.data, wall) if wall is not None else None
        if p is not None and (p.delay_s > 0 or p.quantise):
            revolute = np.array([j.type in ("revolute", "continuous") for j in actuated])
            self._meter = MeasurementPath(round(p.delay_s / physics_dt_s), p.quantise, revolute)
            self._meter.push(self.position, self.velocity, self.effort)

    # The joints' qpos and dof addresses and their actuators (`_Addresses`): set through these, so a
    # subclass's own addresses (the mobile sim's) get their slices too.
    _qadr = _Addresses("_qsel")
    _vadr = _Addresses("_vsel")
    _act = _Addresses("_actsel")
    _qsel: np.ndarray | slice
    _vsel: np.ndarray | slice
    _actsel: np.ndarray | slice

    def _start_at(self, initial_position: dict[str, float] | None) -> None:
        """The arm at `initial_position` (joint name -> rad or m), its mimic joints where their
        constraints put them (y - y0 = poly(x - x0) for joint equalities), kinematics brought up to date."""
        unknown = sorted(set(initial_position or {}) - set(self.joint_names))
        if unknown:
            raise ValueError(f"robot.initial_position names unknown joints {unknown}; the model has {self.joint_names}")
        for n, v in (initial_position or {}).items():
            self.data.qpos[self._qadr[self.joint_names.index(n)]] = v
        for e in np.flatnonzero(self.model.eq_type == mujoco.mjtEq.mjEQ_JOINT):
            follower, leader = self.model.eq_obj1id[e], self.model.eq_obj2id[e]
            fa = self.model.jnt_qposadr[follower]
            x = 0.0
            if leader >= 0:
                la = self.model.jnt_qposadr[leader]
                x = self.data.qpos[la] - self.model.qpos0[la]
            self.data.qpos[fa] = self.model.qpos0[fa] + np.polyval(self.model.eq_data[e, 4::-1], x)
        mujoco.mj_forward(self.model, self.data)

    @property
    def time_ns(self) -> int:
        return self.step_count * self.dt_ns

    @property
    def position(self) -> np.ndarray:
        """Where each joint's output is (with gear play: the motor's angle plus the play's)."""
        return self._output(self.data.qpos, self._qsel, 1)

    @property
    def velocity(self) -> np.ndarray:
        return self._output(self.data.qvel, self._vsel, 2)

    def _output(self, values: np.ndarray, adr: np.ndarray | slice, play_adr: int) -> np.ndarray:
        out: np.ndarray = values[adr].copy()   # a fresh array (a slice is a view)
        if self._play is not None:
            out[self._play[0]] += values[self._play[play_adr]]
        return out

    @property
    def motor_position(self) -> np.ndarray:
        """The motor side of each joint (equal to `position` without gear play)."""
        q: np.ndarray = self.data.qpos[self._qadr]
        return q

    @property
    def motor_velocity(self) -> np.ndarray:
        v: np.ndarray = self.data.qvel[self._vadr]
        return v

    def state(self) -> JointState:
        """What the encoders report: the true state, or (perturbed) what the measurement path delivers,
        stamped now."""
        # position and velocity are fresh arrays already (`_output` copies)
        q, v, e = self._meter.read() if self._meter is not None else (self.position, self.velocity, self.effort.copy())
        return JointState(Header(Time.from_ns(self.time_ns)), list(self.joint_names), q, v, e)

    def check(self, cmd: JointCommand) -> None:
        """Raise CommandError unless `cmd` names every actuated joint, in order, with finite values."""
        if cmd.name != self.joint_names:
            raise CommandError(f"command joints {cmd.name} do not match the sim's {self.joint_names}")
        n = len(self.joint_names)
        if cmd.mode == JointCommand.MODE_EFFORT:
            arrays = {"effort": cmd.effort}
        elif cmd.mode == JointCommand.MODE_POSITION:
            arrays = {"position": cmd.position}
            if len(cmd.velocity):
                arrays["velocity"] = cmd.velocity
        else:
            raise CommandError(f"unknown command mode {cmd.mode}")
        for field, arr in arrays.items():
            if len(arr) != n:
                raise CommandError(f"command {field} has {len(arr)} values for {n} joints")
            values = arr.tolist() if isinstance(arr, np.ndarray) else np.asarray(arr, dtype=float).tolist()
            if not all(map(math.isfinite, values)):   # a third of np.isfinite(...).all()'s time for six
                bad = [self.joint_names[i] for i in np.flatnonzero(~np.isfinite(arr))]
                raise CommandError(f"command {field} is not finite for {bad}")

    def apply(self, cmd: JointCommand) -> None:
        """Take a checked command; it stays in force, re-evaluated every step, until the next one."""
        self.check(cmd)
        self._hold = None
        if cmd.mode == JointCommand.MODE_EFFORT:
            self._tau_cmd, self._goal = cmd.effort.copy(), None
        else:
            v = cmd.velocity.copy() if len(cmd.velocity) else np.zeros(len(self.joint_names))
            self._goal = (np.clip(cmd.position, self.lower, self.upper), v)
        self._update_effort()

    def hold(self) -> None:
        """Safe state: brake every joint to rest from how it moves when the hold begins, within the
        effort limits, then hold there. (Holding the position the hold began at instead makes an
        arm at speed overshoot it and swing back, ringing for seconds.)"""
        if self._hold is None:
            inertia = self._inertia()
            self._hold = Brake(self.position.copy(), self.velocity.copy(),
                               BRAKE_EFFORT_SHARE * self.effort_max / inertia, self.time_ns * 1e-9, self.lower,
                               self.upper)
            # critical damping for each joint's inertia and the servo's stiffness
            self._hold_damping = 2.0 * np.sqrt(self.servo_kp * inertia)
        self._update_effort()

    def _inertia(self) -> np.ndarray:
        """Each actuated joint's own inertia where the arm is (kg m^2, kg): the diagonal of M(q)."""
        full = np.zeros((self.model.nv, self.model.nv))
        try:
            mujoco.mj_fullM(self.model, self.data, full)       # MuJoCo 4: (model, data, out)
        except TypeError:
            mujoco.mj_fullM(self.model, full, self.data.qM)    # MuJoCo 3
        diagonal: np.ndarray = np.maximum(full[self._vadr, self._vadr], 1e-9)
        return diagonal

    def _update_effort(self) -> None:
        """The torques for the coming step. The servo's loop and its motor run continuously, so this
        is recomputed from the current state at every step, not only when a command arrives."""
        if self._hold is not None:
            self._goal = self._hold.at(self.time_ns * 1e-9)
        q, v = self.position, self.velocity   # each read once: both are fresh arrays
        if self._goal is not None:
            # the AX-12A's own position loop, modelled as PD on the joint
            q_goal, v_goal = self._goal
            if self._hold is None:
                tau = self.servo_kp * (q_goal - q) + self.servo_kd * (v_goal - v)
            else:
                # a safe stop: critically damped about the braking reference, gravity taken out (the
                # servo bridge, which knows the model, holds the real arm the same way), so the arm
                # comes to rest where it brakes to instead of sagging and ringing about it
                tau = (self.servo_kp * (q_goal - q) + self._hold_damping * (v_goal - v)
                       + self.data.qfrc_bias[self._vadr])
        else:
            tau = self._tau_cmd
        effort = servo_torque_of(tau.tolist(), v.tolist(), q.tolist(), self._servo)
        self.data.ctrl[self._actsel] = effort
        self.effort = np.array(effort)
        self._effort_step = self.step_count

    def step(self) -> None:
        if self._effort_step != self.step_count:   # not already worked out for this state by apply/hold
            self._update_effort()
        mujoco.mj_step(self.model, self.data)
        self.step_count += 1
        if self.bricks is not None:
            self.bricks.after_step(self.time_ns)
        if self._meter is not None:
            self._meter.push(self.position, self.velocity, self.effort)
