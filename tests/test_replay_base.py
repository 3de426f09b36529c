"""The mobile base in the replay (tools/lib/replay_base.py): a small synthetic mobile run on the site
of shared/config/long_wall.toml becomes an .rrd, read back with rerun's own reader.

The run: the base drives an arc (ground truth, 50 Hz), its odometry turns 2 % too fast, and the
LDS-01's scans (5 Hz) are the beams cast at the site's obstacles and posts from the scanner's pose
computed here from the Waffle URDF's published figures, not by the code under test.
"""

from __future__ import annotations

import math
import subprocess
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun as rr

from services.planner.localise import predict_ranges
from services.planner.stations import mount_offset
from services.recorder.core import McapRecorder
from shared import messages as m
from shared import topics
from shared.robot import RobotModel
from shared.site import Post, Segment, SiteMap, rectangle
from shared.wall import parse_spec
from tests.test_replay import RERUN, RERUN_ENV, URDF, stamp
from tools.lib import replay_base, rerun_geometry, rerun_log

ROOT = Path(__file__).resolve().parent.parent
SPEC_TOML = (ROOT / "shared" / "config" / "long_wall.toml").read_text()
N_POSES, POSE_DT_S = 201, 0.02          # 4 s at 50 Hz
SCAN_EVERY = 10                         # a scan every 10th pose: 5 Hz
V_M_S, OMEGA_RAD_S = 0.15, 0.25
START = (0.45, 0.80, -0.2)              # x m, y m, yaw rad in the site
ODOM_TURN_GAIN = 1.02                   # the odometry's yaw rate is 2 % high
# base_footprint -> base_link 0.010 m up, base_link -> base_scan (-0.064, 0, 0.122): the URDF's header
SCANNER_M = np.array([-0.064, 0.0, 0.132])
RANGE_MIN_M, RANGE_MAX_M = 0.12, 3.5
N_BEAMS = 360


def arc(t_s: np.ndarray, x0: float, y0: float, yaw0: float, omega: float) -> np.ndarray:
    """(N, 3) x, y, yaw of a unicycle at V_M_S and `omega` from (x0, y0, yaw0)."""
    yaw = yaw0 + omega * t_s
    x = x0 + V_M_S / omega * (np.sin(yaw) - math.sin(yaw0))
    y = y0 - V_M_S / omega * (np.cos(yaw) - math.cos(yaw0))
    return np.column_stack([x, y, yaw])


def site_map() -> SiteMap:
    site = parse_spec(SPEC_TOML).site
    assert site is not None
    segments = []
    for o in site.obstacles:
        c = rectangle(np.array(o.center_m), np.array(o.size_m[:2]) / 2, math.radians(o.yaw_deg))
        segments += [Segment(c[k], c[(k + 1) % 4], o.name) for k in range(4)]
    posts = tuple(Post(np.array(p.center_m), p.radius_m, f"post {k}") for k, p in enumerate(site.posts))
    return SiteMap(tuple(segments), posts, SCANNER_M[2])


