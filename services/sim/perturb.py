"""The sim's arm made different from the controller's model, on purpose: what a real arm brings.

Pure: a frozen `Perturbation` (every field with a unit and a neutral default), `edit_spec` for what
changes the scene's structure (gear play joints, a held mass), `apply_to_model` for the compiled
MjModel's numbers and `MeasurementPath` for encoder to controller (delay, quantisation). Without one
the sim stays bit-identical; the controller's RobotModel keeps the nominal URDF, which is the point.
What each field does to the physics: the fields' comments, and docs/robustness.md (How each
perturbation is modelled).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, fields

import mujoco
import numpy as np

from shared.scene import LIMIT_TIMECONST_S, PAYLOAD_BODY, Payload, add_payload

# ROBOTIS e-Manual, AX-12A: present position 0..1023 spans 300 deg; present speed 0.111 rpm per unit
AX12A_RAD_PER_COUNT = math.radians(300.0) / 1023
AX12A_SPEED_UNIT_RAD_S = 0.111 * 2.0 * math.pi / 60.0
PLAY_SUFFIX = "_play"          # the series play joint of joint j is named j + PLAY_SUFFIX


class PerturbationError(ValueError):
    """A perturbation that cannot be applied: the message names the field and the allowed range."""


@dataclass(frozen=True)
class Perturbation:
    mass_scale: float = 1.0                            # every arm link's mass and inertia
    link_mass_scale: tuple[tuple[str, float], ...] = ()   # (link, factor) on top of mass_scale
    inertia_scale: float = 1.0                         # every arm link's rotational inertia alone
    friction_nm: float = 0.0                           # Coulomb friction per arm joint, N m
    damping_nm_s_per_rad: float = 0.0                  # viscous friction per arm joint
    armature_scale: float = 1.0                        # reflected rotor inertia, times the nominal
    effort_scale: float = 1.0                          # servo torque limit, times the URDF effort
    backlash_rad: float = 0.0                          # total gear play per arm joint
    payload_kg: float = 0.0                            # unknown mass held at payload_body
    payload_body: str = "tool_link"
    brick_mass_kg: float | None = None                 # wall scenes: each brick's real mass
    delay_s: float = 0.0                               # measurement delay
    quantise: bool = False                             # AX-12A position and speed resolution

    def check(self, physics_dt_s: float = 0.001) -> None:
        """Raise PerturbationError naming the first field out of its range."""
        for name in ("mass_scale", "inertia_scale", "armature_scale", "effort_scale"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.05 <= v <= 20.0):
                raise PerturbationError(f"perturbation {name} = {v} must be a factor within [0.05, 20]")
        for link, v in self.link_mass_scale:
            if not (isinstance(link, str) and math.isfinite(v) and 0.05 <= v <= 20.0):
                raise PerturbationError(f"perturbation link_mass_scale {link!r} = {v} must be a factor "
                                        "within [0.05, 20]")
        for name in ("friction_nm", "damping_nm_s_per_rad", "payload_kg", "delay_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise PerturbationError(f"perturbation {name} = {v} must be finite and >= 0")
        if not (math.isfinite(self.backlash_rad) and 0 <= self.backlash_rad <= 0.2):
            raise PerturbationError(f"perturbation backlash_rad = {self.backlash_rad} must be within [0, 0.2] rad")
        if self.brick_mass_kg is not None and not (math.isfinite(self.brick_mass_kg) and self.brick_mass_kg > 0):
            raise PerturbationError(f"perturbation brick_mass_kg = {self.brick_mass_kg} must be > 0 "
                                    "(or None: the spec's)")
        steps = self.delay_s / physics_dt_s
        if abs(steps - round(steps)) > 1e-6:
            raise PerturbationError(f"perturbation delay_s = {self.delay_s} must be a whole number of physics "
                                    f"steps ({physics_dt_s} s)")

    @property
    def nominal(self) -> bool:
        return self == Perturbation()

    def changed(self) -> dict[str, object]:
        """The fields that differ from the neutral perturbation."""
        base = Perturbation()
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != getattr(base, f.name)}

    def describe(self) -> str:
        """One line for a table: the changed fields, in their units."""
        c = self.changed()
        if not c:
            return "nominal"
        parts = []
        for k, v in c.items():
            if k == "link_mass_scale":
                # the typed fields themselves: `changed` gives the values as objects
                parts.append("masses " + ", ".join(f"{n.removesuffix('_link')} x{f:g}"
                                                   for n, f in self.link_mass_scale))
            elif k == "backlash_rad":
                parts.append(f"backlash {math.degrees(self.backlash_rad):.2g} deg")
            elif k == "delay_s":
                parts.append(f"delay {self.delay_s * 1e3:g} ms")
            elif k == "quantise":
                parts.append("AX-12A encoder grid")
            elif k == "payload_body":
                continue
            else:
                parts.append(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}")
        return "; ".join(parts)


def edit_spec(spec: mujoco.MjSpec, p: Perturbation, arm_joints: list[str]) -> None:
    """The structural part, before compiling: a play joint in series with each of `arm_joints`
    (same body, axis and anchor; free within +-backlash/2, stopped as stiffly as the servo's end
    stops), and the unknown payload."""
    if p.backlash_rad > 0:
        joints = {j.name: j for j in spec.joints}
        for name in arm_joints:
            j = joints[name]
            if j.type != mujoco.mjtJoint.mjJNT_HINGE:
                raise PerturbationError(f"backlash is modelled on hinge joints; {name} is not one")
            if not j.armature > 0:
                raise PerturbationError(f"backlash on {name} needs its motor's armature (robot.armature): without it "
                                        "the motor side of the gap has no inertia")
            play = j.parent.add_joint(name=name + PLAY_SUFFIX, type=mujoco.mjtJoint.mjJNT_HINGE,
                                      pos=list(j.pos), axis=list(j.axis),
                                      range=[-p.backlash_rad / 2, p.backlash_rad / 2])
            play.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            play.solref_limit = [LIMIT_TIMECONST_S, 1.0]
    if p.payload_kg > 0:
        try:
            add_payload(spec, Payload(p.payload_body, p.payload_kg))
        except ValueError as exc:
            raise PerturbationError(f"perturbation payload: {exc}") from None


def arm_bodies(model: mujoco.MjModel, arm_joints: list[str]) -> list[int]:
    """The bodies of the arm: the tree the first arm joint's body hangs in, less the payload."""
    root = model.body_rootid[model.jnt_bodyid[model.joint(arm_joints[0]).id]]
    payload = {model.body(PAYLOAD_BODY).id} if _has_body(model, PAYLOAD_BODY) else set()
    return [b for b in range(1, model.nbody) if model.body_rootid[b] == root and b not in payload]


