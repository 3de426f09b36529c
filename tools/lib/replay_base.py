"""The mobile base in a Rerun replay: the Waffle at its ground-truth pose carrying the arm, its path by
ground truth and by odometry, the LDS-01's scans in the site, and the site's obstacles and posts.

Called by tools/lib/rerun_log.py `convert` for a recording that has sim/base_pose or /odom (docs/mobile.md).
Everything in the site frame (`site`: the sim's world, z up, the floor at z = 0) is logged with that
coordinate frame; the base's pose is the transform site -> base_footprint, and the arm's URDF root
hangs off base_footprint at the mount frame, so the arm's entity tree moves with the base. Entities:
  /base/body                   the Waffle's footprint as a box (static, in base_footprint)
  /transforms/base_footprint   site -> base_footprint at every ground-truth pose (sim/base_pose), or
                               without ground truth (the real robot) at every /odom pose, odom as the site
  /transforms/arm_mount        base_footprint -> the arm's root link (static, from the base's URDF)
  /base/path/truth, /odom      line strips of the poses; /odom aligned on its first pose to truth's
  /base/{x,y,yaw}/{truth,odom} time series (m, m, rad); /base/odom_error/{position,yaw} (m, rad)
  /base/scan                   each scan's valid beams as points at the scanner's height
  /site/obstacles, /site/posts the wall spec's [site] (the last wall goal's), static
"""

from __future__ import annotations

import logging
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
from rerun.urdf import UrdfTree

from shared import topics
from shared.config import ROOT
from shared.messages import DecodeError, LaserScan, WallGoal, message_type
from shared.wall import SiteConfig, WallSpecError, parse_spec
from tools.lib.rerun_geometry import joint_chain, joint_transforms, quat_mul, rotate_rows
from tools.lib.rerun_read import Recording, decode_columns, get_field

log = logging.getLogger("mason.replay")
SIM_TIME = "sim_time"
SITE_FRAME = "site"
FOOTPRINT_FRAME = "base_footprint"
WAFFLE_URDF = ROOT / "shared" / "robots" / "turtlebot3_waffle.urdf"
MOUNT_FRAME = "arm_mount"
SCAN_FRAME = "base_scan"
# the Waffle's outline, L x W x H, and its body's centre behind base_footprint (the URDF's header)
BODY_SIZE_M = np.array([0.281, 0.306, 0.141])
BODY_CENTER_X_M = -0.064
POST_HEIGHT_M = 0.3            # the posts as the sim's site scene stands them (services/sim/lidar.py)
TRUTH_RGB, ODOM_RGB, SCAN_RGB = (40, 160, 60), (230, 120, 20), (220, 30, 30)

Pose = tuple[np.ndarray, np.ndarray]   # (positions (N, 3) m, xyzw quaternions (N, 4))


@dataclass
class Track:
    """Poses of base_footprint over time, in stamp order."""

    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    xyz_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    quat: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    @property
    def yaw_rad(self) -> np.ndarray:
        x, y, z, w = self.quat.T
        out: np.ndarray = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return out


@dataclass
class MobileRun:
    """The mobile topics of a recording, decoded."""

    truth: Track
    odom: Track
    scans: list[tuple[float, LaserScan]]
    site: SiteConfig | None = None


_POSE_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "pose.pose.position.x", "pose.pose.position.y",
                "pose.pose.position.z", "pose.pose.orientation.x", "pose.pose.orientation.y",
                "pose.pose.orientation.z", "pose.pose.orientation.w")


def track_of(rec: Recording, key: str, until_s: float | None = None) -> Track:
    """The poses of one Odometry topic, decoded as columns (rerun_log's columnar decoding), in stamp
    order, up to `until_s` of sim time."""
    rows: list[np.ndarray] = []   # (N, 9) of _POSE_FIELDS
    for msgtype, payloads in rec.raw.get(key, []):
        decoded = decode_columns(msgtype, payloads.blocks(), list(_POSE_FIELDS))
        if decoded.undecodable:
            rec.undecodable["/" + key] += decoded.undecodable
        rows += [np.column_stack([cols[f][:, 0].astype(float) for f in _POSE_FIELDS]) for _, cols in decoded.groups]
        rows += [np.array([[float(get_field(msg, f)) for f in _POSE_FIELDS]]) for msg in decoded.singles]
    if not rows:
        return Track()
    a = np.concatenate(rows)
    t = a[:, 0] + a[:, 1] * 1e-9
    keep = np.argsort(t, kind="stable")
    if until_s is not None:
        keep = keep[t[keep] <= until_s]
    return Track(t[keep], a[keep, 2:5], a[keep, 5:9])


