"""Control laws: the torque for one joint state and one reference point, and building a law by name.

Pure: arrays in, torques out; no bus, no clock (a law that needs time reads the state's stamp from
the reference). The built-in laws are named, with their settings types, in shared/laws.py (the one
table); each is built here as `Law(model, kp, kd, config, settings)`, its settings taken from the
configuration's `[controller.law_settings.<law>]`. Every law offers `torque(q_rad, v_rad_s, ref) ->
tau_nm`; `reset()` and `diagnostics()` are optional. Torques are returned unsaturated: the
controller clips them at the effort limits and reports the saturation.

Built in (tau in N m, gains as in shared.gains, e = q_d - q):
  ctc         tau = M(q) (qdd_d + Kd e' + Kp e) + C(q, q') q' + g(q)     (thesis eq. 3.20)
  pd          tau = M0 (Kp e + Kd e')     with M0 = diag M(q_home), so the gains mean the same
  pd_gravity  tau = M0 (Kp e + Kd e') + g(q)
  adaptive    Slotine-Li with the payload at the tool frame as the unknown (AdaptiveComputedTorque)

`controller.law` may also name a user's class, "package.module:Class" or "path/to/file.py:Class",
built as `Class(model, kp, kd, config)` (docs/control.md shows one); `make_law` resolves either and
says precisely what is missing.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import sys
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, Protocol, runtime_checkable

import numpy as np
import pinocchio as pin

from shared.config import ROOT, ConfigError, ControllerConfig
from shared.laws import LAWS, AdaptiveSettings, section
from shared.robot import RobotModel


@dataclass(slots=True)
class Sample:
    """A reference point: desired position, velocity and acceleration in the model's joint order."""
    q: np.ndarray        # rad or m
    qd: np.ndarray       # rad/s or m/s
    qdd: np.ndarray      # rad/s^2 or m/s^2
    stamp_ns: int = 0    # stamp of the joint state this reference answers (laws that integrate use it)


@runtime_checkable
class ControlLawLike(Protocol):
    """What the controller needs of a law; a user's class need not inherit anything."""

    def torque(self, q_rad: np.ndarray, v_rad_s: np.ndarray, ref: Sample) -> np.ndarray: ...


class ControlLaw:
    """Base class of the built-in laws (a user's law may subclass it for the defaults)."""

    def __init__(self, model: RobotModel, kp: np.ndarray, kd: np.ndarray, config: ControllerConfig | None = None,
                 settings: Any = None) -> None:
        """`settings`: the law's own (shared/laws.py); a user's law built with four arguments has none."""
        self.model = model
        self.kp, self.kd = np.asarray(kp, float), np.asarray(kd, float)   # 1/s^2, 1/s per joint
        self.config = config if config is not None else ControllerConfig()
        self.settings = settings

    def torque(self, q_rad: np.ndarray, v_rad_s: np.ndarray, ref: Sample) -> np.ndarray:
        """Unsaturated joint torques (N m, or N for prismatic joints) in the model's joint order."""
        raise NotImplementedError

    def reset(self) -> None:
        """The controller's time base broke (an abort, the arm's source left the bus): forget anything
        tied to the previous states' times. The default has nothing to forget."""

    def diagnostics(self) -> dict[str, str]:
        """Extra key/values for the controller's diagnostics (an estimate, a counter)."""
        return {}


def home_inertia(model: RobotModel) -> np.ndarray:
    """diag M(q) at q = 0 (clipped into the limits): scales the PD gains into torques so that Kp, Kd
    keep their computed-torque units (1/s^2, 1/s) and one preset serves every law."""
    return np.diag(model.mass_matrix(np.clip(np.zeros(model.nv), model.lower, model.upper))).copy()


class ComputedTorque(ControlLaw):
    """Thesis eq. 3.20: the arm becomes the linear error system e'' + Kd e' + Kp e = 0."""

    def torque(self, q_rad: np.ndarray, v_rad_s: np.ndarray, ref: Sample) -> np.ndarray:
        a = ref.qdd + self.kd * (ref.qd - v_rad_s) + self.kp * (ref.q - q_rad)
        # M(q) a + C(q, q') q' + g(q) in one recursive Newton-Euler pass (2 us, where crba and the
        # nonlinear terms take 10); tests/test_control_laws.py checks it against the Christoffel form
        return self.model.inverse_dynamics(q_rad, v_rad_s, a)


class PD(ControlLaw):
    """Independent joint PD, no model terms: gravity shows as a steady error."""

    def __init__(self, model: RobotModel, kp: np.ndarray, kd: np.ndarray, config: ControllerConfig | None = None,
                 settings: Any = None) -> None:
        super().__init__(model, kp, kd, config, settings)
        self.m0 = home_inertia(model)

    def torque(self, q_rad: np.ndarray, v_rad_s: np.ndarray, ref: Sample) -> np.ndarray:
        tau: np.ndarray = self.m0 * (self.kp * (ref.q - q_rad) + self.kd * (ref.qd - v_rad_s))
        return tau


