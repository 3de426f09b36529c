"""Arm kinematics as the thesis derives them (chapters 2 and 3): a Denavit-Hartenberg table, forward
kinematics, the geometric Jacobian (eq. 3.3), singularity measures, and inverse kinematics.

Pure numpy, so that tests can hold these against Pinocchio's URDF kinematics as an independent
implementation. The generic parts (`DHChain`, `singularity`, `solve_dls`) work on any serial chain;
the analytic solver (`YawPitchArmIK`) works on any arm shaped like the Reactor (a yaw joint over three
parallel pitch joints and a roll wrist) and reads that arm's geometry off its DH table. An arm's IK
comes from its robot model: `arm_ik` derives the DH chain from the URDF's joint axes (read through
Pinocchio at q = 0, the one place it is used here), checks it against Pinocchio's FK and picks the
solver. `REACTOR_DH`, the table written by hand, is the reference the derivation and the thesis's
tables are compared with.

Conventions
- Standard DH (Siciliano et al. 2009, sec. 2.8.2; the thesis's eq. before Table 1):
  A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i), theta_i = q_i + theta_offset_i (revolute) or
  d_i = q_i + d_offset (prismatic); oMtool = base A_1 ... A_n tool. Frame i-1's z axis is joint i's axis.
- The Jacobian is [J_p; J_o] (linear over angular, eq. 3.3) at the tool origin, in world axes
  (Pinocchio's LOCAL_WORLD_ALIGNED).
- Tool orientation targets for the yaw-pitch arm: R = Rz(heading) Ry(pitch) Rx(roll) in world axes.
  heading is the horizontal direction from the yaw axis out along the arm's vertical plane; pitch is
  the angle of the tool x axis below the horizontal in that plane (|pitch| > pi/2 points back over
  the base); roll turns the tool about its x axis, 0 with the tool y axis horizontal. A 5-DOF arm
  cannot choose the heading: the target position fixes it.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

TWO_PI = 2.0 * math.pi


# --- errors -------------------------------------------------------------------------------------

class KinematicsError(ValueError):
    """A target the kinematics cannot serve; the message says why and by how much."""


class UnreachableError(KinematicsError):
    """The target is outside the workspace: `distance_m` against the reach `[min_reach_m, reach_m]`."""

    def __init__(self, message: str, distance_m: float, reach_m: float, min_reach_m: float = 0.0):
        super().__init__(message)
        self.distance_m, self.reach_m, self.min_reach_m = distance_m, reach_m, min_reach_m


class JointLimitError(KinematicsError):
    """The target is reachable only with `joint` at `value` outside `[lower, upper]`."""

    def __init__(self, message: str, joint: str, value: float, lower: float, upper: float):
        super().__init__(message)
        self.joint, self.value, self.lower, self.upper = joint, value, lower, upper


class SingularTargetError(KinematicsError):
    """The target is at a singularity where the solutions are not isolated (a joint is free), so a
    closed form cannot pick one: give the numerical solver a seed."""


# --- small rotations ------------------------------------------------------------------------------

def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def homogeneous(rotation: np.ndarray | None = None,
                translation: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    if translation is not None:
        T[:3, 3] = translation
    return T


def wrap_to_pi(a: float) -> float:
    """a in (-pi, pi]."""
    a = math.fmod(a + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


def rotation_log(R: np.ndarray) -> np.ndarray:
    """The rotation vector w (axis times angle, |w| <= pi) with R = exp([w]x)."""
    cos_t = max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])   # sin(t) axis
    sin_t = float(np.linalg.norm(v))
    t = math.atan2(sin_t, cos_t)
    if cos_t > -0.9:   # t / sin(t) is well conditioned here (-> 1 at t = 0)
        w: np.ndarray = v * (1.0 if sin_t < 1e-12 else t / sin_t)
        return w
    # near pi sin(t) carries no accuracy: the axis from (R + R^T)/2 - cos(t) I = (1 - cos t) a a^T
    B = (R + R.T) / 2.0 - cos_t * np.eye(3)
    k = int(np.argmax(np.diag(B)))
    axis = B[:, k] / math.sqrt(B[k, k] * (1.0 - cos_t))
    w_pi: np.ndarray = (axis if axis @ v >= 0.0 else -axis) * t
    return w_pi


# --- the DH chain ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class DHRow:
    """One joint of a standard DH table. Lengths in m, angles in rad."""
    joint: str                        # name of the joint it models (the URDF's)
    a_m: float                        # along x_i, from z_{i-1} to z_i
    alpha_rad: float                  # about x_i, from z_{i-1} to z_i
    d_m: float                        # along z_{i-1}, from x_{i-1} to x_i (constant part if prismatic)
    theta_offset_rad: float = 0.0     # theta_i = q_i + offset: where the URDF's zero sits in DH terms
    prismatic: bool = False           # then d_i = q_i + d_m and theta_i = theta_offset_rad
    lower: float = -math.inf          # joint limits in the URDF's q (rad or m)
    upper: float = math.inf


@dataclass(frozen=True, eq=False)
class DHChain:
    """A serial chain: world <- base <- A_1(q_1) ... A_n(q_n) <- tool."""
    rows: tuple[DHRow, ...]
    base: np.ndarray = field(default_factory=lambda: np.eye(4))   # world <- DH frame 0
    tool: np.ndarray = field(default_factory=lambda: np.eye(4))   # DH frame n <- tool frame
    # flat DH parameter vectors for the vectorised forward kinematics, derived in __post_init__
    _a: np.ndarray = field(init=False, repr=False)
    _alpha: np.ndarray = field(init=False, repr=False)
    _d: np.ndarray = field(init=False, repr=False)
    _off: np.ndarray = field(init=False, repr=False)
    _prism: np.ndarray = field(init=False, repr=False)
    _ca: np.ndarray = field(init=False, repr=False)
    _sa: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("base", "tool"):
            T = np.array(getattr(self, name), float)
            if T.shape != (4, 4) or np.abs(T[:3, :3] @ T[:3, :3].T - np.eye(3)).max() > 1e-9 \
                    or np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 0.0:
                raise ValueError(f"DHChain.{name} must be a 4x4 rigid transform, got {T.tolist()}")
            T.setflags(write=False)
            object.__setattr__(self, name, T)
        names = [r.joint for r in self.rows]
        if len(set(names)) != len(names):
            raise ValueError(f"DHChain: joint names repeat: {names}")
        # flat parameter vectors, for the vectorised forward kinematics
        object.__setattr__(self, "_a", np.array([r.a_m for r in self.rows]))
        object.__setattr__(self, "_alpha", np.array([r.alpha_rad for r in self.rows]))
        object.__setattr__(self, "_d", np.array([r.d_m for r in self.rows]))
        object.__setattr__(self, "_off", np.array([r.theta_offset_rad for r in self.rows]))
        object.__setattr__(self, "_prism", np.array([r.prismatic for r in self.rows]))
        object.__setattr__(self, "_ca", np.cos(self._alpha))
        object.__setattr__(self, "_sa", np.sin(self._alpha))

    @property
    def n(self) -> int:
        return len(self.rows)

    @property
    def joint_names(self) -> list[str]:
        return [r.joint for r in self.rows]

    @property
    def lower(self) -> np.ndarray:
        return np.array([r.lower for r in self.rows])

    @property
    def upper(self) -> np.ndarray:
        return np.array([r.upper for r in self.rows])

    def with_limits(self, limits: dict[str, tuple[float, float]]) -> DHChain:
        """The same chain with joint limits replaced by name (e.g. from the URDF through RobotModel)."""
        unknown = sorted(set(limits) - set(self.joint_names))
        if unknown:
            raise ValueError(f"with_limits: unknown joint(s) {unknown}; the chain has {self.joint_names}")
        rows = tuple(DHRow(**{**r.__dict__, "lower": limits[r.joint][0], "upper": limits[r.joint][1]})
                     if r.joint in limits else r for r in self.rows)
        return DHChain(rows, self.base, self.tool)

    # joint vectors of a larger model (the gripper is not in the chain)
    def select(self, q_model: np.ndarray, model_joint_names: Sequence[str]) -> np.ndarray:
        """The chain's joints out of a model joint vector, by name."""
        return np.asarray(q_model, float)[self._indices(model_joint_names)]

    def _indices(self, model_joint_names: Sequence[str]) -> list[int]:
        names = list(model_joint_names)
        missing = [n for n in self.joint_names if n not in names]
        if missing:
            raise ValueError(f"the model has no joint(s) {missing}; it has {names}")
        return [names.index(n) for n in self.joint_names]

    def embed(self, q_chain: np.ndarray, q_model: np.ndarray, model_joint_names: Sequence[str]) -> np.ndarray:
        """A copy of `q_model` with the chain's joints set from `q_chain`; other joints keep their value."""
        out = np.array(q_model, float)
        out[self._indices(model_joint_names)] = q_chain
        return out

    def check_limits(self, q: np.ndarray, tol: float = 1e-9) -> None:
        """JointLimitError for the first joint of `q` outside its limits."""
        for r, v in zip(self.rows, q, strict=False):
            if not (r.lower - tol <= v <= r.upper + tol) or not math.isfinite(v):
                raise JointLimitError(f"{r.joint} {v:.6g} is outside [{r.lower:.6g}, {r.upper:.6g}]",
                                      r.joint, float(v), r.lower, r.upper)

    # --- forward kinematics ---
    def link_transforms(self, Q: np.ndarray) -> np.ndarray:
        """A_i(q_i) for every joint: (..., n, 4, 4) for Q of shape (..., n)."""
        Q = np.asarray(Q, float)
        theta = np.where(self._prism, self._off, Q + self._off)
        d = np.where(self._prism, Q + self._d, self._d)
        ct, st = np.cos(theta), np.sin(theta)
        A = np.zeros(Q.shape + (4, 4))
        A[..., 0, 0], A[..., 0, 1], A[..., 0, 2], A[..., 0, 3] = ct, -st * self._ca, st * self._sa, self._a * ct
        A[..., 1, 0], A[..., 1, 1], A[..., 1, 2], A[..., 1, 3] = st, ct * self._ca, -ct * self._sa, self._a * st
        A[..., 2, 1], A[..., 2, 2], A[..., 2, 3] = self._sa, self._ca, d
        A[..., 3, 3] = 1.0
        return A

    def frames(self, Q: np.ndarray) -> np.ndarray:
        """World placements of DH frames 0..n: (..., n+1, 4, 4). Frame i-1 carries joint i's axis (z)."""
        A = self.link_transforms(Q)
        out = np.empty(A.shape[:-3] + (self.n + 1, 4, 4))
        T = np.broadcast_to(self.base, A.shape[:-3] + (4, 4))
        out[..., 0, :, :] = T
        for i in range(self.n):
            T = T @ A[..., i, :, :]
            out[..., i + 1, :, :] = T
        return out

    def fk(self, Q: np.ndarray) -> np.ndarray:
        """oMtool: (4, 4) for one configuration, (N, 4, 4) for N of them."""
        T = np.broadcast_to(self.base, np.shape(Q)[:-1] + (4, 4))
        A = self.link_transforms(Q)
        for i in range(self.n):
            T = T @ A[..., i, :, :]
        oMtool: np.ndarray = T @ self.tool
        return oMtool

    # --- differential kinematics ---
    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian (eq. 3.3): tool twist [v; w] = J q_dot, at the tool origin, world axes.
        Column j: revolute [z_{j-1} x (p_e - p_{j-1}); z_{j-1}], prismatic [z_{j-1}; 0]."""
        return self._jacobian_from_frames(self.frames(q))

    def _jacobian_from_frames(self, F: np.ndarray) -> np.ndarray:
        p_e = (F[-1] @ self.tool)[:3, 3]
        z, p = F[:-1, :3, 2], F[:-1, :3, 3]
        J = np.zeros((6, self.n))
        rev = ~self._prism
        J[:3, rev] = np.cross(z[rev], p_e - p[rev]).T
        J[3:, rev] = z[rev].T
        J[:3, self._prism] = z[self._prism].T
        return J


@dataclass(frozen=True)
class Manipulability:
    """How far a Jacobian is from losing rank."""
    sigma_min: float      # smallest singular value: 0 at a singularity; the worst-case gain from q_dot to motion
    yoshikawa: float      # product of the singular values, sqrt(det(J J^T)) (wide J) or sqrt(det(J^T J)) (tall)
    condition: float      # sigma_max / sigma_min (inf at a singularity)


def manipulability(J: np.ndarray) -> Manipulability:
    s = np.linalg.svd(J, compute_uv=False)
    smin = float(s[-1])
    return Manipulability(smin, float(np.prod(s)), float(s[0] / smin) if smin > 0.0 else math.inf)


@dataclass(frozen=True)
class Singularity:
    position: Manipulability   # of J_p (3 x n): can the tool point move in every direction?
    full: Manipulability       # of J (6 x n); mixes m and rad, so compare it only with itself


def singularity(chain: DHChain, q: np.ndarray) -> Singularity:
    J = chain.jacobian(q)
    return Singularity(manipulability(J[:3]), manipulability(J))


# --- the Reactor --------------------------------------------------------------------------------

# From shared/robots/phantomx_reactor.urdf (joint origins, axes, limits). Derivation in docs/kinematics.md.
_SHOULDER_Z = 0.081 + 0.0265                  # base -> yaw joint -> shoulder pitch axis
_ELBOW_OFFSET = (0.0385, 0.1445)              # shoulder -> elbow in the bicep: forward, along the upper arm
_FOREARM = 0.1535                             # elbow -> wrist pitch
_LATERAL = 0.00175                            # wrist pitch -> roll joint, sideways (along the pitch axes)
_WRIST_TO_TOOL = 0.071 + 0.05 + 0.0302        # wrist pitch -> roll joint -> gripper guide -> tool point
_ELBOW_ANGLE = math.atan2(_ELBOW_OFFSET[1], _ELBOW_OFFSET[0])   # 1.3104 rad: the upper arm is not straight
_HALF_PI = math.pi / 2

REACTOR_DH = DHChain(
    rows=(
        DHRow("shoulder_yaw", 0.0, -_HALF_PI, _SHOULDER_Z, 0.0, lower=-2.6, upper=2.6),
        DHRow("shoulder_pitch", math.hypot(*_ELBOW_OFFSET), 0.0, 0.0, -_ELBOW_ANGLE, lower=-_HALF_PI, upper=_HALF_PI),
        DHRow("elbow_pitch", _FOREARM, 0.0, 0.0, _ELBOW_ANGLE, lower=-_HALF_PI, upper=_HALF_PI),
        DHRow("wrist_pitch", 0.0, _HALF_PI, _LATERAL, _HALF_PI, lower=-1.7, upper=1.9),
        DHRow("wrist_roll", 0.0, 0.0, _WRIST_TO_TOOL, 0.0, lower=-2.6, upper=2.6),
    ),
    base=np.eye(4),
    # DH frame 5 has z along the approach; the URDF tool frame has x along it and the same y
    tool=homogeneous(rot_y(-_HALF_PI)),
)


# --- the thesis's own DH table, and its joint angles in the URDF's ------------------------------

# Table 1 as printed (cm): a_0..a_5 and d_0..d_5. With Table 2's alpha = (90, 0, 0, 90, 0) deg and no
# theta offsets, frame 0 has z up (d_1 lifts the shoulder) and x along the arm at q_1 = 0.
THESIS_TABLE1_A_CM = (0.0, 0.0, 14.611, 14.551, 0.0, 0.0)
THESIS_TABLE1_D_CM = (0.0, 4.0, 3.97, 0.0, 0.0, 4.6)
THESIS_POSITION_LIMITS_RAD = (3.14, 1.57, 1.57, 1.57, 3.14)   # thesis sec. 4.1, |q_1| .. |q_5|

THESIS_DH = DHChain(
    rows=tuple(
        DHRow(name, THESIS_TABLE1_A_CM[i + 1] / 100, alpha, THESIS_TABLE1_D_CM[i + 1] / 100,
              lower=-THESIS_POSITION_LIMITS_RAD[i], upper=THESIS_POSITION_LIMITS_RAD[i])
        for i, (name, alpha) in enumerate(zip(REACTOR_DH.joint_names, (_HALF_PI, 0.0, 0.0, _HALF_PI, 0.0),
                                              strict=True))),
)


@dataclass(frozen=True)
class JointMap:
    """q_model = offset + sign * q_other, joint by joint: another convention's angles in the model's."""
    joint_names: tuple[str, ...]
    offset_rad: tuple[float, ...]
    sign: tuple[int, ...]

    def to_model(self, q_other: np.ndarray) -> np.ndarray:
        q = np.asarray(q_other, float)
        if q.shape[-1] != len(self.joint_names):
            raise ValueError(f"JointMap: expected {len(self.joint_names)} angles {list(self.joint_names)}, "
                             f"got {q.shape}")
        q_model: np.ndarray = np.asarray(self.offset_rad) + np.asarray(self.sign) * q
        return q_model

    def from_model(self, q_model: np.ndarray) -> np.ndarray:
        q = np.asarray(q_model, float)
        if q.shape[-1] != len(self.joint_names):
            raise ValueError(f"JointMap: expected {len(self.joint_names)} angles {list(self.joint_names)}, "
                             f"got {q.shape}")
        q_other: np.ndarray = (q - np.asarray(self.offset_rad)) * np.asarray(self.sign)
        return q_other

    def interval_to_model(self, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds [lower, upper] in the other convention as model bounds (a negative sign swaps them)."""
        a, b = self.to_model(lower), self.to_model(upper)
        return np.minimum(a, b), np.maximum(a, b)


