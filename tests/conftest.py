"""Fixtures shared by the tests.

- the robot model and the planner's limits of the default launch file, built once per run;
- the servo bridge over a pseudo-terminal (`rig`; a module overrides `rig_spec` for another chain);
- for the tests that start real processes on a real Zenoh bus: services in their own router port and
  ROS namespace, so tests never hear each other (or a demo running on the same machine).

The fast tier (`-m "not processes"`) is guarded by tests/tiers.py: there, a test that starts a
process fails, named.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from shared.config import ROOT
from tests.waits import wait_until as wait_until  # re-exported: tests import it from here
from tools.lib.variants import free_port, write_variant  # noqa: F401  (free_port: for tests)

if TYPE_CHECKING:
    from services.planner.limits import Limits
    from shared.robot import RobotModel
    from tests.rigs import Rig, RigSpec

pytest_plugins = ["tests.tiers"]


@pytest.fixture(scope="session")
def robot() -> RobotModel:
    """The arm of the default launch file: its URDF, tool frame and armature. Shared by every test
    that asks: the model's state is its scratch data, which each computation sets afresh."""
    from shared.config import load
    from shared.robot import RobotModel

    cfg = load()
    return RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)


@pytest.fixture(scope="session")
def limits(robot: RobotModel) -> Limits:
    """The planner's bounds of the default launch file on that arm; read-only, as it is shared."""
    from services.planner.limits import Limits
    from shared.config import load

    p = load().planner
    lim = Limits.for_model(robot, p.max_velocity, p.max_acceleration, p.max_jerk)
    for a in (lim.velocity, lim.acceleration, lim.jerk):
        a.flags.writeable = False
    return lim


@pytest.fixture
def rig_spec() -> RigSpec[Any]:
    """The chain the `rig` serves: the Reactor's AX-12A servos unless a module says otherwise."""
    from tests.rigs import AX_RIG

    return AX_RIG


@pytest.fixture
def rig(rig_spec: RigSpec[Any], tmp_path: Path) -> Iterator[Rig[Any]]:
    """The bridge (not started) on a virtual chain over a pty; the port and the chain closed after."""
    from tests.rigs import open_rig

    with open_rig(rig_spec, tmp_path) as r:
        yield r


def write_config(tmp_path: Path, overrides: dict[str, Any] | None = None, name: str = "test.toml") -> Path:
    """demo.toml on a private bus with its own recording folder, plus overrides."""
    return write_variant(tmp_path, overrides, name)


@pytest.fixture
def make_config(tmp_path: Path) -> Callable[..., Path]:
    return lambda overrides=None, name="test.toml": write_config(tmp_path, overrides, name)


class Service:
    """A service started as `python -m services.NAME --config FILE`, its output kept in a file."""

    def __init__(self, name: str, config: Path, log_dir: Path, *extra: str):
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "w")   # noqa: SIM115 - the service writes to it until stop() closes it
        self.proc = subprocess.Popen([sys.executable, "-m", f"services.{name}", "--config", str(config), *extra],
                                     cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"))

    @property
    def output(self) -> str:
        return self.log_path.read_text()

    def wait_output(self, text: str, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in self.output:
            if self.proc.poll() is not None:
                raise AssertionError(f"{self.name} exited ({self.proc.returncode}) before printing {text!r}:\n"
                                     f"{self.output}")
            if time.monotonic() > deadline:
                raise AssertionError(f"{self.name} did not print {text!r} within {timeout_s} s:\n{self.output}")
            time.sleep(0.02)

    def interrupt(self, timeout_s: float = 10.0) -> tuple[int, float]:
        """SIGINT; returns (exit code, seconds to exit)."""
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGINT)
        try:
            code = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"{self.name} did not exit within {timeout_s} s of SIGINT:\n{self.output}") from None
        return code, time.monotonic() - t0

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._log.close()


@pytest.fixture
def services(tmp_path: Path) -> Iterator[Callable[..., Service]]:
    started: list[Service] = []

    def start(name: str, config: Path, *extra: str) -> Service:
        s = Service(name, config, tmp_path, *extra)
        started.append(s)
        return s

    yield start
    for s in reversed(started):
        s.kill()
