"""Bricklaying: from a checked wall plan (shared/wall.py) to the arm's motions, brick by brick.

Pure core: no bus, no threads, no clocks (OMPL's planning budget aside). `WallBuilder.run` is a
generator: it yields a `Move` (a trajectory to follow, the brick and the phase), the shell executes it
and sends back a `MoveResult` (the controller's verdict and the joint positions measured at its end),
and the generator decides what comes next. Per brick:

  approach   free-space transfer to `approach_m` above the brick in its dispenser, gripper open
  descend    straight vertical line down to the grasp pose (a measured error above
             `correction_tol_m` at the approach pose is corrected once, from the measured joints,
             and the correction carried down the line)
  grasp      close the gripper; the brick is held when the measured opening is about half its width
             (a pick that fails opens, rises and retries `pick_retries` times, then aborts the goal)
  lift       straight line up, the grip checked again
  transfer   free-space transfer, carrying the brick, to `approach_m` above its place
  place      straight line down to `place_gap_m` above its support (corrected like the descent: the
             brick in hand sags the arm, which the controller's model does not know)
  release    open the gripper
  retreat    straight line up
and at the end `return`: back to where the arm started.

Free-space transfers are collision-aware: the joint-space segment is checked against a MuJoCo model
of the scene as it is at that moment (the table, the dispensers and the bricks they present, the wall
built so far, the brick in hand) with a clearance of `collision_margin_m`; when it collides, OMPL's
RRT-Connect finds a path, OMPL's path simplifier shortcuts it, and each remaining segment is timed by
the planner's profile (time / minjerk / energy, services.planner.core.plan_segment) within the servo
limits. Every timed sample is checked again; a segment whose profile leaves the checked straight line
into a collision falls back to minjerk, which follows it exactly. Straight lines are timed along the
path (a 1-D Ruckig profile of the line parameter, bounded so that every joint stays within its
velocity, acceleration and jerk limits) with the IK solved at every sample.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable, Generator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from services.planner.core import plan_segment
from services.planner.limits import Limits, PlanningError
from shared.kinematics import ArmIK, DHChain
from shared.messages import Duration, Header, JointTrajectory, JointTrajectoryPoint, Time, TrajectoryStatus
from shared.robot import RobotModel
from shared.scene import build_spec, yaw_quat
from shared.wall import (
    GRIPPER_JOINT,
    BrickTask,
    Grasp,
    WallPlan,
    WallSpecError,
    brick_size,
    housing_box,
    slot_pose,
    solve_down,
    tool_height_above_bottom,
)

PHASES = ("approach", "descend", "grasp", "lift", "transfer", "place", "release", "retreat", "return")
HOLD_TOL_M = 0.0025          # measured opening within this of half the brick width: the brick is held
LINE_STEP_M = 0.001          # IK samples along a straight line, for its derivatives
TRAJ_CHECK_FRACTION = 0.5    # timed samples must keep this fraction of the clearance
SEGMENT_CHECK_RAD = 0.01     # joint-space step between checks along a straight segment
PARKED = np.array([0.0, 0.0, -5.0])   # where absent bricks of the planning scene wait


class TaskError(PlanningError):
    """The task cannot go on; the message says at which brick and why."""


# --- what the core asks for and hears back --------------------------------------------------------

@dataclass
class Move:
    trajectory: JointTrajectory      # stamp left at 0: the shell stamps it when it sends it
    brick: int
    phase: str
    note: str = ""


@dataclass
class MoveResult:
    state: int                       # TrajectoryStatus.SUCCEEDED / ABORTED / REJECTED
    message: str
    q: np.ndarray                    # measured joint positions (model order) once it ended
    t_ns: int                        # the stamp of that measurement (simulated time)


@dataclass
class BrickRecord:
    index: int
    outcome: str = "pending"         # pending | placed | failed
    attempts: int = 0                # picks tried
    regrasped: bool = False
    start_ns: int = 0
    end_ns: int = 0
    grip_opening_m: float = 0.0
    message: str = ""


@dataclass
class WallResult:
    succeeded: bool
    message: str
    records: list[BrickRecord]


# --- the planning scene: a MuJoCo model for collision checks ------------------------------------------

def urdf_root_link(urdf_path: str | Path) -> str:
    """The URDF's root link (no joint's child): the arm's base body in the MuJoCo scene."""
    root = ET.parse(urdf_path).getroot()
    children = {c.get("link") for j in root.findall("joint") for c in j.findall("child")}
    roots = [name for ln in root.findall("link") if (name := ln.get("name", "")) not in children]
    if len(roots) != 1:
        raise ValueError(f"{urdf_path}: expected one root link, found {roots}")
    return roots[0]


FLOOR_HALF_M = 3.0    # a site's floor in a mobile base's planning scene


