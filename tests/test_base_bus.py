"""The mobile base on the bus: router, recorder, sim (shared/config/mobile.toml: the arm on the Waffle)
and the base service as real processes, driven by /cmd_vel as a teleop would (docs/mobile.md, The base on the
bus). Every figure is taken in the sim's time, from the messages' stamps, so a loaded machine that
runs the sim slower than real time changes nothing but the wall time.

The tests share one set of processes and run in order; the last ones kill the base and then read the
recording.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services.base.__main__ import odom_transform, odometry_message, wheel_command
from services.base.core import POSE_COVARIANCE_DIAGONAL, DriveError, Odometry, twist_of
from services.sim.__main__ import make_sim, wheel_targets_of
from services.sim.core import Simulator
from services.sim.mobile import MobileSim
from shared import config as config_mod
from shared import topics
from shared.bus import Bus
from shared.config import ROOT
from shared.messages import EStop, Header, JointState, Time, Twist, Vector3
from tests.conftest import Service, wait_until
from tools.lib.variants import write_variant

MOBILE_TOML = ROOT / "shared" / "config" / "mobile.toml"
DEMO_TOML = ROOT / "shared" / "config" / "demo.toml"
START_S = 60.0        # the sim builds the mobile scene; two cores shared with other work
RAMP_S = 0.2 / 2.5    # 0.2 m/s down at the 2.5 m/s^2 deceleration limit
MOBILE_KEYS = {t.key for t in topics.MOBILE}


# --- the shell's pure parts ---------------------------------------------------------------------

def test_a_twist_that_is_not_finite_is_refused_and_the_ground_robots_parts_kept() -> None:
    assert twist_of((0.2, 0.0, 0.0), (0.0, 0.0, -0.5)) == (0.2, -0.5)
    for bad in ((math.nan, 0.0, 0.0), (0.0, math.inf, 0.0)):
        with pytest.raises(DriveError, match="not finite"):
            twist_of(bad, (0.0, 0.0, 0.0))
    with pytest.raises(DriveError, match="not finite"):
        twist_of((0.0, 0.0, 0.0), (0.0, 0.0, -math.inf))


def test_odometry_as_turtlebot3_node_sends_it() -> None:
    o = Odometry(x_m=0.3, y_m=-0.1, theta_rad=math.pi / 2, v_m_s=0.2, omega_rad_s=0.5)
    msg = odometry_message(o, Time(3, 0))
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_footprint")
    q = msg.pose.pose.orientation
    assert (q.z, q.w) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5)))
    assert msg.twist.twist.linear.x == 0.2 and msg.twist.twist.angular.z == 0.5
    cov = msg.pose.covariance.reshape(6, 6)
    assert np.diag(cov).tolist() == list(POSE_COVARIANCE_DIAGONAL) and np.count_nonzero(cov) == 6
    (tf,) = odom_transform(o, Time(3, 0)).transforms
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_footprint")
    assert (tf.transform.translation.x, tf.transform.translation.y) == (0.3, -0.1)


def test_wheel_commands_are_checked_by_the_sim() -> None:
    ok = wheel_command(np.array([1.0, -2.0]), Time())
    assert wheel_targets_of(ok).tolist() == [1.0, -2.0]
    swapped = JointState(Header(), ["wheel_right_joint", "wheel_left_joint"], np.zeros(0), np.array([3.0, 4.0]))
    assert wheel_targets_of(swapped).tolist() == [4.0, 3.0]
    for bad, match in ((JointState(Header(), ["wheel_left_joint"], np.zeros(0), np.array([1.0])), "lacks"),
                       (wheel_command(np.array([math.nan, 0.0]), Time()), "not finite"),
                       (JointState(Header(), ["wheel_left_joint", "wheel_right_joint"], np.zeros(0), np.ones(1)),
                        "velocities")):
        with pytest.raises(ValueError, match=match):
            wheel_targets_of(bad)


def test_the_mobile_launch_file_builds_the_arm_on_the_base_and_nothing_changes_without_it() -> None:
    cfg = config_mod.load(MOBILE_TOML)
    assert cfg.base.enabled and "base" in cfg.launch.services and cfg.run.time_mode == "realtime"
    sim = make_sim(cfg)
    assert isinstance(sim, MobileSim) and sim.joint_names == make_sim(config_mod.load(DEMO_TOML)).joint_names
    assert type(make_sim(config_mod.load(DEMO_TOML))) is Simulator
    cfg.sim.wall = str(ROOT / "shared" / "config" / "wall.toml")     # a table's wall: no site to stand on
    with pytest.raises(ValueError, match="needs the wall's \\[site\\] with base_start"):
        make_sim(cfg)
    cfg.sim.payload_kg = 0.05
    with pytest.raises(ValueError, match="takes no payload"):
        make_sim(cfg)


# --- the processes -------------------------------------------------------------------------------

class Watch:
    """Every message of some topics, as (stamp in s, message), from the start of the session."""

    def __init__(self, bus: Bus, *tops: topics.Topic):
        self.lock = threading.Lock()
        self.got: dict[str, list[tuple[float, Any]]] = {t.key: [] for t in tops}
        for t in tops:
            bus.subscribe(t, functools.partial(self._add, t.key))

    def _add(self, key: str, msg: Any) -> None:
        stamp = msg.transforms[0].header.stamp if key == topics.TF.key else msg.header.stamp
        with self.lock:
            self.got[key].append((stamp.ns * 1e-9, msg))

    def __call__(self, topic: topics.Topic, since_s: float = -1.0) -> list[tuple[float, Any]]:
        with self.lock:
            return [(t, m) for t, m in self.got[topic.key] if t >= since_s]

    def now_s(self) -> float:
        """The sim's time: the newest ground truth's stamp."""
        truth = self(topics.BASE_TRUTH)
        return truth[-1][0] if truth else -1.0


def braking(samples: list[tuple[float, Any]], since_s: float, v_m_s: float = 0.2) -> tuple[float, float]:
    """(when the base began to slow from v, when it was at rest) in sim time, from /odom or ground truth
    samples after `since_s`: the first below 95 % of v, then the first after it below 5 mm/s."""
    speeds = [(t, m.twist.twist.linear.x) for t, m in samples if t >= since_s]
    onset = next(t for t, v in speeds if v < 0.95 * v_m_s)
    rest = next(t for t, v in speeds if t >= onset and abs(v) < 0.005)
    return onset, rest


class Rig:
    def __init__(self, bus: Bus, watch: Watch, base: Service, sim: Service, config: Path, recorder: Service,
                 recording: Path):
        self.bus, self.watch, self.base, self.sim, self.config = bus, watch, base, sim, config
        self.recorder, self.recording = recorder, recording
        self.cmd = bus.publisher(topics.CMD_VEL)
        self.last_cmd_s: float | None = None   # sim time of the last /cmd_vel the drive test sent
        self.estop = bus.publisher(topics.ESTOP)

    def drive(self, v_m_s: float, sim_seconds: float, period_s: float = 0.05) -> tuple[float, float]:
        """/cmd_vel at v every `period_s` (wall clock) until `sim_seconds` of sim time passed: (start, end) in
        sim time."""
        t0 = self.watch.now_s()
        while self.watch.now_s() < t0 + sim_seconds:
            self.cmd.put(Twist(Vector3(v_m_s, 0.0, 0.0), Vector3()))
            time.sleep(period_s)
        return t0, self.watch.now_s()

    def wait_sim(self, sim_seconds: float) -> float:
        t0 = self.watch.now_s()
        wait_until(lambda: self.watch.now_s() >= t0 + sim_seconds, 60.0, f"{sim_seconds} s of sim time",
                   lambda: self.base.output[-2000:] + self.sim.output[-2000:])
        return self.watch.now_s()

    def odom_at(self, t_s: float) -> Any:
        """The first /odom stamped at or after t_s."""
        return wait_until(lambda: next((m for t, m in self.watch(topics.ODOM, t_s)), None), 30.0, f"/odom at {t_s}")

    def diag(self, name: str, since_s: float = -1.0) -> dict[str, str]:
        statuses = [s for _, a in self.watch(topics.DIAGNOSTICS, since_s) for s in a.status if s.name == name]
        return {kv.key: kv.value for kv in statuses[-1].values} if statuses else {}

    def next_diag(self, name: str, since_s: float) -> dict[str, str]:
        """The first diagnostics of `name` stamped after `since_s` (they come once a second)."""
        out: dict[str, str] = wait_until(lambda: self.diag(name, since_s), 30.0, f"{name}'s diagnostics")
        return out

    def base_diag(self, since_s: float = -1.0) -> dict[str, str]:
        return self.diag("base", since_s)


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    tmp: Path = tmp_path_factory.mktemp("base_bus")
    cfg_path = write_variant(tmp, {"bus": {"await_services": []}, "recorder": {"required": False},
                                   "run": {"realtime_priority": 0}}, "mobile.toml", base=MOBILE_TOML)
    cfg = config_mod.load(cfg_path)
    procs = [Service("router", cfg_path, tmp)]
    r: Rig | None = None
    try:
        procs[0].wait_output("router listening")
        recording = tmp / "base.mcap"
        procs.append(Service("recorder", cfg_path, tmp, "--output", str(recording)))
        procs[1].wait_output("recording to", START_S)
        procs += [Service("sim", cfg_path, tmp), Service("base", cfg_path, tmp)]
        for p in procs[2:]:
            p.wait_output("ready", START_S)
        with Bus(cfg.bus, "test") as bus:
            watch = Watch(bus, topics.ODOM, topics.TF, topics.SCAN, topics.BASE_TRUTH, topics.DIAGNOSTICS,
                          topics.WHEEL_COMMAND)
            r = Rig(bus, watch, procs[3], procs[2], cfg_path, procs[1], recording)
            wait_until(lambda: watch(topics.ODOM) and watch.now_s() > 0.5, START_S, "/odom and the sim's time")
            yield r
    finally:
        for p in ([r.base] if r is not None else []) + procs[::-1]:
            p.kill()




@pytest.mark.processes
def test_cmd_vel_for_2_s_drives_0_4_m_by_odometry_and_ground_truth(rig: Rig) -> None:
    start = rig.odom_at(rig.watch.now_s())
    x0 = start.pose.pose.position.x
    t0, t1 = rig.drive(0.2, 2.0)
    odom = rig.odom_at(t0 + 2.0)
    travelled_m = odom.pose.pose.position.x - x0
    # 0.2 m/s for 2 s, less the 8 mm the 2.5 m/s^2 ramp up costs
    expected_m = 0.2 * 2.0 - 0.2 * RAMP_S / 2
    truth = next(m for t, m in rig.watch(topics.BASE_TRUTH, t0 + 2.0))
    print(f"\n/cmd_vel 0.2 m/s for 2 s of sim time: /odom {travelled_m * 1000:.1f} mm (expected "
          f"{expected_m * 1000:.0f}), ground truth x {truth.pose.pose.position.x * 1000:.1f} mm, odom x "
          f"{odom.pose.pose.position.x * 1000:.1f}")
    assert travelled_m == pytest.approx(expected_m, rel=0.03)
    assert odom.pose.pose.position.x == pytest.approx(truth.pose.pose.position.x, abs=0.004)
    assert odom.twist.twist.linear.x == pytest.approx(0.2, abs=0.01)
    # /tf carries the same pose as /odom, stamp for stamp (the two topics arrive on queues of their own)
    def tf_x_at_odom_stamp() -> float | None:
        for _, m in rig.watch(topics.TF, t0):
            if m.transforms[0].header.stamp.ns == odom.header.stamp.ns:
                return float(m.transforms[0].transform.translation.x)
        return None

    wait_until(lambda: tf_x_at_odom_stamp() is not None, 5.0, "/tf at the stamp of /odom")
    tfs = [m for _, m in rig.watch(topics.TF, t0)]
    assert all((m.transforms[0].header.frame_id, m.transforms[0].child_frame_id) == ("odom", "base_footprint")
               for m in tfs)
    assert tf_x_at_odom_stamp() == pytest.approx(odom.pose.pose.position.x, abs=1e-9)
    rates = np.diff([t for t, _ in rig.watch(topics.ODOM, t0)])
    assert 1 / np.median(rates) == pytest.approx(50.0, rel=0.1)
    rig.last_cmd_s = t1


@pytest.mark.processes
def test_without_cmd_vel_the_watchdog_ramps_the_base_to_rest(rig: Rig) -> None:
    last_cmd_s = rig.last_cmd_s
    if last_cmd_s is None:
        pytest.skip("follows the drive test, which leaves the base running without /cmd_vel")
    rig.wait_sim(1.5)
    wait_until(lambda: rig.base_diag().get("watchdog") == "tripped", 10.0, "diagnostics: watchdog tripped")
    # when the base itself last had a /cmd_vel, in the sim's time: the test's own view of that time lags
    # on a loaded machine, the base's does not
    received_s = float(rig.base_diag()["last_cmd_vel_s"])
    assert last_cmd_s - 0.5 < received_s
    onset_s, rest_s = braking(rig.watch(topics.ODOM), received_s - 0.2)
    print(f"\nwatchdog: the base slows {(onset_s - received_s) * 1000:.0f} ms after the last /cmd_vel it had "
          f"(timeout 500 ms), at rest {(rest_s - onset_s) * 1000:.0f} ms later by /odom (the ramp: "
          f"{RAMP_S * 1000:.0f} ms)")
    # the trip comes at the first wheel state past the timeout (10 ms apart), /odom comes every 20 ms,
    # and the wheels take a few ms to lose 5 % of their speed
    assert 0.5 - 0.001 < onset_s - received_s < 0.5 + 0.06
    # /odom every 20 ms; the wheel targets' latency varies on a loaded machine
    assert rest_s - onset_s < RAMP_S + 0.1
    assert rig.base_diag()["watchdog_trips"] == "1"
    assert rig.base.output.count("no /cmd_vel for") == 1


@pytest.mark.processes
def test_estop_stops_the_base_and_holds_it_until_reset(rig: Rig) -> None:
    rig.drive(0.2, 0.6)
    engaged_s = rig.watch.now_s()
    rig.estop.put(EStop(Header(), True, "test", "base e-stop test"))
    rig.drive(0.2, 1.0)                           # commands keep coming, and are ignored
    onset_s, rest_s = braking(rig.watch(topics.ODOM), engaged_s - 0.2)
    at_rest = [m.pose.pose.position.x for t, m in rig.watch(topics.ODOM, rest_s + 0.05)]
    print(f"\ne-stop from 0.2 m/s: the base slows {(onset_s - engaged_s) * 1000:.0f} ms after it was sent, at "
          f"rest {(rest_s - onset_s) * 1000:.0f} ms later; held within {(max(at_rest) - min(at_rest)) * 1000:.2f} mm "
          f"for {at_rest and (rig.watch.now_s() - rest_s):.2f} s while /cmd_vel kept coming")
    assert -0.05 < onset_s - engaged_s < 0.4    # the test's view of the sim's time lags on a loaded machine
    assert rest_s - onset_s < RAMP_S + 0.1
    assert len(at_rest) > 20 and max(at_rest) - min(at_rest) < 0.001
    assert rig.base_diag(engaged_s).get("estop") == "engaged"
    rig.estop.put(EStop(Header(), False, "test", ""))
    reset_s = rig.watch.now_s()
    rig.drive(0.2, 0.5)
    assert max(m.twist.twist.linear.x for _, m in rig.watch(topics.ODOM, reset_s)) > 0.15, "drives again"


@pytest.mark.processes
def test_a_malformed_cmd_vel_is_refused_and_counted(rig: Rig) -> None:
    rig.wait_sim(0.8)                             # at rest again (the watchdog)
    before = rig.odom_at(rig.watch.now_s()).pose.pose.position.x
    rejected = int(rig.base_diag().get("cmd_vel_rejected", "0"))
    for bad in (Twist(Vector3(math.nan, 0.0, 0.0), Vector3()), Twist(Vector3(0.1, 0.0, 0.0),
                                                                       Vector3(0.0, 0.0, math.inf))):
        rig.cmd.put(bad)
    t = rig.wait_sim(0.5)
    wait_until(lambda: int(rig.base_diag().get("cmd_vel_rejected", "0")) == rejected + 2, 10.0,
               "diagnostics: 2 more refused twists")
    assert rig.odom_at(t).pose.pose.position.x == pytest.approx(before, abs=1e-3)


@pytest.mark.processes
def test_scan_at_5_hz_with_360_ranges(rig: Rig) -> None:
    t0 = rig.watch.now_s()
    rig.wait_sim(1.2)
    scans = rig.watch(topics.SCAN, t0)
    assert len(scans) >= 5
    hz = 1 / float(np.median(np.diff([t for t, _ in scans])))
    scan = scans[-1][1]
    print(f"\n/scan: {hz:.2f} Hz, {len(scan.ranges)} ranges, range {scan.range_min}..{scan.range_max} m")
    assert hz == pytest.approx(5.0, rel=0.05)
    assert len(scan.ranges) == 360 and scan.header.frame_id == "base_scan"
    assert scan.angle_increment == pytest.approx(math.radians(1.0))
    # an empty floor: nothing within range but, at most, a few beams on the robot's own mount
    assert np.isinf(scan.ranges).mean() > 0.9


def last_turning_command_s(rig: Rig, since_s: float) -> float:
    """The stamp of the base's last base/wheel_command with a wheel asked to turn (its time: the sim's,
    of the wheel state it answered)."""
    turning = [t for t, m in rig.watch(topics.WHEEL_COMMAND, since_s) if np.abs(m.velocity).max() > 0.1]
    assert turning, "no wheel command seen"
    return turning[-1]


@pytest.mark.processes
def test_a_base_stopped_mid_drive_stops_its_wheels_on_the_way_out(rig: Rig, tmp_path: Path) -> None:
    """SIGINT: the base's `finally` sends both wheels a zero target, so the base stops at once, well
    before the sim's 200 ms watchdog would; a new base then takes over."""
    rig.drive(0.2, 0.8)
    stopped_s = rig.watch.now_s()
    code, _ = rig.base.interrupt()
    assert code == 0 and "wheels stopped" in rig.base.output, rig.base.output[-2000:]
    rig.wait_sim(0.5)
    last_s = last_turning_command_s(rig, stopped_s - 0.5)
    _, rest_s = braking(rig.watch(topics.BASE_TRUTH), stopped_s - 0.5)
    print(f"\nbase stopped by SIGINT mid-drive: ground truth at rest {(rest_s - last_s) * 1000:.0f} ms after its "
          f"last turning wheel target")
    assert rest_s - last_s < 0.15               # its zero targets, well before the sim's 0.2 s watchdog
    # its zero targets stopped the wheels, not the sim's watchdog
    later = rig.wait_sim(1.2)
    assert rig.next_diag("sim", later).get("wheel_watchdog_trips") == "0", rig.diag("sim")
    rig.base = Service("base", rig.config, tmp_path)
    rig.base.wait_output("ready", START_S)