# The thesis's angles in the URDF's. Both chains have z up at the base and the arm along x at
# q_1 = 0, so the yaw is the same. The thesis's alpha_1 = +90 deg puts its pitch axes along -y where
# the URDF's point along +y: every pitch angle changes sign. Its zeros (no theta offsets) are the
# upper arm's axis line (shoulder -> elbow) horizontal, the forearm in line with it and the wrist
# link (d_5, along z_4) pointing down; the URDF's are the bicep vertical (its axis line 75.08 deg up:
# the elbow sits 38.5 mm forward), the forearm horizontal, the gripper forward. The roll is the same
# about the same approach axis, assuming the thesis's x_5 is the URDF tool's z (both lie in the arm's
# plane at zero roll; the thesis does not say where its fingers are). Derivation and tests:
# docs/kinematics.md, tests/test_kinematics.py.
THESIS_TO_URDF = JointMap(
    joint_names=tuple(REACTOR_DH.joint_names),
    offset_rad=(0.0, _ELBOW_ANGLE, -_ELBOW_ANGLE, _HALF_PI, 0.0),
    sign=(1, -1, -1, -1, 1),
)


# --- inverse kinematics: a yaw joint over a planar pitch chain, with a roll wrist -------------------

@dataclass(frozen=True)
class ToolTarget:
    """What a 5-DOF yaw-pitch arm can be asked for: a tool position and the tool's pitch and roll."""
    position_m: np.ndarray        # tool origin in world (3,)
    pitch_rad: float              # tool x axis below the horizontal, outward from the yaw axis
    roll_rad: float               # about the tool x axis; 0: tool y axis horizontal


