"""The control laws by name: the one table of built-in laws, each with its own typed settings.

A launch file selects a law with `controller.law` and sets its settings in
`[controller.law_settings.<law>]`; shared/config.py builds that table into the law's settings
dataclass on load, with the same checks as every other section. The implementations live in the
controller (services/controller/laws.py), named here as "module:Class" so that loading a
configuration never imports the controller. Adding a law: its settings dataclass and one `Law`
entry here, its class in the controller, a row in docs/control.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from shared.toml_config import ConfigError


def section(law: str) -> str:
    """Where a law's settings sit in a launch file, for error messages."""
    return f"controller.law_settings.{law}"


@dataclass
class CtcSettings:
    """Computed torque takes nothing but its gains (controller.gains)."""


@dataclass
class PDSettings:
    """PD takes nothing but its gains."""


@dataclass
class PDGravitySettings:
    """PD with gravity takes nothing but its gains."""


@dataclass
class AdaptiveSettings:
    """Slotine-Li, estimating a payload held at robot.tool_frame (docs/control.md)."""

    # 1/s per joint, s = q~' + Lambda q~; empty: Kp/Kd of the gains, so the PD part equals pd's
    lambda_per_s: list[float] = field(default_factory=list)
    # kg^2/(N m): how fast the payload mass estimate follows the errors (1.0: a 50 g brick is learnt
    # to within 10 % in about 2.5 s with the kp2 gains; docs/control.md)
    gamma_mass: float = 1.0
    # kg^2 m^2/(N m): the same for its first moment m c; 0 keeps the centre of mass at com_m
    gamma_com: float = 0.0
    mass_max_kg: float = 0.2             # the mass estimate is kept within [0, this] (projection)
    # m, the payload's nominal centre of mass in robot.tool_frame (0: between the finger pads)
    com_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    com_bound_m: float = 0.05            # with gamma_com > 0: c is kept within this of com_m, per axis

    def check_at(self, where: str) -> None:
        for name in ("gamma_mass", "gamma_com", "com_bound_m"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ConfigError(f"{where}.{name} must be finite and >= 0, not {value}")
        if not (self.mass_max_kg > 0 and math.isfinite(self.mass_max_kg)):
            raise ConfigError(f"{where}.mass_max_kg must be finite and > 0, not {self.mass_max_kg}")
        bad = [x for x in self.lambda_per_s if not (x > 0 and math.isfinite(x))]
        if bad:
            raise ConfigError(f"{where}.lambda_per_s must be finite and > 0 for every joint, not {bad}")
        if len(self.com_m) != 3:
            raise ConfigError(f"{where}.com_m must be [x, y, z] in m, not {self.com_m}")


@dataclass(frozen=True)
class Law:
    """One built-in law: its name in `controller.law`, its settings, its class, what it does."""

    name: str
    settings: type                 # its own dataclass; the defaults are the law's defaults
    implementation: str            # "module:Class" in the controller, built as Class(model, kp, kd, config, settings)
    summary: str                   # one line, e.g. for docs and error messages


LAWS: dict[str, Law] = {law.name: law for law in (
    Law("ctc", CtcSettings, "services.controller.laws:ComputedTorque",
        "computed torque, thesis eq. 3.20: tau = M(q) (qdd_d + Kd e' + Kp e) + C(q, q') q' + g(q)"),
    Law("pd", PDSettings, "services.controller.laws:PD",
        "independent joint PD: tau = M0 (Kp e + Kd e'), M0 = diag M(q_home)"),
    Law("pd_gravity", PDGravitySettings, "services.controller.laws:PDGravity",
        "pd plus the model's gravity torque g(q)"),
    Law("adaptive", AdaptiveSettings, "services.controller.laws:AdaptiveComputedTorque",
        "Slotine-Li computed torque estimating the payload at the tool frame"),
)}


def law_of(settings_type: type) -> Law:
    """The law whose settings are `settings_type` (each law has its own)."""
    for law in LAWS.values():
        if law.settings is settings_type:
            return law
    raise KeyError(f"{settings_type.__name__} is the settings type of no built-in law ({', '.join(LAWS)})")
