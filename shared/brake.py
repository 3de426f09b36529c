"""A safe stop's reference: each joint from (q0, v0) to rest at its own constant deceleration,
then held there. The sim's hold and the servo bridge's follow it, so an arm at speed comes to
rest instead of being pulled back to where the stop began (which overshoots and rings)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Brake:
    q0: np.ndarray          # rad or m, where each joint was when the stop began
    v0: np.ndarray          # rad/s or m/s, how it moved then
    decel: np.ndarray       # rad/s^2 or m/s^2, > 0
    t0_s: float
    lower: np.ndarray
    upper: np.ndarray

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) of the reference at `t_s`."""
        t = t_s - self.t0_s
        stop_s = np.abs(self.v0) / self.decel
        s = np.clip(t, 0.0, stop_s)
        a = -np.sign(self.v0) * self.decel
        q = np.clip(self.q0 + self.v0 * s + 0.5 * a * s * s, self.lower, self.upper)
        return q, np.where(t < stop_s, self.v0 + a * s, 0.0)

    @property
    def end(self) -> np.ndarray:
        """Where every joint comes to rest."""
        q_rest: np.ndarray = np.clip(self.q0 + np.sign(self.v0) * self.v0 ** 2 / (2 * self.decel),
                                     self.lower, self.upper)
        return q_rest
