"""The simulated LDS-01: a 2-D laser scan by ray casting in the MuJoCo scene.

`Lidar.scan(data)` casts the LDS-01's 360 beams (1°, shared/site.py `LDS01`) in the x-y plane of a
frame of the model (a site, or a body, e.g. `base_scan`) with `mujoco.mj_multiRay`, against every
geom except those of the robot itself (the bodies under `exclude_root`, e.g. the mobile base: a beam
that hits one is cast on from the far side), and adds seeded Gaussian range noise from the sensor's
accuracy figures. Out-of-range beams are +inf and beams nearer than range_min -inf, as
sensor_msgs/LaserScan (REP 117) has them; the result is a `shared.site.Scan`.

All beams are taken at one instant. The real sensor sweeps the circle in 0.2 s (300 rpm), so a moving
base smears its scan; the localiser scans a standing base, where this does not matter.

`site_scene_xml` builds a small scene of a site (the table, the laid bricks and feeder housings as
boxes, the fiducial posts as cylinders, a stand-in base with the scanner on it) for tests and studies
of the localiser until the mobile scene holds the real platform.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from shared.scene import yaw_quat
from shared.site import LDS01, Lds01, Post, Scan
from shared.wall import WallSpec, housing_box, layout, magazine_counts

MAX_PASSES = 8               # a beam may cross this many of the robot's own geoms before it is given up


class LidarError(ValueError):
    """A scanner that cannot be set up on this model (the message names the frame or body)."""


def _subtree(model: mujoco.MjModel, root: int) -> np.ndarray:
    """Mask of the bodies in the subtree under `root` (itself included)."""
    mask = np.zeros(model.nbody, bool)
    mask[root] = True
    for b in range(1, model.nbody):          # a parent's id is always below its child's
        if mask[model.body_parentid[b]]:
            mask[b] = True
    return mask


class Lidar:
    """An LDS-01 at a frame of a MuJoCo model; `scan(data)` after mj_forward / mj_kinematics."""

    def __init__(self, model: mujoco.MjModel, frame: str, *, exclude_root: str | None = None,
                 sensor: Lds01 = LDS01, seed: int = 0, noise: bool = True) -> None:
        self.model, self.sensor, self.noise = model, sensor, noise
        self._site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, frame)
        self._body = -1 if self._site >= 0 else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, frame)
        if self._site < 0 and self._body < 0:
            raise LidarError(f"no site or body named {frame!r} in the model for the scanner's frame")
        self._own = np.zeros(model.nbody, bool)
        if exclude_root is not None:
            root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, exclude_root)
            if root < 0:
                raise LidarError(f"no body named {exclude_root!r} to exclude from the scan (the robot's own)")
            self._own = _subtree(model, root)
        self._rng = np.random.default_rng(seed)
        a = sensor.angle_increment_rad * np.arange(sensor.beams)
        self._dirs_local = np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)])

    def _frame(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        if self._site >= 0:
            return data.site_xpos[self._site].copy(), data.site_xmat[self._site].reshape(3, 3).copy()
        return data.xpos[self._body].copy(), data.xmat[self._body].reshape(3, 3).copy()

    def true_ranges_m(self, data: mujoco.MjData) -> np.ndarray:
        """Noise-free distance along every beam to the first geom not of the robot (inf when none)."""
        m, s = self.model, self.sensor
        pnt, rot = self._frame(data)
        dirs = self._dirs_local @ rot.T
        n = s.beams
        geomid = np.full(n, -1, np.int32)
        dist = np.full(n, -1.0)
        cutoff = 2.0 * s.range_max_m
        mujoco.mj_multiRay(m, data, pnt, dirs.reshape(-1), None, True, -1, geomid, dist, None, n, cutoff)
        out = np.where(dist >= 0, dist, np.inf)
        own_geom = self._own[m.geom_bodyid]
        for k in np.flatnonzero((geomid >= 0) & own_geom[np.maximum(geomid, 0)]):
            total, g = 0.0, int(geomid[k])
            hit = np.zeros(1, np.int32)
            for _ in range(MAX_PASSES):
                total += float(dist[k]) + 1e-6
                start = pnt + dirs[k] * total
                d = mujoco.mj_ray(m, data, start, dirs[k], None, 1, -1, hit)
                g = int(hit[0])
                if d < 0 or g < 0 or not own_geom[g]:
                    break
                dist[k] = d
            out[k] = total + d if d >= 0 and g >= 0 and not own_geom[g] else np.inf
        return np.asarray(out)

    def scan(self, data: mujoco.MjData) -> Scan:
        """One scan at this instant: the true ranges, noise from the accuracy figures, range limits."""
        s = self.sensor
        true = self.true_ranges_m(data)
        far = ~np.isfinite(true) | (true > s.range_max_m)
        near = true < s.range_min_m
        r = np.where(far | near, s.range_min_m, true)
        if self.noise:
            r = r + self._rng.normal(0.0, 1.0, len(r)) * s.sigma_m(r)
        r = np.where(far, np.inf, np.where(near, -np.inf, r))
        return Scan(r, 0.0, s.angle_increment_rad, s.range_min_m, s.range_max_m, s.scan_time_s,
                    s.scan_time_s / s.beams)


def _box(name: str, center: np.ndarray, half: np.ndarray, yaw: float, rgba: str) -> str:
    q = yaw_quat(yaw)
    return (f'<geom name="{name}" type="box" pos="{center[0]:.6f} {center[1]:.6f} {center[2]:.6f}" '
            f'size="{half[0]:.6f} {half[1]:.6f} {half[2]:.6f}" quat="{q[0]:.9f} 0 0 {q[3]:.9f}" rgba="{rgba}"/>')


def site_scene_xml(spec: WallSpec, posts: tuple[Post, ...], scanner_pose: tuple[float, float, float],
                   scan_height_m: float, laid: int | None = None, post_height_m: float = 0.3) -> str:
    """MJCF of a site: table, the first `laid` bricks (all when None), the housings, the posts, and a
    stand-in base (body `base`, a 0.16 m box the scanner sits at the front edge of, in its scan plane)
    carrying site `base_scan` at `scanner_pose` (x_m, y_m, theta_rad) and `scan_height_m`."""
    bricks = layout(spec)[: len(layout(spec)) if laid is None else laid]
    geoms = [_box(f"brick{p.index}", p.center_m, p.size_m / 2, p.yaw_rad, "0.7 0.3 0.2 1") for p in bricks]
    for kind, n in magazine_counts(spec).items():
        box = housing_box(spec, kind) if n else None
        if box is not None:
            geoms.append(_box(f"housing_{kind}", box[0], box[1], box[2], "0.4 0.4 0.5 1"))
    for k, p in enumerate(posts):
        geoms.append(f'<geom name="post{k}" type="cylinder" pos="{p.center_m[0]:.6f} {p.center_m[1]:.6f} '
                     f'{post_height_m / 2:.6f}" size="{p.radius_m:.6f} {post_height_m / 2:.6f}" rgba="0.9 0.9 0.1 1"/>')
    x, y, th = scanner_pose
    return f"""<mujoco model="site">
  <worldbody>
    <geom name="floor" type="plane" pos="0 0 -0.02" size="3 3 0.01"/>
    <geom name="table" type="box" pos="0 0 -0.01" size="1.5 1.5 0.01"/>
    {chr(10).join('    ' + g for g in geoms)}
    <body name="base" pos="{x:.6f} {y:.6f} 0" quat="{math.cos(th / 2):.12f} 0 0 {math.sin(th / 2):.12f}">
      <freejoint/>
      <geom name="chassis" type="box" pos="-0.09 0 0.04" size="0.08 0.08 0.04" rgba="0.2 0.2 0.2 1"/>
      <body name="lds">
        <geom name="lds_housing" type="cylinder" pos="0 0 {scan_height_m:.6f}" size="0.006 0.004"/>
        <site name="base_scan" pos="0 0 {scan_height_m:.6f}"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""