def _messages(rec: Recording, key: str) -> list[Any]:
    """Every message of a RAW topic, decoded one by one (the few of them: scans at 5 Hz, wall goals)."""
    out = []
    for msgtype, payloads in rec.raw.get(key, []):
        cls: Any = message_type(msgtype)
        for data in payloads.messages():
            try:
                out.append(cls.decode(data))
            except DecodeError:
                rec.undecodable["/" + key] += 1
    return out


def read_mobile(rec: Recording, until_s: float | None = None) -> MobileRun:
    """sim/base_pose, /odom, /scan (up to `until_s` of sim time) and the last wall goal's [site] of a
    recording read by rerun_log.read_recording."""
    scans = sorted(((m.header.stamp.ns * 1e-9, m) for m in _messages(rec, topics.SCAN.key)), key=lambda s: s[0])
    if until_s is not None:
        scans = [s for s in scans if s[0] <= until_s]
    return MobileRun(track_of(rec, topics.BASE_TRUTH.key, until_s), track_of(rec, topics.ODOM.key, until_s), scans,
                     site_of(_messages(rec, topics.WALL_GOAL.key)))


def site_of(goals: list[WallGoal]) -> SiteConfig | None:
    """The [site] of the last wall goal whose spec has one (the one the run built), else None."""
    for goal in reversed(goals):
        try:
            spec = parse_spec(goal.spec_toml, f"wall goal {goal.goal_id}")
        except WallSpecError as exc:
            log.warning("the wall goal has an unusable spec (%s): no site drawn", exc)
            continue
        if spec.site is not None:
            return spec.site
    return None


# --- the pure parts ------------------------------------------------------------------------------

def fixed_pose(urdf: Path, link: str) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,) m, xyzw quaternion (4,)) of `link` in the URDF's root link with every joint at 0:
    where a fixed part (the mount, the scanner) sits on the base. ValueError for a link it lacks."""
    pos, rot = np.zeros((1, 3)), np.array([[0.0, 0.0, 0.0, 1.0]])
    for joint in joint_chain(UrdfTree.from_file_path(urdf), link):
        translation, quaternion = joint_transforms(joint, np.zeros(1))
        pos = pos + rotate_rows(rot, translation)
        rot = quat_mul(rot, quaternion)
    return pos[0], rot[0]


def about_z(yaw_rad: np.ndarray) -> np.ndarray:
    """xyzw quaternions of turns by yaw about z."""
    h = np.asarray(yaw_rad, float) / 2
    return np.stack([np.zeros_like(h), np.zeros_like(h), np.sin(h), np.cos(h)], axis=-1)


def align(odom: Track, truth: Track) -> Track:
    """The odometry carried into the site frame by the planar move that puts its first pose on truth's
    first pose: its drift from then on is what stays between the two."""
    if not len(odom.t_s) or not len(truth.t_s):
        return odom
    dyaw = float(truth.yaw_rad[0] - odom.yaw_rad[0])
    turn = np.tile(about_z(np.array(dyaw)), (len(odom.t_s), 1))
    rel = odom.xyz_m - odom.xyz_m[0]
    xyz = rotate_rows(turn, rel) + np.r_[truth.xyz_m[0, :2], odom.xyz_m[0, 2]]
    return Track(odom.t_s, xyz, quat_mul(turn, odom.quat))


def wrap_rad(a: np.ndarray) -> np.ndarray:
    out: np.ndarray = (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
    return out


def odom_error(odom: Track, truth: Track) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(odometry stamps, planar position error m, yaw error rad) of aligned odometry against ground
    truth interpolated at its stamps; only within truth's time span."""
    if len(truth.t_s) < 2 or not len(odom.t_s):
        return np.zeros(0), np.zeros(0), np.zeros(0)
    inside = (odom.t_s >= truth.t_s[0]) & (odom.t_s <= truth.t_s[-1])
    t = odom.t_s[inside]
    x = np.interp(t, truth.t_s, truth.xyz_m[:, 0])
    y = np.interp(t, truth.t_s, truth.xyz_m[:, 1])
    yaw = np.interp(t, truth.t_s, np.unwrap(truth.yaw_rad))
    pos_err = np.hypot(odom.xyz_m[inside, 0] - x, odom.xyz_m[inside, 1] - y)
    return t, pos_err, wrap_rad(odom.yaw_rad[inside] - yaw)


