"""The bricks of a wall scene in the running physics: the feeder, ground truth, and the arm's contacts.

Pure core, used by `services.sim.core.Simulator` built with a wall specification. The feeder puts
the next brick of a dispenser's magazine in its slot once the last has left it; `poses()` is the
ground truth for metrics and views only; every contact of a moving link with anything but the arm
is a collision, except a finger on the brick in its jaw (docs/bricklaying.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from shared.messages import ArmContacts, Header, Quaternion, TFMessage, Time, Transform, TransformStamped, Vector3
from shared.scene import BRICK_PREFIX, FINGER_BODIES, brick_name, yaw_quat
from shared.wall import FINGER_PAD_WIDTH_M, WallSpec, brick_size, magazine_counts, slot_pose

TAKEN_M = 0.02               # a presented brick this far from its slot has been taken
FEEDER_CHECK_EVERY = 10      # steps between feeder checks (10 ms at 1 kHz)
JAW_X_M = 0.022              # finger length / 2 plus 2 mm
JAW_Y_MARGIN_M = 0.001
JAW_Z_M = FINGER_PAD_WIDTH_M / 2 + 0.004
MAX_PAIRS_LISTED = 32


@dataclass
class Dispenser:
    kind: str
    bodies: list[int]           # magazine order; bodies[0] starts in the slot
    slot: np.ndarray            # centre of a presented brick
    yaw: float
    size: np.ndarray
    presented: int = 0          # index into bodies of the brick standing in (or last put in) the slot
    taken_ns: int | None = None  # when the presented brick left the slot
    dispensed: int = 1          # bricks put in play so far

    @property
    def empty(self) -> bool:
        return self.presented >= len(self.bodies) - 1 and self.taken_ns is not None


@dataclass
class ContactLog:
    events: int = 0
    steps: int = 0
    pairs: list[str] = field(default_factory=list)
    active: set[tuple[int, int]] = field(default_factory=set)


ArmFrame = Callable[[], tuple[np.ndarray, np.ndarray]]   # the arm's base in the world: position, rotation


class BrickWorld:
    """`arm_prefix` is the arm's name prefix in a scene of several robots; `arm_frame`, where the
    dispensers ride on a moving base, gives the arm's base frame now (the slots are in it); the
    first bricks are then presented at once."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, wall: WallSpec, *, arm_prefix: str = "",
                 arm_frame: ArmFrame | None = None):
        self.model, self.data, self.wall = model, data, wall
        self.arm_frame = arm_frame
        self.dispensers: list[Dispenser] = []
        for kind, count in magazine_counts(wall).items():
            if count:
                slot, yaw = slot_pose(wall, kind)
                bodies = [model.body(brick_name(kind, k)).id for k in range(count)]
                self.dispensers.append(Dispenser(kind, bodies, slot, yaw, brick_size(wall, kind)))
        self.brick_bodies = np.array([i for i in range(model.nbody) if model.body(i).name.startswith(BRICK_PREFIX)])
        self._is_brick_body = np.zeros(model.nbody, bool)
        self._is_brick_body[self.brick_bodies] = True
        root_name = arm_prefix + "base_link"
        root = model.body(root_name).id if _has_body(model, root_name) else 1
        # the arm's moving links: every body below the robot's root, bricks aside
        self._is_arm_body = np.zeros(model.nbody, bool)
        for b in range(model.nbody):
            p = b
            while p != 0 and p != root:
                p = model.body_parentid[p]
            self._is_arm_body[b] = p == root and b != root and not self._is_brick_body[b]
        self._is_finger_body = np.zeros(model.nbody, bool)
        for n in FINGER_BODIES:
            if _has_body(model, arm_prefix + n):
                self._is_finger_body[model.body(arm_prefix + n).id] = True
        self._geom_body = model.geom_bodyid.copy()
        tool = arm_prefix + "tool_link"
        self._tool = model.body(tool).id if _has_body(model, tool) else None
        grip = arm_prefix + "gripper"
        gj = model.joint(grip) if _has_joint(model, grip) else None
        self._gripper_qadr = int(model.jnt_qposadr[gj.id]) if gj is not None else None
        self._free_adr = {b: (int(model.jnt_qposadr[model.body_jntadr[b]]), int(model.jnt_dofadr[model.body_jntadr[b]]))
                          for b in self.brick_bodies}
        self._in_play = np.zeros(model.nbody, bool)
        self.contacts = ContactLog()
        self.steps = 0
        for d in self.dispensers:
            if arm_frame is None:
                self._in_play[d.bodies[0]] = True
            else:
                d.dispensed = 0
                self._dispense(d, d.bodies[0])

    def slot_in_world(self, d: Dispenser) -> tuple[np.ndarray, float]:
        """A dispenser's slot centre and yaw in the world (it moves with a mobile base)."""
        if self.arm_frame is None:
            return d.slot, d.yaw
        p, r = self.arm_frame()
        return p + r @ d.slot, d.yaw + math.atan2(r[1, 0], r[0, 0])

    # --- the feeder ---
    def _brick_near(self, center: np.ndarray, radius: float, exclude: int) -> bool:
        return any(b != exclude and np.linalg.norm(self.data.xpos[b] - center) < radius
                   for b in np.flatnonzero(self._in_play))

    def _dispense(self, d: Dispenser, body: int) -> None:
        qa, va = self._free_adr[body]
        slot, yaw = self.slot_in_world(d)
        self.data.qpos[qa:qa + 3] = [slot[0], slot[1], slot[2] + 1e-4]
        self.data.qpos[qa + 3:qa + 7] = yaw_quat(yaw)
        self.data.qvel[va:va + 6] = 0.0
        self.model.body_gravcomp[body] = 0.0
        self._in_play[body] = True
        d.dispensed += 1

    def _feed(self, time_ns: int) -> None:
        for d in self.dispensers:
            cur = d.bodies[d.presented]
            slot, _ = self.slot_in_world(d)
            if d.taken_ns is None:
                if np.linalg.norm(self.data.xpos[cur] - slot) > TAKEN_M:
                    d.taken_ns = time_ns
                continue
            if d.presented + 1 >= len(d.bodies):
                continue   # the magazine is empty
            if (time_ns - d.taken_ns) * 1e-9 < self.wall.feeder.dispense_s:
                continue
            if self._brick_near(slot, float(np.linalg.norm(d.size[:2])), exclude=-1):
                continue   # something lies in the slot (a dropped brick): jammed until it is cleared
            d.presented += 1
            d.taken_ns = None
            self._dispense(d, d.bodies[d.presented])

    # --- contacts ---
    def _in_jaw(self, brick_body: int) -> bool:
        if self._tool is None:
            return False
        R = self.data.xmat[self._tool].reshape(3, 3)
        r = R.T @ (self.data.xpos[brick_body] - self.data.xpos[self._tool])
        opening = float(self.data.qpos[self._gripper_qadr]) if self._gripper_qadr is not None else 0.0
        return bool(abs(r[0]) <= JAW_X_M and abs(r[1]) <= opening + JAW_Y_MARGIN_M and abs(r[2]) <= JAW_Z_M)

    def _count_contacts(self) -> None:
        n = self.data.ncon
        now: set[tuple[int, int]] = set()
        if n:
            geoms = self.data.contact.geom[:n]
            bodies = self._geom_body[geoms]
            arm = self._is_arm_body[bodies]
            one_arm = arm[:, 0] ^ arm[:, 1]
            for k in np.flatnonzero(one_arm):
                a = 0 if arm[k, 0] else 1
                link, other_geom = int(bodies[k, a]), int(geoms[k, 1 - a])
                other_body = int(bodies[k, 1 - a])
                if self._is_finger_body[link] and self._is_brick_body[other_body] and self._in_jaw(other_body):
                    continue
                now.add((link, other_geom))
        new = now - self.contacts.active
        if new:
            self.contacts.events += len(new)
            for link, geom in sorted(new):
                if len(self.contacts.pairs) < MAX_PAIRS_LISTED:
                    self.contacts.pairs.append(f"{self.model.body(link).name}/{_geom_label(self.model, geom)}")
        if now:
            self.contacts.steps += 1
        self.contacts.active = now

    def after_step(self, time_ns: int) -> None:
        self.steps += 1
        self._count_contacts()
        if self.steps % FEEDER_CHECK_EVERY == 0:
            self._feed(time_ns)

    # --- ground truth ---
    def poses(self, time_ns: int) -> TFMessage:
        header = Header(Time.from_ns(time_ns), "world")
        out = []
        for b in np.flatnonzero(self._in_play):
            p, q = self.data.xpos[b], self.data.xquat[b]
            rotation = Quaternion(float(q[1]), float(q[2]), float(q[3]), float(q[0]))   # MuJoCo's is w, x, y, z
            out.append(TransformStamped(header, self.model.body(int(b)).name,
                                        Transform(Vector3(*map(float, p)), rotation)))
        return TFMessage(out)

    def contact_report(self, time_ns: int) -> ArmContacts:
        c = self.contacts
        return ArmContacts(Header(Time.from_ns(time_ns)), c.events, c.steps, list(c.pairs))


def _has_body(model: mujoco.MjModel, name: str) -> bool:
    return bool(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) >= 0)


def _has_joint(model: mujoco.MjModel, name: str) -> bool:
    return bool(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name) >= 0)


def _geom_label(model: mujoco.MjModel, g: int) -> str:
    name: str = model.geom(g).name or model.body(int(model.geom_bodyid[g])).name
    return name

