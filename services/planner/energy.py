"""Energy-optimal rest-to-rest trajectories: the thesis's chapter 4 optimisation, as a planner profile.

Pure core: no bus, no threads, no clocks (a stopwatch reports the solve time).

Parameterisation (thesis 4.2). Every joint follows a 7th-order polynomial in time with q(0) = q0,
q(tf) = q1 and zero velocity and acceleration at both ends. Those six conditions leave two
coefficients free per joint; the thesis frees the two highest (of t^7 and t^6). In closed form,
with s = t / tf,

    q(s) = q0 + (q1 - q0) (10 s^3 - 15 s^4 + 6 s^5) + s^3 (1 - s)^3 (alpha + beta s)

(the quintic carries the move; s^3 (1 - s)^3 times a line spans the polynomials of degree <= 7 that
vanish with their first two derivatives at both ends), and the t^7 and t^6 coefficients are
-beta / tf^7 and (3 beta - alpha) / tf^6: an invertible linear map of the thesis's free variables.
The solver works in the better conditioned basis psi1 = 64 s^3 (1-s)^3 (a unit bump) and
psi2 = K s^3 (1-s)^3 (2s - 1) (a unit wave), w = (w1, w2) in rad per joint;
`EnergyTrajectory.thesis_coefficients` gives (x_t7, x_t6) back as the thesis's Table 6 lists them.
Revolute joints are optimised. Prismatic joints (the gripper) move by the plain quintic over the
same tf (free coefficients 0): their electrical model is unknown and their motion costs nothing.

Energy measures, J over [0, tf]:
  positive_work  integral of sum_i max(tau_i qd_i, 0): the work the motors put in; braking gives none back
  net_work       integral of sum_i tau_i qd_i. Rest to rest and without friction it is the change of
                 potential energy whatever the trajectory: it cannot rank trajectories
  electrical     integral of sum_i max(tau_i qd_i + n_i R I_i^2, 0), I_i = tau_i / (n_i G k_t): what
                 the 12 V supply gives servos that cannot regenerate, copper losses included (n_i
                 servos share joint i: the Reactor's shoulder and elbow are mirrored pairs)
The default objective is `electrical` (docs/energy.md argues why). In the objective only, max(x, 0)
is smoothed, (x + sqrt(x^2 + eps^2)) / 2 with eps a small fraction of the power; reported measures
are exact, on the verification grid.

Solver. SLSQP on the free coefficients, the energy integral and the torque constraints on
Gauss-Legendre nodes, exact gradients (dtau/dw from Pinocchio's RNEA derivatives, chained through
the basis; no finite differences). Positions, velocities, accelerations and jerks are linear in w:
their constraints are rows at points in s, starting from a coarse grid. After each solve the
trajectory is checked, kinematics exactly (the extrema of each polynomial), torques on a uniform grid
`verify_factor` times denser than the nodes; where the check finds a limit exceeded (or most of its
margin used) the points are added and the solve resumes from where it stopped (cutting planes).
Only a trajectory that passes the check against the real limits is returned; otherwise
PlanningError says which limit binds and the shortest tf that works.

Entry points: `solve` (a given tf), `plan` (tf given or searched), `kinematic_tf_min` and
`shortest_tf`, `energy_segment` (services.planner.core's "energy" profile), `measure_energy`.
"""

from __future__ import annotations

import ctypes
import math
import time
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import cache

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.optimize import minimize

from services.planner.limits import Limits, PlanningError
from shared.kinematics import THESIS_POSITION_LIMITS_RAD, THESIS_TO_URDF
from shared.robot import RobotModel, urdf_joints

OBJECTIVES = ("electrical", "positive_work", "net_work")

# --- AX-12A electrical model (ROBOTIS e-Manual, AX-12A specifications) ---
# ROBOTIS publishes no motor constants, only the servo's: stall torque 1.5 N m at 12 V drawing
# 1.5 A, no-load speed 59 rpm at 12 V, gear ratio 254:1. The constants below are derived from those
# and are estimates (docs/energy.md):
#   R   = 12 V / 1.5 A = 8 ohm: at stall there is no back-EMF, so the supply sees only the winding
#         (with the driver's switches and the wiring, which burn power the same way).
#   k_t = 1.5 N m / (254 x 1.5 A) = 3.94 mN m/A referred to the motor shaft, so that I = tau / (G k_t)
#         reproduces the stall point; it folds the gearbox's losses at stall into the constant.
#   k_e = 12 V / (59 rpm x 254) = 7.65 mV s/rad from the no-load speed (for the docs: k_t/k_e = 0.52 is
#         the implied gearbox efficiency; no-load current is not published and not modelled).
AX12A_SUPPLY_V = 12.0
AX12A_STALL_TORQUE_NM = 1.5
AX12A_STALL_CURRENT_A = 1.5
AX12A_NO_LOAD_SPEED_RAD_S = 59.0 * 2 * math.pi / 60
AX12A_GEAR_RATIO = 254.0


@dataclass(frozen=True)
class ServoElectrics:
    """Per-servo electrical constants (defaults: the AX-12A, derived as above)."""
    gear_ratio: float = AX12A_GEAR_RATIO
    resistance_ohm: float = AX12A_SUPPLY_V / AX12A_STALL_CURRENT_A
    torque_constant_nm_per_a: float = AX12A_STALL_TORQUE_NM / (AX12A_GEAR_RATIO * AX12A_STALL_CURRENT_A)
    stall_torque_nm: float = AX12A_STALL_TORQUE_NM   # one servo's; a joint with more effort has more servos

    @property
    def back_emf_v_s_per_rad(self) -> float:
        return AX12A_SUPPLY_V / (AX12A_NO_LOAD_SPEED_RAD_S * self.gear_ratio)

    def current_a(self, tau_joint_nm: np.ndarray, servos: np.ndarray) -> np.ndarray:
        """Current in each of the `servos` motors that share a joint torque equally."""
        tau_motor = tau_joint_nm / np.maximum(servos, 1) / self.gear_ratio
        return np.where(servos > 0, tau_motor / self.torque_constant_nm_per_a, 0.0)

    def copper_coefficient(self, servos: np.ndarray) -> np.ndarray:
        """W per (N m)^2 of joint torque: n R (tau / (n G k_t))^2 = c tau^2; 0 where no servo is modelled."""
        gk = self.gear_ratio * self.torque_constant_nm_per_a
        return np.where(servos > 0, self.resistance_ohm / (np.maximum(servos, 1) * gk * gk), 0.0)


def servo_counts(model: RobotModel, electrics: ServoElectrics = ServoElectrics()) -> np.ndarray:
    """Servos per joint: a revolute joint whose effort limit is k stall torques is k servos in a
    mirrored pair (or more); prismatic joints get 0, their transmission being unknown."""
    kinds = {j.name: j.type for j in urdf_joints(model.urdf_path)}
    return np.array([max(1, round(model.effort_max[i] / electrics.stall_torque_nm)) if kinds[n] != "prismatic" else 0
                     for i, n in enumerate(model.joint_names)], dtype=int)


@dataclass(frozen=True)
class EnergyMeasures:
    positive_work_j: float
    net_work_j: float
    electrical_j: float
    copper_loss_j: float           # the I^2 R part alone (before the no-regeneration clip)
    duration_s: float
    peak_electrical_w: float = 0.0   # max over the samples of sum_i max(tau_i qd_i + n_i R I_i^2, 0)
    peak_positive_w: float = 0.0     # ... of sum_i max(tau_i qd_i, 0): the mechanical power put in

    @property
    def mean_electrical_w(self) -> float:
        """Electrical energy over the duration: the supply's mean power during the move."""
        return self.electrical_j / self.duration_s if self.duration_s > 0 else 0.0

    @property
    def mean_positive_w(self) -> float:
        return self.positive_work_j / self.duration_s if self.duration_s > 0 else 0.0

    def get(self, objective: str) -> float:
        return {"electrical": self.electrical_j, "positive_work": self.positive_work_j,
                "net_work": self.net_work_j}[objective]


def measure_energy(t_s: np.ndarray, qd: np.ndarray, tau_nm: np.ndarray, copper: np.ndarray) -> EnergyMeasures:
    """The energy measures of samples (t_s (N,), qd and tau (N, n)), by the trapezoid rule.

    `copper` is `ServoElectrics.copper_coefficient(servo_counts(...))`. Works for planned samples and
    for measured ones (the sim's efforts and velocities) alike.
    """
    p = tau_nm * qd
    cu = copper * tau_nm * tau_nm

    def integral(x: np.ndarray) -> float:
        return float(np.trapezoid(x.sum(axis=1), t_s)) if len(t_s) > 1 else 0.0

    def peak(x: np.ndarray) -> float:
        return float(x.sum(axis=1).max()) if len(t_s) else 0.0

    return EnergyMeasures(integral(np.maximum(p, 0)), integral(p), integral(np.maximum(p + cu, 0)), integral(cu),
                          float(t_s[-1] - t_s[0]) if len(t_s) else 0.0, peak(np.maximum(p + cu, 0)),
                          peak(np.maximum(p, 0)))


# --- limits and options ---
# thesis §4.1: |q1|, |q5| <= 3.14, |q2..q4| <= 1.57 rad in the thesis's own joint angles, which
# THESIS_TO_URDF turns into the URDF's (shared/kinematics.py, docs/kinematics.md)
THESIS_VELOCITY_LIMIT_RAD_S = 2.26


