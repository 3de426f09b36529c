"""The planner's bounds and its refusal: what the motion planners (core.py, energy.py, bricklaying.py)
all build on, in a module of its own so that none of them needs another for these two."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.robot import RobotModel


class PlanningError(ValueError):
    """A goal the planner refuses, with the reason."""


@dataclass(frozen=True)
class Limits:
    velocity: np.ndarray       # rad/s (m/s) per joint
    acceleration: np.ndarray   # rad/s^2
    jerk: np.ndarray           # rad/s^3

    @classmethod
    def for_model(cls, model: RobotModel, max_velocity: float, max_acceleration: float, max_jerk: float) -> Limits:
        """Planner bounds, never above the URDF's; a joint slower than `max_velocity` (the gripper)
        gets acceleration and jerk scaled by the same ratio, so its motion takes a similar time shape."""
        v = np.minimum(model.velocity_max, max_velocity)
        ratio = v / max_velocity
        return cls(v, max_acceleration * ratio, max_jerk * ratio)
