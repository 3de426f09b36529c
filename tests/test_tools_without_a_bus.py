"""The tools that need the bus, when it is not all there: they say so within their bounds, in one
line naming what is missing, and never hang or print a traceback."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from shared import config as config_mod
from shared.config import ROOT
from shared.robot import RobotModel


def run_tool(module: str, *args: str, timeout_s: float = 60.0) -> tuple[subprocess.CompletedProcess[str], float]:
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True,
                         timeout=timeout_s)
    return out, time.monotonic() - t0


def one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip() and " INFO " not in ln and " WARNING " not in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.processes
def test_goal_and_estop_say_at_once_that_the_router_cannot_be_reached(make_config):
    cfg_path = make_config()   # its router is not started
    endpoint = config_mod.load(cfg_path).bus.connect[0]
    for module, extra in (("tools.goal", ["--sequence", "demo", "--timeout", "60"]), ("tools.estop", [])):
        out, took = run_tool(module, "--config", str(cfg_path), *extra)
        assert out.returncode == 1, (module, out.stdout, out.stderr)
        line = one_line(out.stderr)
        assert f"cannot reach the router at {endpoint} within 3 s" in line, line
        assert took < 15.0, f"{module} took {took:.1f} s to say so"   # bus.connect_timeout_s, not --timeout


@pytest.mark.processes
def test_a_goals_timeout_bounds_the_whole_wait(make_config, services):
    cfg_path = make_config({"bus": {"await_services": ["recorder"]}})   # a router, and nothing else
    services("router", cfg_path).wait_output("router listening")
    out, took = run_tool("tools.goal", "--config", str(cfg_path), "--sequence", "demo", "--timeout", "4")
    assert out.returncode == 1, (out.stdout, out.stderr)
    assert "no planner answered on /" in out.stderr and "/planner/move" in out.stderr, out.stderr
    assert took < 4.0 + 8.0, f"--timeout 4 took {took:.1f} s"   # the 4 s, and the interpreter's start


def test_numbers_in_refusals_are_for_people():
    model = RobotModel(ROOT / "shared" / "robots" / "phantomx_reactor.urdf")
    q = np.zeros(model.nv)
    q[0] = -1e308
    (line,) = model.limit_violations(q)
    assert line.startswith("shoulder_yaw -1e+308 is outside [") and len(line) < 80, line
    q[0] = 3.0
    assert model.limit_violations(q)[0].startswith("shoulder_yaw 3.0000 is outside [")


@pytest.mark.processes
def test_up_secure_makes_the_certificates_on_first_use_only(tmp_path):
    from shared.security import IDENTITIES
    from tools.lib.launcher import SECURE_CONFIG, ensure_certificates

    text = SECURE_CONFIG.read_text().replace('ca = "certs/ca.pem"', f'ca = "{tmp_path}/certs/ca.pem"') \
        .replace('certs = "certs"', f'certs = "{tmp_path}/certs"')
    cfg = tmp_path / "secure.toml"
    cfg.write_text(text)
    made = ensure_certificates(cfg)
    assert {p.name for p in made} >= {"ca.pem", "ca.key"} | {f"{i}.pem" for i in IDENTITIES}
    config_mod.load(cfg)   # a secure launch file that loads: every file it names is there
    stamps = {p: p.stat().st_mtime_ns for p in made}
    assert ensure_certificates(cfg) == [] and all(p.stat().st_mtime_ns == t for p, t in stamps.items())
    plain = tmp_path / "plain.toml"
    plain.write_text((ROOT / "shared" / "config" / "demo.toml").read_text())
    with pytest.raises(config_mod.ConfigError, match=r"--secure needs a launch file with bus\.tls\.enabled = true"):
        ensure_certificates(plain)