class PlanningScene:
    """The arm from the URDF plus the table, the dispensers' towers, the bricks they present, the wall's
    bricks and a brick in hand, all as obstacles that can be shown or hidden. Only contacts of the arm
    (or the brick in hand) with an obstacle, or of two arm links, count; the margin makes contacts
    appear at `margin_m` of clearance."""

    def __init__(self, urdf_path: str | Path, plan: WallPlan, margin_m: float,
                 extra_boxes: list[tuple[np.ndarray, np.ndarray, float]] | None = None, table_top_z_m: float = 0.0):
        # `table_top_z_m`: what the wall stands on, when it is not the arm's own table (a mobile
        # base's floor, below the arm's base): a surface that far up (negative: down) and wide
        self.plan = plan
        self.margin_m = margin_m
        spec = build_spec(urdf_path, table=True)
        for g in spec.geoms:   # the arm: collides with obstacles (2) and itself (1)
            if g.name not in ("floor", "table"):
                g.contype, g.conaffinity = 1, 3
        for g in spec.geoms:
            if g.name == "table":
                g.contype, g.conaffinity, g.margin = 2, 1, margin_m
                if table_top_z_m != 0.0:
                    g.pos = [0.0, 0.0, table_top_z_m + g.pos[2]]
                    g.size = [FLOOR_HALF_M, FLOOR_HALF_M, g.size[2]]
            if g.name == "floor":
                g.contype = g.conaffinity = 0
        world = spec.worldbody
        ws = plan.spec
        boxes: list[tuple[str, np.ndarray, np.ndarray, float]] = []
        for kind, n in plan.magazine.items():
            if n:
                box = housing_box(ws, kind)
                if box is not None:
                    boxes.append((f"housing_{kind}", *box))
        for k, (c, half, yaw) in enumerate(extra_boxes or []):
            boxes.append((f"obstacle_{k}", np.asarray(c, float), np.asarray(half, float), float(yaw)))
        for name, c, half, yaw in boxes:
            world.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=half.tolist(), pos=c.tolist(),
                           quat=yaw_quat(yaw), contype=2, conaffinity=1, margin=margin_m)
        # movable bricks: the wall's, one per dispenser slot, and the one in hand
        self._mocap: dict[str, int] = {}
        bricks = [(f"wall_{p.index}", p.size_m) for p in plan.bricks]
        bricks += [(f"slot_{kind}", brick_size(ws, kind)) for kind, n in plan.magazine.items() if n]
        bricks += [(f"held_{kind}", brick_size(ws, kind)) for kind, n in plan.magazine.items() if n]
        for name, size in bricks:
            b = world.add_body(name=name, mocap=True, pos=PARKED.tolist())
            held = name.startswith("held_")
            b.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=(np.asarray(size) / 2).tolist(),
                       contype=1 if held else 2, conaffinity=2 if held else 1, margin=0.0 if held else margin_m)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        for name, _ in bricks:
            self._mocap[name] = int(self.model.body_mocapid[self.model.body(name).id])
        self._geom_body = self.model.geom_bodyid
        arm_root = self.model.body(urdf_root_link(urdf_path)).id
        self._is_arm = np.zeros(self.model.ngeom, bool)
        for g in range(self.model.ngeom):
            b = self._geom_body[g]
            while b not in (0, arm_root):
                b = self.model.body_parentid[b]
            self._is_arm[g] = b == arm_root and self._geom_body[g] != arm_root
        self._is_held = np.array([self.model.geom(g).name.startswith("held_") for g in range(self.model.ngeom)])
        self._qadr = {j: int(self.model.jnt_qposadr[self.model.joint(j).id]) for j in plan.arm_joints + [GRIPPER_JOINT]}
        mimic = [self.model.joint(i).name for i in range(self.model.njnt)
                 if self.model.joint(i).name == f"{GRIPPER_JOINT}_mimic"]
        self._mimic_adr = int(self.model.jnt_qposadr[self.model.joint(mimic[0]).id]) if mimic else None
        self._tool = self.model.body("tool_link").id
        self._held: str | None = None
        self._held_offset = np.array([tool_height_above_bottom(ws) - ws.brick.height_m / 2, 0.0, 0.0])
        self.checks = 0
        # arm links that touch in the zero pose touch by design (a joint's two sides): not collisions
        self._allowed: set[tuple[int, int]] = set()
        self.set_scene(placed=0, holding=None)
        self._set_q(np.zeros(len(plan.arm_joints)), plan.open_m)
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_collision(self.model, self.data)
        for i in range(self.data.ncon):
            g1, g2 = self.data.contact.geom[i]
            if self._is_arm[g1] and self._is_arm[g2]:
                self._allowed.add((min(g1, g2), max(g1, g2)))

    def set_scene(self, placed: int, holding: str | None, slots: dict[str, bool] | None = None) -> None:
        """The first `placed` bricks of the wall stand in it; `holding` is the kind in hand (or None);
        `slots` says which dispensers present a brick (default: all but the one just emptied)."""
        for p in self.plan.bricks:
            at = p.center_m if p.index < placed else PARKED
            self.data.mocap_pos[self._mocap[f"wall_{p.index}"]] = at
            self.data.mocap_quat[self._mocap[f"wall_{p.index}"]] = yaw_quat(p.yaw_rad)
        for kind, n in self.plan.magazine.items():
            if not n:
                continue
            shown = slots.get(kind, True) if slots is not None else holding != kind
            c, yaw = slot_pose(self.plan.spec, kind)
            self.data.mocap_pos[self._mocap[f"slot_{kind}"]] = c if shown else PARKED
            self.data.mocap_quat[self._mocap[f"slot_{kind}"]] = yaw_quat(yaw)
            self.data.mocap_pos[self._mocap[f"held_{kind}"]] = PARKED
        self._held = holding

    def _set_q(self, q_arm: np.ndarray, gripper_m: float) -> None:
        for j, v in zip(self.plan.arm_joints, q_arm, strict=False):
            self.data.qpos[self._qadr[j]] = v
        self.data.qpos[self._qadr[GRIPPER_JOINT]] = gripper_m
        if self._mimic_adr is not None:
            self.data.qpos[self._mimic_adr] = gripper_m

    def contacts(self, q_arm: np.ndarray, gripper_m: float | None = None, arm_threshold_m: float | None = None,
                 held_threshold_m: float | None = None, ignore: tuple[str, ...] = ()) -> list[tuple[str, str, float]]:
        """(arm or held geom, obstacle, distance) closer than the thresholds at configuration `q_arm`
        (default: the full margin, for the arm and for the brick in hand alike)."""
        self.checks += 1
        self._set_q(q_arm, self.plan.open_m if gripper_m is None else gripper_m)
        mujoco.mj_kinematics(self.model, self.data)
        if self._held is not None:
            R = self.data.xmat[self._tool].reshape(3, 3)
            k = self._mocap[f"held_{self._held}"]
            self.data.mocap_pos[k] = self.data.xpos[self._tool] + R @ self._held_offset
            # the brick's length lies along the tool z axis (the fingers close across its width)
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, (R @ np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], float)).reshape(-1))
            self.data.mocap_quat[k] = quat
            mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_collision(self.model, self.data)
        arm_thr = self.margin_m if arm_threshold_m is None else arm_threshold_m
        held_thr = arm_thr if held_threshold_m is None else held_threshold_m
        out = []
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            g1, g2 = int(c.geom[0]), int(c.geom[1])
            a1, a2 = self._is_arm[g1], self._is_arm[g2]
            h1, h2 = self._is_held[g1], self._is_held[g2]
            if a1 and a2:
                if (min(g1, g2), max(g1, g2)) in self._allowed or c.dist >= 0.0:
                    continue
            elif h1 or h2:
                if a1 or a2 or c.dist >= held_thr:
                    continue   # the fingers hold it
            elif a1 or a2:
                if c.dist >= arm_thr:
                    continue
            else:
                continue
            if not (a1 or h1):   # name the arm's (or the held brick's) geom first
                g1, g2 = g2, g1
            n1, n2 = self._name(g1), self._name(g2)
            if any(x in n1 or x in n2 for x in ignore):
                continue
            out.append((n1, n2, float(c.dist)))
        return out

    def valid(self, q_arm: np.ndarray, gripper_m: float | None = None, fraction: float = 1.0) -> bool:
        return not self.contacts(q_arm, gripper_m, self.margin_m * fraction)

    def _name(self, g: int) -> str:
        return str(self.model.geom(g).name or self.model.body(int(self._geom_body[g])).name)


