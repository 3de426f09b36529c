"""A user's control law, as a worked example: PD + gravity compensation + integral action.

The integral removes the steady error a model error leaves (a brick heavier than the model thinks),
which plain pd_gravity cannot. Select it in a launch file, no change to the controller service:

    [controller]
    law = "docs/examples/my_controller.py:PidGravity"
    gains = "kp2"
    params = { ki = 4.0, integral_limit_rad_s = 10.0 }

The controller builds the class as PidGravity(model, kp, kd, config): the robot model
(shared.robot.RobotModel), the Kp and Kd diagonals of the chosen gains (1/s^2, 1/s per joint) and the
[controller] section (shared.config.ControllerConfig, whose `params` table is for laws like this
one). Every state it calls torque(q_rad, v_rad_s, ref) for the unsaturated joint torques; `ref` has
the desired q, qd, qdd and the state's stamp_ns. reset() and diagnostics() are optional.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from shared.config import ConfigError


class PidGravity:
    # defaults: 1/s^3, and the bound on the integral (rad s)
    PARAMS: ClassVar[dict[str, float]] = {"ki": 4.0, "integral_limit_rad_s": 10.0}

    def __init__(self, model, kp: np.ndarray, kd: np.ndarray, config) -> None:
        unknown = sorted(set(config.params) - set(self.PARAMS))
        if unknown:
            raise ConfigError(f"controller.params {unknown} are not parameters of PidGravity; "
                              f"it takes {sorted(self.PARAMS)}")
        p = self.PARAMS | config.params
        self.model, self.kp, self.kd, self.ki = model, kp, kd, p["ki"]
        self.limit = p["integral_limit_rad_s"]
        # scale the gains by the arm's inertia at home, so Kp and Kd mean what they mean under ctc
        self.m0 = np.diag(model.mass_matrix(np.clip(np.zeros(model.nv), model.lower, model.upper)))
        self.integral = np.zeros(model.nv)     # rad s
        self.last_ns: int | None = None

    def torque(self, q_rad: np.ndarray, v_rad_s: np.ndarray, ref) -> np.ndarray:
        e = ref.q - q_rad
        if self.last_ns is not None and 0 < ref.stamp_ns - self.last_ns < 50_000_000:
            # integrate over the real time between states; a long gap (a pause) is not integrated
            self.integral += e * ((ref.stamp_ns - self.last_ns) * 1e-9)
            np.clip(self.integral, -self.limit, self.limit, out=self.integral)   # no wind-up
        self.last_ns = ref.stamp_ns
        pid = self.kp * e + self.kd * (ref.qd - v_rad_s) + self.ki * self.integral
        return self.m0 * pid + self.model.gravity(q_rad)

    def reset(self) -> None:
        self.integral[:] = 0.0
        self.last_ns = None

    def diagnostics(self) -> dict[str, str]:
        return {"integral_max_rad_s": f"{np.abs(self.integral).max():.4f}"}