def nearest(track: Track, t_s: float) -> int:
    """The index of the pose stamped nearest to t_s."""
    i = int(np.searchsorted(track.t_s, t_s))
    if i == len(track.t_s) or (i > 0 and t_s - track.t_s[i - 1] < track.t_s[i] - t_s):
        i -= 1
    return i


def scan_points(scan: LaserScan, base_xyz_m: np.ndarray, base_quat: np.ndarray,
                scanner_m: np.ndarray) -> np.ndarray:
    """(N, 3) site-frame points of a scan's valid beams (finite, within range_min..range_max), the
    scanner at `scanner_m` on base_footprint, the base at (base_xyz_m, base_quat)."""
    r = np.asarray(scan.ranges, float)
    a = scan.angle_min + scan.angle_increment * np.arange(len(r))
    ok = np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max)
    local = np.column_stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok]), np.zeros(int(ok.sum()))])
    q = np.tile(base_quat, (len(local) + 1, 1))
    rotated = rotate_rows(q, np.vstack([scanner_m, local + scanner_m]))
    out: np.ndarray = rotated[1:] + base_xyz_m
    return out


# --- the logging ---------------------------------------------------------------------------------

def _base_urdf_and_mount(launch_toml: bytes | None) -> tuple[Path, str]:
    """The platform's URDF and mount frame from the run's launch.toml [base], else the Waffle's."""
    if launch_toml:
        try:
            base = tomllib.loads(launch_toml.decode()).get("base", {})
        except (tomllib.TOMLDecodeError, UnicodeDecodeError):
            base = {}
        urdf = Path(str(base.get("urdf") or WAFFLE_URDF))
        urdf = urdf if urdf.is_absolute() else ROOT / urdf
        if urdf.is_file():
            return urdf, str(base.get("mount_frame") or MOUNT_FRAME)
        log.warning("the run's base.urdf %s is not here: drawing the base with %s", urdf, WAFFLE_URDF)
    return WAFFLE_URDF, MOUNT_FRAME


def _times(t_s: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(SIM_TIME, duration=t_s)]


SERIES_STYLE = {"truth": ("ground truth", TRUTH_RGB), "odom": ("odometry", ODOM_RGB),
                "position": ("position (m)", ODOM_RGB), "yaw": ("yaw (rad)", (120, 60, 200))}


def _series(stream: rr.RecordingStream, path: str, t_s: np.ndarray, v: np.ndarray) -> None:
    """One plot line, named and coloured the same in every plot by what it is (the path's last part)."""
    if len(t_s):
        name, rgb = SERIES_STYLE[path.rsplit("/", 1)[-1]]
        stream.log(path, rr.SeriesLines(colors=[rgb], names=[name]), static=True)
        stream.send_columns(path, _times(t_s), rr.Scalars.columns(scalars=np.asarray(v, float)))


