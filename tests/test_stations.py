"""The station planner (services/planner/stations.py): the long wall's stations, checked against the
arm's IK independently of the planner's reach intervals, the bond kept across stations, the base's
clearance, the refusals, and a short wall that needs only today's base pose."""

from __future__ import annotations

import math
import tomllib
from itertools import pairwise

import numpy as np
import pytest
import tomli_w

from services.planner.stations import (
    WAFFLE_LENGTH_M,
    WAFFLE_WIDTH_M,
    StationError,
    StationPlan,
    drive_time_s,
    mount_offset,
    plan_stations,
    site_posts,
)
from shared import config as config_mod
from shared.kinematics import ArmIK, arm_ik
from shared.robot import RobotModel
from shared.site import FIDUCIAL_POST_RADIUS_M
from shared.wall import (
    LINE_CHECK_POINTS,
    WallSpec,
    WallSpecError,
    layout,
    load_spec,
    parse_spec,
    solve_down,
    tool_height_above_bottom,
)
from tests.specs import edited_spec

LAUNCH = config_mod.load(config_mod.ROOT / "shared" / "config" / "bricklaying.toml")
LONG = config_mod.ROOT / "shared" / "config" / "long_wall.toml"


@pytest.fixture(scope="module")
def ik() -> ArmIK:
    return arm_ik(RobotModel(LAUNCH.robot.urdf_path, LAUNCH.robot.tool_frame, LAUNCH.robot.armature))


@pytest.fixture(scope="module")
def mount() -> np.ndarray:
    return mount_offset()


@pytest.fixture(scope="module")
def long_plan(ik: ArmIK, mount: np.ndarray) -> StationPlan:
    return plan_stations(load_spec(LONG), ik, mount)


def long_with(**changes: object) -> WallSpec:
    """The long wall with changes given as section__key=value (site__surface_height_m: [site] surface_height_m)."""
    return edited_spec(LONG.read_text(), changes, ".")


def reaches(ik: ArmIK, spec: WallSpec, p_arm: np.ndarray, yaw_rad: float, margin_m: float) -> bool:
    """The place pose, its approach and the straight line between, from the base off by the margin."""
    for ex, ey in ((0, 0), (margin_m, 0), (-margin_m, 0), (0, margin_m), (0, -margin_m)):
        for s in np.linspace(0.0, 1.0, LINE_CHECK_POINTS):
            p = p_arm + np.array([ex, ey, spec.motion.approach_m * s])
            try:
                solve_down(ik, p, yaw_rad, None, "check")
            except WallSpecError:
                return False
    return True


def in_arm_frame(plan: StationPlan, station: int, p_site: np.ndarray) -> np.ndarray:
    s = plan.stations[station]
    th = s.pose[2]
    d = p_site[:2] - s.mount_m[:2]
    return np.array([math.cos(th) * d[0] + math.sin(th) * d[1], -math.sin(th) * d[0] + math.cos(th) * d[1],
                     p_site[2] - s.mount_m[2]])


def place_tool_site(plan: StationPlan, b: int) -> np.ndarray:
    spec, brick = plan.spec, plan.bricks[b]
    bottom = brick.center_m[2] - brick.placement.size_m[2] / 2 + spec.motion.place_gap_m
    return np.array([brick.center_m[0], brick.center_m[1], bottom + tool_height_above_bottom(spec)])


