"""The building site as a 2-D laser scanner sees it: the map of known features, and the scanner's figures.

A scan is a horizontal plane at the scanner's height, so the map is 2-D geometry in the site frame
(the wall specification's world frame, shared/wall.py: z up, the table top at z = 0, metres):

  * the faces of the laid bricks the scan plane cuts (a brick is in the map when its height band
    holds the plane), as segments with their outward normals, the faces inside the joints
    included; a face touching a neighbour (closer than `JOINT_HIDDEN_M`) is left out, since no beam
    gets to it;
  * the outline of each dispenser's magazine housing (60 mm tall in the default wall, so any scan
    plane under its top cuts it);
  * fiducial posts: vertical cylinders of known radius at surveyed positions.

`LDS01` holds the ROBOTIS LDS-01's published figures (the TurtleBot3 Waffle's scanner) and the
range noise they imply, and `Scan` is one scan in sensor_msgs/LaserScan's convention; the simulated
scanner and the localiser both use them, so they agree on the sensor. Pure: numpy only, no MuJoCo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.wall import BrickPlacement, WallSpec, housing_box, layout, magazine_counts

# A scan plane within this distance of a brick's top or bottom face is refused: the beam's vertical
# spread (a few mm at these ranges) would graze the face and the return is not a clean side hit.
PLANE_MARGIN_M = 0.002
# A face this close to a neighbour's touches it and is hidden. The faces of a joint (2 mm in the
# default wall) stay in the map: a beam that enters the joint returns from its side face, up to a
# brick's width behind the wall's face, and matched to the wall's face it would pull the fit back.
JOINT_HIDDEN_M = 0.0005
# A 25 mm post (a 1-inch tube or dowel) returns 2-4 beams at 0.3-0.6 m and is cheap to survey.
FIDUCIAL_POST_RADIUS_M = 0.0125


class SiteError(ValueError):
    """A site map that cannot be built as asked (the message names the field and the limit)."""


@dataclass(frozen=True)
class Lds01:
    """The LDS-01's figures, from the ROBOTIS e-Manual (TurtleBot3, appendix LDS-01):
    range 120-3,500 mm, accuracy ±15 mm (120-499 mm) and ±5.0 % (500-3,500 mm), precision ±10 mm
    and ±3.5 %, 300 ± 10 rpm, 360° at 1° resolution, 1.8 kHz sampling.
    https://emanual.robotis.com/docs/en/platform/turtlebot3/appendix_lds_01/"""

    beams: int = 360
    scan_rate_hz: float = 5.0            # 300 rpm
    range_min_m: float = 0.12
    range_max_m: float = 3.5
    accuracy_near_m: float = 0.015       # ± over 0.12-0.5 m
    accuracy_far_frac: float = 0.05      # ± of the range over 0.5-3.5 m
    near_limit_m: float = 0.5
    # The ± accuracy figure is read as a 2-sigma bound on each beam's error (the datasheet does not
    # say); accuracy, not the tighter precision, so the model covers a unit's own offsets too.
    sigmas_per_figure: float = 2.0

    @property
    def angle_increment_rad(self) -> float:
        return 2.0 * math.pi / self.beams

    @property
    def scan_time_s(self) -> float:
        return 1.0 / self.scan_rate_hz

    def sigma_m(self, range_m: np.ndarray) -> np.ndarray:
        """1-sigma range noise at each range (m), from the accuracy figures."""
        r = np.asarray(range_m, float)
        acc = np.where(r < self.near_limit_m, self.accuracy_near_m, self.accuracy_far_frac * r)
        return np.asarray(acc / self.sigmas_per_figure)


LDS01 = Lds01()


@dataclass(frozen=True)
class Segment:
    """A straight face in the scan plane, from `a_m` to `b_m`, with the outside on its left."""

    a_m: np.ndarray             # (2,)
    b_m: np.ndarray             # (2,)
    what: str

    @property
    def normal(self) -> np.ndarray:
        d = (self.b_m - self.a_m) / np.linalg.norm(self.b_m - self.a_m)
        return np.array([-d[1], d[0]])


@dataclass(frozen=True)
class Post:
    """A vertical cylinder of known radius (a fiducial post)."""

    center_m: np.ndarray        # (2,)
    radius_m: float
    what: str


@dataclass(frozen=True)
class SiteMap:
    segments: tuple[Segment, ...]
    posts: tuple[Post, ...]
    scan_height_m: float

    def segment_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(starts (M, 2), ends (M, 2), outward normals (M, 2)) for vectorised matching."""
        if not self.segments:
            z = np.zeros((0, 2))
            return z, z, z
        a = np.array([s.a_m for s in self.segments])
        b = np.array([s.b_m for s in self.segments])
        return a, b, np.array([s.normal for s in self.segments])

    def post_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.posts:
            return np.zeros((0, 2)), np.zeros(0)
        return np.array([p.center_m for p in self.posts]), np.array([p.radius_m for p in self.posts])


def rectangle(center_m: np.ndarray, half_m: np.ndarray, yaw_rad: float) -> np.ndarray:
    """The four corners of a rectangle, clockwise, so that the side from corner k to k + 1 has the
    outside on its left (`Segment`'s convention)."""
    u = np.array([math.cos(yaw_rad), math.sin(yaw_rad)])
    v = np.array([-u[1], u[0]])
    c = np.asarray(center_m, float)[:2]
    return np.array([c + sx * half_m[0] * u + sy * half_m[1] * v for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))])