class PDGravity(PD):
    """PD plus the model's gravity torque."""

    def torque(self, q_rad: np.ndarray, v_rad_s: np.ndarray, ref: Sample) -> np.ndarray:
        tau = super().torque(q_rad, v_rad_s, ref)
        tau += self.model.gravity(q_rad)
        return tau


def point_mass_parameters(com_m: np.ndarray) -> np.ndarray:
    """Pinocchio's 10 dynamic parameters (m, m c, inertia about the frame origin: xx xy yy xz yz zz)
    of a unit point mass at `com_m` in the frame."""
    c = np.asarray(com_m, float)
    inertia = float(c @ c) * np.eye(3) - np.outer(c, c)
    return np.array([1.0, *c, inertia[0, 0], inertia[0, 1], inertia[1, 1], inertia[0, 2], inertia[1, 2], inertia[2, 2]])


class AdaptiveComputedTorque(ControlLaw):
    """Slotine-Li adaptive control; the unknown is a payload held at the model's tool frame.

    With q~ = q - q_d (Slotine and Li's sign; the controller's e = -q~), s = q~' + Lambda q~,
    q_r' = q_d' - Lambda q~ and q_r'' = q_d'' - Lambda q~':

        tau          = M(q) q_r'' + C(q, q') q_r' + g(q) + Y(q, q', q_r', q_r'') theta^ - K_D s
        theta^'      = -Gamma Y^T s,   projected onto the bounds below

    M, C, g are the known arm. Y theta is the payload's share of the same expression, linear in its
    inertial parameters: theta = (m) with the centre of mass held at `com_m`, or, with
    `gamma_com > 0`, theta = (m, m c_x, m c_y, m c_z). Both treat the payload as a point
    mass: in the second, its inertia about the frame origin is taken at the nominal centre of mass
    (for a 50 g brick the neglected part is ~1e-6 kg m^2, beside ~1e-3 of servo armature). As always
    with adaptive control, the tracking error converges whatever the motion; the estimate converges
    to the true parameters only where the motion excites them (the mass does under gravity in any
    pose that is not upright; a centre of mass in three axes needs richer motion than one move).

    C is the Christoffel-symbol matrix (M' - 2C skew-symmetric, which the stability proof needs). RNEA
    gives R(u, a) = M a + h(u) + g with h(u) = C(q, u) u a symmetric quadratic form, so by polarisation
    C(q, v) w = (h(v + w) - h(v - w)) / 4, and two passes give the whole expression:
        (R(v + w, 2 a_r) - R'(v - w, -2 a_r)) / 4 = M a_r + C(q, v) w + g      (w = q_r')
    where R' is RNEA on a copy of the model whose gravity is -3 g. The payload's regressor rides along:
    after each pass Pinocchio's body regressor of the tool frame, mapped by the frame Jacobian.

    Gains: K_D = M0 Kd (M0 = diag M(q_home), as in pd) and, unless configured, Lambda = Kp / Kd, so
    K_D Lambda = M0 Kp: the feedback part is exactly pd's, and the preset names keep their meaning.

    The estimate is integrated (explicit Euler) over the time between state stamps; a step whose
    torque saturates does not adapt (the arm did not get that torque, so the error says nothing
    about theta), and a gap longer than `resume_gap_s` is not integrated across.
    """

    def __init__(self, model: RobotModel, kp: np.ndarray, kd: np.ndarray, config: ControllerConfig | None = None,
                 settings: AdaptiveSettings | None = None) -> None:
        """Without `settings`, those of the configuration's [controller.law_settings.adaptive]."""
        super().__init__(model, kp, kd, config)
        c: AdaptiveSettings = settings if settings is not None else self.config.settings(AdaptiveSettings)
        self.settings = c
        n, names = model.nv, model.joint_names
        key = f"{section('adaptive')}.lambda_per_s"
        if c.lambda_per_s:
            lam = np.array(c.lambda_per_s, float)
            if len(lam) != n:
                raise ConfigError(f"{key} has {len(lam)} values for the model's {n} joints {names}")
            where = key
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                lam = self.kp / self.kd
            where = f"Kp/Kd of the gains (set {key})"
        bad = [f"{names[i]} {lam[i]:g}" for i in range(n) if not (np.isfinite(lam[i]) and lam[i] > 0)]
        if bad:
            raise ConfigError(f"adaptive law: Lambda from {where} must be finite and > 0 for every joint: {bad}")
        self.lam = lam                           # 1/s
        self.k_d = home_inertia(model) * self.kd  # N m s/rad
        self.pin_model = model.model
        self.data = model.model.createData()     # our own: the model's data serves the other calls
        self.pin_model_3g = model.model.copy()   # gravity -3 g: the second polarisation pass
        self.pin_model_3g.gravity = pin.Motion(-3.0 * model.model.gravity.vector)
        self.data_3g = self.pin_model_3g.createData()
        self.frame_id = model.tool_frame_id
        frame = model.model.frames[self.frame_id]
        self.parent_joint, self.frame_placement = frame.parentJoint, frame.placement
        com0 = np.array(c.com_m, float)
        unit = point_mass_parameters(com0)
        self.estimate_com = c.gamma_com > 0
        mass_max, r = c.mass_max_kg, c.com_bound_m
        if self.estimate_com:
            # pi = B theta: mass column with the inertia of the nominal point, then m c directly
            self.basis = np.zeros((10, 4))
            self.basis[:, 0] = unit
            self.basis[1:4, 0] = 0.0
            self.basis[1:4, 1:4] = np.eye(3)
            self.gamma = np.array([c.gamma_mass] + [c.gamma_com] * 3)
        else:
            self.basis = unit[:, None]
            self.gamma = np.array([c.gamma_mass])
        self.mass_max_kg, self.com0_m, self.com_bound_m = mass_max, com0, r
        self.theta = np.zeros(len(self.gamma))   # no payload until the errors say otherwise
        self.max_dt_ns = int(self.config.resume_gap_s * 1e9)
        self._rate = np.zeros_like(self.theta)
        self._last_ns: int | None = None
        self._zero = np.zeros(n)
        self.effort_max = model.effort_max
        self.frozen_steps = 0                    # steps that did not adapt because the torque saturated
        self.regressor = np.zeros((n, len(self.theta)))   # Y of the last step (tests, plugins)

    @property
    def payload_mass_kg(self) -> float:
        return float(self.theta[0])

    @property
    def payload_com_m(self) -> np.ndarray:
        """The estimated centre of mass in the tool frame (the nominal one while m is ~0)."""
        if not self.estimate_com or self.theta[0] < 1e-6:
            return np.array(self.settings.com_m, float)
        com_m: np.ndarray = self.theta[1:4] / self.theta[0]
        return com_m

    def project(self) -> None:
        """Keep the estimate physical: m in [0, mass_max_kg] and, when the centre of mass is estimated,
        m c in [m (c0 - r), m (c0 + r)] (c within com_bound_m of the nominal c0).
        For the mass alone this is the Euclidean projection, which never moves the estimate away from
        any admissible value, so the Lyapunov argument survives it."""
        th = self.theta
        th[0] = min(max(th[0], 0.0), self.mass_max_kg)
        if self.estimate_com:
            np.clip(th[1:4], th[0] * (self.com0_m - self.com_bound_m), th[0] * (self.com0_m + self.com_bound_m),
                    out=th[1:4])

    def reset(self) -> None:
        # the payload is still there: keep the estimate, but do not integrate across the break
        self._last_ns = None
        self._rate[:] = 0.0

    def _pass(self, model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, a: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        """RNEA torque of the known arm and the payload's 6x10 body regressor, for one (v, a)."""
        tau = pin.rnea(model, data, q, v, a)
        X, j = self.frame_placement, self.parent_joint
        # pin.frameBodyRegressor refuses models with mimic joints; the frame's motion is unaffected
        # by the gripper's mimic finger, so the body regressor is built from it directly
        return tau, pin.bodyRegressor(X.actInv(data.v[j]), X.actInv(data.a_gf[j]))

    def torque(self, q_rad: np.ndarray, v_rad_s: np.ndarray, ref: Sample) -> np.ndarray:
        if self._last_ns is not None:
            dt_ns = ref.stamp_ns - self._last_ns
            if 0 < dt_ns <= self.max_dt_ns:
                self.theta += dt_ns * 1e-9 * self._rate
                self.project()
        self._last_ns = ref.stamp_ns
        q_err = q_rad - ref.q
        v_err = v_rad_s - ref.qd
        s = v_err + self.lam * q_err
        v_r = ref.qd - self.lam * q_err
        a_r = ref.qdd - self.lam * v_err
        a2 = 2.0 * a_r
        # 2 M a_r + h(v + w) + g, then -2 M a_r + h(v - w) - 3 g
        tau_p, phi_p = self._pass(self.pin_model, self.data, q_rad, v_rad_s + v_r, a2)
        tau_m, phi_m = self._pass(self.pin_model_3g, self.data_3g, q_rad, v_rad_s - v_r, -a2)
        jac = pin.computeFrameJacobian(self.pin_model, self.data, q_rad, self.frame_id, pin.LOCAL)
        self.regressor = jac.T @ (0.25 * (phi_p - phi_m) @ self.basis)
        tau: np.ndarray = 0.25 * (tau_p - tau_m) + self.regressor @ self.theta - self.k_d * s
        if np.any(np.abs(tau) > self.effort_max):
            self._rate[:] = 0.0
            self.frozen_steps += 1
        else:
            self._rate = -self.gamma * (self.regressor.T @ s)
        return tau

    def diagnostics(self) -> dict[str, str]:
        out = {"payload_mass_kg": f"{self.payload_mass_kg:.5f}", "adaptation_frozen_steps": str(self.frozen_steps)}
        if self.estimate_com:
            out["payload_com_m"] = " ".join(f"{x:.4f}" for x in self.payload_com_m)
        return out


def _import_file(spec: str, target: str) -> ModuleType:
    path = Path(target)
    if not path.is_absolute():
        path = ROOT / path
    if not path.is_file():
        raise ConfigError(f"controller.law {spec!r}: file {path} does not exist (paths are relative to the "
                          f"project root {ROOT}, or absolute)")
    # a name per file, so two users' my_controller.py do not collide in sys.modules
    name = f"mason_user_law_{path.stem}_{hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:8]}"
    if name in sys.modules:
        return sys.modules[name]
    mod_spec = importlib.util.spec_from_file_location(name, path)
    if mod_spec is None or mod_spec.loader is None:
        raise ConfigError(f"controller.law {spec!r}: {path} cannot be imported as Python source")
    module = importlib.util.module_from_spec(mod_spec)
    sys.modules[name] = module
    try:
        mod_spec.loader.exec_module(module)
    except Exception as exc:   # the user's code: whatever it raises, say where it came from
        del sys.modules[name]
        raise ConfigError(f"controller.law {spec!r}: importing {path} failed: {type(exc).__name__}: {exc}") from exc
    return module


def _import_module(spec: str, target: str) -> ModuleType:
    try:
        return importlib.import_module(target)
    except ModuleNotFoundError as exc:
        if exc.name is not None and (target == exc.name or target.startswith(exc.name + ".")):
            raise ConfigError(f"controller.law {spec!r}: no module named {exc.name!r} on the Python path "
                              f"(for a file, give its path ending in .py)") from None
        raise ConfigError(f"controller.law {spec!r}: importing {target} failed: {exc}") from exc
    except Exception as exc:   # the user's code: whatever it raises, say where it came from
        raise ConfigError(f"controller.law {spec!r}: importing {target} failed: {type(exc).__name__}: {exc}") from exc


def load_law_class(spec: str) -> type:
    """The class a "package.module:Class" or "path/to/file.py:Class" spec names, checked for `torque`."""
    target, sep, cls_name = spec.rpartition(":")
    if not sep or not target or not cls_name:
        raise ConfigError(f"controller.law {spec!r} is neither a built-in law {sorted(LAWS)} (shared/laws.py) nor "
                          f"'package.module:Class' or 'path/to/file.py:Class'")
    is_file = target.endswith(".py") or "/" in target or "\\" in target
    module = _import_file(spec, target) if is_file else _import_module(spec, target)
    cls = getattr(module, cls_name, None)
    if cls is None:
        found = sorted(n for n, v in vars(module).items() if inspect.isclass(v) and v.__module__ == module.__name__)
        raise ConfigError(f"controller.law {spec!r}: {target} has no {cls_name!r}; classes defined there: {found}")
    if not inspect.isclass(cls):
        raise ConfigError(f"controller.law {spec!r}: {cls_name} in {target} is a {type(cls).__name__}, not a class")
    torque = getattr(cls, "torque", None)
    if not callable(torque) or torque is ControlLaw.torque:
        raise ConfigError(f"controller.law {spec!r}: class {cls_name} has no torque(q_rad, v_rad_s, ref) method; "
                          f"a control law must define one (docs/control.md)")
    return cls


def make_law(spec: str, model: RobotModel, kp: np.ndarray, kd: np.ndarray,
             config: ControllerConfig | None = None) -> ControlLawLike:
    """The law `spec` names (a built-in name or a user's class), built for this model and these gains;
    a built-in law gets its settings from `config.law_settings`, a user's from `config.params`."""
    config = config if config is not None else ControllerConfig()
    builtin = LAWS.get(spec)
    cls = load_law_class(builtin.implementation if builtin is not None else spec)
    try:
        if builtin is not None:
            law = cls(model, kp, kd, config, config.law_settings[spec])
        else:
            law = cls(model, kp, kd, config)
    except ConfigError:
        raise
    except TypeError as exc:
        raise ConfigError(f"controller.law {spec!r}: {cls.__name__} must take (model, kp, kd, config): {exc}") from exc
    assert isinstance(law, ControlLawLike)   # load_law_class checked for torque()
    return law
