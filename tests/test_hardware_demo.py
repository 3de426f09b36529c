"""The arm in the loop: the controller's position output, the launcher's virtual servo chain, and
`just demo-hardware` end to end -- planner -> controller (position output) -> servo bridge ->
virtual AX-12A chain on a pty, in real time, recorded to MCAP and converted for Rerun.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from services.controller.core import JointController
from services.planner.core import plan_segment
from services.planner.limits import Limits
from shared import topics
from shared.config import ROOT, load
from shared.messages import Header, JointState, Time
from shared.recording.reader import iter_messages
from shared.robot import RobotModel
from tools.lib.launcher import Launcher
from tools.lib.variants import write_variant

pytestmark = pytest.mark.processes   # services, the router or tools as processes

HARDWARE = ROOT / "shared" / "config" / "hardware.toml"
RERUN = ROOT / ".venv" / "bin" / "rerun"


def test_controller_position_output_sends_the_reference() -> None:
    cfg = load(HARDWARE)
    model = RobotModel(cfg.robot.urdf_path, armature=cfg.robot.armature)
    ctl = JointController(model, "pd", "kp2", output="position")
    q0 = np.zeros(model.nv)
    q1 = model.vector(cfg.planner.poses["above_pick"], default=q0)
    lim = Limits.for_model(model, cfg.planner.max_velocity, cfg.planner.max_acceleration, cfg.planner.max_jerk)
    traj = plan_segment(model, q0, q1, lim, "time", 0.01, Time.from_ns(1_000_000_000))
    assert ctl.submit(traj) is None
    names = list(model.joint_names)
    seen_moving = False
    for k in range(0, 3000, 10):                      # 3 s of states at 100 Hz, the arm standing still
        js = JointState(Header(Time.from_ns(1_000_000_000 + k * 1_000_000)), names, q0.copy(), np.zeros(model.nv),
                        np.zeros(model.nv))
        out = ctl.update(js)
        assert out is not None
        cmd = out.command
        assert cmd.mode == cmd.MODE_POSITION and len(cmd.effort) == 0, cmd
        t_s = k * 1e-3
        ref = ctl._traj.sampler.sample(t_s) if ctl._traj is not None else None
        if ref is not None:
            np.testing.assert_allclose(cmd.position, ref.q, err_msg=f"t = {t_s} s")
            np.testing.assert_allclose(cmd.velocity, ref.qd, err_msg=f"t = {t_s} s")
            seen_moving |= bool(np.abs(cmd.velocity).max() > 1.0)
    assert seen_moving, "the reference velocity went out with the positions"
    with pytest.raises(ValueError, match="output must be 'effort' or 'position', not 'torque'"):
        JointController(model, "pd", "kp2", output="torque")


def test_launcher_starts_the_virtual_chain_only_for_a_path_outside_dev(tmp_path: Path) -> None:
    virtual = write_variant(tmp_path, {"servo_bridge": {"port": str(tmp_path / "servos")}}, "v.toml", base=HARDWARE)
    launcher = Launcher(virtual, echo=False)
    assert launcher.services == ["router", "recorder", "virtual_servos", "servo_bridge", "controller", "planner",
                                 "state_publisher"]
    cmd = launcher._command("virtual_servos")
    assert cmd[1:3] == ["-m", "tools.virtual_servos"] and str(tmp_path / "servos") in cmd and "--no-stdin" in cmd
    real = write_variant(tmp_path, {"servo_bridge": {"port": "/dev/ttyUSB0"}}, "r.toml", base=HARDWARE)
    launcher = Launcher(real, echo=False)
    assert "virtual_servos" not in launcher.services and "servo_bridge" in launcher.services
    assert launcher.notes == ["servo_bridge.port /dev/ttyUSB0 is a device: the real arm is used, no virtual servo chain"]


def test_demo_hardware_end_to_end(tmp_path: Path) -> None:
    cfg_path = write_variant(tmp_path, {
        # the chain's pty link in the test's own folder; generous reply timeouts on two busy cores
        "servo_bridge": {"port": str(tmp_path / "servos"), "reply_timeout_s": 0.5},
        "planner": {"sequences": {"demo": ["above_pick", "home"]}},
    }, "hardware.toml", base=HARDWARE)
    out = subprocess.run([sys.executable, "-m", "tools.demo", "--config", str(cfg_path), "--quiet"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    text = out.stdout
    assert out.returncode == 0, text + out.stderr
    assert "motion: succeeded (2 segment(s) done)" in text, text
    mcap = Path(re.search(r"^recording: (\S+)$", text, re.M).group(1))
    rrd = Path(re.search(r"^rerun:\s+(\S+)", text, re.M).group(1))

    cfg = load(cfg_path)
    model = RobotModel(cfg.robot.urdf_path)
    names = list(model.joint_names)
    states, desired, actual, ends, keys, bridge_diag = [], [], [], [], set(), 0
    for key, msg, _, _ in iter_messages(mcap):
        keys.add(key)
        if key == topics.JOINT_STATES.key:
            states.append(np.asarray(msg.position))
            assert msg.name == names
        elif key == topics.CONTROLLER_STATE.key:
            desired.append(np.asarray(msg.desired.positions))
            actual.append(np.asarray(msg.actual.positions))
        elif key == topics.TRAJECTORY.key:
            ends.append(np.asarray(msg.points[-1].positions))
        elif key == topics.DIAGNOSTICS.key:
            bridge_diag += any(s.name == "servo_bridge" for s in msg.status)
    # the joint states came from the servo bridge: no sim on the bus, the bridge's diagnostics are
    assert topics.CLOCK.key not in keys and bridge_diag > 0, sorted(keys)
    assert len(states) > 100, len(states)
    q = np.array(states)
    # they follow the plan: the arm reached every segment's end, and stayed near the reference
    for k, end in enumerate(ends):
        gap = np.abs(q - end).max(axis=1).min()
        assert gap < 0.03, f"segment {k}: the arm never came within {gap:.3f} rad of the plan's end {end.round(3)}"
    np.testing.assert_allclose(q[-1], model.vector(cfg.planner.poses["home"]), atol=0.02)
    err = np.abs(np.array(desired) - np.array(actual)).max(axis=0)
    print("max tracking error per joint (rad, m):", dict(zip(names, err.round(4))))
    assert np.all(err < 0.35), f"tracking error {err.round(3)} rad: the arm did not follow the reference"
    env = dict(os.environ, CI="1")   # keeps the rerun CLI from sending analytics
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120, env=env)
    assert verify.returncode == 0, verify.stdout + verify.stderr