def odometry(t_s: float, pose: np.ndarray, frame: str) -> m.Odometry:
    x, y, yaw = pose
    msg = m.Odometry(stamp(round(t_s * 1e9)), "base_footprint", m.PoseWithCovariance(m.Pose(
        m.Point(x, y, 0.0), m.Quaternion(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))))
    msg.header.frame_id = frame
    return msg


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    t = np.arange(N_POSES) * POSE_DT_S
    truth = arc(t, *START, OMEGA_RAD_S)
    odom = arc(t, 0.0, 0.0, 0.0, OMEGA_RAD_S * ODOM_TURN_GAIN)
    site = site_map()
    angles = np.radians(np.arange(N_BEAMS, dtype=float))
    scans = []
    path = tmp_path_factory.mktemp("mobile") / "mobile.mcap"
    names = RobotModel(URDF).joint_names
    with path.open("wb") as f:
        rec = McapRecorder(f, chunk_size_bytes=64 * 1024)
        rec.attach("robot.urdf", "application/xml", URDF.read_bytes(), 0)
        rec.attach("launch.toml", "application/toml",
                   b"[run]\nname = 'mobile'\n[base]\nurdf = 'shared/robots/turtlebot3_waffle.urdf'\n"
                   b"mount_frame = 'arm_mount'\n", 0)
        goal = m.WallGoal(stamp(0), "w1", "time", SPEC_TOML)
        rec.write(topics.WALL_GOAL.key, goal.encode(), 0)
        for k in range(N_POSES):
            t_ns = round(t[k] * 1e9)
            js = m.JointState(stamp(t_ns), list(names), np.full(len(names), 0.01), np.zeros(len(names)),
                              np.zeros(len(names)))
            rec.write(topics.JOINT_STATES.key, js.encode(), t_ns)
            rec.write(topics.BASE_TRUTH.key, odometry(t[k], truth[k], "world").encode(), t_ns)
            rec.write(topics.ODOM.key, odometry(t[k], odom[k], "odom").encode(), t_ns)
            if k % SCAN_EVERY == 0 and k:
                x, y, yaw = truth[k]
                scanner = np.array([x + SCANNER_M[0] * math.cos(yaw), y + SCANNER_M[0] * math.sin(yaw), yaw])
                ranges, _ = predict_ranges(scanner, angles, site)
                ranges[ranges > RANGE_MAX_M] = np.inf
                ranges[:3] = (np.nan, RANGE_MIN_M / 2, RANGE_MAX_M + 1)   # never drawn
                scans.append((t[k], scanner, ranges))
                msg = m.LaserScan(stamp(t_ns), 0.0, 2 * math.pi - angles[1], angles[1], 0.0, 0.2,
                                  RANGE_MIN_M, RANGE_MAX_M, ranges.astype(np.float32), np.zeros(N_BEAMS, np.float32))
                msg.header.frame_id = "base_scan"
                rec.write(topics.SCAN.key, msg.encode(), t_ns)
        rec.finish()
    rrd = path.with_suffix(".rrd")
    result = rerun_log.convert(path, rrd)
    return {"rrd": rrd, "result": result, "truth": truth, "odom": odom, "t": t, "scans": scans, "site": site}


def chunks_by_entity(rrd: Path) -> dict[str, list[Any]]:
    """Every chunk's record batch, per entity path, read back with rerun's own reader."""
    out: dict[str, list[Any]] = defaultdict(list)
    for chunk in rr.chunk.RrdReader(rrd).stream():
        out[chunk.entity_path].append(chunk.to_record_batch())
    return out


def column(batches: list[Any], component: str) -> list[Any]:
    """The rows of one component (e.g. `Points3D:positions`) over an entity's chunks, in time order."""
    rows: list[tuple[float, Any]] = []
    for b in batches:
        if component not in b.schema.names:
            continue
        t = b.column(rerun_log.SIM_TIME).to_pylist() if rerun_log.SIM_TIME in b.schema.names else [None] * b.num_rows
        rows += [(-1.0 if ti is None else ti.total_seconds(), v) for ti, v in zip(t, b.column(component).to_pylist(),
                                                                               strict=True)]
    rows.sort(key=lambda r: r[0])
    return [v for _, v in rows]


@pytest.fixture(scope="module")
def entities(run: dict[str, Any]) -> dict[str, list[Any]]:
    return chunks_by_entity(run["rrd"])


def test_the_base_moves_on_its_ground_truth_and_carries_the_arm(run: dict[str, Any],
                                                               entities: dict[str, list[Any]]) -> None:
    tf = entities["/transforms/base_footprint"]
    xyz = np.array([r[0] for r in column(tf, "Transform3D:translation")])
    assert len(xyz) == N_POSES
    np.testing.assert_allclose(xyz[:, :2], run["truth"][:, :2], atol=1e-6)
    q = np.array([r[0] for r in column(tf, "Transform3D:quaternion")])
    np.testing.assert_allclose(2 * np.arctan2(q[:, 2], q[:, 3]), run["truth"][:, 2], atol=1e-6)
    assert {f for row in column(tf, "Transform3D:child_frame") for f in row} == {"base_footprint"}
    assert {f for row in column(tf, "Transform3D:parent_frame") for f in row} == {"site"}
    mount = entities["/transforms/arm_mount"]
    (mount_xyz,) = column(mount, "Transform3D:translation")
    np.testing.assert_allclose(mount_xyz[0], mount_offset(), atol=1e-6)   # pinocchio's reading of the URDF
    assert column(mount, "Transform3D:child_frame") == [["base_link"]]    # the arm's root link
    (half,) = column(entities["/base/body"], "Boxes3D:half_sizes")
    np.testing.assert_allclose(np.array(half[0]) * 2, [0.281, 0.306, 0.141], atol=1e-6)
    (center,) = column(entities["/base/body"], "Boxes3D:centers")
    assert center[0][0] == pytest.approx(-0.064)
    assert run["result"]["base"]["truth"] == N_POSES


