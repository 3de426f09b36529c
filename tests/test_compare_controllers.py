"""Over the bus, as real processes: a user's control law named in the launch file drives the arm through
the controller service, and `just compare-controllers --quick` writes its report and figures."""

from __future__ import annotations

import re
import threading
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from services.planner.core import plan_segment
from services.planner.limits import Limits
from shared import topics
from shared.bus import Bus
from shared.config import load
from shared.messages import ControllerState, DiagnosticArray, Time, TrajectoryStatus
from shared.robot import RobotModel
from tests.conftest import write_config
from tools import compare_controllers
from tools.lib.launcher import Launcher

pytestmark = pytest.mark.processes   # services, the router or tools as processes

EXAMPLE = "docs/examples/my_controller.py:PidGravity"


def test_a_user_law_runs_in_the_controller_service(tmp_path: Path) -> None:
    path = write_config(tmp_path, {
        "controller": {"law": EXAMPLE, "params": {"ki": 4.0}},
        "launch": {"services": ["router", "sim", "controller"]},
        "bus": {"await_services": []},
    })
    cfg = load(path)
    robot = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    q0 = robot.vector(cfg.robot.initial_position)
    q1 = q0.copy()
    q1[0] += 0.2
    lim = Limits.for_model(robot, cfg.planner.max_velocity, cfg.planner.max_acceleration, cfg.planner.max_jerk)
    traj = plan_segment(robot, q0, q1, lim, "time", cfg.planner.sample_period_s, stamp=Time.from_ns(0))
    launcher = Launcher(path, echo=False)
    states: list[ControllerState] = []
    diag = threading.Event()

    def on_diag(msg: DiagnosticArray) -> None:
        if any(st.name == "controller" and any(kv.key == "integral_max_rad_s" for kv in st.values) for st in msg.status):
            diag.set()

    try:
        launcher.start()
        with Bus(launcher.cfg.bus, "test") as bus:
            bus.subscribe(topics.CONTROLLER_STATE, states.append)
            bus.subscribe(topics.DIAGNOSTICS, on_diag)
            status, _ = compare_controllers.send_trajectory(bus, traj, 60.0)
            assert diag.wait(10.0), "the controller's diagnostics never carried the law's own keys"
    finally:
        codes = launcher.stop()
    log = "\n".join(line for p in launcher.procs.values() for line in p.lines[-20:])
    assert status is not None and status.state == TrajectoryStatus.SUCCEEDED, (status, log)
    assert all(c == 0 for c in codes.values()), (codes, log)
    assert states and {s.controller for s in states} == {EXAMPLE}
    final = states[-1]
    assert np.abs(final.error.positions).max() < cfg.controller.settle_tolerance_rad, final.error.positions.tolist()


def table_rows(report: str, title: str) -> dict[str, list[float]]:
    """case label -> numbers of the markdown table that follows `title`."""
    section = report.split(title, 1)[1].split("\n\n", 2)[1]
    rows = {}
    for line in section.splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = [float(c) for c in cells[1:]]
    return rows


def test_compare_controllers_quick_writes_the_report(tmp_path: Path) -> None:
    out = tmp_path / "control"
    assert compare_controllers.main(["--quick", "--out", str(out)]) == 0
    report = (out / "report.md").read_text()
    cases = [c.slug for c in compare_controllers.QUICK]
    for name in [*cases, "comparison"]:
        png = out / f"{name}.png"
        assert png.is_file(), f"{png} missing"
        with Image.open(png) as img:
            assert img.format == "PNG" and img.width > 1000 and img.height > 300, (png, img.size)
        if name != "comparison":
            assert f"({name}.png)" in report
    rms = table_rows(report, "RMS error over the window (mrad):")
    assert set(rms) == {c.label for c in compare_controllers.QUICK}, rms
    ctc, adaptive = rms["ctc kp2 + 50 g"], rms["adaptive kp2 + 50 g"]
    print(f"RMS mrad: ctc {ctc}, adaptive {adaptive}")
    assert len(ctc) == 5 and np.mean(adaptive) < 0.5 * np.mean(ctc), (ctc, adaptive)
    assert re.search(r"Adaptive against computed torque under the unknown 50 g payload", report)