def apply_to_model(model: mujoco.MjModel, p: Perturbation, arm_joints: list[str], actuators: list[int],
                   brick_bodies: Sequence[int] = ()) -> None:
    """The numeric part, on a compiled model in place: masses, inertias, friction, damping,
    armature, torque limits, brick masses; then MuJoCo's derived constants are recomputed."""
    names = {model.body(b).name: b for b in arm_bodies(model, arm_joints)}
    unknown = sorted(n for n, _ in p.link_mass_scale if n not in names)
    if unknown:
        raise PerturbationError(f"link_mass_scale names {unknown}, not links of the arm; it has {sorted(names)}")
    scale = {b: p.mass_scale for b in names.values()}
    for n, f in p.link_mass_scale:
        scale[names[n]] *= f
    for b, f in scale.items():
        model.body_mass[b] *= f
        model.body_inertia[b] *= f * p.inertia_scale
    dofs = [model.jnt_dofadr[model.joint(n).id] for n in arm_joints]
    model.dof_frictionloss[dofs] += p.friction_nm
    model.dof_damping[dofs] += p.damping_nm_s_per_rad
    model.dof_armature[dofs] *= p.armature_scale
    model.actuator_ctrlrange[actuators] *= p.effort_scale
    if p.brick_mass_kg is not None:
        for b in brick_bodies:
            f = p.brick_mass_kg / model.body_mass[b]
            model.body_mass[b] *= f
            model.body_inertia[b] *= f
    data = mujoco.MjData(model)
    mujoco.mj_setConst(model, data)   # invweights and friends follow the new masses


def _has_body(model: mujoco.MjModel, name: str) -> bool:
    try:
        model.body(name)
    except KeyError:
        return False
    return True


def quantise_position(q_rad: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Positions on the AX-12A grid where `mask` (joint zero on a count, as the servo map centres it)."""
    out = np.array(q_rad, dtype=float)
    out[mask] = np.round(out[mask] / AX12A_RAD_PER_COUNT) * AX12A_RAD_PER_COUNT
    return out


def quantise_speed(v_rad_s: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = np.array(v_rad_s, dtype=float)
    out[mask] = np.round(out[mask] / AX12A_SPEED_UNIT_RAD_S) * AX12A_SPEED_UNIT_RAD_S
    return out


class MeasurementPath:
    """Between the encoders and the controller: `push` the true state after every physics step,
    `read` what the controller gets: the state of `delay_steps` steps ago (the oldest one before
    that many exist), quantised where `mask` says."""

    def __init__(self, delay_steps: int, quantise: bool, mask: np.ndarray):
        if delay_steps < 0:
            raise PerturbationError(f"delay of {delay_steps} steps must be >= 0")
        self.quantise = quantise
        self.mask = np.asarray(mask, dtype=bool)
        self._buf: deque[tuple[np.ndarray, np.ndarray, np.ndarray]] = deque(maxlen=delay_steps + 1)

    def push(self, q: np.ndarray, v: np.ndarray, effort: np.ndarray) -> None:
        self._buf.append((np.array(q, dtype=float), np.array(v, dtype=float), np.array(effort, dtype=float)))

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self._buf:
            raise RuntimeError("the measurement path has no state yet; push one first")
        q, v, e = self._buf[0]
        if self.quantise:
            return quantise_position(q, self.mask), quantise_speed(v, self.mask), e.copy()
        return q.copy(), v.copy(), e.copy()