@dataclass(frozen=True)
class IKSolution:
    q_rad: np.ndarray             # the chain's joints, in chain order
    elbow: str                    # "up" or "down": the elbow above or below the shoulder-wrist line
    flipped: bool                 # yaw turned half a turn: the arm leans back over the base
    heading_rad: float            # the arm plane's outward direction; R = Rz(heading) Ry(pitch) Rx(roll)


@dataclass(frozen=True)
class _Candidate:
    q: list[float]
    elbow: str
    flipped: bool
    heading: float


class YawPitchArmIK:
    """Closed-form IK for a yaw joint over three parallel pitch joints and a roll joint whose axis
    carries the tool point, with any offsets (the Reactor's 38.5 mm elbow offset and 1.75 mm lateral
    wrist offset are solved exactly). The geometry is read off the DH chain at q = 0, so another arm of
    this shape needs only its table.

    Planar problem: in the arm's vertical plane (u outward, w up) the pitch joints turn links by
    phi_i = c_i q_i (c_i = +-1, positive turning down), so with complex numbers z = u + i w
        E = S + exp(-i phi2) e,  W = E + exp(-i (phi2+phi3)) f,  T = W + exp(-i (phi2+phi3+phi4)) t.
    A pitch fixes phi2+phi3+phi4, hence W from T; |W - S| fixes the elbow angle up to sign (law of
    cosines), and the rest follows. The yaw comes from the tool's horizontal position corrected for
    the lateral offset delta: (x, y) = Rz(heading) (u_T, delta), u_T = +-sqrt(x^2 + y^2 - delta^2).
    """

    def __init__(self, chain: DHChain, tol: float = 1e-9):
        if chain.n != 5 or any(r.prismatic for r in chain.rows):
            raise ValueError(f"YawPitchArmIK needs 5 revolute joints, the chain has {chain.joint_names}")
        self.chain = chain
        F = chain.frames(np.zeros(5))
        T0 = chain.fk(np.zeros(5))
        z, o = F[:5, :3, 2], F[:5, :3, 3]
        up = np.array([0.0, 0.0, 1.0])
        names = chain.joint_names
        if np.linalg.norm(np.cross(z[0], up)) > tol:
            raise ValueError(f"{names[0]}: the yaw axis {z[0].tolist()} must be vertical")
        n = z[1]
        if abs(n @ up) > tol:
            raise ValueError(f"{names[1]}: the pitch axis {n.tolist()} must be horizontal")
        for i in (2, 3):
            if np.linalg.norm(np.cross(z[i], n)) > tol:
                raise ValueError(f"{names[i]}: axis {z[i].tolist()} is not parallel to {names[1]}'s {n.tolist()}")
        self._o0 = o[0]
        ex = np.cross(n, up)
        if (T0[:3, 3] - o[0]) @ ex < 0.0:   # orient the plane so that the zero pose reaches outward
            n, ex = -n, -ex
        self._ex, self._ey = ex, n
        self._s1 = 1.0 if z[0] @ up > 0 else -1.0          # heading = psi0 + s1 q1
        self._psi0 = math.atan2(ex[1], ex[0])
        self._c = [float(np.sign(z[i] @ n)) for i in (1, 2, 3)]

        def plane(p: np.ndarray) -> complex:
            r = p - o[0]
            return complex(r @ ex, r @ up)

        S, E, W, T = plane(o[1]), plane(o[2]), plane(o[3]), plane(T0[:3, 3])
        self._S, self._e, self._f, self._t = S, E - S, W - E, T - W
        self.lateral_m = float((T0[:3, 3] - o[0]) @ n)
        roll_axis = z[4]
        if abs(roll_axis @ n) > tol:
            raise ValueError(f"{names[4]}: the roll axis {roll_axis.tolist()} is not perpendicular to the pitch axes")
        off_axis = float(np.linalg.norm(np.cross(T0[:3, 3] - o[4], roll_axis)))
        if off_axis > tol:
            raise ValueError(f"the tool point is {off_axis:.3g} m off the {names[4]} axis: its position would depend "
                             f"on the roll")
        xt = T0[:3, 0]
        if np.linalg.norm(np.cross(xt, roll_axis)) > tol:
            raise ValueError(f"the tool x axis {xt.tolist()} is not along the {names[4]} axis {roll_axis.tolist()}")
        self._s5 = float(np.sign(xt @ roll_axis))
        self._beta0 = math.atan2(-(xt @ up), xt @ ex)      # tool pitch at q = 0
        Rref = np.column_stack([ex, n, up]) @ rot_y(self._beta0)
        Rx0 = Rref.T @ T0[:3, :3]
        if np.abs(Rx0[0] - [1.0, 0.0, 0.0]).max() > tol:
            raise ValueError("internal: the zero-pose tool frame is not a roll of the reference frame")
        self._rho0 = math.atan2(Rx0[2, 1], Rx0[1, 1])     # tool roll at q = 0
        self._le, self._lf = abs(self._e), abs(self._f)
        self.reach_m = self._le + self._lf                 # of the wrist pitch axis from the shoulder axis
        self.min_reach_m = abs(self._le - self._lf)
        self._arg_fe = cmath.phase(self._f) - cmath.phase(self._e)
        self._lo, self._hi = chain.lower.tolist(), chain.upper.tolist()
        self._names = names
        self._tol = tol

    # the singular configurations of this geometry, for docs and tests
    @property
    def elbow_straight_rad(self) -> float:
        """The elbow joint value that lines the forearm up with the shoulder->elbow segment (boundary)."""
        return wrap_to_pi(self._c[1] * self._arg_fe)

    def tool_plane_u(self, q: np.ndarray) -> float:
        """Signed distance of the tool point from the yaw axis along the arm plane (0: internal singularity)."""
        return self._planar(q)[3].real

    def _planar(self, q: Sequence[float] | np.ndarray) -> tuple[complex, complex, complex, complex, float]:
        p2 = self._c[0] * q[1]
        p23 = p2 + self._c[1] * q[2]
        p234 = p23 + self._c[2] * q[3]
        E = self._S + cmath.exp(-1j * p2) * self._e
        W = E + cmath.exp(-1j * p23) * self._f
        T = W + cmath.exp(-1j * p234) * self._t
        return self._S, E, W, T, p234

    def task(self, q: np.ndarray) -> tuple[ToolTarget, float]:
        """The forward map in IK terms: the ToolTarget `q` reaches, and its heading."""
        _, _, _, T, p234 = self._planar(q)
        beta = self._beta0 + p234
        rho = self._rho0 + self._s5 * q[4]
        psi = self._psi0 + self._s1 * q[0]
        if T.real < 0.0:   # the tool is behind the yaw axis: outward is the other way
            beta, rho, psi = math.pi - beta, rho + math.pi, psi + math.pi
        p = self.chain.fk(np.asarray(q, float))[:3, 3]
        return ToolTarget(p, wrap_to_pi(beta), wrap_to_pi(rho)), wrap_to_pi(psi)

    def _in_limits(self, i: int, v: float) -> list[float]:
        """Every v + 2 pi k inside joint i's limits (a value within tol of a limit is put on it)."""
        lo, hi, tol = self._lo[i], self._hi[i], self._tol
        if not (math.isfinite(lo) and math.isfinite(hi)):   # unbounded: one value, near zero
            w = wrap_to_pi(v)
            w = w + TWO_PI if w < lo - tol else w - TWO_PI if w > hi + tol else w
            return [min(max(w, lo), hi)] if lo - tol <= w <= hi + tol else []
        out: list[float] = []
        k = math.ceil((lo - tol - v) / TWO_PI)
        while True:
            w = v + k * TWO_PI
            if w > hi + tol:
                return out
            out.append(min(max(w, lo), hi))
            k += 1

    def solve(self, target: ToolTarget) -> list[IKSolution]:
        """Every solution inside the joint limits: up to 2 elbows x 2 yaw branches (more for joints
        with over a turn of travel), the arm leaning toward the target first. At a boundary
        singularity (elbow straight) the two elbows coincide and one solution is returned.
        Raises UnreachableError (with the distance and the reach), JointLimitError (naming the
        joint that stops the least-violating solution) or SingularTargetError."""
        x, y, zc = (float(target.position_m[0]) - self._o0[0], float(target.position_m[1]) - self._o0[1],
                    float(target.position_m[2]) - self._o0[2])
        beta, rho = float(target.pitch_rad), float(target.roll_rad)
        if not all(math.isfinite(v) for v in (x, y, zc, beta, rho)):
            raise KinematicsError(f"target is not finite: position {list(target.position_m)}, pitch {beta}, roll {rho}")
        delta, tol = self.lateral_m, self._tol
        rxy2 = x * x + y * y
        if rxy2 < delta * delta - 2.0 * tol * abs(delta):
            raise UnreachableError(
                f"target is {math.sqrt(rxy2):.6g} m from the yaw axis, inside the {abs(delta):.6g} m lateral offset "
                f"of the tool from the arm plane", math.sqrt(rxy2), math.inf, abs(delta))
        r = math.sqrt(max(rxy2 - delta * delta, 0.0))
        if r < tol and abs(delta) < tol:
            raise SingularTargetError(
                f"target ({target.position_m[0]:.6g}, {target.position_m[1]:.6g}) is on the {self._names[0]} axis: "
                f"the yaw is free; use solve_dls with a seed")
        sols: list[_Candidate] = []
        rejected: list[tuple[str, float, float, float, float]] = []   # joint, value, lo, hi, excess
        worst_reach: tuple[float, float] | None = None
        # at r = 0 (tool point over the yaw axis, an internal singularity) "outward" is undefined and
        # both branches are solutions, with pitch read either way
        branches = ((r, False), (-r, True))
        for u_t, flipped in branches:
            psi = math.atan2(y, x) - math.atan2(delta, u_t)          # the arm plane's heading
            q1 = self._s1 * (psi - self._psi0)
            b_p, r_p = (math.pi - beta, rho + math.pi) if flipped else (beta, rho)
            p234 = b_p - self._beta0
            W = complex(u_t, zc) - cmath.exp(-1j * p234) * self._t
            D = W - self._S
            dist = abs(D)
            kappa = (dist * dist - self._le * self._le - self._lf * self._lf) / (2.0 * self._le * self._lf)
            if abs(kappa) > 1.0 + 1e-12:
                if worst_reach is None or abs(kappa) < worst_reach[1]:
                    worst_reach = (dist, abs(kappa))
                continue
            if dist < tol:
                raise SingularTargetError(
                    f"the wrist pitch axis would sit on the {self._names[1]} axis: the shoulder is free")
            # at the boundary (elbow straight) rounding leaves kappa a hair inside 1 and would split the
            # one solution into two ~sqrt(eps) apart; snapping moves the tool by < 1e-13 m
            gamma = 0.0 if abs(kappa) > 1.0 - 1e-13 else math.acos(kappa)
            for sign in ((1.0, -1.0) if gamma > 0.0 else (1.0,)):
                p3 = self._arg_fe - sign * gamma
                p2 = cmath.phase(self._e + cmath.exp(-1j * p3) * self._f) - cmath.phase(D)
                p4 = p234 - p2 - p3
                q_raw = [q1, self._c[0] * p2, self._c[1] * p3, self._c[2] * p4, self._s5 * (r_p - self._rho0)]
                E = self._S + cmath.exp(-1j * p2) * self._e
                cross = (D.conjugate() * (E - self._S)).imag      # > 0: elbow left of S->W
                up = cross * (1.0 if D.real >= 0.0 else -1.0) > 0.0
                choices = []
                for i, v in enumerate(q_raw):
                    c = self._in_limits(i, v)
                    if not c:
                        w = wrap_to_pi(v) if self._hi[i] - self._lo[i] < TWO_PI else v
                        excess = max(self._lo[i] - w, w - self._hi[i])
                        rejected.append((self._names[i], w, self._lo[i], self._hi[i], excess))
                        break
                    choices.append(c)
                else:
                    for q in _product(choices):
                        heading = wrap_to_pi(psi + math.pi) if flipped else wrap_to_pi(psi)
                        sols.append(_Candidate(q, "up" if up else "down", flipped, heading))
        if sols:
            out: list[IKSolution] = []
            for cand in sols:
                if all(max(abs(a - b) for a, b in zip(cand.q, s.q_rad, strict=False)) > 1e-9 for s in out):
                    out.append(IKSolution(np.array(cand.q), cand.elbow, cand.flipped, cand.heading))
            return out
        if rejected:
            j, v, lo, hi, _ = min(rejected, key=lambda t: t[4])
            detail = "; ".join(f"{n} {v:.4f} outside [{lo:.4f}, {hi:.4f}]" for n, v, lo, hi, _ in rejected)
            raise JointLimitError(f"target reachable only outside the joint limits: {detail}", j, v, lo, hi)
        dist = worst_reach[0] if worst_reach else math.nan
        raise UnreachableError(
            f"target at pitch {beta:.4f} rad needs the {self._names[3]} axis {dist:.6g} m from the {self._names[1]} "
            f"axis; "
            f"the arm reaches {self.min_reach_m:.6g} to {self.reach_m:.6g} m", dist, self.reach_m, self.min_reach_m)

    def solve_nearest(self, target: ToolTarget, q_ref: np.ndarray) -> IKSolution:
        """The solution closest to `q_ref` (largest joint step smallest): for a moving arm."""
        return min(self.solve(target), key=lambda s: float(np.abs(s.q_rad - q_ref).max()))

    def solve_pose(self, oMtool: np.ndarray, q_seed: np.ndarray, tol_m: float = 1e-10,
                   tol_rad: float = 1e-9) -> tuple[np.ndarray, DLSResult | None]:
        """A full 6-D tool pose, which a 5-DOF arm can take only if the tool x axis lies in the arm
        plane. Such a pose is solved exactly (analytic, nearest to `q_seed`; the DLS result is None).
        Any other is the damped-least-squares fallback: the position met exactly and the orientation
        as close as the arm allows, started from the nearest analytic solution of its projection."""
        T = np.asarray(oMtool, float)
        p, R = T[:3, 3], T[:3, :3]
        x, y = p[0] - self._o0[0], p[1] - self._o0[1]
        r = math.sqrt(max(x * x + y * y - self.lateral_m ** 2, 0.0))
        q_seed = np.asarray(q_seed, float)
        best: tuple[float, float, np.ndarray] | None = None
        for u_t in (r, -r):
            heading = math.atan2(y, x) - math.atan2(self.lateral_m, u_t) + (math.pi if u_t < 0.0 else 0.0)
            Rl = rot_z(-heading) @ R                      # = Ry(pitch) Rx(roll) when the arm can take it
            pitch = math.atan2(-Rl[2, 0], Rl[0, 0])
            roll = math.atan2(-Rl[1, 2], Rl[1, 1])
            try:
                sols = self.solve(ToolTarget(p, pitch, roll))
            except KinematicsError:
                continue
            for s in sols:
                err = float(np.linalg.norm(rotation_log(self.chain.fk(s.q_rad)[:3, :3].T @ R)))
                step = float(np.abs(s.q_rad - q_seed).max())
                if best is None or (err > tol_rad, step) < (best[0] > tol_rad, best[1]):
                    best = (err, step, s.q_rad)
        if best is not None and best[0] <= tol_rad:
            return best[2], None
        res = solve_dls(self.chain, p, R, q_seed if best is None else best[2], tol_m=tol_m, tol_rad=tol_rad,
                        exact_orientation=False)
        return res.q_rad, res