def _inside(p: np.ndarray, center: np.ndarray, half: np.ndarray, yaw: float) -> bool:
    u = np.array([math.cos(yaw), math.sin(yaw)])
    d = p - center
    return bool(abs(float(d @ u)) <= half[0] and abs(float(d @ np.array([-u[1], u[0]]))) <= half[1])


def _outline(corners: np.ndarray, what: str) -> list[Segment]:
    return [Segment(corners[k], corners[(k + 1) % 4], f"{what} side {k}") for k in range(4)]


def check_scan_height(bricks: list[BrickPlacement], scan_height_m: float) -> None:
    """Refuse a scan plane that grazes a brick's top or bottom (the returns there are not side hits)."""
    for p in bricks:
        h = p.size_m[2] / 2
        for face in (p.center_m[2] - h, p.center_m[2] + h):
            if face > 0 and abs(scan_height_m - face) < PLANE_MARGIN_M:
                raise SiteError(f"scan height {scan_height_m * 1e3:.1f} mm is within {PLANE_MARGIN_M * 1e3:.0f} mm of "
                                f"the face at {face * 1e3:.1f} mm of {p.label}: put the scan plane inside a course")


def site_map(spec: WallSpec, scan_height_m: float, posts: tuple[Post, ...] = (),
             laid: int | None = None) -> SiteMap:
    """The features a scan plane at `scan_height_m` cuts: the first `laid` bricks of the wall (all when
    None), the feeder's housings, and `posts`."""
    if not scan_height_m > 0:
        raise SiteError(f"scan height {scan_height_m} m must be above the table (> 0)")
    bricks = layout(spec)
    if laid is not None:
        if not 0 <= laid <= len(bricks):
            raise SiteError(f"laid = {laid} bricks, but the wall has {len(bricks)}")
        bricks = bricks[:laid]
    check_scan_height(bricks, scan_height_m)
    cut = [p for p in bricks if abs(scan_height_m - p.center_m[2]) < p.size_m[2] / 2]
    segments: list[Segment] = []
    for p in cut:
        half = p.size_m[:2] / 2
        for seg in _outline(rectangle(p.center_m, half, p.yaw_rad), p.label):
            probe = (seg.a_m + seg.b_m) / 2 + seg.normal * JOINT_HIDDEN_M
            if not any(_inside(probe, q.center_m[:2], q.size_m[:2] / 2, q.yaw_rad) for q in cut if q is not p):
                segments.append(seg)
    for kind, n in magazine_counts(spec).items():
        box = housing_box(spec, kind) if n else None
        if box is not None and scan_height_m < 2 * box[1][2]:
            segments += _outline(rectangle(box[0], box[1][:2], box[2]), f"feeder.{kind} housing")
    for post in posts:
        if not post.radius_m > 0:
            raise SiteError(f"{post.what}: radius {post.radius_m} m must be > 0")
    return SiteMap(tuple(segments), tuple(posts), scan_height_m)


def site_features(spec: WallSpec, scan_height_m: float, laid: list[BrickPlacement] | None = None) -> SiteMap:
    """The map a mobile base's scanner localises against, in the site frame ([site] of `spec`): the
    known obstacles and the laid bricks (`laid`, placed in the site frame) the plane cuts, and the
    fiducial posts. (A feeder riding on the base is part of the robot: the scanner does not see it.)"""
    if spec.site is None:
        raise SiteError("the wall spec has no [site]: a site map needs its obstacles and posts")
    if not scan_height_m > 0:
        raise SiteError(f"scan height {scan_height_m} m must be above the floor (> 0)")
    laid = list(laid or [])
    check_scan_height(laid, scan_height_m)
    segments: list[Segment] = []
    for o in spec.site.obstacles:
        if scan_height_m < o.size_m[2]:
            half = np.array(o.size_m[:2]) / 2
            segments += _outline(rectangle(np.array(o.center_m), half, math.radians(o.yaw_deg)), o.name)
    cut = [p for p in laid if abs(scan_height_m - p.center_m[2]) < p.size_m[2] / 2]
    for p in cut:
        segments += _outline(rectangle(p.center_m, p.size_m[:2] / 2, p.yaw_rad), p.label)
    posts = tuple(Post(np.array(c.center_m, float), c.radius_m, f"post {k}") for k, c in enumerate(spec.site.posts))
    return SiteMap(tuple(segments), posts, scan_height_m)


def posts_at(centers_m: list[tuple[float, float]], radius_m: float = FIDUCIAL_POST_RADIUS_M) -> tuple[Post, ...]:
    return tuple(Post(np.array(c, float), radius_m, f"post {k}") for k, c in enumerate(centers_m))


@dataclass(frozen=True)
class Scan:
    """One 2-D scan in sensor_msgs/LaserScan's convention: beam k at angle_min + k * increment,
    counter-clockwise about the scanner's z from its x axis; +inf where nothing was hit within
    range_max, -inf where the target was nearer than range_min (REP 117)."""

    ranges_m: np.ndarray        # (beams,)
    angle_min_rad: float
    angle_increment_rad: float
    range_min_m: float
    range_max_m: float
    scan_time_s: float
    time_increment_s: float

    @property
    def angles_rad(self) -> np.ndarray:
        return self.angle_min_rad + self.angle_increment_rad * np.arange(len(self.ranges_m))

    def valid(self) -> np.ndarray:
        r = self.ranges_m
        return np.asarray(np.isfinite(r) & (r >= self.range_min_m) & (r <= self.range_max_m))

    def points_m(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (N, 2) in the scanner frame, their ranges (N,)) of the valid beams."""
        ok = self.valid()
        a, r = self.angles_rad[ok], self.ranges_m[ok]
        return np.column_stack([r * np.cos(a), r * np.sin(a)]), r