# --- OMPL: RRT-Connect and shortcutting ---------------------------------------------------------------

_SEEDED: list[int] = []


def seed_planner(seed: int) -> None:
    """Seed OMPL's random numbers (once per process, before its first planner: OMPL derives every
    planner's generator from this seed, so a run's transfers repeat with the configuration's seed)."""
    if _SEEDED:
        return
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_WARN)
    ou.RNG.setSeed(int(seed) + 1)   # OMPL refuses a seed of 0
    _SEEDED.append(seed)


def rrt_connect(scene: PlanningScene, lower: np.ndarray, upper: np.ndarray, q0: np.ndarray, q1: np.ndarray,
                gripper_m: float, time_s: float) -> list[np.ndarray]:
    """A collision-free joint-space path q0 -> q1 (RRT-Connect, then OMPL's shortcutting), as
    waypoints whose straight segments are each checked at SEGMENT_CHECK_RAD; TaskError if none."""
    from ompl import base as ob
    from ompl import geometric as og

    n = len(q0)
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(upper[i]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)

    def is_valid(state: Any) -> bool:   # an OMPL RealVectorStateSpace state, indexable by joint
        return scene.valid(np.array([state[i] for i in range(n)]), gripper_m)

    si.setStateValidityChecker(is_valid)
    # OMPL's motion check steps a fraction of the space's extent: SEGMENT_CHECK_RAD per step
    si.setStateValidityCheckingResolution(SEGMENT_CHECK_RAD / space.getMaximumExtent())
    si.setup()
    start, goal = space.allocState(), space.allocState()
    for i in range(n):
        start[i], goal[i] = float(q0[i]), float(q1[i])
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(start, goal)
    planner = og.RRTConnect(si)
    planner.setProblemDefinition(pdef)
    planner.setup()
    solved = planner.solve(time_s)
    if not pdef.hasExactSolution():
        raise TaskError(f"RRT-Connect found no collision-free path within {time_s:.1f} s ({solved})")
    path = pdef.getSolutionPath()
    og.PathSimplifier(si).simplifyMax(path)
    return [np.array([path.getState(k)[i] for i in range(n)]) for k in range(path.getStateCount())]