@dataclass(frozen=True)
class EnergyLimits:
    """What a trajectory must stay inside; None means not limited."""
    lower: np.ndarray               # rad (m)
    upper: np.ndarray
    velocity: np.ndarray            # rad/s
    effort: np.ndarray              # N m (N)
    acceleration: np.ndarray | None = None   # rad/s^2
    jerk: np.ndarray | None = None           # rad/s^3
    names: tuple[str, ...] = ()             # labels for error messages: ("thesis",) for the thesis's bounds

    @classmethod
    def for_model(cls, model: RobotModel, max_velocity: float = THESIS_VELOCITY_LIMIT_RAD_S,
                  lim: Limits | None = None) -> EnergyLimits:
        """The model's position and effort limits; velocity min(URDF, max_velocity), or the planner's
        velocity/acceleration/jerk bounds when `lim` is given."""
        if lim is not None:
            return cls(model.lower.copy(), model.upper.copy(), lim.velocity.copy(), model.effort_max.copy(),
                       lim.acceleration.copy(), lim.jerk.copy())
        return cls(model.lower.copy(), model.upper.copy(), np.minimum(model.velocity_max, max_velocity),
                   model.effort_max.copy())

    @classmethod
    def thesis(cls, model: RobotModel) -> EnergyLimits:
        """Chapter 4's bounds (|q1|, |q5| <= 3.14, |q2..q4| <= 1.57 rad in the thesis's joint angles,
        |qd| <= 2.26 rad/s) on the joints THESIS_TO_URDF maps, turned into the model's angles and
        intersected with the model's own limits; the rest as the model has them."""
        base = cls.for_model(model, THESIS_VELOCITY_LIMIT_RAD_S)
        lo, hi = base.lower.copy(), base.upper.copy()
        idx = [model.index[n] for n in THESIS_TO_URDF.joint_names]
        b = np.asarray(THESIS_POSITION_LIMITS_RAD)
        t_lo, t_hi = THESIS_TO_URDF.interval_to_model(-b, b)
        lo[idx], hi[idx] = np.maximum(lo[idx], t_lo), np.minimum(hi[idx], t_hi)
        return replace(base, lower=lo, upper=hi, names=("thesis",))

    def position_violations(self, q: np.ndarray, joint_names: list[str], tol: float = 1e-9) -> list[str]:
        return [f"{n} {q[i]:.4f} is outside [{self.lower[i]:.4f}, {self.upper[i]:.4f}]"
                for i, n in enumerate(joint_names) if not self.lower[i] - tol <= q[i] <= self.upper[i] + tol]


@dataclass(frozen=True)
class EnergyOptions:
    objective: str = "electrical"     # which measure is minimised (OBJECTIVES)
    nodes: int = 20                   # Gauss-Legendre nodes: the energy integral and the torque constraints
    kinematic_grid: int = 12          # uniform interior points where the linear kinematic rows start
    verify_factor: int = 10           # torques are verified on verify_factor x nodes + 1 uniform samples
    rounds: int = 6                   # solves: the first, then one per set of points where the check failed
    cut_spread: float = 0.015         # a failed point adds its neighbours this far apart in s, too
    row_reach: float = 0.5            # grid rows of a limit go to SLSQP once a value is this fraction of the way to it
    torque_margin: float = 0.02       # the solve keeps torques this fraction inside the limits
    kinematic_margin: float = 1e-3    # ... velocity, acceleration and jerk this fraction inside
    position_margin: float = 1e-4     # ... and positions this many rad inside, mid-move
    monotone: bool = False            # every joint moves one way only (no overshoot): the planner profile's choice
    monotone_margin: float = 1e-2     # ... at least this fraction of the quintic's speed, mid-move
    smoothing: float = 0.01           # width of the smoothed max(x, 0), relative to the RMS power of the quintic
    max_iter: int = 60                # SLSQP iterations per round
    ftol: float = 1e-7                # SLSQP tolerance on the objective, scaled to 1 where each round starts
    electrics: ServoElectrics = field(default_factory=ServoElectrics)

    def check(self) -> None:
        if self.objective not in OBJECTIVES:
            raise PlanningError(f"unknown energy objective {self.objective!r}; known: {OBJECTIVES}")
        if self.nodes < 4 or self.kinematic_grid < 2 or self.verify_factor < 1 or self.rounds < 1:
            raise PlanningError("energy options: nodes >= 4, kinematic_grid >= 2, verify_factor >= 1, rounds >= 1")


# --- the polynomial basis on s in [0, 1]: ascending coefficients, degree 7 ---
_P = np.array([0, 0, 0, 10, -15, 6, 0, 0], float)              # quintic rest-to-rest, 0 -> 1
_B = np.array([0, 0, 0, 1, -3, 3, -1, 0], float)               # s^3 (1 - s)^3
_PP = np.polynomial.polynomial


_DER = np.diag(np.arange(1, 8, dtype=float), 1)      # ascending coefficients c -> those of c', c' = _DER @ c
_SCAN = np.linspace(0.0, 1.0, 257)
_SCAN_POW = _SCAN[:, None] ** np.arange(8)