def _product(choices: list[list[float]]) -> list[list[float]]:
    out: list[list[float]] = [[]]
    for c in choices:
        out = [o + [v] for o in out for v in c]
    return out


# --- damped least squares: any chain, any target --------------------------------------------------

@dataclass(frozen=True)
class DLSResult:
    q_rad: np.ndarray
    position_error_m: float
    orientation_error_rad: float      # 0 when no orientation was asked for
    iterations: int


def _damped_pinv(J: np.ndarray, lam2: float) -> np.ndarray:
    """J^T (J J^T + lambda^2 I)^-1 through the SVD (exact pseudo-inverse at lambda = 0)."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    den = s * s + lam2
    inv = np.divide(s, den, out=np.zeros_like(s), where=den > 1e-300)
    pinv: np.ndarray = (Vt.T * inv) @ U.T
    return pinv


def solve_dls(chain: DHChain, position_m: np.ndarray, rotation: np.ndarray | None, q_seed: np.ndarray, *,
              tol_m: float = 1e-10, tol_rad: float = 1e-9, max_iterations: int = 200,
              damping_bias: float = 1e-9, max_step_rad: float = 0.3,
              exact_orientation: bool = True) -> DLSResult:
    """Damped least squares from `q_seed`, for any chain: the position first, the orientation (if
    given) in the position task's null space (task priority, Siciliano & Slotine 1991), so an arm with
    too few joints for the pose still meets the position and gets the nearest orientation it can.

    Both steps are damped with lambda^2 = |e|^2 + `damping_bias` for their own error (Sugihara 2011):
    large far from the target or at a singularity, where the plain pseudo-inverse would take huge
    steps (the orientation step's null-space Jacobian is singular wherever the full one is: the
    Reactor's straight elbow), and vanishing at the solution, where it would slow convergence. At
    the fixed point a few position-only steps remove what the orientation steps cost the position.
    A joint at a limit that a step would push further is taken out of that step (an active set)
    rather than clipped, so the other joints still make progress.
    This is a local method: it finds the solution the seed leads to, or none.

    Raises UnreachableError when the position cannot be met from this seed (JointLimitError when
    joints pinned at their limits are what stops it), and, with `exact_orientation`, when the
    orientation cannot be met either."""
    lo, hi = chain.lower, chain.upper
    q = np.clip(np.asarray(q_seed, float).copy(), lo, hi)
    p_t = np.asarray(position_m, float)
    n = chain.n

    def errors(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
        F = chain.frames(q)
        T = F[-1] @ chain.tool
        e_p = p_t - T[:3, 3]
        e_o = rotation_log(rotation @ T[:3, :3].T) if rotation is not None else np.zeros(3)
        return F, e_p, e_o, float(np.linalg.norm(e_p)), float(np.linalg.norm(e_o))

    def step(F: np.ndarray, e_p: np.ndarray, e_o: np.ndarray, ep: float, eo: float,
             with_orientation: bool) -> np.ndarray:
        J = chain._jacobian_from_frames(F)
        free = np.ones(n, bool)
        for _ in range(n):
            Jf = J * free
            dq = _damped_pinv(Jf[:3], ep * ep + damping_bias) @ e_p
            if with_orientation:
                N = np.eye(n) - _damped_pinv(Jf[:3], damping_bias) @ Jf[:3]
                dq = dq + N @ (_damped_pinv(Jf[3:] @ N, eo * eo + damping_bias) @ (e_o - Jf[3:] @ dq))
            pushing = ((q <= lo) & (dq < 0.0)) | ((q >= hi) & (dq > 0.0))
            if not (pushing & free).any():
                break
            free &= ~pushing
        step: np.ndarray = dq * min(1.0, max_step_rad / max(float(np.abs(dq).max()), 1e-300))
        return step

    orient = rotation is not None and n > 3
    F, e_p, e_o, ep, eo = errors(q)
    best, since_best, it = math.inf, 0, 0
    while it < max_iterations:
        it += 1
        if ep < tol_m and (rotation is None or eo < tol_rad):
            break
        dq = step(F, e_p, e_o, ep, eo, orient)
        q = np.clip(q + dq, lo, hi)
        F, e_p, e_o, ep, eo = errors(q)
        score = ep + 0.05 * eo
        if score < best * (1.0 - 1e-9):
            best, since_best = score, 0
        else:
            since_best += 1
        if since_best >= 10 or float(np.abs(dq).max()) < 1e-13:
            break   # a fixed point: a limit, a singularity, out of reach, or the best orientation there is
    # the orientation steps leave the position off by their second-order effect: finish it alone
    for _ in range(10 if orient else 0):
        if ep < tol_m:
            break
        q_new = np.clip(q + step(F, e_p, e_o, ep, eo, False), lo, hi)
        trial = errors(q_new)
        if trial[3] >= ep:
            break
        q, (F, e_p, e_o, ep, eo) = q_new, trial
    T = chain.fk(q)
    pos_err = float(np.linalg.norm(p_t - T[:3, 3]))
    ori_err = float(np.linalg.norm(rotation_log(rotation @ T[:3, :3].T))) if rotation is not None else 0.0
    result = DLSResult(q, pos_err, ori_err, it)
    ori_bad = exact_orientation and rotation is not None and ori_err > max(tol_rad, 1e-7)
    if pos_err <= max(tol_m, 1e-8) and not ori_bad:
        return result
    what = f"position error {pos_err:.3g} m"
    what += f", orientation error {ori_err:.3g} rad" if rotation is not None else ""
    pinned = [(r.joint, float(v), r.lower, r.upper) for r, v in zip(chain.rows, q, strict=True)
              if v <= r.lower or v >= r.upper]
    if pinned:
        j, v, lo_j, hi_j = pinned[0]
        raise JointLimitError(f"damped least squares stopped with {what}; "
                              + "; ".join(f"{n} pinned at {v:.4f} in [{a:.4f}, {b:.4f}]" for n, v, a, b in pinned),
                              j, v, lo_j, hi_j)
    sm = manipulability(chain.jacobian(q)[:3]).sigma_min
    if sm < 1e-4:   # the typical end of a reach for a point out of range: stretched out, singular
        what += f", at a singular configuration (sigma_min of J_p {sm:.3g} m)"
    # an upper bound of the reach: every link stretched out
    reach = float(sum(math.hypot(r.a_m, abs(r.d_m) + (max(abs(r.lower), abs(r.upper)) if r.prismatic else 0.0))
                      for r in chain.rows) + np.linalg.norm(chain.tool[:3, 3]))
    dist = float(np.linalg.norm(p_t - chain.base[:3, 3]))
    raise UnreachableError(f"damped least squares stopped with {what} after {it} iterations; target {dist:.4g} m "
                           f"from the base, reach at most {reach:.4g} m", dist, reach)


# --- the IK of a robot model: its DH chain derived from the URDF ------------------------------------

@dataclass(frozen=True)
class JointAxis:
    """A joint's axis line in world coordinates at q = 0, as the robot model gives it."""
    name: str
    point_m: np.ndarray               # a point on the axis (the joint's origin)
    direction: np.ndarray             # unit vector; positive q turns (or slides) about (along) it
    prismatic: bool = False
    lower: float = -math.inf
    upper: float = math.inf


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not n > 1e-12:
        raise KinematicsError(f"{what}: zero-length axis {np.asarray(v).tolist()}")
    out: np.ndarray = np.asarray(v, float) / n
    return out


def chain_from_axes(axes: Sequence[JointAxis], oMtool0: np.ndarray, tol: float = 1e-9) -> DHChain:
    """The standard DH chain of a serial arm from its joint axis lines and tool pose at q = 0.

    Frame 0 sits on joint 1's axis at the foot of the world origin, x_0 along the world x (y when
    the axis is along x). Frame i (i < n) lies on joint i+1's axis where the common normal with
    joint i's meets it, x_i along that normal; for parallel axes the normal through frame i-1's
    origin (d_i = 0); for intersecting ones x_i = z_{i-1} x z_i, turned to agree with x_{i-1}.
    Frame n keeps the last axis and x_{n-1} (a_n = 0, no offset), at the tool point's foot on the
    last axis; `tool` carries the rest. The choices make every offset as small as the geometry lets."""
    if not axes:
        raise KinematicsError("chain_from_axes: no joints between the base and the tool")
    z = _unit(axes[0].direction, axes[0].name)
    o = np.asarray(axes[0].point_m, float)
    o = o - (o @ z) * z                                   # foot of the world origin on axis 1
    x = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = _unit(x - (x @ z) * z, "frame 0")
    base = homogeneous(np.column_stack([x, np.cross(z, x), z]), o)
    rows = []
    for i, ax in enumerate(axes):
        if i + 1 < len(axes):
            nxt = axes[i + 1]
            z_n, p_n = _unit(nxt.direction, nxt.name), np.asarray(nxt.point_m, float)
            c = np.cross(z, z_n)
            if np.linalg.norm(c) < tol:                   # parallel: the normal through o
                o_n = p_n + ((o - p_n) @ z_n) * z_n
                v = o_n - o
                x_n = v / np.linalg.norm(v) if np.linalg.norm(v) > tol else x
            else:                                         # the closest points of the two lines
                w0, b = o - p_n, float(z @ z_n)
                s = (b * (z_n @ w0) - z @ w0) / (1.0 - b * b)
                t = ((z_n @ w0) - b * (z @ w0)) / (1.0 - b * b)
                o_n = p_n + t * z_n
                v = o_n - (o + s * z)
                if np.linalg.norm(v) > tol:
                    x_n = v / np.linalg.norm(v)
                else:                                     # intersecting
                    x_n = c / np.linalg.norm(c)
                    x_n = -x_n if x_n @ x < -tol else x_n
        else:
            p_t = np.asarray(oMtool0, float)[:3, 3]
            z_n, x_n = z, x
            o_n = o + ((p_t - o) @ z) * z
        y = np.cross(z, x)
        rows.append(DHRow(ax.name, float((o_n - o) @ x_n), math.atan2(float(np.cross(z, z_n) @ x_n), float(z @ z_n)),
                          float((o_n - o) @ z), math.atan2(float(x_n @ y), float(x_n @ x)), ax.prismatic,
                          float(ax.lower), float(ax.upper)))
        z, x, o = z_n, x_n, o_n
    chain = DHChain(tuple(rows), base)
    F_n = chain.frames(np.zeros(len(rows)))[-1]
    return DHChain(chain.rows, base, _rigid_inverse(F_n) @ np.asarray(oMtool0, float))


def _rigid_inverse(T: np.ndarray) -> np.ndarray:
    R, p = T[:3, :3], T[:3, 3]
    return homogeneous(R.T, -R.T @ p)


def model_axes(model: RobotModelLike) -> list[JointAxis]:
    """The joint axes between the robot model's base and its tool frame, at q = 0, from Pinocchio.

    Raises KinematicsError naming a joint on that path that the model does not actuate (a mimic):
    a chain of the actuated joints could not say where the tool is."""
    import pinocchio as pin  # only here: the FK above stays independent of Pinocchio

    m = model.model
    d = m.createData()
    q0 = pin.neutral(m)
    pin.computeJointJacobians(m, d, q0)
    pin.framesForwardKinematics(m, d, q0)
    parent = m.frames[model.tool_frame_id].parentJoint
    out = []
    for jid in list(m.supports[parent])[1:]:           # [0] is the universe
        name, j = m.names[jid], m.joints[jid]
        if j.nv == 0:
            raise KinematicsError(f"joint {name!r} between the base and the tool frame {model.tool_frame!r} is not "
                                  f"actuated (a mimic): the arm's IK needs a chain of its own joints")
        col = pin.getJointJacobian(m, d, jid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, j.idx_v]
        prismatic = float(np.linalg.norm(col[3:])) < 1e-12
        k = model.index[name]
        out.append(JointAxis(name, d.oMi[jid].translation.copy(), _unit(col[:3] if prismatic else col[3:], name),
                             prismatic, float(model.lower[k]), float(model.upper[k])))
    return out


def check_chain(chain: DHChain, model: RobotModelLike, n_configs: int = 200, seed: int = 0,
                tol: float = 1e-9) -> None:
    """The chain against the model's own FK at `n_configs` seeded configurations inside the limits
    (the joints outside the chain move too): every joint axis line, then the tool pose, to `tol`.
    Raises KinematicsError naming the first joint whose axis is off, or the tool frame."""
    import pinocchio as pin

    m = model.model
    d = m.createData()
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(model.lower), model.lower, -math.pi)
    hi = np.where(np.isfinite(model.upper), model.upper, math.pi)
    jids = [m.getJointId(n) for n in chain.joint_names]
    for _ in range(n_configs):
        q = rng.uniform(lo, hi)
        qc = chain.select(q, model.joint_names)
        F = chain.frames(qc)
        pin.computeJointJacobians(m, d, q)
        for i, (jid, row) in enumerate(zip(jids, chain.rows, strict=False)):
            col = pin.getJointJacobian(m, d, jid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, m.joints[jid].idx_v]
            axis = col[:3] if row.prismatic else col[3:]
            z, p = F[i, :3, 2], F[i, :3, 3]
            off = d.oMi[jid].translation - p
            dist = float(np.linalg.norm(off - (off @ z) * z))
            turn = float(np.linalg.norm(axis / np.linalg.norm(axis) - z))
            if dist > tol or turn > tol:
                raise KinematicsError(f"the DH chain breaks at joint {row.joint!r}: its axis is {dist:.3g} m and "
                                      f"{turn:.3g} rad off the model's at q = {np.round(q, 6).tolist()}")
        T = F[-1] @ chain.tool
        M = model.tool_pose(q)
        err = max(float(np.abs(T[:3, 3] - M.translation).max()), float(np.abs(T[:3, :3] - M.rotation).max()))
        if err > tol:
            raise KinematicsError(f"the DH chain breaks at the tool frame {model.tool_frame!r}: {err:.3g} off the "
                                  f"model's at q = {np.round(q, 6).tolist()}")


