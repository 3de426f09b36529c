"""Servo map calibration (tools/calibrate_servos.py): offsets from readings at a known pose, the
mirrored pairs checked, directions from a second reading, the servo map rewritten with its
comments kept, and the tool run as a process against the virtual chain on a pty.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from services.servo_bridge import servo_map as sm
from shared.config import ROOT
from tools.calibrate_servos import CalibrationError, calibrate, directions, rewrite_servo_map
from tools.virtual_servos import PtyServoChain, chain_from_servo_map

AX_MAP = ROOT / "shared" / "config" / "reactor_servos.toml"
MX_MAP = ROOT / "shared" / "config" / "reactor_mx64_servos.toml"
URDF = ROOT / "shared" / "robots" / "phantomx_reactor.urdf"

# the arm held at its zero pose, every horn mounted a few counts off the placeholder 512
HORNS_OFF = {1: 530, 2: 497, 3: 1023 - 497, 4: 540, 5: 1023 - 540 + 3, 6: 505, 7: 520, 8: 0}


def test_offsets_from_a_known_pose_and_the_pairs_checked() -> None:
    smap = sm.load(AX_MAP, URDF)
    cal = {c.joint: c for c in calibrate(smap, HORNS_OFF, {})}
    assert {j: c.new_offset for j, c in cal.items()} == {"shoulder_yaw": 530, "shoulder_pitch": 497, "elbow_pitch": 540,
                                                         "wrist_pitch": 505, "wrist_roll": 520, "gripper": None}
    assert cal["elbow_pitch"].mirror_error_counts == 3 and cal["elbow_pitch"].mirror_ok
    # a pose other than zero: the offset is the counts at 0, found through the direction
    at = {**HORNS_OFF, 2: 600, 3: 1023 - 600}
    c = {c.joint: c for c in calibrate(smap, at, {"shoulder_pitch": 0.5})}["shoulder_pitch"]
    assert c.new_offset == round(600 - 0.5 / smap.joints[1].units_per_count)
    # a horn that slipped on a mirrored servo is named, not calibrated away
    slipped = {**HORNS_OFF, 3: 1023 - 497 + 40}
    c = {c.joint: c for c in calibrate(smap, slipped, {})}["shoulder_pitch"]
    assert not c.mirror_ok and c.mirror_error_counts == 40
    with pytest.raises(CalibrationError, match=r"ID 6 \(wrist_pitch\): offset 100 .* outside its min..max 200..830"):
        calibrate(smap, {**HORNS_OFF, 6: 100}, {})
    with pytest.raises(CalibrationError, match=r"names joint\(s\) \['elbow'\]"):
        calibrate(smap, HORNS_OFF, {"elbow": 0.1})


def test_directions_from_two_readings() -> None:
    smap = sm.load(AX_MAP, URDF)
    after = {**HORNS_OFF, 1: 560, 2: 470, 4: 545}
    assert directions(smap, HORNS_OFF, after) == {"shoulder_yaw": 1, "shoulder_pitch": -1, "elbow_pitch": None,
                                                  "wrist_pitch": None, "wrist_roll": None, "gripper": None}


def test_rewrite_keeps_comments_and_passes_the_checks() -> None:
    text = AX_MAP.read_text()
    out = rewrite_servo_map(text, {1: {"offset": 530}, 2: {"offset": 497, "direction": -1}, 8: {"offset": 3}})
    assert [ln for ln in out.splitlines() if ln.startswith("#")] == [ln for ln in text.splitlines() if ln.startswith("#")]
    data = tomllib.loads(out)
    by_id = {s["id"]: s for s in data["servo"]}
    assert by_id[1]["offset"] == 530 and (by_id[2]["offset"], by_id[2]["direction"]) == (497, -1)
    assert by_id[8]["offset"] == 3, "a missing key is added to its table"
    assert by_id[4] == tomllib.loads(text)["servo"][3], "other tables are untouched"
    assert len(out.splitlines()) == len(text.splitlines()) + 1
    with pytest.raises(CalibrationError, match=r"no \[\[servo\]\] table for ID\(s\) \[42\]"):
        rewrite_servo_map(text, {42: {"offset": 1}})


@pytest.mark.processes
@pytest.mark.parametrize("servo_map,counts", [
    (AX_MAP, HORNS_OFF),
    (MX_MAP, {1: 2100, 2: 2000, 3: 4095 - 2000, 4: 2060, 5: 4095 - 2060, 6: 1990, 7: 2048, 8: 2048}),
])
def test_the_tool_against_the_virtual_chain(tmp_path: Path, servo_map: Path, counts: dict[int, int]) -> None:
    chain = chain_from_servo_map(servo_map)
    for i, c in counts.items():
        chain.servos[i].position = float(c)
        chain.servos[i].step(0.0)        # a step publishes the registers; the limp horn stays put
    with PtyServoChain(chain, tmp_path / "servos") as pty:
        out_map = tmp_path / "calibrated.toml"
        proc = subprocess.Popen([sys.executable, "-m", "tools.calibrate_servos", "--port", pty.path, "--servo-map",
                                 str(servo_map), "--directions", "--write", str(out_map)],
                                cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert proc.stdout is not None and proc.stdin is not None
        for line in proc.stdout:
            if "press Enter" in line:
                break
        else:
            raise AssertionError(f"no prompt for the second reading: {proc.communicate(timeout=30)}")
        # the person moves the yaw and the shoulder the positive way (the yaw's horn turns backwards)
        def move(ch):  # type: ignore[no-untyped-def]
            for i, d in ((1, -60), (2, 60), (3, -60)):
                ch.servos[i].position += d
                ch.servos[i].step(0.0)
        pty.call(move)
        rest, err = proc.communicate("\n", timeout=60)
    assert proc.returncode == 0, rest + err
    smap = sm.load(out_map, URDF)
    offsets = {jm.name: jm.offset_counts for jm in smap.joints if jm.kind == "revolute"}
    assert offsets == {"shoulder_yaw": counts[1], "shoulder_pitch": counts[2], "elbow_pitch": counts[4],
                       "wrist_pitch": counts[6], "wrist_roll": counts[7]}, rest
    assert [jm.direction for jm in smap.joints][:2] == [-1, 1] and "(the map says +1)" in rest
    readings = {i: sm.ServoReading(c, 0, 0) for i, c in counts.items()}
    q = sm.joint_readings(smap, readings).position
    # a pair reads the mean of its two servos: the elbow's mirror sits 3 counts off in HORNS_OFF
    np.testing.assert_allclose(q[:5], 0.0, atol=1.5 * smap.joints[0].servo_rad_per_count + 1e-12,
                               err_msg="the calibrated map reads the known pose as 0")
    assert "wrote" in rest and "mirror reads +0 counts" in rest