def _horner(C: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Row i of C (ascending coefficients) evaluated at s[i]."""
    out = C[:, -1].copy()
    for p in range(C.shape[1] - 2, -1, -1):
        out = out * s + C[:, p]
    return out


def _local_extrema(C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every local extremum over s in [0, 1] of each row of C (m, 8), ascending coefficients:
    (row, s, value, +1 for a maximum / -1 for a minimum), the ends counted as both.

    A scan on 257 points finds each interior extremum's cell; Newton on p' = 0, kept inside the
    neighbouring cells, then finds it to rounding error (two extrema of a degree-7 polynomial closer
    than a cell differ by ~h^3 of its scale, so taking one for the other costs nothing).
    Vectorised: it runs after every solve round.
    """
    C = np.atleast_2d(np.asarray(C, float))
    m = len(C)
    vals = C @ _SCAN_POW.T
    d = np.diff(vals, axis=1)
    # interior cell k is a maximum where the scan rises into it and falls after it (and a minimum...)
    rise, fall = d[:, :-1], d[:, 1:]
    r_max, k_max = np.nonzero((rise > 0) & (fall <= 0))
    r_min, k_min = np.nonzero((rise < 0) & (fall >= 0))
    h = _SCAN[1]
    # ... and an extremum inside the first or last cell shows in no interior cell: start Newton in
    # the middle of both end cells too, for either kind
    edge_r = np.tile(np.arange(m), 4)
    r = np.concatenate([r_max, r_min, edge_r])
    s0 = np.concatenate([_SCAN[k_max + 1], _SCAN[k_min + 1], np.repeat([h / 2, 1 - h / 2, h / 2, 1 - h / 2], m)])
    kind = np.concatenate([np.ones(len(r_max)), -np.ones(len(r_min)), np.repeat([1.0, 1.0, -1.0, -1.0], m)])
    Cr = C[r]
    v0 = _horner(Cr, s0)
    s = s0.copy()
    D1, D2 = Cr @ _DER.T, Cr @ (_DER @ _DER).T
    lo, hi = np.maximum(s0 - h, 0.0), np.minimum(s0 + h, 1.0)
    for _ in range(4):
        g, gg = _horner(D1, s), _horner(D2, s)
        step = np.divide(g, gg, out=np.zeros_like(g), where=np.abs(gg) > 1e-300)
        s = np.clip(s - step, lo, hi)
    v = _horner(Cr, s)
    better = kind * v > kind * v0
    s, v = np.where(better, s, s0), np.where(better, v, v0)
    ends_r = np.tile(np.arange(m), 4)
    ends_s = np.repeat([0.0, 1.0, 0.0, 1.0], m)
    ends_v = np.concatenate([vals[:, 0], vals[:, -1], vals[:, 0], vals[:, -1]])
    ends_kind = np.repeat([1.0, 1.0, -1.0, -1.0], m)
    return (np.concatenate([r, ends_r]), np.concatenate([s, ends_s]), np.concatenate([v, ends_v]),
            np.concatenate([kind, ends_kind]))


def _extrema_batch(C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(min, s at min, max, s at max) over s in [0, 1] of each row of C (m, 8)."""
    C = np.atleast_2d(np.asarray(C, float))
    r, s, v, kind = _local_extrema(C)
    out = []
    for k in (-1.0, 1.0):
        sel = kind == k
        rr, ss, vv = r[sel], s[sel], k * v[sel]
        best = np.full(len(C), -np.inf)
        np.maximum.at(best, rr, vv)
        at = np.zeros(len(C))
        hit = vv == best[rr]
        at[rr[hit]] = ss[hit]
        out += [k * best, at]
    return out[0], out[1], out[2], out[3]


def _extrema(c: np.ndarray) -> tuple[float, float, float, float]:
    """(min, s at min, max, s at max) of one polynomial (ascending, degree <= 7) over s in [0, 1]."""
    c8 = np.zeros(8)
    c8[:len(c)] = c
    mn, s_mn, mx, s_mx = (float(x[0]) for x in _extrema_batch(c8[None]))
    return mn, s_mn, mx, s_mx


def _absmax(c: np.ndarray) -> tuple[float, float]:
    lo, s_lo, hi, s_hi = _extrema(c)
    return (-lo, s_lo) if -lo > hi else (hi, s_hi)


_K2 = 1.0 / _absmax(_PP.polymul(_B, [-1, 2])[:8])[0]
PSI = np.array([64.0 * _B, _K2 * _PP.polymul(_B, [-1, 2])[:8]])   # (2, 8): unit bump, unit wave


_FALLING = np.array([[math.perm(p, r) for p in range(8)] for r in range(4)], float)   # p! / (p - r)!


def _powers(s: np.ndarray, order: int) -> np.ndarray:
    """(order+1, N, 8): the r-th s-derivative of s^p, p = 0..7, so that values = M[r] @ coefficients."""
    S = np.asarray(s, float)[:, None] ** np.arange(8)
    out = np.zeros((order + 1, len(S), 8))
    for r in range(order + 1):
        out[r, :, r:] = _FALLING[r, r:] * S[:, :8 - r]
    return out


@dataclass(frozen=True)
class _Grid:
    """Basis values at points s: P[r] (N,) and Psi[r] (N, 2) for the r-th s-derivative, r = 0..3."""
    s: np.ndarray
    P: np.ndarray
    Psi: np.ndarray

    @classmethod
    def at(cls, s: np.ndarray) -> _Grid:
        M = _powers(s, 3)
        return cls(np.asarray(s, float), M @ _P, np.einsum("rnp,mp->rnm", M, PSI))


_ENDS = _Grid.at(np.array([0.0, 1.0]))
_MID_S = np.linspace(0.05, 0.95, 19)                  # where a joint's speed is compared with the quintic's


@cache
def _gauss(n: int) -> tuple[_Grid, np.ndarray]:
    """Gauss-Legendre nodes on [0, 1] and weights: the integral of f over s is sum(w f(s))."""
    x, w = np.polynomial.legendre.leggauss(n)
    return _Grid.at((x + 1) / 2), w / 2


def _coefficients(q0: np.ndarray, dq: np.ndarray, W: np.ndarray) -> np.ndarray:
    """(n, 8) ascending s-coefficients of every joint's polynomial."""
    c = np.outer(dq, _P) + W @ PSI
    c[:, 0] += q0
    coefficients: np.ndarray = c
    return coefficients


# --- BLAS threads ---
@cache
def _blas_thread_setters() -> tuple[Callable[[int], int], ...]:
    """OpenBLAS's per-thread thread-count setters of the BLAS libraries loaded in this process.

    The solver's products are tiny (8 x 257, 7 x 7): OpenBLAS's worker threads give nothing there and,
    on a busy 2-core machine, cost (measured: twice the CPU time per solve, and up to 4x the wall
    time when another process holds the other core). openblas_set_num_threads_local changes the
    calling thread only. Where it is not found (another BLAS, another OS), nothing changes.
    """
    try:
        with open("/proc/self/maps") as f:
            paths = sorted({line.split()[-1] for line in f if "openblas" in line and ".so" in line})
    except OSError:
        return ()
    setters: list[Callable[[int], int]] = []
    for path in paths:
        try:
            fn = ctypes.CDLL(path).openblas_set_num_threads_local
        except (OSError, AttributeError):
            continue
        fn.restype, fn.argtypes = ctypes.c_int, [ctypes.c_int]
        setters.append(fn)
    return tuple(setters)


@contextmanager
def _one_blas_thread() -> Iterator[None]:
    setters = _blas_thread_setters()
    previous = [fn(1) for fn in setters]
    try:
        yield
    finally:
        for fn, n in zip(setters, previous):
            fn(n)


# --- dynamics with the mimic joints of the model resolved ---
class _Dynamics:
    """Inverse dynamics and its derivatives in the model's actuated coordinates.

    pin.computeRNEADerivatives refuses mimic joints, so both run on the model with its mimic joints
    free (q_free = G q + offset, v_free = G v, a_free = G a) and map back: tau = G^T tau_free,
    dtau/dq = G^T dtau_free/dq_free G (G is constant). The armature is the model's, on the leaders.
    """

    def __init__(self, model: RobotModel):
        self.free = pin.buildModelFromUrdf(str(model.urdf_path), False)
        self.data = self.free.createData()
        n = model.nv
        self.G = np.zeros((self.free.nv, n))
        self.q_src = np.zeros(self.free.nq, dtype=int)
        self.q_scale = np.zeros(self.free.nq)
        self.q_offset = np.zeros(self.free.nq)
        armature = np.zeros(self.free.nv)
        for i in range(1, self.free.njoints):
            jf, jm = self.free.joints[i], model.model.joints[model.model.getJointId(self.free.names[i])]
            scale, offset = 1.0, 0.0
            if jm.nv == 0:
                mimic = jm.extract()
                scale, offset = mimic.scaling, mimic.offset
            else:
                armature[jf.idx_v] = model.model.armature[jm.idx_v]
            self.G[jf.idx_v, jm.idx_v] = scale
            self.q_src[jf.idx_q], self.q_scale[jf.idx_q], self.q_offset[jf.idx_q] = jm.idx_q, scale, offset
        self.free.armature[:] = armature
        # dtau/dqdd is M; some Pinocchio versions fill only its upper triangle: find out once
        probe = pin.neutral(self.free)
        M = pin.computeRNEADerivatives(self.free, self.data, probe, np.zeros(self.free.nv), np.zeros(self.free.nv))[2]
        self.upper_only = not np.allclose(M, M.T)

    def _lift(self, Q: np.ndarray, V: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.q_scale * Q[:, self.q_src] + self.q_offset, V @ self.G.T, A @ self.G.T

    def tau(self, Q: np.ndarray, V: np.ndarray, A: np.ndarray) -> np.ndarray:
        """(N, n) joint torques along samples (N, n) of q, qd, qdd."""
        Qf, Vf, Af = self._lift(Q, V, A)
        out = np.empty((len(Q), self.free.nv))
        for k in range(len(Q)):
            out[k] = pin.rnea(self.free, self.data, Qf[k], Vf[k], Af[k])
        return out @ self.G

    def tau_and_derivatives(self, Q: np.ndarray, V: np.ndarray,
                            A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """tau (N, n) and dtau/dq, dtau/dqd, dtau/dqdd (N, n, n)."""
        Qf, Vf, Af = self._lift(Q, V, A)
        N, nf = len(Q), self.free.nv
        tau = np.empty((N, nf))
        D = np.empty((3, N, nf, nf))
        for k in range(N):
            dq, dv, da = pin.computeRNEADerivatives(self.free, self.data, Qf[k], Vf[k], Af[k])
            tau[k], D[0, k], D[1, k], D[2, k] = self.data.tau, dq, dv, da
        if self.upper_only:
            D[2] = np.triu(D[2]) + np.swapaxes(np.triu(D[2], 1), 1, 2)
        G = self.G
        D = (G.T @ D) @ G
        return tau @ G, D[0], D[1], D[2]


@dataclass
class _Context:
    dyn: _Dynamics
    optimised: np.ndarray         # bool per joint: revolute joints carry free coefficients
    servos: np.ndarray            # servos per joint, for the copper losses


_CONTEXTS: weakref.WeakKeyDictionary[RobotModel, _Context] = weakref.WeakKeyDictionary()


def _context(model: RobotModel) -> _Context:
    ctx = _CONTEXTS.get(model)
    if ctx is None:
        kinds = {j.name: j.type for j in urdf_joints(model.urdf_path)}
        ctx = _Context(_Dynamics(model), np.array([kinds[n] != "prismatic" for n in model.joint_names]),
                       servo_counts(model))
        _CONTEXTS[model] = ctx
    return ctx


# --- results ---
@dataclass
class Verification:
    """The check of a finished trajectory against the limits (not the solver's tightened ones)."""
    ok: bool
    worst: dict[str, float]          # limit -> largest |value| / limit (position: overshoot, rad)
    violations: list[str]            # one line per joint and limit that is exceeded
    torque_points: int               # how many samples the torques were checked on


@dataclass
class EnergyTrajectory:
    """A rest-to-rest move: q_j(s) = q0_j + dq_j P(s) + w_j . psi(s), s = t / tf_s."""
    joint_names: list[str]
    q0: np.ndarray
    q1: np.ndarray
    tf_s: float
    w: np.ndarray                    # (n, 2) free coefficients, rad, in the psi basis
    objective: str
    measures: EnergyMeasures         # on the verification grid, exact (unsmoothed)
    verification: Verification
    peak_velocity: np.ndarray        # rad/s per joint, exact
    peak_torque: np.ndarray          # N m per joint, on the verification grid
    solve_time_s: float
    iterations: int                  # SLSQP iterations over all rounds
    rounds: int                      # solves: the first, then one per set of added constraint points
    converged: bool                  # SLSQP reported success (else the best verified point was kept)
    message: str

    @property
    def s_coefficients(self) -> np.ndarray:
        """(n, 8) ascending coefficients of q_j in s = t / tf."""
        return _coefficients(self.q0, self.q1 - self.q0, self.w)

    @property
    def t_coefficients(self) -> np.ndarray:
        """(n, 8) ascending coefficients of q_j in t: the thesis's h, g, f, e, d, c, then x_t6, x_t7."""
        c_t: np.ndarray = self.s_coefficients / self.tf_s ** np.arange(8)
        return c_t

    @property
    def thesis_coefficients(self) -> np.ndarray:
        """(n, 2): (coefficient of t^7, of t^6) per joint, the thesis's (x1, x2), (x3, x4), ..."""
        c = self.t_coefficients
        return np.stack([c[:, 7], c[:, 6]], axis=1)

    def sample(self, t_s: np.ndarray | float, order: int = 2) -> list[np.ndarray]:
        """[q, qd, qdd (, jerk)] at times t_s (clipped to [0, tf]): each (N, n), or (n,) for a scalar t."""
        scalar = np.ndim(t_s) == 0
        s = np.clip(np.atleast_1d(np.asarray(t_s, float)) / self.tf_s, 0.0, 1.0)
        M = _powers(s, order)
        c = self.s_coefficients
        out = [(M[r] @ c.T) / self.tf_s ** r for r in range(order + 1)]
        return [o[0] for o in out] if scalar else out


# --- constraints linear in w: positions, velocities, accelerations, jerks ---
def _position_bounds(j: int, q0: np.ndarray, q1: np.ndarray, limits: EnergyLimits) -> tuple[float, float]:
    """(lo, hi) for joint j's position: its limits, not tighter than the ends."""
    return min(limits.lower[j], q0[j], q1[j]), max(limits.upper[j], q0[j], q1[j])


def _kinematic_bounds(j: int, r: int, q0: np.ndarray, q1: np.ndarray, limits: EnergyLimits,
                      margin: float) -> tuple[float, float] | None:
    """(lo, hi) for the r-th time derivative of joint j (r = 0: positions, not tighter than the ends)."""
    if r == 0:
        return _position_bounds(j, q0, q1, limits)
    lim = (limits.velocity, limits.acceleration, limits.jerk)[r - 1]
    if lim is None:
        return None
    return -lim[j] * (1 - margin), lim[j] * (1 - margin)


def _linear_rows(q0: np.ndarray, q1: np.ndarray, tf: float, limits: EnergyLimits, opt: EnergyOptions,
                 free: np.ndarray, points: dict[tuple[int, int], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """A x <= b for the free joints: each (joint, r) at its points s, r = 0..3, and r = -1 for the
    monotone rows; plus the end rows that the points cannot see (see below)."""
    dq = q1 - q0
    nf = len(free)
    rows, rhs = [], []

    def add(col: int, Psi: np.ndarray, bound: np.ndarray) -> None:
        A = np.zeros((len(Psi), 2 * nf))
        A[:, 2 * col:2 * col + 2] = Psi
        rows.append(A)
        rhs.append(bound)

    for col, j in enumerate(free):
        for r in range(4):
            s = points.get((j, r))
            b = _kinematic_bounds(j, r, q0, q1, limits, opt.kinematic_margin)
            if s is None or len(s) == 0 or b is None:
                continue
            g = _Grid.at(s)
            scale = tf ** r
            base = (g.P[r] * dq[j] + (q0[j] if r == 0 else 0.0)) / scale
            # positions keep `position_margin` inside mid-move, fading as 64 s^3 (1-s)^3 towards the
            # ends, which may lie on a limit (a start on a limit is valid)
            shrink = opt.position_margin * g.Psi[0][:, 0] if r == 0 else 0.0
            add(col, g.Psi[r] / scale, b[1] - shrink - base)
            add(col, -g.Psi[r] / scale, -b[0] - shrink + base)
        sgn = np.sign(dq[j])
        if opt.monotone and sgn != 0:
            # sign(dq) q'(s) >= mu |dq| P'(s): at least a fraction mu of the quintic's speed, a margin
            # that fades towards the ends like the speed itself
            keep = (1 - opt.monotone_margin) * abs(dq[j])
            s = points.get((j, -1))
            if s is not None and len(s):
                g = _Grid.at(s)
                add(col, -sgn * g.Psi[1], keep * g.P[1])
            # near an end q' ~ q'''(end) (s - end)^2 / 2: the sign of q''' there must agree with dq
            add(col, -sgn * _ENDS.Psi[3], keep * _ENDS.P[3])
        # An end on a position limit: there q - q_end ~ q'''(end) (s - end)^3 / 6, so q''' at that end
        # must point inwards, which no point of a grid between the ends can see.
        for e, q_end, side in ((0, q0[j], 1.0), (1, q1[j], -1.0)):
            for bound, inward in ((limits.upper[j], -1.0), (limits.lower[j], 1.0)):
                if abs(q_end - bound) <= opt.position_margin:
                    k = inward * side            # need k q'''(end) >= 0
                    add(col, -k * _ENDS.Psi[3][e:e + 1], np.array([k * _ENDS.P[3][e] * dq[j]]))
    if not rows:
        return np.zeros((0, 2 * nf)), np.zeros(0)
    return np.vstack(rows), np.concatenate(rhs)


# --- the problem at one tf ---
class _Problem:
    """Objective and torque constraints of one solve, with exact gradients, cached per x."""

    def __init__(self, ctx: _Context, q0: np.ndarray, q1: np.ndarray, tf: float, limits: EnergyLimits,
                 opt: EnergyOptions, free: np.ndarray, nodes: int, extra_s: np.ndarray, eps: float):
        self.ctx, self.q0, self.q1, self.dq, self.tf, self.opt = ctx, q0, q1, q1 - q0, tf, opt
        self.n, self.free = len(q0), free
        g, self.wq = _gauss(nodes)
        self.n_obj = len(g.s)
        self.g = _Grid.at(np.concatenate([g.s, extra_s]))       # Gauss nodes, then the added torque points
        self.copper = opt.electrics.copper_coefficient(ctx.servos)
        self.tau_max = limits.effort * (1 - opt.torque_margin)
        self.eps = eps
        self.mask_hi = self.mask_lo = np.zeros((len(self.g.s), self.n), bool)
        self._x: np.ndarray | None = None
        self._cached: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def W(self, x: np.ndarray) -> np.ndarray:
        W = np.zeros((self.n, 2))
        W[self.free] = x.reshape(-1, 2)
        return W

    def _eval(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(qd, tau, dtau/dw) at the points, for the coefficients x."""
        if self._x is not None and self._cached is not None and np.array_equal(x, self._x):
            return self._cached
        W, g, tf = self.W(x), self.g, self.tf
        # q, qd, qdd at the points: d^r/dt^r = d^r/ds^r / tf^r
        Q = np.outer(g.P[0], self.dq) + g.Psi[0] @ W.T + self.q0
        V = (np.outer(g.P[1], self.dq) + g.Psi[1] @ W.T) / tf
        A = (np.outer(g.P[2], self.dq) + g.Psi[2] @ W.T) / tf ** 2
        tau, Dq, Dv, Da = self.ctx.dyn.tau_and_derivatives(Q, V, A)
        f = self.free
        # the chain rule through the basis: dtau[k, i] / dw[j, m] for the free joints j, (N, n, nf, 2)
        J = (Dq[:, :, f, None] * g.Psi[0][:, None, None, :]
             + Dv[:, :, f, None] * (g.Psi[1][:, None, None, :] / tf)
             + Da[:, :, f, None] * (g.Psi[2][:, None, None, :] / tf ** 2))
        self._x, self._cached = x.copy(), (V, tau, J)
        return V, tau, J

    def integrand(self, V: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Power per joint as the objective counts it, and its derivatives in tau and qd."""
        obj = self.opt.objective
        p = tau * V
        if obj == "net_work":
            return p, V, tau
        x = p + self.copper * tau * tau if obj == "electrical" else p
        dx_tau = V + 2 * self.copper * tau if obj == "electrical" else V
        root = np.sqrt(x * x + self.eps * self.eps)
        dphi = (1 + x / root) / 2
        return (x + root) / 2, dphi * dx_tau, dphi * tau

    def objective(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """The energy integral on the Gauss nodes and its exact gradient in x."""
        V, tau, J = self._eval(x)
        n = self.n_obj
        phi, d_tau, d_v = self.integrand(V[:n], tau[:n])
        wt = self.wq * self.tf
        grad = np.tensordot(wt[:, None] * d_tau, J[:n], axes=([0, 1], [0, 1]))
        grad += (wt[:, None] * d_v[:, self.free]).T @ self.g.Psi[1][:n] / self.tf
        return float(wt @ phi.sum(axis=1)), grad.reshape(-1)

    def select_torque_rows(self, x: np.ndarray, fraction: float = 0.5) -> None:
        """Keep the torque rows that are within reach of their limit; SLSQP's cost grows with the rows."""
        _, tau, _ = self._eval(x)
        near = fraction * self.tau_max
        extra = np.zeros(len(self.g.s), bool)
        extra[self.n_obj:] = True
        self.mask_hi = (tau > near) | extra[:, None]
        self.mask_lo = (tau < -near) | extra[:, None]

    def torque_constraints(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """c(x) >= 0 and its Jacobian: tau_max - tau and tau_max + tau on the selected rows."""
        _, tau, J = self._eval(x)
        tm = np.broadcast_to(self.tau_max, tau.shape)
        Jf = J.reshape(tau.shape[0], tau.shape[1], -1)
        c = np.concatenate([(tm - tau)[self.mask_hi], (tm + tau)[self.mask_lo]])
        jac = np.vstack([-Jf[self.mask_hi], Jf[self.mask_lo]])
        return c, jac


# what _inspect finds: the Verification, the cuts (joint, r, s), the torque cuts s, the peak velocities
# and torques per joint, and the samples t, qd, tau
_Inspection = tuple[Verification, list[tuple[int, int, float]], list[float], np.ndarray, np.ndarray, np.ndarray,
                    np.ndarray, np.ndarray]


def _inspect(ctx: _Context, names: list[str], q0: np.ndarray, q1: np.ndarray, tf: float, W: np.ndarray,
             limits: EnergyLimits, opt: EnergyOptions, n_fine: int) -> _Inspection:
    """Check a trajectory: exact kinematic extrema, torques on n_fine + 1 uniform samples (ends included).

    Returns the Verification against the real limits, the cuts (points where the solver's own,
    tightened limits are exceeded: (joint, r, s) and torque s), and the samples for the measures.
    """
    dq = q1 - q0
    c = _coefficients(q0, dq, W)
    n = len(q0)
    derivs = [c]
    for _ in range(3):
        derivs.append(derivs[-1] @ _DER.T)
    allc = np.concatenate(derivs)
    mins, _, maxs, _ = (x.reshape(4, n) for x in _extrema_batch(allc))
    loc_row, loc_s, loc_v, loc_kind = _local_extrema(allc)
    worst = {"position": 0.0, "velocity": 0.0, "acceleration": 0.0, "jerk": 0.0, "torque": 0.0}
    bad: list[str] = []
    cuts: list[tuple[int, int, float]] = []
    peak_v = np.maximum(-mins[1], maxs[1]) / tf
    for j, name in enumerate(names):
        if opt.monotone and dq[j] != 0:
            back = (-mins[1, j]) if dq[j] > 0 else maxs[1, j]
            if back > 1e-12 * abs(dq[j]):
                bad.append(f"{name} moves against its direction at {back / tf:.2e} rad/s")
            # cut where sign(dq) q' uses more than half of its margin mu |dq| P'
            # (at the ends q' = 0 and the margin is 0: the end rows look after them)
            sel = (loc_row == n + j) & (loc_kind == (-1.0 if dq[j] > 0 else 1.0)) & (loc_s > 1e-6) & (loc_s < 1 - 1e-6)
            ss = loc_s[sel]
            slack = np.sign(dq[j]) * loc_v[sel] - 0.5 * opt.monotone_margin * abs(dq[j]) * 30 * ss ** 2 * (1 - ss) ** 2
            cuts += [(j, -1, float(x)) for x in ss[slack < -1e-12 * abs(dq[j])]]
        for r in range(4):
            strict = _kinematic_bounds(j, r, q0, q1, limits, 0.0)
            tight = _kinematic_bounds(j, r, q0, q1, limits, opt.kinematic_margin)
            if strict is None or tight is None:   # both or neither: the limit is not given
                continue
            lo_v, hi_v = mins[r, j] / tf ** r, maxs[r, j] / tf ** r
            what = ("position", "velocity", "acceleration", "jerk")[r]
            # a cut where more than half the margin between the solver's bound and the real one is used
            if r == 0:
                over = max(hi_v - strict[1], strict[0] - lo_v, 0.0)
                worst[what] = max(worst[what], over)
                if over > 1e-12:
                    bad.append(f"{name} position reaches [{lo_v:.4f}, {hi_v:.4f}] outside "
                               f"[{limits.lower[j]:.4f}, {limits.upper[j]:.4f}]")
                sel = loc_row == j
                ss, vv, kk = loc_s[sel], loc_v[sel], loc_kind[sel]
                half = 0.5 * opt.position_margin * 64 * ss ** 3 * (1 - ss) ** 3
                hit = np.where(kk > 0, vv > strict[1] - half + 1e-13, vv < strict[0] + half - 1e-13)
                cuts += [(j, 0, float(x)) for x in ss[hit]]
                continue
            peak = max(-lo_v, hi_v)
            worst[what] = max(worst[what], peak / strict[1] if strict[1] > 0 else math.inf * (peak > 0))
            if peak > strict[1] * (1 + 1e-12):
                bad.append(f"{name} {what} {peak:.4f} exceeds {strict[1]:.4f}")
            sel = loc_row == r * n + j
            hit = np.abs(loc_v[sel]) / tf ** r > (tight[1] + strict[1]) / 2
            cuts += [(j, r, float(x)) for x in loc_s[sel][hit]]
    t = np.linspace(0.0, tf, n_fine + 1)
    M = _powers(t / tf, 2)
    Q, V, A = [(M[r] @ c.T) / tf ** r for r in range(3)]
    tau = ctx.dyn.tau(Q, V, A)
    peak_tau = np.abs(tau).max(axis=0)
    ratio = peak_tau / limits.effort
    worst["torque"] = float(ratio.max())
    for j in np.flatnonzero(ratio > 1).tolist():
        bad.append(f"{names[j]} torque {peak_tau[j]:.4f} N m exceeds {limits.effort[j]:.4f}")
    halfway = limits.effort * (1 - opt.torque_margin / 2)
    tau_cuts = [float(t[np.argmax(np.abs(tau[:, j]))] / tf) for j in np.flatnonzero(peak_tau > halfway)]
    return Verification(not bad, worst, bad, len(t)), cuts, tau_cuts, peak_v, peak_tau, t, V, tau


def check_endpoints(model: RobotModel, q0: np.ndarray, q1: np.ndarray, limits: EnergyLimits) -> None:
    """PlanningError naming every joint whose start or target is outside the limits or cannot be held."""
    label = " (the thesis's limits)" if "thesis" in limits.names else ""
    for q, what in ((q0, "start"), (q1, "target")):
        if len(q) != model.nv or not np.all(np.isfinite(q)):
            raise PlanningError(f"{what}: expected {model.nv} finite positions for {model.joint_names}, got {list(q)}")
        bad = limits.position_violations(q, model.joint_names)
        if bad:
            raise PlanningError(f"{what}{label}: " + "; ".join(bad))
    ctx = _context(model)
    for q, what in ((q0, "start"), (q1, "target")):
        g = ctx.dyn.tau(q[None], np.zeros((1, model.nv)), np.zeros((1, model.nv)))[0]
        over = np.flatnonzero(np.abs(g) > limits.effort)
        if len(over):
            raise PlanningError(f"{what}: holding it needs " + "; ".join(
                f"{model.joint_names[j]} {abs(g[j]):.3f} N m, above its {limits.effort[j]:.3f}" for j in over)
                + "; no duration helps")


# --- the thesis's Table 4 move, in the model's joint angles ---
TABLE4_Q0_THESIS_RAD = (0.7071, 1.7071, 1.7071, 1.7071, 1.7071)   # thesis Table 4, its q_1 .. q_5
TABLE4_Q1_THESIS_RAD = (1.7070, 1.2217, 1.2217, 1.2217, 1.2217)


@dataclass(frozen=True)
class ThesisMove:
    """A move given in the thesis's joint angles, as the model runs it."""
    q0_thesis: np.ndarray            # (5,) the thesis's angles
    q1_thesis: np.ndarray
    q0_mapped: np.ndarray            # (nv,) through THESIS_TO_URDF; other joints from `rest`
    q1_mapped: np.ndarray
    q0: np.ndarray                   # the mapped poses clamped onto the limits: the move that is run
    q1: np.ndarray
    violations: dict[str, list[str]]  # "start" / "target": the mapped pose's joints outside the limits
    clamped: list[str]               # what the clamp moved, in the model's and the thesis's angles


def thesis_move(model: RobotModel, q0_thesis: np.ndarray, q1_thesis: np.ndarray, rest: np.ndarray,
                limits: EnergyLimits) -> ThesisMove:
    """The thesis's move through THESIS_TO_URDF, each joint outside `limits` named and clamped onto them.

    `rest` is a model vector for the joints the thesis does not have (the gripper)."""
    idx = [model.index[n] for n in THESIS_TO_URDF.joint_names]
    mapped, clamped, violations, notes = [], [], {}, []
    for what, qt in (("start", q0_thesis), ("target", q1_thesis)):
        q = np.array(rest, float)
        q[idx] = THESIS_TO_URDF.to_model(qt)
        c = np.clip(q, limits.lower, limits.upper)
        violations[what] = limits.position_violations(q, model.joint_names)
        ct = THESIS_TO_URDF.from_model(c[idx])
        for k, i in enumerate(idx):
            if c[i] != q[i]:
                notes.append(f"{what} {model.joint_names[i]}: {q[i]:.4f} -> {c[i]:.4f} rad "
                             f"(the thesis's q{k + 1} {qt[k]:.4f} -> {ct[k]:.4f})")
        mapped.append(q)
        clamped.append(c)
    return ThesisMove(np.asarray(q0_thesis, float), np.asarray(q1_thesis, float), mapped[0], mapped[1],
                      clamped[0], clamped[1], violations, notes)


def thesis_table6_samples(q0_thesis: np.ndarray, q1_thesis: np.ndarray, tf_s: float, x: npt.ArrayLike,
                          t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, qd, qdd) at times t_s, (N, 5) in the model's angles, of the thesis's own trajectory: Table 6's
    free coefficients x = (x1, ..., x10) (t^7 and t^6 of joints 1..5, in the thesis's angles) with the
    rest from the boundary conditions, mapped through THESIS_TO_URDF. Exact derivatives."""
    x = np.asarray(x, float).reshape(5, 2)
    q0, dq = np.asarray(q0_thesis, float), np.asarray(q1_thesis, float) - np.asarray(q0_thesis, float)
    beta = -x[:, 0] * tf_s ** 7                          # x_t7 = -beta / tf^7, x_t6 = (3 beta - alpha) / tf^6
    alpha = 3 * beta - x[:, 1] * tf_s ** 6
    c = q0[:, None] * np.eye(8)[0] + dq[:, None] * _P + alpha[:, None] * _B + beta[:, None] * np.roll(_B, 1)
    s = np.asarray(t_s, float) / tf_s
    out = []
    for r in range(3):
        out.append(_PP.polyval(s, c.T).T / tf_s ** r * np.asarray(THESIS_TO_URDF.sign))
        c = c @ _DER.T
    out[0] = out[0] + np.asarray(THESIS_TO_URDF.offset_rad)
    return out[0], out[1], out[2]


@dataclass(frozen=True)
class TfBound:
    tf_s: float        # the shortest duration the limits allow, rounded up to the millisecond
    joint: str         # the joint that needs it
    constraint: str    # velocity | acceleration | jerk (or several joined by /) | torque
    # free coefficients (n, 2) that meet every kinematic limit at tf_s: a feasible start for the solver
    shapes: np.ndarray | None = field(default=None, compare=False, repr=False)


_QUINTIC_PEAKS = (15 / 8, 10 / math.sqrt(3), 60.0)   # max |P'|, |P''|, |P'''| of the unit quintic


_SHAPE_GRID = _Grid.at(np.linspace(0, 1, 257))


def _best_shapes(k: dict[int, float], monotone_margin: float | None, keep: int = 4) -> np.ndarray:
    """The unit shapes u (P + u . psi) with the smallest max_r (k_r A_r(u))^(1/r), best first, where
    A_r(u) = max_s |d^r/ds^r (P + u . psi)| sampled on 257 points: a grid search over u in
    [-0.3, 0.3]^2 refined four times around its best (the function is quasi-convex in u). With a
    monotone margin, shapes slower than that fraction of the quintic somewhere are left out."""
    g = _SHAPE_GRID
    roots: dict[int, Callable[[np.ndarray], np.ndarray]] = {1: lambda x: x, 2: np.sqrt, 3: np.cbrt}

    def score(U: np.ndarray) -> np.ndarray:
        F = np.zeros(len(U))
        for r, kr in k.items():
            F = np.maximum(F, roots[r](kr * np.abs(g.P[r][None, :] + U @ g.Psi[r].T).max(axis=1)))
        if monotone_margin is not None:
            slow = np.any(g.P[1][None, :] + U @ g.Psi[1].T < monotone_margin * g.P[1][None, :] - 1e-12, axis=1)
            ends = np.any(_ENDS.P[3][None, :] + U @ _ENDS.Psi[3].T < monotone_margin * _ENDS.P[3][None, :], axis=1)
            F[slow | ends] = np.inf
        return F

    centre, half = np.zeros(2), 0.3
    best = np.zeros((0, 2))
    for _ in range(5):
        axis = np.linspace(-half, half, 9)
        U = centre + np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
        F = score(U)
        order = np.argsort(F)
        best = U[order[:keep]]
        if not np.isfinite(F[order[0]]):
            break
        centre, half = U[order[0]], half / 4
    return best


def _kinematic_tf_min_impl(model: RobotModel, q0: np.ndarray, q1: np.ndarray, limits: EnergyLimits,
                           options: EnergyOptions) -> TfBound:
    """Joint by joint: for one limit r the shortest tf of a joint is (|dq| A_r(u) / L_r)^(1/r), A_r(u) = max |d^r/ds^r|
    of the unit shape P + u . psi; with several, the u that minimises the largest of them. u comes
    from a refined grid search and the tf is then computed exactly for it, so the bound is feasible
    and within a fraction of a percent of the best the family allows. Prismatic joints: the quintic,
    in closed form.
    """
    ctx = _context(model)
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    dq = q1 - q0
    m = 1 - options.kinematic_margin
    names = ("velocity", "acceleration", "jerk")
    lims = [(r, lim) for r, lim in ((1, limits.velocity), (2, limits.acceleration), (3, limits.jerk)) if lim is not None]
    best = TfBound(0.0, model.joint_names[0], "velocity")
    shapes = np.zeros((model.nv, 2))
    for j in np.flatnonzero(dq != 0).tolist():
        k = {r: abs(dq[j]) / (lim[j] * m) for r, lim in lims}

        def tf_of(peaks: dict[int, float]) -> tuple[float, str]:
            t = {r: (k[r] * peaks[r]) ** (1 / r) for r in k}
            top = max(t.values())
            return top, "/".join(names[r - 1] for r in sorted(t) if t[r] >= top * (1 - 1e-3))

        tf, what = tf_of({r: _QUINTIC_PEAKS[r - 1] for r in k})        # the quintic: always a candidate
        if ctx.optimised[j]:
            for u in _best_shapes(k, options.monotone_margin if options.monotone else None):
                c = _P + u @ PSI
                rows = [c @ _DER.T, c @ (_DER @ _DER).T, c @ (_DER @ _DER @ _DER).T]
                mins, _, maxs, _ = _extrema_batch(np.array(rows))
                t_u, what_u = tf_of({r: max(-mins[r - 1], maxs[r - 1]) for r in k})
                if t_u < tf and _joint_ok(j, u * dq[j], q0, q1, t_u * (1 + 1e-9), limits, options):
                    tf, what = t_u, what_u
                    shapes[j] = u * dq[j]
                    break
        if tf > best.tf_s:
            best = TfBound(tf, model.joint_names[j], what)
    return replace(best, tf_s=math.ceil(best.tf_s * 1000 - 1e-6) / 1000, shapes=shapes)


def _joint_ok(j: int, wj: np.ndarray, q0: np.ndarray, q1: np.ndarray, tf: float, limits: EnergyLimits,
              opt: EnergyOptions) -> bool:
    """Does joint j with free coefficients wj meet its (tightened) kinematic limits at tf, exactly?"""
    dq = q1[j] - q0[j]
    d = dq * _P + np.asarray(wj) @ PSI
    d[0] += q0[j]
    rows = [d]
    for _ in range(3):
        rows.append(_DER @ rows[-1])
    mins, _, maxs, _ = _extrema_batch(np.array(rows))
    if opt.monotone and dq != 0 and (mins[1] if dq > 0 else -maxs[1]) < -1e-12:
        return False
    for r in range(4):
        b = _kinematic_bounds(j, r, q0, q1, limits, opt.kinematic_margin)
        lo_v, hi_v = mins[r] / tf ** r, maxs[r] / tf ** r
        if b is not None and (lo_v < b[0] * (1 + 1e-9) - 1e-12 or hi_v > b[1] * (1 + 1e-9) + 1e-12):
            return False
    return True


def _free_joints(ctx: _Context, q0: np.ndarray, q1: np.ndarray, limits: EnergyLimits, opt: EnergyOptions) -> np.ndarray:
    dq = q1 - q0
    free = ctx.optimised.copy()
    if opt.monotone:
        free &= dq != 0                 # a joint that does not move stays put
    at_bound = np.minimum(np.abs(q0 - limits.upper), np.abs(q0 - limits.lower)) <= opt.position_margin
    free &= ~((dq == 0) & at_bound)     # ... and so does one resting on a limit
    return np.flatnonzero(free)


def _kinematic_ranges(q0: np.ndarray, dq: np.ndarray, W: np.ndarray, tf: float) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) over the move of q, qd, qdd and jerk per joint, exactly: two (4, n) arrays."""
    c = _coefficients(q0, dq, W)
    derivs = [c]
    for _ in range(3):
        derivs.append(derivs[-1] @ _DER.T)
    mins, _, maxs, _ = _extrema_batch(np.concatenate(derivs))
    scale = (tf ** np.arange(4))[:, None]
    return mins.reshape(4, -1) / scale, maxs.reshape(4, -1) / scale


def _near_rows(q0: np.ndarray, q1: np.ndarray, W: np.ndarray, tf: float, limits: EnergyLimits, opt: EnergyOptions,
               free: np.ndarray) -> set[tuple[int, int]]:
    """The (joint, r) whose values come within reach of their bounds for these coefficients: only
    their grid rows go to SLSQP, whose cost grows with the rows (the cuts catch the others)."""
    dq = q1 - q0
    mins, maxs = _kinematic_ranges(q0, dq, W, tf)
    near: set[tuple[int, int]] = set()
    for j in free:
        lo, hi = _position_bounds(j, q0, q1, limits)
        if maxs[0, j] > hi - (1 - opt.row_reach) * 0.2 * (hi - lo) or mins[0, j] < lo + (1 - opt.row_reach) * 0.2 * (hi - lo):
            near.add((j, 0))
        for r in (1, 2, 3):
            b = _kinematic_bounds(j, r, q0, q1, limits, opt.kinematic_margin)
            if b is not None and max(-mins[r, j], maxs[r, j]) > opt.row_reach * b[1]:
                near.add((j, r))
        if opt.monotone and dq[j] != 0:
            # the quintic's speed profile is the reference: slower than half of it somewhere
            c = (dq[j] * _P + W[j] @ PSI) @ _DER.T
            ratio = np.sign(dq[j]) * _PP.polyval(_MID_S, c) / (abs(dq[j]) * _PP.polyval(_MID_S, _P @ _DER.T))
            if ratio.min() < 1 - opt.row_reach:
                near.add((j, -1))
    return near


@dataclass
class _Cuts:
    """Constraint points added by cutting planes, in s: they carry over between solves of one move."""
    points: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)   # (joint, r) -> s
    torque_s: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _solve(model: RobotModel, q0: np.ndarray, q1: np.ndarray, tf: float, limits: EnergyLimits,
           opt: EnergyOptions, warm_start: np.ndarray | None,
           cuts_in: _Cuts | None = None) -> tuple[EnergyTrajectory | None, list[str]]:
    """SLSQP, then cutting planes: each round adds the points where the exact check finds the
    solver's tightened limits exceeded and solves again from where it stopped. Returns the trajectory
    (verified against the real limits) or None with the violations of the last candidate.
    `cuts_in`, when given, seeds the points and collects the new ones (the tf search shares it)."""
    t_start = time.perf_counter()
    ctx = _context(model)
    names = list(model.joint_names)
    n = len(q0)
    free = _free_joints(ctx, q0, q1, limits, opt)
    n_fine = opt.verify_factor * opt.nodes
    grid = np.linspace(0, 1, opt.kinematic_grid + 2)[1:-1]
    memory = cuts_in if cuts_in is not None else _Cuts()
    cut_points = memory.points
    extra_s = memory.torque_s
    x = np.zeros(2 * len(free)) if warm_start is None else np.asarray(warm_start, float)[free].reshape(-1)

    def W_of(xx: np.ndarray) -> np.ndarray:
        W = np.zeros((n, 2))
        W[free] = xx.reshape(-1, 2)
        return W

    # smoothing width of max(., 0), relative to the power of the quintic so that it means the same
    # for a flick of the wrist and a sweep of the whole arm
    probe = _Problem(ctx, q0, q1, tf, limits, opt, free, opt.nodes, extra_s, 1.0)
    V0, tau0, _ = probe._eval(np.zeros(2 * len(free)))
    x_pow = tau0 * V0 + (probe.copper * tau0 ** 2 if opt.objective == "electrical" else 0)
    eps = opt.smoothing * float(np.sqrt(np.mean(x_pow ** 2))) + 1e-12
    iters, rounds, ok, msg = 0, 0, True, "nothing to optimise"
    inspected: tuple[np.ndarray, _Inspection] | None = None
    for rounds in range(1, opt.rounds + 1):   # noqa: B007 - the count of rounds run goes into the result
        if len(free) == 0:
            break
        near = _near_rows(q0, q1, W_of(x), tf, limits, opt, free)
        points = {key: np.concatenate([grid if key in near else np.zeros(0), cut_points.get(key, np.zeros(0))])
                  for key in set(near) | set(cut_points)}
        prob = _Problem(ctx, q0, q1, tf, limits, opt, free, opt.nodes, extra_s, eps)
        prob.select_torque_rows(x)
        A, b = _linear_rows(q0, q1, tf, limits, opt, free, points)
        f0, _ = prob.objective(x)
        scale = 1.0 / max(abs(f0), 1e-9)     # the objective is ~1 where the solve starts, whatever the move

        def fun(xx: np.ndarray, prob: _Problem = prob, scale: float = scale) -> tuple[float, np.ndarray]:
            v, g = prob.objective(xx)
            return v * scale, g * scale

        cons = []
        if len(b):
            cons.append({"type": "ineq", "fun": lambda xx, A=A, b=b: b - A @ xx, "jac": lambda xx, A=A: -A})
        if prob.mask_hi.any() or prob.mask_lo.any():
            cons.append({"type": "ineq", "fun": lambda xx, p=prob: p.torque_constraints(xx)[0],
                         "jac": lambda xx, p=prob: p.torque_constraints(xx)[1]})
        span = np.repeat(np.maximum(limits.upper - limits.lower, 1e-3)[free], 2)
        res = minimize(fun, x, jac=True, method="SLSQP", constraints=cons, bounds=list(zip(-4 * span, 4 * span)),
                       options={"maxiter": opt.max_iter, "ftol": opt.ftol})
        x, ok, msg = res.x, bool(res.success), str(res.message)
        iters += int(res.nit)
        inspected = (x.copy(), _inspect(ctx, names, q0, q1, tf, W_of(x), limits, opt, n_fine))
        _, cuts, tau_cuts, *_ = inspected[1]
        if not cuts and not tau_cuts:
            break
        for j, r, s in cuts:
            # a limit that binds over an interval (a joint resting on its position limit, a velocity
            # plateau) moves its worst point along: add the point's neighbours at once
            have = cut_points.get((j, r), np.zeros(0))
            new = np.clip(s + np.array([0.0, -1, 1, -2, 2]) * opt.cut_spread, 1e-6, 1 - 1e-6)
            cut_points[(j, r)] = np.append(have, [v for v in new if not np.any(np.abs(have - v) < 1e-9)])
        extra_s = np.append(extra_s, [s for s in tau_cuts if not np.any(np.abs(extra_s - s) < 1e-9)])
        memory.torque_s = extra_s
    # the solution; if it fails the check, the start (feasible by construction when it is the
    # kinematic bound's shape), then the quintic (x = 0)
    violations: list[str] = []
    x_start = np.zeros(2 * len(free)) if warm_start is None else np.asarray(warm_start, float)[free].reshape(-1)
    fallbacks = [(x, "")]
    if np.any(x_start != 0):
        fallbacks.append((x_start, "; kept the starting point, the optimum failed the check"))
    fallbacks.append((np.zeros_like(x), "; kept the quintic, the optimum failed the check"))
    for xc, note in fallbacks:
        if inspected is not None and np.array_equal(inspected[0], xc):
            result = inspected[1]
        else:
            result = _inspect(ctx, names, q0, q1, tf, W_of(xc), limits, opt, n_fine)
        ver, _, _, pv, pt, t, V, tau = result
        if ver.ok:
            meas = measure_energy(t, V, tau, opt.electrics.copper_coefficient(ctx.servos))
            return EnergyTrajectory(names, q0.copy(), q1.copy(), float(tf), W_of(xc), opt.objective, meas, ver, pv,
                                    pt, time.perf_counter() - t_start, iters, rounds, ok and not note, msg + note), []
        violations = violations or ver.violations
    return None, violations


def _solve_from(model: RobotModel, q0: np.ndarray, q1: np.ndarray, tf: float, limits: EnergyLimits,
                opt: EnergyOptions, starts: list[np.ndarray | None]) -> EnergyTrajectory | None:
    """The first start from which a solve passes the check. Near a torque limit SLSQP is local: the
    kinematic bound's shape and the quintic reach different sides of it."""
    for start in starts:
        traj, _ = _solve(model, q0, q1, tf, limits, opt, start)
        if traj is not None:
            return traj
    return None


def _bound_message(model: RobotModel, q0: np.ndarray, q1: np.ndarray, tf_s: float, kin: TfBound,
                   limits: EnergyLimits) -> str:
    j = model.index[kin.joint]
    lim = {"velocity": limits.velocity, "acceleration": limits.acceleration, "jerk": limits.jerk}.get(kin.constraint)
    what = f"its {kin.constraint} limit" + (f" {lim[j]:.3f}" if lim is not None else "s")
    return (f"duration {tf_s:.3f} s is too short: {kin.joint} cannot cover {abs(q1[j] - q0[j]):.4f} within {what}; "
            f"shortest feasible tf {kin.tf_s:.3f} s")


def _solve_impl(model: RobotModel, q0: np.ndarray, q1: np.ndarray, tf_s: float, limits: EnergyLimits | None,
                options: EnergyOptions, warm_start: np.ndarray | None) -> EnergyTrajectory:
    options.check()
    limits = limits or EnergyLimits.for_model(model)
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    check_endpoints(model, q0, q1, limits)
    if not (tf_s > 0 and math.isfinite(tf_s)):
        raise PlanningError(f"duration {tf_s} s must be a positive number of seconds")
    kin = _kinematic_tf_min_impl(model, q0, q1, limits, options)
    if tf_s < kin.tf_s - 1e-9:
        raise PlanningError(_bound_message(model, q0, q1, tf_s, kin, limits))
    traj = _solve_from(model, q0, q1, tf_s, limits, options, [warm_start] if warm_start is not None else [kin.shapes, None])
    if traj is None:
        # the kinematic limits allow tf_s, so the torques bind: find the shortest tf that works
        b = _shortest_tf_impl(model, q0, q1, limits, options, lower=tf_s)
        j = model.index[b.joint]
        raise PlanningError(f"duration {tf_s:.3f} s is too short for the torque limits: shortest feasible tf "
                            f"{b.tf_s:.3f} s ({b.joint} torque binds, limit {limits.effort[j]:.3f} N m)")
    return traj


def _shortest_tf_impl(model: RobotModel, q0: np.ndarray, q1: np.ndarray, limits: EnergyLimits | None,
                      options: EnergyOptions, lower: float) -> TfBound:
    limits = limits or EnergyLimits.for_model(model)
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    check_endpoints(model, q0, q1, limits)
    kin = _kinematic_tf_min_impl(model, q0, q1, limits, options)

    def feasible(tf: float) -> bool:
        return _solve_from(model, q0, q1, tf, limits, options, [kin.shapes, None]) is not None

    lo = max(kin.tf_s, lower)
    if lo > 0 and feasible(lo):
        return kin if lo == kin.tf_s else TfBound(lo, kin.joint, kin.constraint)
    hi = max(lo, 1e-3) * 1.25
    for _ in range(30):
        if feasible(hi):
            break
        lo, hi = hi, hi * 1.5
    else:
        raise PlanningError(f"no duration up to {hi:.1f} s keeps the torques inside the limits")
    while hi - lo > 1e-3:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
    # the joint whose torque binds hardest just below the bound (the quintic there, for the message)
    ctx = _context(model)
    c = _coefficients(q0, q1 - q0, np.zeros((len(q0), 2)))
    t = np.linspace(0, lo, 201)
    M = _powers(t / lo, 2)
    tau = ctx.dyn.tau(*[(M[r] @ c.T) / lo ** r for r in range(3)])
    joint = model.joint_names[int(np.argmax(np.abs(tau).max(axis=0) / limits.effort))]
    return TfBound(math.ceil(hi * 1000 - 1e-6) / 1000, joint, "torque")


# --- the duration, when the caller leaves it open ---
@dataclass(frozen=True)
class TfSearch:
    """How `plan` looks for the tf with the least energy, from the shortest feasible tf upwards."""
    step: float = 1.15               # tf grows by this factor while the energy falls ...
    span: float = 4.0                # ... up to span x the shortest tf
    refine: int = 2                  # golden-section steps inside the bracket found
    nodes: int = 10                  # Gauss nodes of the search's solves; the chosen tf is solved in full
    rounds: int = 3                  # ... and their cutting-plane rounds (a search point that fails is skipped)
    hold_duration_s: float = 1e-3    # the duration of a "move" to where the arm already is


def _plan_impl(model: RobotModel, q0: np.ndarray, q1: np.ndarray, limits: EnergyLimits | None,
               options: EnergyOptions, duration_s: float | None, search: TfSearch) -> EnergyTrajectory:
    options.check()
    limits = limits or EnergyLimits.for_model(model)
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    if duration_s is not None:
        return _solve_impl(model, q0, q1, duration_s, limits, options, None)
    check_endpoints(model, q0, q1, limits)
    t_start = time.perf_counter()
    if np.all(q1 == q0):     # a hold: every joint stays exactly where it is (monotone fixes them)
        return _solve_impl(model, q0, q1, search.hold_duration_s, limits, replace(options, monotone=True), None)
    kin = _kinematic_tf_min_impl(model, q0, q1, limits, options)
    lo = kin.tf_s
    coarse = replace(options, nodes=min(search.nodes, options.nodes), rounds=min(search.rounds, options.rounds))
    solved: dict[float, EnergyTrajectory] = {}
    memory = _Cuts()

    def energy(tf: float) -> float:
        tf = round(tf, 4)
        if tf not in solved:
            near = min(solved, key=lambda k: abs(k - tf), default=None)
            traj, _ = _solve(model, q0, q1, tf, limits, coarse, solved[near].w if near is not None else kin.shapes,
                             memory)
            if traj is None:
                return math.inf
            solved[tf] = traj
        return solved[tf].measures.get(options.objective)

    if not math.isfinite(energy(lo)):          # the torques bind before the kinematic limits do
        lo = _shortest_tf_impl(model, q0, q1, limits, coarse, lower=lo).tf_s
        solved.clear()
        energy(lo)
    # Holding the arm against gravity costs copper losses for as long as the move lasts, and
    # accelerating it costs more the shorter the move: the energy has one minimum, usually close to
    # the shortest tf. Walk up until it rises, then narrow that bracket by golden section.
    tfs, es = [lo], [energy(lo)]
    while tfs[-1] * search.step <= search.span * lo * (1 + 1e-9):
        tfs.append(tfs[-1] * search.step)
        es.append(energy(tfs[-1]))
        if es[-1] >= es[-2]:
            break
    k = int(np.argmin(es))
    left, right = tfs[max(k - 1, 0)], tfs[min(k + 1, len(tfs) - 1)]
    phi = (math.sqrt(5) - 1) / 2
    for _ in range(search.refine):
        c1, c2 = right - phi * (right - left), left + phi * (right - left)
        if energy(c1) <= energy(c2):
            right = c2
        else:
            left = c1
    best_tf = min(solved, key=lambda t: solved[t].measures.get(options.objective))
    final, _ = _solve(model, q0, q1, best_tf, limits, options, solved[best_tf].w, memory)
    if final is None:          # the coarse solve passed the same check: keep it rather than fail
        final = solved[best_tf]
    final.solve_time_s = time.perf_counter() - t_start
    return final


# --- entry points (each runs with one BLAS thread, see _blas_thread_setters) ---
def solve(model: RobotModel, q0: np.ndarray, q1: np.ndarray, tf_s: float, limits: EnergyLimits | None = None,
          options: EnergyOptions = EnergyOptions(), warm_start: np.ndarray | None = None) -> EnergyTrajectory:
    """The energy-optimal trajectory from q0 to q1 in exactly tf_s seconds, inside every limit.

    Raises PlanningError naming the binding constraint and the shortest feasible tf when there is none.
    `warm_start`: free coefficients (n, 2) to start from, e.g. the solution at a nearby tf.
    """
    with _one_blas_thread():
        return _solve_impl(model, q0, q1, tf_s, limits, options, warm_start)


def shortest_tf(model: RobotModel, q0: np.ndarray, q1: np.ndarray, limits: EnergyLimits | None = None,
                options: EnergyOptions = EnergyOptions(), lower: float = 0.0) -> TfBound:
    """The shortest tf (to 1 ms) with a trajectory inside every limit, torques included: the kinematic
    bound if a trajectory exists there, else a bisection on solves."""
    with _one_blas_thread():
        return _shortest_tf_impl(model, q0, q1, limits, options, lower)


def plan(model: RobotModel, q0: np.ndarray, q1: np.ndarray, limits: EnergyLimits | None = None,
         options: EnergyOptions = EnergyOptions(), duration_s: float | None = None,
         search: TfSearch | None = None) -> EnergyTrajectory:
    """`solve` at duration_s, or, without one, at the tf a short 1-D search finds cheapest in energy."""
    with _one_blas_thread():
        return _plan_impl(model, q0, q1, limits, options, duration_s, search or TfSearch())


def kinematic_tf_min(model: RobotModel, q0: np.ndarray, q1: np.ndarray, limits: EnergyLimits,
                     options: EnergyOptions = EnergyOptions()) -> TfBound:
    """The shortest tf at which every joint's polynomial can meet its velocity, acceleration and jerk
    limits and stay inside its positions (torques aside), rounded up to the millisecond."""
    with _one_blas_thread():
        return _kinematic_tf_min_impl(model, q0, q1, limits, options)


# --- the planner profile ---
PROFILE_OPTIONS = EnergyOptions(monotone=True)   # like the other profiles: no joint overshoots its target
START_TOLERANCE = 1e-3                           # rad (m): how far outside a limit a measured start may read


def energy_segment(model: RobotModel, q0: np.ndarray, q1: np.ndarray, lim: Limits, duration_s: float | None = None,
                   options: EnergyOptions = PROFILE_OPTIONS
                   ) -> tuple[float, Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """(duration, at(t) -> (q, qd, qdd)) for services.planner.core.plan_segment's "energy" profile:
    within the planner's velocity, acceleration and jerk bounds, the model's positions and efforts."""
    limits = EnergyLimits.for_model(model, lim=lim)
    # The start is where the arm was measured: a joint resting on its limit may read a hair beyond it.
    # Start from the limit then (the controller takes up the difference) rather than refuse the move.
    clipped = np.clip(q0, limits.lower, limits.upper)
    if np.all(np.abs(clipped - q0) <= START_TOLERANCE):
        q0 = clipped
    traj = plan(model, q0, q1, limits, options, duration_s)

    def at(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, v, a = traj.sample(float(t))
        return q, v, a

    return traj.tf_s, at


# --- the solver's functions, exposed for checking them (tests, diagnostics) ---
def objective_and_gradient(model: RobotModel, q0: np.ndarray, q1: np.ndarray, tf_s: float, w: np.ndarray,
                           options: EnergyOptions = EnergyOptions(), nodes: int | None = None,
                           smoothing_w: float = 1e-3) -> tuple[float, np.ndarray]:
    """The objective the solver minimises (Gauss nodes, max(., 0) smoothed with width smoothing_w)
    at free coefficients w (n, 2), and its analytic gradient (n, 2) (zero for prismatic joints)."""
    ctx = _context(model)
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    free = np.flatnonzero(ctx.optimised)
    prob = _Problem(ctx, q0, q1, tf_s, EnergyLimits.for_model(model), options, free, nodes or options.nodes,
                    np.zeros(0), smoothing_w)
    with _one_blas_thread():
        value, grad = prob.objective(np.asarray(w, float)[free].reshape(-1))
    out = np.zeros((model.nv, 2))
    out[free] = grad.reshape(-1, 2)
    return value, out


def torques_and_jacobian(model: RobotModel, q0: np.ndarray, q1: np.ndarray, tf_s: float, w: np.ndarray,
                         s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint torques (N, n) at s = t / tf along the trajectory with free coefficients w (n, 2), and
    their analytic derivatives d tau[k, i] / d w[j, m] (N, n, n, 2), as the torque constraints use them."""
    ctx = _context(model)
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    free = np.flatnonzero(ctx.optimised)
    prob = _Problem(ctx, q0, q1, tf_s, EnergyLimits.for_model(model), EnergyOptions(), free, 4,
                    np.asarray(s, float), 1.0)
    with _one_blas_thread():
        _, tau, J = prob._eval(np.asarray(w, float)[free].reshape(-1))
    full = np.zeros(tau.shape + (model.nv, 2))
    full[:, :, free] = J
    return tau[prob.n_obj:], full[prob.n_obj:]
