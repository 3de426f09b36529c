"""A wall from the mobile base, station by station (services/planner/mobile_wall.py,
tools/lib/mobile_wall_run.py): the pure pieces, a short wall built in one process with its figures,
and the faults that must stop it with the reason, the base stopped and the arm at rest."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from services.planner.mobile_wall import (
    BaseFrames,
    DriveConfig,
    compose,
    drive_twist,
    footprint_covariance,
    in_the_way,
    inverse,
    station_plan,
)
from services.planner.stations import ArmClearance, StationError, frame_offset, mount_offset, plan_stations
from shared import config as config_mod
from shared import topics
from shared.config import ROOT
from shared.kinematics import arm_ik
from shared.robot import RobotModel
from shared.site import Scan
from shared.wall import WallSpec
from tests.specs import edited_spec
from tools.lib.mobile_wall_run import build_mobile_in_process, wall_metrics

LONG_WALL = ROOT / "shared" / "config" / "long_wall.toml"
MOBILE_WALL = ROOT / "shared" / "config" / "mobile_wall.toml"
# one course of 8 bricks (0.33 m): two stations, a drive between them, and the base put down 4 cm
# short of the first
SHORT = {"wall__courses": 1, "wall__bricks_per_course": 8, "site__base_start": [0.62, 0.70, 0.0]}


def short_spec(**more: object) -> WallSpec:
    return edited_spec(LONG_WALL.read_text(), SHORT | more, ".")


@pytest.fixture(scope="module")
def cfg() -> config_mod.Config:
    return config_mod.load(MOBILE_WALL)


@pytest.fixture(scope="module")
def frames(cfg: config_mod.Config) -> BaseFrames:
    return BaseFrames(frame_offset(cfg.base.urdf_path, "base_scan"), mount_offset(cfg.base.urdf_path))


# --- the pure pieces ------------------------------------------------------------------------------

def test_poses_compose_and_invert() -> None:
    a, b = (0.3, -0.2, 0.7), (0.1, 0.05, -1.2)
    c = compose(a, b)
    back = compose(inverse(a), c)
    assert np.allclose(back, b, atol=1e-12)
    assert np.allclose(compose(a, inverse(a)), (0.0, 0.0, 0.0), atol=1e-12)


def test_the_drive_slows_to_the_station_and_steers_back_to_the_line() -> None:
    cfg = DriveConfig()
    target = (1.0, 0.7, 0.0)
    full = cfg.speed_m_s
    v, w, along = drive_twist((0.5, 0.7, 0.0), target, 0.0, cfg, 0.01)     # from rest: one step of the ramp
    assert v == pytest.approx(cfg.accel_m_s2 * 0.01) and w == 0.0 and along == pytest.approx(0.5)
    v, _, _ = drive_twist((0.5, 0.7, 0.0), target, full, cfg)               # under way: the speed limit
    assert v == full
    v, _, along = drive_twist((0.99, 0.7, 0.0), target, full, cfg)         # 10 mm to go: sqrt(2 a d)
    assert v == pytest.approx(math.sqrt(2 * cfg.accel_m_s2 * (0.01 - cfg.stop_tol_m / 2)))
    v, _, _ = drive_twist((1.2, 0.7, 0.0), target, -full, cfg)              # past it: backwards
    assert v == -full
    _, w, _ = drive_twist((0.5, 0.69, 0.0), target, full, cfg)             # right of the line, forward: turn left
    assert w > 0
    _, w, _ = drive_twist((0.5, 0.7, 0.05), target, full, cfg)             # heading left of the line: turn right
    assert w == pytest.approx(-cfg.heading_gain_per_s * 0.05)


def test_a_return_in_the_corridor_ahead_stops_the_way(frames: BaseFrames) -> None:
    def scan_with(point_xy: tuple[float, float]) -> Scan:
        ranges = np.full(360, np.inf)
        x, y = point_xy[0] - frames.scan_m[0], point_xy[1] - frames.scan_m[1]   # base -> scanner frame
        k = round(math.degrees(math.atan2(y, x))) % 360
        ranges[k] = math.hypot(x, y)
        return Scan(ranges, 0.0, math.radians(1.0), 0.12, 3.5, 0.2, 0.2 / 360)

    cfg = DriveConfig()
    front = frames.body_center_x_m + frames.length_m / 2
    gap = in_the_way(scan_with((front + 0.05, 0.0)), True, frames, cfg)
    assert gap == pytest.approx(0.05, abs=0.003)
    assert in_the_way(scan_with((front + 0.05, 0.0)), False, frames, cfg) is None     # behind us when reversing
    assert in_the_way(scan_with((front + 0.05, 0.3)), True, frames, cfg) is None      # beside the corridor
    assert in_the_way(scan_with((front + 0.3, 0.0)), True, frames, cfg) is None       # beyond the look-ahead


def test_the_footprints_covariance_carries_the_scanners_heading_error_as_position(frames: BaseFrames) -> None:
    from services.planner.mobile_wall import base_from_scanner

    cov = np.diag([1e-6, 4e-6, 1e-4])
    heading = 0.4
    j = np.zeros((3, 3))
    p0 = base_from_scanner((1.0, 2.0, heading), frames)
    for k in range(3):   # finite differences of the footprint's pose by the scanner's
        d = np.zeros(3)
        d[k] = 1e-7
        p1 = base_from_scanner((1.0 + d[0], 2.0 + d[1], heading + d[2]), frames)
        j[:, k] = (np.array(p1) - np.array(p0)) / 1e-7
    assert np.allclose(footprint_covariance(cov, heading, frames), j @ cov @ j.T, rtol=1e-5, atol=1e-15)


def test_a_visit_is_planned_in_the_arms_frame_from_the_estimate(cfg: config_mod.Config, frames: BaseFrames) -> None:
    from services.planner.stations import site_bricks

    spec = short_spec()
    model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    ik = arm_ik(model)
    # the site and the wall run the same way in this spec: a brick's yaw is the same in both
    lay = [replace(b.placement, center_m=b.center_m) for b in site_bricks(spec)[:2]]
    base = (0.66, 0.699, math.radians(0.3))
    plan, scene = station_plan(spec, model, ik, str(cfg.robot.urdf_path), base, frames, lay, [])
    mount = compose(base, (float(frames.mount_m[0]), float(frames.mount_m[1]), 0.0))
    for p, site in zip(plan.bricks, lay, strict=True):
        x, y, yaw = compose(mount, (float(p.center_m[0]), float(p.center_m[1]), p.yaw_rad))
        assert (x, y) == pytest.approx((site.center_m[0], site.center_m[1]), abs=1e-12)
        assert p.center_m[2] == pytest.approx(site.center_m[2] - frames.mount_m[2], abs=1e-12)
        assert yaw == pytest.approx(site.yaw_rad, abs=1e-12)
    assert scene.checks >= 0 and len(plan.tasks) == 2


def test_the_arm_clearing_its_own_base_decides_what_a_station_reaches(cfg: config_mod.Config) -> None:
    """From the Waffle's plate the arm reaches the floor only with its upper arm against its own
    base: a wall on the floor is refused when the clearance counts, and is planned when it does not."""
    spec = short_spec(site__surface_height_m=0.0)
    model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    ik = arm_ik(model)
    mount = mount_offset(cfg.base.urdf_path)
    assert plan_stations(spec, ik, mount).stations          # the IK alone: reachable
    clear = ArmClearance(cfg.robot.urdf_path, ik.chain.joint_names, spec.motion.collision_margin_m)
    with pytest.raises(StationError, match="out of the arm's reach from every station"):
        plan_stations(spec, ik, mount, clear)
    assert plan_stations(short_spec(), ik, mount, clear).stations   # on the 60 mm footing


# --- the short wall in one process --------------------------------------------------------------

@pytest.mark.slow
def test_a_short_wall_builds_from_two_stations(cfg: config_mod.Config) -> None:
    run = build_mobile_in_process(cfg, short_spec())
    rep, wall = run.report, run.report.wall
    assert wall.state == "succeeded", wall.message
    assert (wall.placed, wall.total, wall.collisions, wall.drops) == (8, 8, 0, 0), wall.table()
    assert wall.max_error_mm < 2.0 and wall.max_yaw_error_deg < 1.0, wall.table()
    assert len(rep.stops) == 2 and all(s.status == "good" for s in rep.stops)
    # the base was put down 12 mm and 0.8 deg off: the localiser finds it to well under a millimetre
    assert all(s.error_mm < 1.0 and abs(s.error_deg) < 0.2 for s in rep.stops), rep.table()
    # the first drive went by odometry from where the base should have been, so it stopped 12 mm past
    # station 0; the fix found that, and the drive to station 1 was 12 mm short of their 146 mm
    assert rep.stops[1].drive_m == pytest.approx(0.146 - 0.012, abs=0.003)
    # the joint between the stations' bricks carries both fixes' errors along the wall (each ~0.3 mm
    # sigma): within the tolerance, not within one fix's
    assert rep.alignment_pairs == 1 and rep.joint_error_mm < 2.0 and rep.alignment_across_mm < 1.0
    assert rep.straightness_mm < 1.0 and rep.bricks_per_hour_with_moves > 300
    assert rep.ok
    straight, across, joint, pairs = wall_metrics(run.run_plan, wall, run.poses)   # the same from the parts
    assert (max(straight), across, joint, pairs) == (rep.straightness_mm, rep.alignment_across_mm,
                                                     rep.joint_error_mm, rep.alignment_pairs)


# --- faults ------------------------------------------------------------------------------------------

def _with_obstacle(extra: dict[str, object]) -> WallSpec:
    obstacles = tomllib.loads(LONG_WALL.read_text())["site"]["obstacles"] + [extra]
    return short_spec(site__obstacles=obstacles)


def test_a_base_blocked_by_something_off_the_map_stops_short(cfg: config_mod.Config) -> None:
    """Put down 26 cm short of station 0, with a bucket nobody mapped between: the base sets off,
    sees the bucket in its way and stops clear of it."""
    far = {"site__base_start": [0.40, 0.70, 0.0]}
    hidden = _with_obstacle({"name": "a bucket nobody mapped", "center_m": [0.64, 0.70], "size_m": [0.05, 0.05, 0.25]})
    run = build_mobile_in_process(cfg, short_spec(**far), sim_spec=edited_spec(hidden.source, far, "."))
    wall = run.report.wall
    assert wall.state == "aborted" and "blocked: something not on the site map" in wall.message, wall.message
    assert "short of station 0" in wall.message and wall.placed == 0 and wall.collisions == 0
    assert run.report.path[-1][1] > 0.40 + 0.012 + 0.01     # it had set off
    assert run.base_speed_m_s < 0.005 and run.arm_speed_rad_s < 0.05
    assert run.base_clearance_m > 0.05      # stopped well clear of it


def test_localisation_lost_aborts_before_any_brick(cfg: config_mod.Config) -> None:
    run = build_mobile_in_process(cfg, short_spec(), sim_spec=short_spec(site__posts=[]))
    wall = run.report.wall
    assert wall.state == "aborted" and "localisation" in wall.message and "station 0" in wall.message, wall.message
    assert wall.placed == 0 and run.report.stops[0].status != "good"
    assert run.base_speed_m_s < 0.005 and run.arm_speed_rad_s < 0.05


# --- over the bus: the base killed mid-drive ------------------------------------------------------

@pytest.mark.processes
def test_the_base_killed_mid_drive_aborts_the_wall_with_the_base_stopped(tmp_path: Path) -> None:
    from shared.bus import Bus
    from shared.goal_client import GoalClient
    from shared.messages import BuildWallGoal, WallStatus
    from shared.nodes import BUILD_WALL
    from tests.conftest import Service, wait_until
    from tools.lib.variants import write_variant

    spec = short_spec(site__base_start=[0.40, 0.70, 0.0])     # a 26 cm drive to station 0 first
    wall = tmp_path / "wall.toml"
    wall.write_text(spec.source)
    cfg_path = write_variant(tmp_path, {"bus": {"await_services": []}, "recorder": {"required": False},
                                        "run": {"realtime_priority": 0}, "sim": {"wall": str(wall)}},
                             "mobile_wall.toml", base=MOBILE_WALL)
    cfg = config_mod.load(cfg_path)
    procs = [Service("router", cfg_path, tmp_path)]
    try:
        procs[0].wait_output("router listening")
        procs += [Service(n, cfg_path, tmp_path) for n in ("sim", "controller", "planner", "base")]
        for p in procs[1:]:
            p.wait_output("ready", 90.0)
        base = procs[4]
        with Bus(cfg.bus, "test") as bus:
            truth = bus.latest(topics.BASE_TRUTH)
            states = bus.latest(topics.JOINT_STATES)
            killed: list[float] = []

            def on_feedback(st: WallStatus) -> None:
                if st.phase == "drive" and not killed:
                    wait_until(lambda: truth.value is not None and truth.value.twist.twist.linear.x > 0.05, 20.0,
                               "the base under way")
                    base.kill()
                    killed.append(truth.value.header.stamp.ns * 1e-9)

            result, _ = GoalClient(bus, BUILD_WALL, on_feedback).run(BuildWallGoal("time", spec.source), 120.0)
            assert killed, "the goal never drove"
            assert result is not None and result.state == WallStatus.ABORTED, result
            assert "base" in result.message and ("left the bus" in result.message or "no odometry" in result.message), \
                result.message
            assert all(b.outcome == 0 for b in result.bricks)      # nothing laid, nothing half-done
            # the wheels' own watchdog stopped the base; the controller holds the arm
            t_kill = killed[0]
            wait_until(lambda: truth.value.header.stamp.ns * 1e-9 > t_kill + 1.0, 20.0, "a second after the kill")
            tw = truth.value.twist.twist
            assert abs(tw.linear.x) < 0.005 and abs(tw.angular.z) < 0.02, tw
            assert float(np.abs(states.value.velocity).max()) < 0.05
    finally:
        for p in procs[::-1]:
            p.kill()


def test_a_wrong_base_start_and_a_launch_file_without_a_base_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    from shared.wall import WallSpecError
    from tools.wall import DEFAULT_LAUNCH
    from tools.wall import main as wall_main

    with pytest.raises(WallSpecError, match=r"site.base_start \[0.62, 0.7\] must be \[x_m, y_m, heading_deg\]"):
        short_spec(site__base_start=[0.62, 0.70])
    with pytest.raises(WallSpecError, match=r"site.base_start .* must lie within"):
        short_spec(site__base_start=[900.0, 0.70, 0.0])
    assert wall_main(["--wall", str(LONG_WALL), "--config", str(DEFAULT_LAUNCH), "--in-process"]) == 2
    assert "has a [site]: it is built from a mobile base" in capsys.readouterr().err


def test_the_site_layout_is_where_the_station_planner_puts_every_brick() -> None:
    from services.planner.stations import site_bricks
    from shared.wall import site_layout

    spec = edited_spec(LONG_WALL.read_text(), {"site__heading_deg": 30.0, "wall__origin_m": [0.1, -0.2],
                                               "wall__heading_deg": 10.0}, ".")
    for p, b in zip(site_layout(spec), site_bricks(spec), strict=True):
        assert np.allclose(p.center_m, b.center_m, atol=1e-12) and p.index == b.placement.index
        assert p.yaw_rad == pytest.approx(math.radians(30.0))
