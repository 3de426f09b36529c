"""The LDS-01 in MuJoCo, the site map and the localiser: scans from known poses, recovered within the
predicted accuracy, and every verdict reached for its reason."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from services.planner.localise import (
    DEGENERATE,
    FAR,
    GOOD,
    LOST,
    TOO_FEW,
    UNCERTAIN,
    LocaliseConfig,
    LocaliseError,
    Thresholds,
    localise,
    predict_ranges,
    wrap,
)
from services.sim.lidar import Lidar, LidarError, site_scene_xml
from shared.site import LDS01, Scan, Segment, SiteError, SiteMap, posts_at, site_map
from shared.wall import WallSpec, layout, load_spec

SCAN_HEIGHT_M = 0.0225          # inside the second course (15-30 mm)
POSTS = posts_at([(0.15, 0.40), (0.15, -0.40)])     # clear of the housings' shadows
NOMINAL = np.array([-0.05, 0.0, 0.0])
PRIOR_COV = np.diag([0.02 ** 2, 0.02 ** 2, math.radians(2.0) ** 2])


def three_courses() -> WallSpec:
    spec = load_spec()
    return dataclasses.replace(spec, wall=dataclasses.replace(spec.wall, courses=3))


class Site:
    """The MuJoCo site scene with the scanner on a stand-in base that can be moved."""

    def __init__(self, xml: str, seed: int = 0, noise: bool = True, exclude: str | None = "base") -> None:
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.lidar = Lidar(self.model, "base_scan", exclude_root=exclude, seed=seed, noise=noise)

    def place(self, pose: np.ndarray) -> None:
        self.data.qpos[:3] = [pose[0], pose[1], 0.0]
        self.data.qpos[3:7] = [math.cos(pose[2] / 2), 0.0, 0.0, math.sin(pose[2] / 2)]
        mujoco.mj_kinematics(self.model, self.data)

    def scans(self, n: int) -> list[Scan]:
        return [self.lidar.scan(self.data) for _ in range(n)]


@pytest.fixture(scope="module")
def spec() -> WallSpec:
    return three_courses()


@pytest.fixture(scope="module")
def the_map(spec: WallSpec) -> SiteMap:
    return site_map(spec, SCAN_HEIGHT_M, POSTS)


@pytest.fixture(scope="module")
def site(spec: WallSpec) -> Site:
    return Site(site_scene_xml(spec, POSTS, tuple(NOMINAL), SCAN_HEIGHT_M), seed=7)


# --- the sensor's figures and the simulated scanner -------------------------------------------------

def test_lds01_noise_follows_the_accuracy_figures() -> None:
    sig = LDS01.sigma_m(np.array([0.2, 0.499, 0.5, 2.0]))
    assert sig == pytest.approx([0.0075, 0.0075, 0.0125, 0.05])
    assert LDS01.beams * LDS01.angle_increment_rad == pytest.approx(2 * math.pi)
    assert LDS01.scan_time_s == pytest.approx(0.2)


BOX_XML = """<mujoco><worldbody>
  <geom name="box" type="box" pos="{x} 0 0.05" size="0.01 0.2 0.05"/>
  <body name="base" pos="0 0 0"><freejoint/>
    <geom name="chassis" type="box" pos="-0.09 0 0.04" size="0.08 0.08 0.04"/>
    <body name="lds">
      <geom type="cylinder" pos="0 0 0.03" size="0.006 0.004"/><site name="base_scan" pos="0 0 0.03"/>
    </body>
  </body></worldbody></mujoco>"""


def test_lidar_ranges_a_box_at_a_known_distance() -> None:
    scans = Site(BOX_XML.format(x=0.31), seed=1).scans(20)
    front = np.array([s.ranges_m[0] for s in scans])              # beam 0 looks along the scanner's x
    # the box's near face is at 0.30 m; 20 beams of 7.5 mm noise average within 4 sigma / sqrt(20)
    assert abs(front.mean() - 0.30) < 4 * 0.0075 / math.sqrt(20)
    assert 0.003 < front.std() < 0.013
    truth = Site(BOX_XML.format(x=0.31), noise=False).scans(1)[0]
    assert truth.ranges_m[0] == pytest.approx(0.30, abs=1e-9)
    assert truth.ranges_m[10] == pytest.approx(0.30 / math.cos(math.radians(10)), abs=1e-9)
    assert truth.angle_min_rad == 0.0 and truth.angle_increment_rad == pytest.approx(math.radians(1))


def test_lidar_reports_inf_beyond_range_and_minus_inf_too_near() -> None:
    far = Site(BOX_XML.format(x=3.61), noise=False).scans(1)[0]   # face at 3.6 m, past the 3.5 m range
    assert np.all(np.isposinf(far.ranges_m))
    near = Site(BOX_XML.format(x=0.11), noise=False).scans(1)[0]  # face at 0.10 m, inside the 0.12 m minimum
    assert np.isneginf(near.ranges_m[0]) and not near.valid()[0]


def test_lidar_does_not_see_the_robots_own_bodies() -> None:
    own = Site(BOX_XML.format(x=0.31), noise=False).scans(1)[0]
    back = own.ranges_m[180]                  # straight through the chassis behind the scanner
    assert np.isposinf(back)
    blind = Site(BOX_XML.format(x=0.31), noise=False, exclude=None).scans(1)[0]
    # without the exclusion every beam stops in the scanner's own housing, 6 mm out
    assert np.all(np.isneginf(blind.ranges_m))
    with pytest.raises(LidarError, match="no body named 'waffle'"):
        Lidar(Site(BOX_XML.format(x=0.31)).model, "base_scan", exclude_root="waffle")


# --- the site map -------------------------------------------------------------------------------

def test_site_map_holds_the_cut_course_the_housings_and_the_posts(spec: WallSpec, the_map: SiteMap) -> None:
    course1 = [p for p in layout(spec) if p.course == 1]
    assert len(course1) == 5
    labels = {s.what.split(" side")[0] for s in the_map.segments}
    assert labels == {p.label for p in course1} | {"feeder.full housing", "feeder.half housing"}
    assert len(the_map.posts) == 2 and the_map.posts[0].radius_m == pytest.approx(0.0125)
    # normals point out of the brick: the wall's face towards the base (-x) is among them
    normals = np.array([s.normal for s in the_map.segments if "course 1" in s.what])
    assert np.any(np.all(np.isclose(normals, [-1.0, 0.0], atol=1e-9), axis=1))
    with pytest.raises(SiteError, match=r"within 2 mm of the face at 15\.0 mm"):
        site_map(spec, 0.0155, POSTS)


def test_predicted_ranges_match_the_mujoco_scan(the_map: SiteMap) -> None:
    """The map's ray cast and MuJoCo's agree at the true pose (two independent implementations)."""
    pose = NOMINAL + [0.01, -0.02, math.radians(3)]
    truth = Site(site_scene_xml(three_courses(), POSTS, tuple(pose), SCAN_HEIGHT_M), noise=False).scans(1)[0]
    pred, _ = predict_ranges(pose, truth.angles_rad, the_map)
    ok = truth.valid()
    assert ok.sum() > 60
    assert np.max(np.abs(pred[ok] - truth.ranges_m[ok])) < 1e-6      # the scene's XML keeps 6 decimals


# --- the localiser ------------------------------------------------------------------------------

def test_thresholds_follow_from_the_bricklaying_tolerance() -> None:
    th = Thresholds.from_tolerance(tolerance_m=0.002, arm_error_m=0.0004, lever_m=0.42)
    # 0.8 mm each for position (at 2.45 sigma) and for heading times the 0.42 m lever (at 2 sigma)
    assert th.sigma_position_m == pytest.approx(0.0008 / math.sqrt(5.991))
    assert th.sigma_heading_rad == pytest.approx(0.0008 / 2 / 0.42)
    with pytest.raises(LocaliseError, match="leaves nothing"):
        Thresholds.from_tolerance(tolerance_m=0.001, arm_error_m=0.0012)


def test_covariance_is_honest_over_seeded_poses(site: Site, the_map: SiteMap) -> None:
    rng = np.random.default_rng(11)
    nees, errors, statuses = [], [], []
    for trial in range(60):
        true = NOMINAL + rng.uniform(-1, 1, 3) * [0.03, 0.03, math.radians(5)]
        prior = true + rng.normal(0, 1, 3) * np.sqrt(np.diag(PRIOR_COV))
        site.place(true)
        est = localise(site.scans(1), the_map, prior, PRIOR_COV)
        e = est.pose - true
        e[2] = wrap(e[2])
        statuses.append(est.status)
        assert 0.5 < est.chi2_per_dof < 2.5, (trial, est.chi2_per_dof)
        nees.append(float(e @ np.linalg.solve(est.covariance, e)))
        errors.append(e)
    # normalised estimation error squared: chi-square with 3 degrees of freedom for an honest
    # covariance (median 2.37, mean 3, 1 % above 11.34); one scan's fit has a heavier tail (a few
    # beams on a post or a face end carry the heading), so the mean is allowed up to twice
    nees_a = np.array(nees)
    assert 1.8 < np.median(nees_a) < 3.2, np.median(nees_a)
    assert 2.0 < np.mean(nees_a) < 6.0, np.mean(nees_a)
    assert np.mean(nees_a > 11.34) < 0.15, np.sort(nees_a)[-8:]
    # one scan is never good enough for the bricklaying thresholds: it asks for more scans
    assert statuses.count(UNCERTAIN) >= 57, statuses
    assert np.std(np.array(errors)[:, 0]) < 0.003                  # within a few mm on one scan


def test_a_prior_off_by_5_cm_and_3_deg_converges(site: Site, the_map: SiteMap) -> None:
    true = NOMINAL + [0.01, 0.015, math.radians(2)]
    site.place(true)
    prior = true + [0.05, 0.0, math.radians(3)]
    cov = np.diag([0.05 ** 2, 0.05 ** 2, math.radians(3) ** 2])
    est = localise(site.scans(10), the_map, prior, cov)
    e = est.pose - true
    assert np.linalg.norm(e[:2]) < 4 * est.sigma_position_m + 1e-4, (e, est.sigma_position_m)
    assert abs(e[2]) < 4 * est.sigma_heading_rad, (e, est.sigma_heading_rad)
    assert est.status in (UNCERTAIN, GOOD) and est.points_used > 200


def test_more_scans_shrink_the_uncertainty_and_enough_make_it_good(site: Site, the_map: SiteMap) -> None:
    site.place(NOMINAL)
    one = localise(site.scans(1), the_map, NOMINAL, PRIOR_COV)
    many = localise(site.scans(16), the_map, NOMINAL, PRIOR_COV)
    assert many.sigma_position_m == pytest.approx(one.sigma_position_m / 4, rel=0.35)
    assert "take more scans" in one.reason
    loose = LocaliseConfig(thresholds=Thresholds(sigma_position_m=0.002, sigma_heading_rad=math.radians(0.5)))
    assert localise(site.scans(16), the_map, NOMINAL, PRIOR_COV, loose).status == GOOD


LONG_WALL_XML = """<mujoco><worldbody>
  <geom name="wall" type="box" pos="0.31 0 0.05" size="0.01 1.5 0.05"/>
  <body name="base" pos="0 0 0"><freejoint/>
    <body name="lds"><geom type="sphere" pos="0 0 0.03" size="0.004"/><site name="base_scan" pos="0 0 0.03"/></body>
  </body></worldbody></mujoco>"""


def test_a_straight_wall_alone_is_degenerate_along_the_wall() -> None:
    wall = SiteMap((Segment(np.array([0.30, -1.5]), np.array([0.30, 1.5]), "wall face"),), (), 0.03)
    scans = Site(LONG_WALL_XML, seed=3).scans(5)
    est = localise(scans, wall, np.array([0.0, 0.01, 0.0]), PRIOR_COV)
    assert est.status == DEGENERATE, est.reason
    assert "position along (0.00, 1.00)" in est.reason
    assert abs(est.weak_direction[1]) > 0.99
    # the prior still holds the free direction: the combined sigma is the odometry's 20 mm
    assert est.sigma_position_m == pytest.approx(0.02, rel=0.05)


def test_the_wall_without_housings_or_posts_is_degenerate_along_it(spec: WallSpec) -> None:
    """The wall's 20 mm end faces lie inside the corner margin, so nothing fixes the along-wall position."""
    f = spec.feeder
    bare = dataclasses.replace(spec, feeder=dataclasses.replace(
        f, full=dataclasses.replace(f.full, housing_m=[0.0, 0.0, 0.0]),
        half=dataclasses.replace(f.half, housing_m=[0.0, 0.0, 0.0])))
    wall_only = site_map(bare, SCAN_HEIGHT_M)
    assert {s.what.split(" side")[0] for s in wall_only.segments} == {p.label for p in layout(bare) if p.course == 1}
    scans = Site(site_scene_xml(bare, (), tuple(NOMINAL), SCAN_HEIGHT_M), seed=5).scans(4)
    est = localise(scans, wall_only, NOMINAL, PRIOR_COV)
    assert est.status == DEGENERATE and "position along (0.00, 1.00)" in est.reason, est.reason


