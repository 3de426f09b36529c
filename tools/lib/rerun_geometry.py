"""Quaternions and URDF joint chains as numpy arrays, vectorised over samples: the forward kinematics
the replay draws the tool path with (tools/lib/rerun_log.py) and the base's mount and scans with
(tools/lib/replay_base.py). Quaternions are xyzw, as Rerun takes them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from rerun.urdf import UrdfTree


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of xyzw quaternions, row by row (broadcasting)."""
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def _rpy_quat(rpy: Sequence[float]) -> np.ndarray:
    """URDF origin rpy (fixed axes x, y, z: R = Rz(yaw) Ry(pitch) Rx(roll)) as an xyzw quaternion."""
    r, p, y = (float(v) / 2 for v in rpy)
    qx = np.array([np.sin(r), 0, 0, np.cos(r)])
    qy = np.array([0, np.sin(p), 0, np.cos(p)])
    qz = np.array([0, 0, np.sin(y), np.cos(y)])
    return quat_mul(qz, quat_mul(qy, qx))


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vector v rotated by the unit xyzw quaternion q."""
    u, w = q[:3], q[3]
    out: np.ndarray = 2 * np.dot(u, v) * u + (w * w - np.dot(u, u)) * v + 2 * w * np.cross(u, v)
    return out


def joint_transforms(joint: Any, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translations (N, 3), xyzw quaternions (N, 4)) of a URDF joint's child frame in its parent for
    joint values q, vectorised: what rerun's compute_transform_columns gives (a test checks it), at a
    fraction of its cost for thousands of samples."""
    q = np.asarray(q, float)
    xyz = np.asarray(joint.origin_xyz, float)
    q0 = _rpy_quat(joint.origin_rpy)
    axis = np.asarray(joint.axis, float)
    axis = axis / (np.linalg.norm(axis) or 1.0)
    n = len(q)
    if joint.joint_type in ("revolute", "continuous"):
        half = q[:, None] / 2
        spin = np.concatenate([np.sin(half) * axis, np.cos(half)], axis=1)
        return np.tile(xyz, (n, 1)), quat_mul(q0, spin)
    if joint.joint_type == "prismatic":
        return xyz + q[:, None] * _rotate(q0, axis), np.tile(q0, (n, 1))
    return np.tile(xyz, (n, 1)), np.tile(q0, (n, 1))


def rotate_rows(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors v (N, 3) rotated by unit xyzw quaternions q (N, 4), row by row."""
    u, w = q[:, :3], q[:, 3:]
    out: np.ndarray = 2 * np.sum(u * v, axis=1, keepdims=True) * u \
        + (w * w - np.sum(u * u, axis=1, keepdims=True)) * v + 2 * w * np.cross(u, v)
    return out


def joint_chain(tree: UrdfTree, link: str) -> list[Any]:
    """The joints from the URDF's root link to `link`, root first; ValueError for a link it lacks."""
    by_child = {j.child_link: j for j in tree.joints()}
    root = tree.root_link().name
    if link != root and link not in by_child:
        raise ValueError(f"the URDF has no link {link!r} (robot.tool_frame)")
    chain = []
    while link != root:
        joint = by_child[link]
        chain.append(joint)
        link = joint.parent_link
    return chain[::-1]


def link_positions(chain: list[Any], q_by_joint: dict[str, np.ndarray], n: int) -> np.ndarray:
    """(n, 3) positions in the root link's frame of the last link of `chain` for n joint vectors
    (joint name -> (n,) values; a joint without values is at 0, a mimic follows its leader):
    forward kinematics from the URDF's own joints, the transforms the viewer draws, for every
    sample at once (a test checks it against Pinocchio)."""
    pos = np.zeros((n, 3))
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    for joint in chain:
        q = q_by_joint.get(joint.name)
        if q is None and joint.mimic is not None and joint.mimic.joint in q_by_joint:
            q = joint.mimic.multiplier * q_by_joint[joint.mimic.joint] + joint.mimic.offset
        translation, quaternion = joint_transforms(joint, np.zeros(n) if q is None else q)
        pos = pos + rotate_rows(rot, translation)
        rot = quat_mul(rot, quaternion)
    return pos