def log_base(stream: rr.RecordingStream, run: MobileRun, arm_root: str | None,
             launch_toml: bytes | None = None) -> dict[str, int]:
    """Draw a mobile run (see the module's docstring); returns how many samples of each went in."""
    urdf, mount_frame = _base_urdf_and_mount(launch_toml)
    site = rr.CoordinateFrame(SITE_FRAME)
    drawn = {"truth": len(run.truth.t_s), "odom": len(run.odom.t_s), "scans": 0, "scan_points": 0,
             "obstacles": 0, "posts": 0}
    half = BODY_SIZE_M / 2
    stream.log("base/body", rr.Boxes3D(centers=[[BODY_CENTER_X_M, 0.0, half[2]]], half_sizes=[half],
                                       colors=[(60, 60, 66)], fill_mode="majorwireframe", labels=["Waffle"],
                                       show_labels=False),
               rr.CoordinateFrame(FOOTPRINT_FRAME), static=True)
    if arm_root is not None:
        try:
            mount_m, mount_q = fixed_pose(urdf, mount_frame)
        except ValueError as exc:
            log.warning("the arm not placed on the base: %s", exc)
        else:
            mount = rr.Transform3D(translation=mount_m, quaternion=rr.Quaternion(xyzw=mount_q),
                                   parent_frame=FOOTPRINT_FRAME, child_frame=arm_root)
            stream.log("transforms/arm_mount", mount, static=True)
    truth = run.truth
    odom = align(run.odom, truth)
    # the base where ground truth has it; a recording without (the real robot's) where its odometry does
    pose = truth if len(truth.t_s) else odom
    if len(pose.t_s):
        n = len(pose.t_s)
        stream.send_columns("transforms/base_footprint", _times(pose.t_s), rr.Transform3D.columns(
            translation=pose.xyz_m, quaternion=pose.quat, parent_frame=[SITE_FRAME] * n,
            child_frame=[FOOTPRINT_FRAME] * n))
    if len(truth.t_s):
        stream.log("base/path/truth", rr.LineStrips3D([truth.xyz_m + [0, 0, 0.002]], radii=0.004,
                                                      colors=[TRUTH_RGB], labels=["ground truth"]),
                   site, static=True)
        for name, v in (("x", truth.xyz_m[:, 0]), ("y", truth.xyz_m[:, 1]), ("yaw", np.unwrap(truth.yaw_rad))):
            _series(stream, f"base/{name}/truth", truth.t_s, v)
    if len(odom.t_s):
        stream.log("base/path/odom", rr.LineStrips3D([odom.xyz_m + [0, 0, 0.004]], radii=0.003,
                                                     colors=[ODOM_RGB], labels=["odometry"]), site, static=True)
        for name, v in (("x", odom.xyz_m[:, 0]), ("y", odom.xyz_m[:, 1]), ("yaw", np.unwrap(odom.yaw_rad))):
            _series(stream, f"base/{name}/odom", odom.t_s, v)
        t_err, pos_err, yaw_err = odom_error(odom, truth)
        _series(stream, "base/odom_error/position", t_err, pos_err)
        _series(stream, "base/odom_error/yaw", t_err, yaw_err)
    if run.scans and len(pose.t_s):
        try:
            scanner_m, _ = fixed_pose(urdf, SCAN_FRAME)
        except ValueError as exc:
            log.warning("no scan drawn: %s", exc)
        else:
            t_scan, clouds = [], []
            for t, scan in run.scans:
                i = nearest(pose, t)
                clouds.append(scan_points(scan, pose.xyz_m[i], pose.quat[i], scanner_m))
                t_scan.append(t)
            points = np.concatenate(clouds) if clouds else np.zeros((0, 3))
            stream.log("base/scan", site, static=True)
            stream.send_columns("base/scan", _times(np.array(t_scan)), rr.Points3D.columns(
                positions=points, radii=np.full(len(points), 0.008), colors=np.tile(SCAN_RGB, (len(points), 1)),
            ).partition([len(c) for c in clouds]))
            drawn["scans"], drawn["scan_points"] = len(clouds), len(points)
    if run.site is not None:
        drawn["obstacles"], drawn["posts"] = log_site(stream, run.site)
    return drawn


def log_site(stream: rr.RecordingStream, site_cfg: SiteConfig) -> tuple[int, int]:
    """The site's obstacles as boxes on the floor and its posts as cylinders, static, in the site frame."""
    site = rr.CoordinateFrame(SITE_FRAME)
    obs = site_cfg.obstacles
    if obs:
        stream.log("site/obstacles", rr.Boxes3D(
            centers=[[o.center_m[0], o.center_m[1], o.size_m[2] / 2] for o in obs],
            half_sizes=[np.asarray(o.size_m) / 2 for o in obs],
            quaternions=[rr.Quaternion(xyzw=about_z(np.radians(o.yaw_deg))) for o in obs],
            colors=[(150, 110, 70)], fill_mode="solid", labels=[o.name for o in obs], show_labels=False),
            site, static=True)
    posts = site_cfg.posts
    if posts:
        stream.log("site/posts", rr.Cylinders3D(
            lengths=[POST_HEIGHT_M] * len(posts), radii=[p.radius_m for p in posts],
            centers=[[p.center_m[0], p.center_m[1], POST_HEIGHT_M / 2] for p in posts],
            colors=[(230, 210, 30)], fill_mode="solid", labels=[f"post {k}" for k in range(len(posts))],
            show_labels=False), site, static=True)
    return len(obs), len(posts)