def test_the_paths_and_the_odometrys_drift(run: dict[str, Any], entities: dict[str, list[Any]]) -> None:
    (truth_strip,) = column(entities["/base/path/truth"], "LineStrips3D:strips")
    (odom_strip,) = column(entities["/base/path/odom"], "LineStrips3D:strips")
    truth_xy, odom_xy = np.array(truth_strip[0])[:, :2], np.array(odom_strip[0])[:, :2]
    assert len(truth_xy) == len(odom_xy) == N_POSES
    np.testing.assert_allclose(odom_xy[0], START[:2], atol=1e-6)   # aligned on truth's first pose
    # the odometry in the site: the same arc from the same start, turning 2 % faster
    want = arc(run["t"], *START, OMEGA_RAD_S * ODOM_TURN_GAIN)
    np.testing.assert_allclose(odom_xy, want[:, :2], atol=1e-5)
    err = np.array(column(entities["/base/odom_error/position"], "Scalars:scalars")).ravel()
    yaw_err = np.array(column(entities["/base/odom_error/yaw"], "Scalars:scalars")).ravel()
    assert len(err) == len(yaw_err) == N_POSES
    assert err[0] == pytest.approx(0.0, abs=1e-9)
    assert err[-1] == pytest.approx(np.hypot(*(want[-1, :2] - run["truth"][-1, :2])), abs=1e-5)
    assert err[-1] > 0.002   # visible: 2 % of 1 rad of turn over 0.6 m
    assert yaw_err[-1] == pytest.approx((ODOM_TURN_GAIN - 1) * OMEGA_RAD_S * run["t"][-1], abs=1e-6)
    for name in ("x", "y", "yaw"):
        for source in ("truth", "odom"):
            assert len(column(entities[f"/base/{name}/{source}"], "Scalars:scalars")) == N_POSES, (name, source)


def test_scan_points_land_on_the_sites_obstacles(run: dict[str, Any], entities: dict[str, list[Any]]) -> None:
    clouds = column(entities["/base/scan"], "Points3D:positions")
    assert len(clouds) == len(run["scans"]) == (N_POSES - 1) // SCAN_EVERY
    site: SiteMap = run["site"]
    a, b, _ = site.segment_arrays()
    centers, radii = site.post_arrays()
    hits = 0
    for cloud, (_, _, ranges) in zip(clouds, run["scans"], strict=True):
        p = np.array(cloud)
        valid = np.isfinite(ranges) & (ranges >= RANGE_MIN_M) & (ranges <= RANGE_MAX_M)
        assert len(p) == valid.sum() > 0   # the NaN, the too near and the too far beams left out
        np.testing.assert_allclose(p[:, 2], SCANNER_M[2], atol=1e-9)
        # each point's distance to the nearest obstacle face or post surface
        e = b - a
        s = np.clip(np.einsum("nmk,mk->nm", p[:, None, :2] - a[None], e) / np.einsum("mk,mk->m", e, e), 0, 1)
        d_face = np.linalg.norm(p[:, None, :2] - (a[None] + s[..., None] * e[None]), axis=2).min(axis=1)
        d_post = np.abs(np.linalg.norm(p[:, None, :2] - centers[None], axis=2) - radii[None]).min(axis=1)
        assert np.minimum(d_face, d_post).max() < 0.001
        hits += len(p)
    # the column's face toward the base, y = 1.05 between x = 1.0 and 1.2, seen in the first scan
    first = np.array(clouds[0])
    on_face = first[(first[:, 0] > 1.0) & (first[:, 0] < 1.2) & (first[:, 1] < 1.1)]
    assert len(on_face) >= 3 and np.abs(on_face[:, 1] - 1.05).max() < 0.001
    assert run["result"]["base"]["scan_points"] == hits


def test_the_sites_obstacles_and_posts_are_drawn(run: dict[str, Any], entities: dict[str, list[Any]]) -> None:
    site = parse_spec(SPEC_TOML).site
    assert site is not None
    centers = column(entities["/site/obstacles"], "Boxes3D:centers")[0]
    half = column(entities["/site/obstacles"], "Boxes3D:half_sizes")[0]
    assert len(centers) == len(site.obstacles) == 2
    for c, h, o in zip(centers, half, site.obstacles, strict=True):
        np.testing.assert_allclose(c, [*o.center_m, o.size_m[2] / 2], atol=1e-6)   # standing on the floor
        np.testing.assert_allclose(np.array(h) * 2, o.size_m, atol=1e-6)
    posts = column(entities["/site/posts"], "Cylinders3D:centers")[0]
    np.testing.assert_allclose(np.array(posts)[:, :2], [p.center_m for p in site.posts], atol=1e-6)
    assert column(entities["/site/obstacles"], "CoordinateFrame:frame") == [["site"]]