def segment_valid(scene: PlanningScene, q0: np.ndarray, q1: np.ndarray, gripper_m: float) -> bool:
    steps = max(1, int(np.ceil(np.max(np.abs(q1 - q0)) / SEGMENT_CHECK_RAD)))
    return all(scene.valid(q0 + (q1 - q0) * k / steps, gripper_m) for k in range(steps + 1))


# --- trajectories -----------------------------------------------------------------------------------

def _arrays(traj: JointTrajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t = np.array([p.time_from_start.s for p in traj.points])
    return (t, np.array([p.positions for p in traj.points]), np.array([p.velocities for p in traj.points]),
            np.array([p.accelerations for p in traj.points]))


def from_arrays(names: list[str], t: np.ndarray, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> JointTrajectory:
    pts = [JointTrajectoryPoint(q[k].copy(), v[k].copy(), a[k].copy(), np.zeros(0), Duration.from_s(float(t[k])))
           for k in range(len(t))]
    return JointTrajectory(Header(Time()), list(names), pts)


def concatenate(parts: list[JointTrajectory]) -> JointTrajectory:
    """One trajectory from rest-to-rest parts that start where the previous one ends."""
    t_all, q_all, v_all, a_all = [], [], [], []
    offset = 0.0
    for k, part in enumerate(parts):
        t, q, v, a = _arrays(part)
        s = 0 if k == 0 else 1   # the junction point once
        t_all.append(t[s:] + offset)
        q_all.append(q[s:])
        v_all.append(v[s:])
        a_all.append(a[s:])
        offset += float(t[-1])
    return from_arrays(parts[0].joint_names, np.concatenate(t_all), np.vstack(q_all), np.vstack(v_all),
                       np.vstack(a_all))


def with_dwell(traj: JointTrajectory, dwell_s: float) -> JointTrajectory:
    """The same trajectory, holding its last point `dwell_s` longer (the controller reports success
    only after the last point's time)."""
    if dwell_s <= 0:
        return traj
    last = traj.points[-1]
    end = last.time_from_start.s + dwell_s
    n = len(last.positions)
    traj.points.append(JointTrajectoryPoint(last.positions.copy(), np.zeros(n), np.zeros(n), np.zeros(0),
                                            Duration.from_s(end)))
    return traj


def scalar_profile(length: float, v_max: float, a_max: float,
                   j_max: float) -> tuple[float, Callable[[float], tuple[float, float, float]]]:
    """A time-optimal, jerk-limited rest-to-rest profile of one coordinate from 0 to `length` (Ruckig)."""
    inp = InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [float(length)]
    inp.current_velocity = inp.current_acceleration = inp.target_velocity = inp.target_acceleration = [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [float(v_max)], [float(a_max)], [float(j_max)]
    traj = Trajectory(1)
    if Ruckig(1).calculate(inp, traj) not in (Result.Working, Result.Finished):
        raise TaskError("ruckig could not time a straight line")

    def at(t: float) -> tuple[float, float, float]:
        p, v, a = traj.at_time(t)
        return float(p[0]), float(v[0]), float(a[0])

    return float(traj.duration), at


def brake_trajectory(model: RobotModel, q: np.ndarray, v: np.ndarray, lim: Limits,
                     sample_period_s: float = 0.01) -> JointTrajectory:
    """From the measured state to rest as fast as the limits allow (Ruckig's velocity interface):
    how a cancelled goal stops the arm without a jump in its reference."""
    n = len(q)
    inp = InputParameter(n)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position = np.clip(q, model.lower, model.upper).tolist()
    inp.current_velocity = np.clip(v, -lim.velocity, lim.velocity).tolist()
    inp.current_acceleration = [0.0] * n
    inp.target_velocity = inp.target_acceleration = [0.0] * n
    inp.max_velocity, inp.max_acceleration = lim.velocity.tolist(), lim.acceleration.tolist()
    inp.max_jerk = lim.jerk.tolist()
    traj = Trajectory(n)
    if Ruckig(n).calculate(inp, traj) not in (Result.Working, Result.Finished):
        raise TaskError("ruckig could not plan the stop")
    T = max(float(traj.duration), sample_period_s)
    times = np.minimum(np.arange(int(np.ceil(T / sample_period_s)) + 1) * sample_period_s, T)
    times = np.unique(times)
    rows = [traj.at_time(float(t)) for t in times]
    qs = np.clip(np.array([r[0] for r in rows]), model.lower, model.upper)
    return from_arrays(model.joint_names, times, qs, np.array([r[1] for r in rows]), np.array([r[2] for r in rows]))


# --- the builder --------------------------------------------------------------------------------------

@dataclass
class _Pose:
    """The commanded state: the last trajectory's final point (the controller holds it)."""
    q_arm: np.ndarray
    gripper_m: float


class WallBuilder:
    """Lays the bricks of `plan`; see the module docstring for the sequence."""

    def __init__(self, plan: WallPlan, model: RobotModel, ik: ArmIK, limits: Limits, scene: PlanningScene,
                 profile: str = "time", sample_period_s: float = 0.01, plan_time_s: float | None = None):
        self.plan, self.model, self.ik, self.limits, self.scene = plan, model, ik, limits, scene
        self.chain: DHChain = ik.chain
        self.profile = profile
        self.dt = sample_period_s
        self.plan_time_s = plan.spec.motion.plan_time_s if plan_time_s is None else plan_time_s
        scale = plan.spec.motion.carry_accel_scale
        self.carry_limits = Limits(limits.velocity, limits.acceleration * scale, limits.jerk * scale)
        self.records = [BrickRecord(p.index) for p in plan.bricks]
        self.taken = {kind: 0 for kind in plan.magazine}      # bricks lifted out of each dispenser
        self.notes: list[str] = []                             # profile fallbacks, RRT use: for the log
        self.rrt_calls = 0
        self._gi = model.index[GRIPPER_JOINT]
        self._arm_idx = [model.index[n] for n in plan.arm_joints]

    # --- helpers ---
    def q_model(self, q_arm: np.ndarray, gripper_m: float) -> np.ndarray:
        q = np.zeros(self.model.nv)
        q[self._arm_idx] = q_arm
        q[self._gi] = gripper_m
        return q

    def arm(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(q)[self._arm_idx]

    def tool_error_m(self, q_measured: np.ndarray, target_m: np.ndarray) -> np.ndarray:
        err: np.ndarray = self.model.tool_pose(q_measured).translation - target_m
        return err

    def gripper_move(self, pose: _Pose, to_m: float, dwell_s: float) -> JointTrajectory:
        traj = plan_segment(self.model, self.q_model(pose.q_arm, pose.gripper_m), self.q_model(pose.q_arm, to_m),
                            self.limits, "time", self.dt)
        return with_dwell(traj, dwell_s)

    def line(self, pose: _Pose, p0: np.ndarray, p1: np.ndarray, yaw: float, roll: float, q_end_arm: np.ndarray,
             carrying: bool) -> tuple[JointTrajectory, np.ndarray]:
        """A straight tool line p0 -> p1 (tool down, fingers across a brick of `yaw`), starting from the
        commanded pose (any small offset from the IK at p0, e.g. a correction, is blended out along
        the line) and ending at `q_end_arm`. Returns the trajectory and the final arm joints."""
        lim = self.carry_limits if carrying else self.limits
        length = float(np.linalg.norm(p1 - p0))
        n = max(3, int(np.ceil(length / LINE_STEP_M)) + 1)
        s_grid = np.linspace(0.0, 1.0, n)
        Q = np.empty((n, len(q_end_arm)))
        q_ref = pose.q_arm
        for k, s in enumerate(s_grid):
            Q[k], _ = solve_down(self.ik, p0 + s * (p1 - p0), yaw, q_ref, f"straight line {k}/{n}", roll)
            q_ref = Q[k]
        delta0 = pose.q_arm - Q[0]
        delta1 = q_end_arm - Q[-1]
        Qb = Q + (1 - s_grid)[:, None] * delta0 + s_grid[:, None] * delta1
        dQ = np.gradient(Qb, s_grid, axis=0)
        ddQ = np.gradient(dQ, s_grid, axis=0)
        arm_v = lim.velocity[self._arm_idx]
        arm_a = lim.acceleration[self._arm_idx]
        arm_j = lim.jerk[self._arm_idx]
        a1 = np.maximum(np.abs(dQ).max(axis=0), 1e-9)
        b1 = np.abs(ddQ).max(axis=0)
        sd = min(float(np.min(arm_v / a1)), self.plan.spec.motion.line_speed_m_s / max(length, 1e-9))
        while True:
            room = arm_a - b1 * sd * sd
            if np.all(room > 0.2 * arm_a):
                break
            sd *= 0.8
        sdd = float(np.min(room / a1))
        sddd = float(np.min(np.maximum(arm_j - 3 * b1 * sd * sdd, 0.2 * arm_j) / a1))
        T, at = scalar_profile(1.0, sd, sdd, sddd)
        times = np.unique(np.minimum(np.arange(int(np.ceil(T / self.dt)) + 1) * self.dt, T))
        qs, vs, as_ = [], [], []
        q_prev = pose.q_arm
        for t in times:
            s, v, a = at(float(t))
            s = min(max(s, 0.0), 1.0)
            q_line, _ = solve_down(self.ik, p0 + s * (p1 - p0), yaw, q_prev, "straight line", roll)
            q_prev = q_line
            q = q_line + (1 - s) * delta0 + s * delta1
            d1 = np.array([np.interp(s, s_grid, dQ[:, i]) for i in range(dQ.shape[1])])
            d2 = np.array([np.interp(s, s_grid, ddQ[:, i]) for i in range(ddQ.shape[1])])
            qs.append(self.q_model(q, pose.gripper_m))
            vs.append(self.q_model(d1 * v, 0.0))
            as_.append(self.q_model(d1 * a + d2 * v * v, 0.0))
        qs[0] = self.q_model(pose.q_arm, pose.gripper_m)
        qs[-1] = self.q_model(q_end_arm, pose.gripper_m)
        vs[0] = vs[-1] = as_[0] = as_[-1] = np.zeros(self.model.nv)
        traj = from_arrays(self.model.joint_names, times, np.array(qs), np.array(vs), np.array(as_))
        return traj, q_end_arm

    def _timed(self, q0: np.ndarray, q1: np.ndarray, gripper_m: float, opening_m: float,
               carrying: bool) -> JointTrajectory:
        """One straight joint-space segment timed by the goal's profile, or by minjerk when the profile
        cannot plan it or its samples leave the checked segment into a collision."""
        lim = self.carry_limits if carrying else self.limits
        a, b = self.q_model(q0, gripper_m), self.q_model(q1, gripper_m)
        if self.profile != "minjerk":
            try:
                traj = plan_segment(self.model, a, b, lim, self.profile, self.dt)
                if all(self.scene.valid(self.arm(p.positions), opening_m, TRAJ_CHECK_FRACTION) for p in traj.points):
                    return traj
                self.notes.append(f"{self.profile} profile leaves the checked segment: minjerk instead")
            except PlanningError as exc:
                self.notes.append(f"{self.profile} profile failed ({exc}): minjerk instead")
        return plan_segment(self.model, a, b, lim, "minjerk", self.dt)

    def transfer(self, pose: _Pose, q1_arm: np.ndarray, carrying: bool, what: str) -> JointTrajectory:
        """A collision-free free-space move from the commanded pose to `q1_arm`."""
        q0 = pose.q_arm
        # the fingers stand where the brick in hand stops them, not at the commanded squeeze
        opening = self.plan.spec.brick.width_m / 2 if carrying else pose.gripper_m
        for label, q in (("target", q1_arm), ("start", q0)):
            if not self.scene.valid(q, opening):
                raise TaskError(f"{what}: the {label} pose is within {self.scene.margin_m * 1e3:.0f} mm of an "
                                f"obstacle: "
                                f"{self.scene.contacts(q, opening)[:3]}")
        if segment_valid(self.scene, q0, q1_arm, opening):
            waypoints = [q0, q1_arm]
        else:
            self.rrt_calls += 1
            try:
                waypoints = rrt_connect(self.scene, self.chain.lower, self.chain.upper, q0, q1_arm, opening,
                                        self.plan_time_s)
            except TaskError as exc:
                raise TaskError(f"{what}: {exc}") from None
            self.notes.append(f"{what}: RRT-Connect path with {len(waypoints)} waypoints")
        parts = [self._timed(waypoints[k], waypoints[k + 1], pose.gripper_m, opening, carrying)
                 for k in range(len(waypoints) - 1)]
        return parts[0] if len(parts) == 1 else concatenate(parts)

    # --- the task ---
    def run(self, q_start: np.ndarray, t_start_ns: int = 0) -> Generator[Move, MoveResult, WallResult]:
        """Yields Moves, takes MoveResults; returns the WallResult (also when it aborts). `q_start` and
        `t_start_ns` are the measured joints and their stamp when the goal began."""
        pose = _Pose(self.arm(q_start).copy(), float(np.clip(q_start[self._gi], self.model.lower[self._gi],
                                                            self.model.upper[self._gi])))
        t_last = t_start_ns
        for task in self.plan.tasks:
            rec = self.records[task.placement.index]
            try:
                pose, t_last = yield from self._lay(task, rec, pose, t_last)
            except TaskError as exc:
                rec.outcome, rec.message = "failed", str(exc)
                return WallResult(False, f"brick {task.placement.index} ({task.placement.label}): {exc}", self.records)
        # back to where the arm started
        self.scene.set_scene(len(self.plan.bricks), None)
        try:
            traj = self.transfer(pose, self.arm(q_start), False, "return")
        except TaskError as exc:
            return WallResult(True, f"{len(self.plan.bricks)} bricks placed; not returning to the start: {exc}",
                              self.records)
        res = yield Move(traj, len(self.plan.bricks) - 1, "return")
        if res.state != TrajectoryStatus.SUCCEEDED:
            return WallResult(True, f"{len(self.plan.bricks)} bricks placed; the return move failed: {res.message}",
                              self.records)
        return WallResult(True, f"{len(self.plan.bricks)} bricks placed", self.records)

    def _execute(self, traj: JointTrajectory, brick: int, phase: str) -> Generator[Move, MoveResult, MoveResult]:
        res = yield Move(traj, brick, phase)
        if res.state != TrajectoryStatus.SUCCEEDED:
            raise TaskError(f"{phase}: the controller reported {res.message or res.state}")
        return res

    def _correct(self, pose: _Pose, res: MoveResult, target_m: np.ndarray, q_target: np.ndarray, brick: int,
                 phase: str, carrying: bool) -> Generator[Move, MoveResult, tuple[_Pose, MoveResult, np.ndarray]]:
        """At an approach pose, in free space: when the measured tool point is off `target_m` by more than
        the tolerance, command the joints that far the other way, once. The controller's model does not
        know the brick in hand, which sags the arm by about a millimetre; the offset found here is
        returned, for the straight line down to carry (the sag changes little over a few centimetres,
        and below, touching the wall, the arm could no longer be corrected sideways)."""
        err = self.tool_error_m(res.q, target_m)
        if float(np.linalg.norm(err)) > self.plan.spec.motion.correction_tol_m:
            q_new = np.clip(pose.q_arm + (q_target - self.arm(res.q)), self.chain.lower, self.chain.upper)
            traj = plan_segment(self.model, self.q_model(pose.q_arm, pose.gripper_m),
                                self.q_model(q_new, pose.gripper_m),
                                self.carry_limits if carrying else self.limits, "time", self.dt)
            res = yield from self._execute(traj, brick, phase)
            pose = _Pose(q_new, pose.gripper_m)
        return pose, res, pose.q_arm - q_target

    def _descend(self, pose: _Pose, res: MoveResult, grasp: Grasp, brick: int, phases: tuple[str, str],
                 carrying: bool) -> Generator[Move, MoveResult, tuple[_Pose, MoveResult]]:
        """From the approach pose of `grasp`: correct it (phase `phases[0]`), then the straight line down
        to its tool pose carrying the correction's offset (phase `phases[1]`)."""
        pose, res, offset = yield from self._correct(pose, res, grasp.above_m, grasp.q_above, brick, phases[0],
                                                     carrying)
        traj, q_end = self.line(pose, grasp.above_m, grasp.tool_m, grasp.brick_yaw_rad, grasp.roll_rad,
                                grasp.q_tool + offset, carrying)
        res = yield from self._execute(traj, brick, phases[1])
        return _Pose(q_end, pose.gripper_m), res

    def _rise(self, pose: _Pose, grasp: Grasp, carrying: bool) -> tuple[JointTrajectory, np.ndarray]:
        """The straight line from the tool pose of `grasp` back up to its approach pose."""
        return self.line(pose, grasp.tool_m, grasp.above_m, grasp.brick_yaw_rad, grasp.roll_rad, grasp.q_above,
                         carrying)

    def _holding(self, res: MoveResult) -> bool:
        half = self.plan.spec.brick.width_m / 2
        return abs(float(res.q[self._gi]) - half) <= HOLD_TOL_M

    def _lay(self, task: BrickTask, rec: BrickRecord, pose: _Pose, t_last: int
             ) -> Generator[Move, MoveResult, tuple[_Pose, int]]:
        p = task.placement
        i, kind = p.index, p.kind
        mo = self.plan.spec.motion
        plan = self.plan
        rec.start_ns = t_last   # a brick's cycle begins where the previous one's retreat ended
        while True:
            if self.taken[kind] >= plan.magazine[kind]:
                raise TaskError(f"feeder.{kind} is empty: {self.taken[kind]} bricks taken, "
                                f"{getattr(plan.spec.feeder, kind).spares} spares included")
            rec.attempts += 1
            self.scene.set_scene(i, None)
            # approach: open the gripper first if it is not (a release leaves it open)
            if abs(pose.gripper_m - plan.open_m) > 1e-6:
                res = yield from self._execute(self.gripper_move(pose, plan.open_m, 0.0), i, "approach")
                pose = _Pose(pose.q_arm, plan.open_m)
            res = yield from self._execute(self.transfer(pose, task.pick.q_above, False, f"approach to {p.label}"), i,
                                           "approach")
            pose = _Pose(task.pick.q_above, pose.gripper_m)
            pose, res = yield from self._descend(pose, res, task.pick, i, ("approach", "descend"), False)
            res = yield from self._execute(self.gripper_move(pose, plan.grip_m, mo.settle_s), i, "grasp")
            pose = _Pose(pose.q_arm, plan.grip_m)
            rec.grip_opening_m = float(res.q[self._gi])
            held = self._holding(res)
            if held:
                self.taken[kind] += 1
                self.scene.set_scene(i, kind)
            traj, q_end = self._rise(pose, task.pick, held)
            if not held:
                res = yield from self._execute(self.gripper_move(pose, plan.open_m, 0.0), i, "grasp")
                pose = _Pose(pose.q_arm, plan.open_m)
                traj, q_end = self._rise(pose, task.pick, False)
                res = yield from self._execute(traj, i, "lift")
                pose = _Pose(q_end, pose.gripper_m)
                rec.regrasped = True
                if rec.attempts > mo.pick_retries:
                    raise TaskError(
                        f"pick failed {rec.attempts} time(s) at feeder.{kind}: the gripper closed to "
                        f"{rec.grip_opening_m * 1e3:.1f} mm, not {plan.spec.brick.width_m / 2 * 1e3:.1f} "
                        f"+- {HOLD_TOL_M * 1e3:.1f} mm; is the dispenser empty or its brick out of place?")
                continue
            res = yield from self._execute(traj, i, "lift")
            pose = _Pose(q_end, pose.gripper_m)
            if not self._holding(res):
                rec.regrasped = True
                self.notes.append(f"brick {i}: lost on the lift (opening {res.q[self._gi] * 1e3:.1f} mm): another one")
                continue
            # transfer, carrying it
            res = yield from self._execute(self.transfer(pose, task.place.q_above, True, f"transfer of {p.label}"), i,
                                           "transfer")
            pose = _Pose(task.place.q_above, pose.gripper_m)
            if not self._holding(res):
                rec.regrasped = True
                self.notes.append(f"brick {i}: lost in transfer (opening {res.q[self._gi] * 1e3:.1f} mm): another one")
                continue
            pose, res = yield from self._descend(pose, res, task.place, i, ("transfer", "place"), True)
            res = yield from self._execute(self.gripper_move(pose, plan.open_m, mo.settle_s), i, "release")
            pose = _Pose(pose.q_arm, plan.open_m)
            self.scene.set_scene(i + 1, None)
            traj, q_end = self._rise(pose, task.place, False)
            res = yield from self._execute(traj, i, "retreat")
            pose = _Pose(q_end, pose.gripper_m)
            rec.outcome = "placed"
            rec.end_ns = res.t_ns
            return pose, res.t_ns


def check_lines(plan: WallPlan, scene: PlanningScene, threshold_m: float = 0.001) -> None:
    """Refuse a plan whose straight descents would touch something: the arm within `threshold_m` of the
    table, the feeder or a brick, or the brick in hand overlapping another (checked at 10 samples of
    every line, with the wall as built up to that brick)."""
    for task in plan.tasks:
        p = task.placement
        for what, grasp, placed, holding in (("pick", task.pick, p.index, None),
                                             ("place", task.place, p.index, p.kind)):
            scene.set_scene(placed, holding)
            opening = plan.spec.brick.width_m / 2 if holding else plan.open_m
            for s in np.linspace(0.0, 1.0, 10):
                q = grasp.q_above + s * (grasp.q_tool - grasp.q_above)
                hits = scene.contacts(q, opening, threshold_m, held_threshold_m=0.0)
                if hits:
                    a, b, d = hits[0]
                    how = f"into {b} ({-d * 1e3:.1f} mm deep)" if d < 0 else f"within {d * 1e3:.1f} mm of {b}"
                    raise WallSpecError(f"{p.label}: the straight {what} line would bring {a} {how} "
                                        f"({s:.0%} of the way down)")
    scene.set_scene(0, None)