def test_a_map_of_another_site_is_lost(site: Site, spec: WallSpec) -> None:
    other = dataclasses.replace(spec, wall=dataclasses.replace(spec.wall, origin_m=[0.26, 0.02], heading_deg=60.0))
    wrong = site_map(other, SCAN_HEIGHT_M, posts_at([(0.5, 0.1)]))
    site.place(NOMINAL)
    est = localise(site.scans(3), wrong, NOMINAL, PRIOR_COV)
    assert est.status == LOST, est.reason
    assert "the map does not fit" in est.reason


def test_an_odometry_prior_that_claims_too_much_is_reported_far(site: Site, the_map: SiteMap) -> None:
    site.place(NOMINAL)
    prior = NOMINAL + [0.02, 0.0, 0.0]
    tight = np.diag([0.001 ** 2, 0.001 ** 2, math.radians(0.1) ** 2])
    est = localise(site.scans(5), the_map, prior, tight, LocaliseConfig(gates_m=(0.05, 0.03, 0.015)))
    assert est.status == FAR, est.reason
    assert "from odometry" in est.reason


POSTS_XML = """<mujoco><worldbody>
  <geom type="cylinder" pos="0.15 0.4 0.15" size="0.0125 0.15"/>
  <geom type="cylinder" pos="0.15 -0.4 0.15" size="0.0125 0.15"/>
  <body name="base" pos="-0.05 0 0"><freejoint/>
    <body name="lds"><geom type="sphere" pos="0 0 0.0225" size="0.004"/><site name="base_scan" pos="0 0 0.0225"/></body>
  </body></worldbody></mujoco>"""


def test_two_posts_alone_are_too_few_points() -> None:
    est = localise(Site(POSTS_XML, seed=2).scans(1), SiteMap((), POSTS, SCAN_HEIGHT_M), NOMINAL, PRIOR_COV)
    assert est.status == TOO_FEW, est.reason
    assert 4 <= est.points_valid <= 8, est.points_valid       # 2-4 beams on each 25 mm post at 0.45 m


def test_bad_input_is_refused_with_the_reason(the_map: SiteMap) -> None:
    with pytest.raises(LocaliseError, match="no scans"):
        localise([], the_map, NOMINAL, PRIOR_COV)
    scan = Scan(np.full(360, np.inf), 0.0, math.radians(1), 0.12, 3.5, 0.2, 0.2 / 360)
    with pytest.raises(LocaliseError, match="positive-definite"):
        localise([scan], the_map, NOMINAL, -PRIOR_COV)
    with pytest.raises(LocaliseError, match="3 finite numbers"):
        localise([scan], the_map, np.array([0.0, math.nan, 0.0]), PRIOR_COV)
    assert localise([scan], the_map, NOMINAL, PRIOR_COV).status == TOO_FEW