def chain_from_model(model: RobotModelLike, tol: float = 1e-9) -> DHChain:
    """The robot model's arm as a DH chain: derived from the URDF's joint axes and checked against
    Pinocchio's FK (check_chain), with the URDF's joint limits."""
    pin_q0 = model.tool_pose(np.zeros(model.nv))
    oMtool0 = homogeneous(pin_q0.rotation, pin_q0.translation)
    chain = chain_from_axes(model_axes(model), oMtool0, tol)
    check_chain(chain, model, tol=tol)
    return chain


class NumericArmIK:
    """The IK of an arm with six or more joints that is not of the yaw-pitch shape: the same targets as
    YawPitchArmIK (a tool position, pitch and roll, the heading the horizontal direction from frame 0's
    origin to the target), solved by damped least squares. A local method: `solve` returns one
    solution, from the previous call's solution when it converges (a warm start: the planner samples
    straight lines every millimetre, and a fresh start costs several times more), else from the first
    of a fixed set of seeds (the zero pose, then seeded ones) that does. So a result can depend on the
    call before; solutions carry no elbow label ('')."""

    N_SEEDS = 6

    def __init__(self, chain: DHChain, seed: int = 0):
        if chain.n < 6:
            raise ValueError(f"NumericArmIK needs at least 6 joints for a full tool pose, the chain has "
                             f"{chain.joint_names}")
        self.chain = chain
        lo = np.where(np.isfinite(chain.lower), chain.lower, -math.pi)
        hi = np.where(np.isfinite(chain.upper), chain.upper, math.pi)
        rng = np.random.default_rng(seed)
        mid = np.clip(np.zeros(chain.n), lo, hi)
        inner = (lo + 0.25 * (hi - lo), hi - 0.25 * (hi - lo))   # seeds away from the limits
        self._seeds = [mid] + [rng.uniform(*inner) for _ in range(self.N_SEEDS - 1)]
        self._last: list[np.ndarray] = []

    def _pose(self, target: ToolTarget) -> tuple[np.ndarray, np.ndarray, float]:
        p = np.asarray(target.position_m, float)
        o0 = self.chain.base[:3, 3]
        heading = math.atan2(p[1] - o0[1], p[0] - o0[0])
        R = rot_z(heading) @ rot_y(float(target.pitch_rad)) @ rot_x(float(target.roll_rad))
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
            raise KinematicsError(f"target is not finite: position {p.tolist()}, pitch {target.pitch_rad}, "
                                  f"roll {target.roll_rad}")
        return p, R, heading

    def _first(self, seeds: Sequence[np.ndarray], target: ToolTarget) -> IKSolution:
        p, R, heading = self._pose(target)
        last: KinematicsError | None = None
        for s in seeds:
            try:
                q = solve_dls(self.chain, p, R, s).q_rad
            except KinematicsError as exc:
                last = exc
                continue
            self._last = [q]
            return IKSolution(q, "", False, heading)
        raise last if last is not None else KinematicsError("no seed to start from")

    def solve(self, target: ToolTarget) -> list[IKSolution]:
        """One solution (see the class); the last seed's error when none converges."""
        try:
            return [self._first(self._last, target)]
        except KinematicsError:
            return [self._first(self._seeds, target)]

    def solve_nearest(self, target: ToolTarget, q_ref: np.ndarray) -> IKSolution:
        """From `q_ref` first (a moving arm stays on its branch), else as `solve`."""
        try:
            return self._first([np.asarray(q_ref, float)], target)
        except KinematicsError:
            return self.solve(target)[0]


class RobotModelLike(Protocol):
    """What the IK factory reads off a robot model (shared/robot.py RobotModel)."""
    model: Any
    nv: int
    joint_names: list[str]
    index: dict[str, int]
    lower: np.ndarray
    upper: np.ndarray
    tool_frame: str
    tool_frame_id: int

    def tool_pose(self, q: np.ndarray) -> Any: ...


ArmIK = YawPitchArmIK | NumericArmIK


def arm_ik(model: RobotModelLike) -> ArmIK:
    """The inverse kinematics of the model's arm, from its URDF: the closed form for a yaw joint over
    three pitch joints and a roll (the Reactor), the numerical solver for an arm of six or more joints
    of another shape; any other arm is refused with the reason its shape does not fit."""
    chain = chain_from_model(model)
    try:
        return YawPitchArmIK(chain)
    except ValueError as shape:
        if chain.n >= 6:
            return NumericArmIK(chain)
        raise KinematicsError(f"no IK for the arm {chain.joint_names}: it is not a yaw-pitch-pitch-pitch-roll arm "
                              f"({shape}) and has fewer than 6 joints for the numerical solver") from None