def rect_gap_m(a: np.ndarray, b: np.ndarray) -> float:
    """Distance between two convex polygons given as corners (0 when they overlap)."""
    def seg(p: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
        d = q1 - q0
        t = float(np.clip((p - q0) @ d / (d @ d), 0.0, 1.0))
        return float(np.linalg.norm(p - (q0 + t * d)))

    def inside(p: np.ndarray, poly: np.ndarray) -> bool:
        def cross(u: np.ndarray, v: np.ndarray) -> float:
            return float(u[0] * v[1] - u[1] * v[0])

        signs = [cross(poly[(k + 1) % 4] - poly[k], p - poly[k]) for k in range(4)]
        return all(s >= 0 for s in signs) or all(s <= 0 for s in signs)

    if any(inside(p, b) for p in a) or any(inside(p, a) for p in b):
        return 0.0
    return min(min(seg(p, b[k], b[(k + 1) % 4]) for p in a for k in range(4)),
               min(seg(p, a[k], a[(k + 1) % 4]) for p in b for k in range(4)))


# --- the long wall ------------------------------------------------------------------------------------

def test_long_wall_spec_is_long_and_three_courses(long_plan: StationPlan) -> None:
    spec = long_plan.spec
    ends = [(b.along_m - b.placement.size_m[0] / 2, b.along_m + b.placement.size_m[0] / 2) for b in long_plan.bricks]
    assert max(e for _, e in ends) - min(s for s, _ in ends) >= 1.2
    assert spec.wall.courses >= 3 and spec.wall.bond == "running"
    default = load_spec()
    assert (spec.brick.length_m, spec.brick.width_m, spec.brick.height_m) == (
        default.brick.length_m, default.brick.width_m, default.brick.height_m)


def test_long_wall_needs_three_stations_and_two_cannot_cover(long_plan: StationPlan, ik: ArmIK) -> None:
    assert len(long_plan.stations) == 3
    # three course-0 bricks pairwise so far apart that no mount position lays two of them: a station
    # between two bricks D apart is at least D/2 from one of them, and the IK reaches no brick that far
    # along the wall at any standoff the spec allows, not even without the margin; so 2 cannot do
    spec = long_plan.spec
    course0 = sorted((b for b in long_plan.bricks if b.placement.course == 0), key=lambda b: b.along_m)
    picks = [course0[0], course0[len(course0) // 2], course0[-1]]
    half_gap = min(b.along_m - a.along_m for a, b in pairwise(picks)) / 2
    assert half_gap > 0.25
    assert spec.stations is not None
    lo, hi = spec.stations.standoff_m
    assert spec.site is not None
    z = spec.site.surface_height_m + spec.motion.place_gap_m + tool_height_above_bottom(spec) - mount_offset()[2]
    for standoff in np.arange(lo, hi + 1e-9, 0.01):
        y = -(spec.brick.width_m / 2 + standoff)
        for dx in np.arange(half_gap, 0.46, 0.01):
            for sign in (1, -1):
                assert not reaches(ik, spec, np.array([sign * dx, y, z]), 0.0, 0.0), (standoff, dx)
    # and the planner itself refuses two
    with pytest.raises(StationError, match=r"needs 3 stations, more than stations.max_count 2"):
        plan_stations(long_with(stations__max_count=2, stations__standoff_m=[0.18, 0.18]), ik, mount_offset())


def test_every_brick_is_reachable_with_margin_from_its_station(long_plan: StationPlan, ik: ArmIK) -> None:
    spec = long_plan.spec
    assert spec.stations is not None
    assign = long_plan.assignment
    assert sorted(assign) == list(range(len(long_plan.bricks)))
    for b, k in assign.items():
        yaw = long_plan.bricks[b].placement.yaw_rad - long_plan.stations[k].pose[2]
        p = in_arm_frame(long_plan, k, place_tool_site(long_plan, b))
        assert reaches(ik, spec, p, yaw, spec.stations.reach_margin_m), long_plan.bricks[b].placement.label
    # the stations use the reach: with 20 mm more margin some brick would be out of reach from its station
    tight = [b for b, k in assign.items()
             if not reaches(ik, spec, in_arm_frame(long_plan, k, place_tool_site(long_plan, b)),
                            long_plan.bricks[b].placement.yaw_rad - long_plan.stations[k].pose[2],
                            spec.stations.reach_margin_m + 0.02)]
    assert tight


def test_support_order_is_kept_across_stations(long_plan: StationPlan) -> None:
    laid_at = {b: i for i, b in enumerate(b for v in long_plan.visits for b in v.bricks)}
    bricks = layout(long_plan.spec)
    crossed = 0
    for p in bricks:
        below = [q for q in bricks if q.course == p.course - 1
                 and abs(float(q.center_m[0] - p.center_m[0])) < (q.size_m[0] + p.size_m[0]) / 2]
        if p.course:
            assert below, p.label
        for q in below:
            assert laid_at[q.index] < laid_at[p.index], f"{p.label} laid before {q.label}"
            crossed += long_plan.assignment[q.index] != long_plan.assignment[p.index]
    assert crossed >= 4   # bricks over the joins between stations rest on bricks laid from the neighbour
    # the fewest moves: fewer than course by course, and one pass cannot keep the bond here
    assert long_plan.moves == 3
    assert long_plan.strategies["course by course"] == 6
    assert long_plan.strategies["station by station (one pass)"] is None


def test_drive_distance_and_time(long_plan: StationPlan) -> None:
    at = [s.along_m for s in long_plan.stations]
    steps = [abs(at[b.station] - at[a.station]) for a, b in pairwise(long_plan.visits)]
    assert long_plan.drive_m == pytest.approx(sum(steps))
    assert long_plan.drive_s == pytest.approx(sum(d / 0.26 + 0.26 / 2.5 for d in steps))
    assert drive_time_s(0.01) == pytest.approx(2 * math.sqrt(0.01 / 2.5))   # too short for full speed
    # stations at the mount's standoff, parallel to the wall, and spaced by at most the reach's span
    site = long_plan.spec.site
    assert site is not None
    for s in long_plan.stations:
        assert s.pose[2] == pytest.approx(math.radians(site.heading_deg))
    gaps = np.diff(at)
    lo, hi = long_plan.reach_m[0]
    assert np.all(gaps > 0) and np.all(gaps <= hi - lo + 0.042)


def test_footprint_keeps_clear_of_wall_and_obstacles(long_plan: StationPlan) -> None:
    spec = long_plan.spec
    assert spec.site is not None and spec.stations is not None
    clear = spec.stations.clearance_m
    face_y = spec.site.origin_m[1] + spec.brick.width_m / 2      # the wall runs along site x
    assert long_plan.footprint_m[0] == pytest.approx(WAFFLE_LENGTH_M)
    assert long_plan.footprint_m[1] == pytest.approx(WAFFLE_WIDTH_M)   # the feeder's trays sit within its width
    obstacles = [np.array([[o.center_m[0] + sx * o.size_m[0] / 2, o.center_m[1] + sy * o.size_m[1] / 2]
                           for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))]) for o in spec.site.obstacles]
    for s in long_plan.stations:
        c = s.footprint.corners()
        assert c[:, 1].min() - face_y >= clear - 1e-9
        for o in obstacles:
            assert rect_gap_m(c, o) >= clear - 1e-9
    # the drives sweep the footprint along the line between stations
    for a, b in pairwise(long_plan.visits):
        ca, cb = long_plan.stations[a.station].footprint.corners(), long_plan.stations[b.station].footprint.corners()
        swept = np.array([[min(ca[:, 0].min(), cb[:, 0].min()), ca[:, 1].min()],
                          [max(ca[:, 0].max(), cb[:, 0].max()), ca[:, 1].min()],
                          [max(ca[:, 0].max(), cb[:, 0].max()), ca[:, 1].max()],
                          [min(ca[:, 0].min(), cb[:, 0].min()), ca[:, 1].max()]])
        for o in obstacles:
            assert rect_gap_m(swept, o) >= clear - 1e-9


# --- refusals -------------------------------------------------------------------------------------------

def short_site(**site: object) -> str:
    """The default wall on a site (2 courses x 4 bricks), the feeder on the base away from the wall."""
    data = tomllib.loads(load_spec().source)
    data["site"] = {"origin_m": [0.20, -0.085], "heading_deg": 90.0, "surface_height_m": 0.166} | site
    data["stations"] = {"standoff_m": [0.19, 0.19]}
    data["feeder"]["full"]["position_m"] = [-0.06, 0.12]
    data["feeder"]["full"]["yaw_deg"] = 0.0
    data["feeder"]["half"]["position_m"] = [0.06, 0.12]
    data["feeder"]["half"]["yaw_deg"] = 0.0
    return tomli_w.dumps(data)


def test_short_wall_is_one_station_at_todays_base_pose(ik: ArmIK, mount: np.ndarray) -> None:
    # the site frame here is today's world frame with the work surface at the mount's height, so the
    # one station must put the arm's base where the fixed base stands: the origin, 0.2 m from the wall
    plan = plan_stations(parse_spec(short_site(), "short"), ik, mount)
    assert len(plan.stations) == 1 and plan.moves == 0 and plan.drive_m == 0.0
    s = plan.stations[0]
    assert np.allclose(s.mount_m[:2], [0.0, 0.0], atol=0.003)
    assert s.pose[2] == pytest.approx(math.pi / 2)
    assert len(plan.visits[0].bricks) == len(layout(plan.spec))


def test_refuses_a_brick_out_of_reach(ik: ArmIK, mount: np.ndarray) -> None:
    with pytest.raises(StationError, match=r"course 0 brick 0 \(full\) is out of the arm's reach from every station"):
        plan_stations(parse_spec(short_site(surface_height_m=0.6), "high"), ik, mount)


def test_refuses_a_blocked_station(ik: ArmIK, mount: np.ndarray) -> None:
    text = short_site() + '\n[[site.obstacles]]\nname = "crate"\ncenter_m = [-0.05, 0.0]\nsize_m = [0.1, 0.6, 0.2]\n'
    blocked = r"every station that reaches course \d brick \d \(\w+\) is blocked.*obstacle 'crate'"
    with pytest.raises(StationError, match=blocked):
        plan_stations(parse_spec(text, "crate"), ik, mount)


def test_refuses_a_drive_past_an_obstacle(ik: ArmIK, mount: np.ndarray) -> None:
    spec = long_with(wall__bricks_per_course=16, wall__courses=2, stations__standoff_m=[0.18, 0.18],
                     site__obstacles=[{"name": "post", "center_m": [0.5 + 0.336, 0.69], "size_m": [0.02, 0.02, 1.0]}])
    with pytest.raises(StationError, match=r"drive from station \d to station \d .*obstacle 'post'"):
        plan_stations(spec, ik, mount)


def test_refuses_a_standoff_too_close_for_the_footprint(ik: ArmIK, mount: np.ndarray) -> None:
    too_close = r"at a standoff of 150 mm the base's footprint overlaps the wall's face by 3 mm"
    with pytest.raises(StationError, match=too_close):
        plan_stations(long_with(stations__standoff_m=[0.10, 0.15]), ik, mount)


def test_needs_a_site(ik: ArmIK, mount: np.ndarray) -> None:
    with pytest.raises(StationError, match=r"no \[site\]"):
        plan_stations(load_spec(), ik, mount)


def fixed_feeder_spec(full_xy: list[float], half_xy: list[float]) -> WallSpec:
    return long_with(wall__bricks_per_course=16, wall__courses=2, stations__standoff_m=[0.18, 0.18],
                     feeder__placement="table",
                     **{"feeder.full__position_m": full_xy, "feeder.half__position_m": half_xy})


def test_fixed_feeder_costs_a_trip_per_brick(ik: ArmIK, mount: np.ndarray) -> None:
    # the feeder on the site behind the stations' line, the base driving back to it for every brick
    plan = plan_stations(fixed_feeder_spec([0.80, 0.89], [0.90, 0.89]), ik, mount)
    assert len(plan.stations) == 2 and plan.feeder_along_m is not None
    assert plan.footprint_m == pytest.approx((WAFFLE_LENGTH_M, WAFFLE_WIDTH_M))   # nothing rides on the base
    at = [s.along_m for s in plan.stations]
    trips = sum(2 * abs(at[v.station] - plan.feeder_along_m) * len(v.bricks) for v in plan.visits)
    assert plan.feeder_trips_m == pytest.approx(trips) and trips > 5.0
    trips_s = sum(2 * drive_time_s(at[v.station] - plan.feeder_along_m) * len(v.bricks) for v in plan.visits)
    assert plan.feeder_trips_s == pytest.approx(trips_s)
    assert plan.payload_kg == 0.0
    # from the feeder's station the arm picks from both slots (the IK, with the margin)
    spec = plan.spec
    assert spec.stations is not None and spec.site is not None
    mount_xy = np.array([spec.site.origin_m[0] + plan.feeder_along_m, spec.site.origin_m[1] + 0.01 + plan.standoff_m])
    for xy in (spec.feeder.full.position_m, spec.feeder.half.position_m):
        p = np.array([xy[0] - mount_xy[0], xy[1] - mount_xy[1], tool_height_above_bottom(spec) - mount[2]])
        assert reaches(ik, spec, p, 0.0, spec.stations.reach_margin_m)


def test_refuses_a_fixed_feeder_out_of_reach(ik: ArmIK, mount: np.ndarray) -> None:
    with pytest.raises(StationError, match=r"no free station on the line along the wall reaches the feeder's slots"):
        plan_stations(fixed_feeder_spec([0.80, 1.40], [0.90, 1.40]), ik, mount)


def test_site_posts_are_the_localisers_posts(long_plan: StationPlan) -> None:
    posts = site_posts(long_plan.spec)
    assert [p.center_m.tolist() for p in posts] == [[0.45, 1.0], [0.80, 1.0], [1.45, 1.0], [1.80, 1.0]]
    assert all(p.radius_m == 0.04 for p in posts)
    assert parse_spec(LONG.read_text().replace("radius_m = 0.04", ""), "test").site.posts[0].radius_m == \
        FIDUCIAL_POST_RADIUS_M   # the default: a 25 mm post
    assert site_posts(load_spec()) == ()
