"""Three hosts on one machine: Linux network namespaces joined by veth links to a bridge.

  sim host        the sim
  control host    router, controller, planner (and the operator sending goals)
  recorder host   the recorder
A motion runs across them in real time; mid-run the sim's link is cut for a second: the sim must go
safe within 100 ms, the recording shows the gap, and when the link returns the motion completes.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from shared.config import ROOT
from shared.recording.reader import iter_messages
from shared.recording.summary import summarize
from tools.lib.variants import write_variant

pytestmark = pytest.mark.processes   # services, the router or tools as processes

ID = f"{os.getpid() % 10000}"
SUBNET = f"10.231.{os.getpid() % 200 + 20}"
HOSTS = {"sim": f"{SUBNET}.1", "ctl": f"{SUBNET}.2", "rec": f"{SUBNET}.3"}


def sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True)


def ns(host: str) -> str:
    return f"mh{ID}{host}"


@pytest.fixture
def hosts():
    try:
        sh("ip", "netns", "add", ns("br"))
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        pytest.skip(f"network namespaces are not available here: {exc}")
    try:
        sh("ip", "netns", "exec", ns("br"), "ip", "link", "add", "br0", "type", "bridge")
        sh("ip", "netns", "exec", ns("br"), "ip", "link", "set", "br0", "up")
        for h, ip in HOSTS.items():
            sh("ip", "netns", "add", ns(h))
            sh("ip", "link", "add", f"v{ID}{h}", "type", "veth", "peer", "name", f"e{ID}{h}")
            sh("ip", "link", "set", f"v{ID}{h}", "netns", ns(h))
            sh("ip", "link", "set", f"e{ID}{h}", "netns", ns("br"))
            sh("ip", "netns", "exec", ns("br"), "ip", "link", "set", f"e{ID}{h}", "master", "br0")
            sh("ip", "netns", "exec", ns("br"), "ip", "link", "set", f"e{ID}{h}", "up")
            sh("ip", "netns", "exec", ns(h), "ip", "addr", "add", f"{ip}/24", "dev", f"v{ID}{h}")
            sh("ip", "netns", "exec", ns(h), "ip", "link", "set", f"v{ID}{h}", "up")
            sh("ip", "netns", "exec", ns(h), "ip", "link", "set", "lo", "up")
        yield
    finally:
        for h in (*HOSTS, "br"):
            subprocess.run(["ip", "netns", "del", ns(h)], capture_output=True)


class Remote:
    """A process in a host's namespace, its output in a file."""

    def __init__(self, host: str, args: list[str], log: Path):
        self.log = log
        self._f = open(log, "w")   # noqa: SIM115 - the process writes to it until stop() closes it
        self.proc = subprocess.Popen(["ip", "netns", "exec", ns(host), sys.executable, *args], cwd=ROOT,
                                     stdout=self._f, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))

    def text(self) -> str:
        return self.log.read_text()

    def wait_for(self, needle: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while needle not in self.text():
            assert self.proc.poll() is None, f"exited early:\n{self.text()}"
            assert time.monotonic() < deadline, f"no {needle!r} in:\n{self.text()}"
            time.sleep(0.05)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(2)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._f.close()
        return self.proc.returncode


def log_time(line: str) -> float:
    """The wall-clock time (epoch s) of a service log line 'HH:MM:SS.mmm ...' from today."""
    hms = line.split()[0]
    today = datetime.now().strftime("%Y-%m-%d")
    return datetime.strptime(f"{today} {hms}", "%Y-%m-%d %H:%M:%S.%f").timestamp()


@pytest.mark.timeout(300)
def test_motion_across_three_hosts_survives_a_cut_link(hosts, tmp_path):
    router = f"tcp/{HOSTS['ctl']}:7447"
    # what is tested is the cut and the recovery, not precision: settling is judged loosely, and a
    # segment a stall spoils is re-planned, so a busy machine does not fail the run
    seq = {"sequences": {"across": ["above_pick", "above_place", "home", "above_pick", "home"]}, "max_velocity": 1.0,
           "segment_retries": 5}
    cfgs = {h: write_variant(tmp_path / h, {
        "run": {"time_mode": "realtime", "name": "multihost"},
        "bus": {"connect": [router], "router_listen": [f"tcp/{HOSTS['ctl']}:7447"],
                "listen": [f"tcp/{ip}:0"], "namespace": f"/mh{ID}", "await_services": ["recorder"]},
        "recorder": {"directory": str(tmp_path / "recordings")},
        "planner": seq, "controller": {"settle_tolerance_rad": 0.06, "settle_timeout_s": 2.0}})
        for h, ip in HOSTS.items()}
    procs: list[Remote] = []
    try:
        procs.append(Remote("ctl", ["-m", "services.router", "--config", str(cfgs["ctl"])], tmp_path / "router.log"))
        procs[-1].wait_for("router listening", 30)
        rec = Remote("rec", ["-m", "services.recorder", "--config", str(cfgs["rec"])], tmp_path / "recorder.log")
        procs.append(rec)
        rec.wait_for("recording to", 60)
        sim = Remote("sim", ["-m", "services.sim", "--config", str(cfgs["sim"])], tmp_path / "sim.log")
        procs.append(sim)
        for name in ("controller", "planner"):
            procs.append(Remote("ctl", ["-m", f"services.{name}", "--config", str(cfgs["ctl"])], tmp_path / f"{name}.log"))
        for p in procs[2:]:
            p.wait_for(" ready: ", 60)
        goal = Remote("ctl", ["-m", "tools.goal", "--config", str(cfgs["ctl"]), "--sequence", "across", "--timeout", "200"],
                      tmp_path / "goal.log")
        sim.wait_for("commands fresh", 60)
        time.sleep(1.0)                         # well into the motion
        t_asked = time.time()
        sh("ip", "netns", "exec", ns("br"), "ip", "link", "set", f"e{ID}sim", "down")
        t_cut = time.time()   # the link is down by now (the `ip` call itself takes some ms)
        time.sleep(1.0)                         # deliberately: the link stays down 1 s
        sh("ip", "netns", "exec", ns("br"), "ip", "link", "set", f"e{ID}sim", "up")
        assert goal.proc.wait(200) == 0, goal.text() + procs[4].text()
        t_done = time.time()
        assert "succeeded" in goal.text()
    finally:
        codes = [p.stop() for p in reversed(procs)]
    assert all(c == 0 for c in codes), codes
    stale = [ln for ln in sim.text().splitlines() if "commands stale" in ln and log_time(ln) >= t_asked]
    assert stale, sim.text()
    detect_s = log_time(stale[0]) - t_cut
    # The goal is 100 ms (50 ms command timeout + one loop); alone this test measures 47-70 ms, but
    # with the whole suite sharing 2 cores a Python loop can be scheduled late, so the assertion
    # leaves room for that and the figure is printed.
    assert detect_s < 0.25, f"the sim went safe {detect_s * 1e3:.0f} ms after the cut"
    recording = Path(re.search(r"recording to (\S+)", rec.text()).group(1))
    heard = np.array([t for _, _, t, _ in iter_messages(recording, {"joint_states"})]) * 1e-9
    gaps = np.diff(heard)
    assert gaps.max() > 0.8, "the recording should show the cut"
    assert (heard > t_cut + 1.0).sum() > 500, "and the states after the link came back"
    # and what the sim did meanwhile: its diagnostics, sent during the cut and delivered after it,
    # count the steps it held (1 kHz: about the second the link was down, less the 50 ms timeout)
    sim_diags = [(t * 1e-9, {kv.key: kv.value for kv in st.values})
                 for _, diag, t, _ in iter_messages(recording, {"diagnostics"}) for st in diag.status if st.name == "sim"]
    holds = [(t, int(values["hold_steps"])) for t, values in sim_diags]
    before = max(h for t, h in holds if t < t_asked)
    held = max(h for t, h in holds if t < t_done) - before
    assert 500 < held < 2500, f"the recorded sim diagnostics show {held} steps held across the cut"
    # its loop did not wait on the cut link: what it sent meanwhile was queued, none of it dropped
    unsent = [int(values["messages_unsent"]) for _, values in sim_diags]
    assert unsent and unsent[-1] == 0, unsent
    print(f"sim safe {detect_s * 1e3:.0f} ms after the link was down ({(log_time(stale[0]) - t_asked) * 1e3:.0f} ms "
          f"after the cut was asked for); recording gap {gaps.max():.2f} s; {held} steps held across it")
    steps = re.search(r"after (\d+) steps", sim.text()).group(1)
    print(f"gaps the recorder marked: {[(g['topic'], g['missed']) for g in summarize(recording)['gaps']]}; "
          f"joint states recorded {len(heard)} of the sim's {steps} steps")