@pytest.mark.processes
def test_rerun_verifies_the_mobile_rrd(run: dict[str, Any]) -> None:
    done = subprocess.run([str(RERUN), "rrd", "verify", str(run["rrd"])], capture_output=True, text=True,
                          env=RERUN_ENV)
    assert done.returncode == 0, done.stderr


def test_align_and_scan_points_pure() -> None:
    t = np.arange(5) * 0.1
    truth = replay_base.Track(t, np.column_stack([1 + t, 2 + 0 * t, 0 * t]), replay_base.about_z(np.full(5, 0.5)))
    # the same motion seen from a frame turned by -0.5 rad and shifted: aligned, it is the truth
    turn = replay_base.about_z(np.full(5, -0.5))
    rel = rerun_geometry.rotate_rows(turn, truth.xyz_m - truth.xyz_m[0]) + [3.0, -1.0, 0.0]
    odom = replay_base.Track(t, rel, replay_base.about_z(np.zeros(5)))
    aligned = replay_base.align(odom, truth)
    np.testing.assert_allclose(aligned.xyz_m, truth.xyz_m, atol=1e-12)
    np.testing.assert_allclose(aligned.yaw_rad, truth.yaw_rad, atol=1e-12)
    _, pos_err, yaw_err = replay_base.odom_error(aligned, truth)
    assert np.abs(pos_err).max() < 1e-12 and np.abs(yaw_err).max() < 1e-12
    scan = m.LaserScan(angle_min=0.0, angle_increment=math.pi / 2, range_min=0.1, range_max=2.0,
                       ranges=np.array([1.0, np.inf, 0.05, 1.5], np.float32))
    pts = replay_base.scan_points(scan, np.array([1.0, 1.0, 0.0]), replay_base.about_z(np.array(math.pi / 2)),
                                  np.array([-0.1, 0.0, 0.2]))
    # the base faces +y: the scanner 0.1 m behind it, beam 0 along +y, beam 3 (270 deg) along +x
    np.testing.assert_allclose(pts, [[1.0, 0.9 + 1.0, 0.2], [1.0 + 1.5, 0.9, 0.2]], atol=1e-6)


def test_without_ground_truth_the_base_and_its_scans_follow_the_odometry(tmp_path: Path) -> None:
    """The real robot's recording: /odom and /scan, no sim/base_pose; odom is then the site frame."""
    t = np.arange(51) * POSE_DT_S
    odom = arc(t, *START, OMEGA_RAD_S)
    site = site_map()
    path = tmp_path / "robot.mcap"
    with path.open("wb") as f:
        rec = McapRecorder(f)
        for k in range(len(t)):
            rec.write(topics.ODOM.key, odometry(t[k], odom[k], "odom").encode(), round(t[k] * 1e9))
        x, y, yaw = odom[-1]
        scanner = np.array([x + SCANNER_M[0] * math.cos(yaw), y + SCANNER_M[0] * math.sin(yaw), yaw])
        ranges, _ = predict_ranges(scanner, np.radians(np.arange(N_BEAMS, dtype=float)), site)
        ranges[ranges > RANGE_MAX_M] = np.inf
        scan = m.LaserScan(stamp(round(t[-1] * 1e9)), 0.0, 0.0, math.radians(1.0), 0.0, 0.2, RANGE_MIN_M,
                           RANGE_MAX_M, ranges.astype(np.float32))
        rec.write(topics.SCAN.key, scan.encode(), round(t[-1] * 1e9))
        rec.finish()
    result = rerun_log.convert(path, tmp_path / "robot.rrd")
    assert result["base"]["truth"] == 0 and result["base"]["odom"] == len(t)
    entities = chunks_by_entity(tmp_path / "robot.rrd")
    xyz = np.array([r[0] for r in column(entities["/transforms/base_footprint"], "Transform3D:translation")])
    np.testing.assert_allclose(xyz[:, :2], odom[:, :2], atol=1e-6)
    (cloud,) = column(entities["/base/scan"], "Points3D:positions")
    hit = np.array(cloud)
    want = scanner[:2] + ranges[np.isfinite(ranges)][:, None] * np.column_stack(
        [np.cos(scanner[2] + np.radians(np.flatnonzero(np.isfinite(ranges)))),
         np.sin(scanner[2] + np.radians(np.flatnonzero(np.isfinite(ranges))))])
    np.testing.assert_allclose(hit[:, :2], want, atol=1e-5)
    assert "/base/path/truth" not in entities and "/base/odom_error/position" not in entities
    assert "/transforms/arm_mount" not in entities   # no arm URDF attached: only the base