@pytest.mark.processes
def test_the_sims_watchdog_stops_the_wheels_when_the_base_is_killed(rig: Rig) -> None:
    rig.drive(0.2, 0.8)
    rig.base.proc.kill()                          # SIGKILL: no finally, no last zero target
    killed_s = rig.watch.now_s()
    rig.wait_sim(0.8)
    last_s = last_turning_command_s(rig, killed_s - 0.5)
    truth = rig.watch(topics.BASE_TRUTH)
    _, rest_s = braking(truth, killed_s - 0.5)
    print(f"\nbase killed mid-drive: ground truth at rest {(rest_s - last_s) * 1000:.0f} ms after its last wheel "
          f"target (the sim's watchdog: 200 ms)")
    assert 0.2 <= rest_s - last_s < 0.5
    assert abs(truth[-1][1].twist.twist.linear.x) < 0.005
    later = rig.wait_sim(1.2)
    assert rig.next_diag("sim", later).get("wheel_watchdog_trips") == "1", rig.diag("sim")


@pytest.mark.processes
def test_the_recorder_records_the_bases_topics(rig: Rig) -> None:
    from shared.recording.reader import iter_messages
    code, _ = rig.recorder.interrupt()
    assert code == 0, rig.recorder.output[-2000:]
    counts: dict[str, int] = {}
    for key, _msg, _, _ in iter_messages(rig.recording):
        counts[key] = counts.get(key, 0) + 1
    print(f"\nrecorded: {', '.join(f'/{k} {n}' for k, n in sorted(counts.items()) if k in MOBILE_KEYS)}")
    for t in (topics.ODOM, topics.SCAN, topics.CMD_VEL, topics.WHEEL_COMMAND, topics.WHEEL_STATES, topics.BASE_TRUTH):
        assert counts.get(t.key, 0) > 0, f"/{t.key} not recorded: {sorted(counts)}"
    # the test sent /cmd_vel at 20 Hz for 2 + 0.6 + 1 + 0.5 + 0.8 + 0.8 s of sim time, and 2 bad twists
    assert counts[topics.CMD_VEL.key] > 50


@pytest.mark.processes
def test_the_replay_draws_the_recorded_base(rig: Rig) -> None:
    """The recording of the tests above (the recorder stopped by the last one) in Rerun: the base at
    every ground-truth pose, every scan (tools/lib/replay_base.py)."""
    from tools.lib import rerun_log
    if rig.recorder.proc.poll() is None:
        pytest.skip("follows the recorder test, which stops the recorder")
    result = rerun_log.convert(rig.recording, rig.recording.with_suffix(".rrd"))
    counts = result["messages"]
    assert result["base"]["truth"] == counts["/" + topics.BASE_TRUTH.key]
    assert result["base"]["odom"] == counts["/" + topics.ODOM.key]
    assert result["base"]["scans"] == counts["/" + topics.SCAN.key] > 0
