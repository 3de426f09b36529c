"""Gain presets for the joint-space controllers.

Kp1/Kd1 and Kp2/Kd2 are the thesis's chapter 6 presets for the five arm joints (yaw, shoulder,
elbow, wrist pitch, wrist roll). Under computed torque they are the coefficients of the error
dynamics e'' + Kd e' + Kp e = 0, so their units are 1/s^2 and 1/s.

Which joint gets which gain:
- a prismatic joint (a gripper) takes EXTRA_KP/EXTRA_KD, a critically damped 10 rad/s error response;
- a preset with one value per joint role (kp1, kp2: the Reactor's five) goes to the revolute joints in
  model order, and only to an arm with exactly five of them: for another arm it is refused, with the
  advice to use 'custom' or a preset defined for that arm, since a sixth joint has no thesis role;
- a preset with the same gains on every joint (stiff) applies to any number of revolute joints.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

PRESETS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "kp1": ((1.8, 0.65, 2.0, 0.7, 2.5), (10.0, 2.0, 10.0, 2.0, 10.0)),
    "kp2": ((14.8, 7.65, 15.0, 6.7, 20.5), (10.0, 2.0, 10.0, 2.0, 10.0)),
    # a stiffer, critically damped set (20 rad/s) for fast moves such as bricklaying
    "stiff": ((400.0,) * 5, (40.0,) * 5),
}
ROLES = ("yaw", "shoulder pitch", "elbow pitch", "wrist pitch", "wrist roll")   # of a per-role preset
EXTRA_KP = 100.0   # 1/s^2
EXTRA_KD = 20.0    # 1/s


def gains(name: str, n_joints: int, kp: list[float] | None = None, kd: list[float] | None = None, *,
          prismatic: Sequence[bool] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(Kp, Kd) diagonals for `n_joints` joints from a preset name, or from kp/kd when name is 'custom'.
    `prismatic` says which joints slide (RobotModel.angular negated); without it, joints past the
    preset's five are taken for prismatic (the Reactor's gripper). ValueError when the preset does not
    fit the arm (module docstring)."""
    if name == "custom":
        if not kp or not kd or len(kp) != n_joints or len(kd) != n_joints:
            raise ValueError(f"custom gains need kp and kd with {n_joints} values each")
        return np.array(kp, float), np.array(kd, float)
    if name not in PRESETS:
        raise ValueError(f"unknown gain preset {name!r}; known: {sorted(PRESETS)} or 'custom'")
    pkp, pkd = PRESETS[name]
    slides = [i >= len(pkp) for i in range(n_joints)] if prismatic is None else [bool(p) for p in prismatic]
    if len(slides) != n_joints:
        raise ValueError(f"gains: prismatic has {len(slides)} flags for {n_joints} joints")
    revolute = [i for i, s in enumerate(slides) if not s]
    uniform = len(set(pkp)) == 1 and len(set(pkd)) == 1
    if not uniform and len(revolute) != len(pkp):
        raise ValueError(f"gain preset {name!r} has one gain per joint of the Reactor's {len(pkp)} arm joints "
                         f"({', '.join(ROLES)}); this arm has {len(revolute)} revolute joint(s): use gains = 'custom' "
                         f"with kp and kd for each of its {n_joints} joints, or a preset defined for that arm")
    out_kp = np.full(n_joints, EXTRA_KP)
    out_kd = np.full(n_joints, EXTRA_KD)
    for k, i in enumerate(revolute):
        out_kp[i], out_kd[i] = (pkp[0], pkd[0]) if uniform else (pkp[k], pkd[k])
    return out_kp, out_kd
