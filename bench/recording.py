"""Recording and replay: the recorder's sustained lossless throughput, and replay to Rerun.

Rows: JointState-sized messages published as fast as the bus takes them to the recorder service,
against a bare zenoh-python subscriber (zero loss checked); and `tools.lib.rerun_log.convert` on synthetic
demo-shaped recordings, in process and as a command, against `rerun mcap convert` timed in the same
run. The method in full: docs/recording.md (Benchmarks).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench._stats import median_iqr, row
from shared.config import ROOT
from tools.lib.variants import free_port

PAYLOAD_JOINTS = 6
RERUN = ROOT / ".venv" / "bin" / "rerun"
URDF = ROOT / "shared" / "robots" / "phantomx_reactor.urdf"
ENV = {**os.environ, "CI": "1", "PYTHONUNBUFFERED": "1"}   # CI=1: rerun's analytics stay off


def _config(tmp: Path, port: int, prefix: str) -> Path:
    p = tmp / "bench.toml"
    p.write_text(f'[run]\nname = "bench"\n[bus]\nnamespace = "/{prefix}"\nconnect = []\n'
                 f'listen = ["tcp/127.0.0.1:{port}"]\nwait_timeout_s = 20.0\n[recorder]\ndirectory = "{tmp}"\n')
    return p


def _publisher_bus(port: int, prefix: str):
    from shared.bus import Bus
    from shared.config import BusConfig
    return Bus(BusConfig(mode="peer", connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"],
                         namespace=f"/{prefix}", wait_timeout_s=20.0), "bench", announce=False)


def _payloads(n: int) -> list[bytes]:
    from shared.messages import Header, JointState, Time
    names = ["shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll", "gripper"]
    q = np.linspace(-1, 1, PAYLOAD_JOINTS)
    # distinct stamps, so the file proves order and completeness; built before timing starts
    return [JointState(Header(Time.from_ns(k * 1_000_000)), names, q, q, q).encode() for k in range(n)]


def _bench_publisher(bus):
    """joint_states exactly as the sim publishes it (block on congestion, never drop)."""
    from shared import topics
    return bus.publisher(topics.JOINT_STATES)


def _wait_matched(pub, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pub.matched():
        if time.monotonic() > deadline:
            raise TimeoutError("the subscriber never matched the publisher")
        time.sleep(0.01)
    time.sleep(0.2)   # let the route settle: the first puts must not race the declaration


def recorder_run(n: int) -> dict:
    """One throughput run of the real recorder process; returns rates, loss, gaps, peak queue."""
    from mcap.reader import make_reader

    from shared import topics
    with tempfile.TemporaryDirectory(prefix="mason-bench-rec-") as tmp_s:
        tmp = Path(tmp_s)
        port, prefix = free_port(), f"benchrec{os.getpid()}"
        out = tmp / "bench.mcap"
        proc = subprocess.Popen([sys.executable, "-m", "services.recorder", "--config", str(_config(tmp, port, prefix)),
                                 "--output", str(out)], cwd=ROOT, env=ENV, stderr=subprocess.PIPE, text=True)
        try:
            assert proc.stderr is not None
            for line in proc.stderr:
                if "recording to" in line:
                    break
            payloads = _payloads(n)
            reports: list[dict[str, str]] = []
            with _publisher_bus(port, prefix) as bus:
                # the recorder's 1 Hz diagnostics say when it has heard and written everything
                bus.subscribe(topics.DIAGNOSTICS, lambda d: reports.extend(
                    {kv.key: kv.value for kv in st.values} for st in d.status if st.name == "recorder"))
                pub = _bench_publisher(bus)
                _wait_matched(pub)
                t0 = time.perf_counter()
                for data in payloads:
                    pub.put_bytes(data)
                t_put = time.perf_counter() - t0
                deadline = time.monotonic() + 60
                last: dict[str, str] = {}
                while time.monotonic() < deadline:
                    last = reports[-1] if reports else {}
                    if int(last.get("written joint_states", 0)) >= n:
                        break
                    time.sleep(0.05)
                written_ns = int(last.get("last write ns joint_states", 0))
                peak_queue = max((int(r.get("messages_queued", 0)) for r in reports), default=0)
            proc.send_signal(signal.SIGINT)
            rest = proc.stderr.read()
            code = proc.wait(60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if code != 0:
            raise RuntimeError(f"recorder exited {code}: {rest[-2000:]}")
        with out.open("rb") as f:
            got, gaps = 0, 0
            first: int | None = None
            last_ns: int | None = None
            for _s, ch, msg in make_reader(f).iter_messages(log_time_order=False):
                if ch.topic == "/recorder/gaps":
                    gaps += 1
                elif ch.topic == "/joint_states":
                    got += 1
                    first = msg.log_time if first is None else min(first, msg.log_time)
                    last_ns = msg.log_time if last_ns is None else max(last_ns, msg.log_time)
        # sustained: from the first message heard to the last one written (both the recorder's clock)
        rate = got / ((written_ns - first) * 1e-9) if first is not None and written_ns > first else 0.0
        heard = ((got - 1) / ((last_ns - first) * 1e-9)
                 if got > 1 and first is not None and last_ns is not None and last_ns > first else 0.0)
        return {"rate": rate, "heard_rate": heard, "lost": n - got, "gaps": gaps, "put_rate": n / t_put,
                "peak_queue": peak_queue}


_COUNTER = """
import sys, threading, time, zenoh, json
port, n = sys.argv[1], int(sys.argv[2])
c = zenoh.Config()
c.insert_json5("mode", '"peer"'); c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
done, seen = threading.Event(), [0]
def cb(s):
    s.payload.to_bytes(); seen[0] += 1
    if seen[0] == n: done.set()
with zenoh.open(c) as z:
    sub = z.declare_subscriber("0/bare/**", cb)   # domain 0, namespace /bare
    print("ready", flush=True)
    done.wait(120)
    print(seen[0], flush=True)
"""


def bare_run(n: int) -> float:
    """The same publisher into a subscriber that only counts: what the bus itself allows."""
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-c", _COUNTER, str(port), str(n)], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        payloads = _payloads(n)
        with _publisher_bus(port, "bare") as bus:
            pub = _bench_publisher(bus)
            _wait_matched(pub)
            t0 = time.perf_counter()
            for data in payloads:
                pub.put_bytes(data)
            count = int(proc.stdout.readline())
            t1 = time.perf_counter()
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if count != n:
        raise RuntimeError(f"bare subscriber saw {count} of {n}")
    return n / (t1 - t0)


def synthetic_recording(path: Path, duration_s: float) -> float:
    """A demo-shaped recording: returns its simulated duration in seconds. Chunks end every 0.5 s
    (the recorder's default flush interval) as in a real recording, not only when 1 MiB is full."""
    from services.recorder.core import McapRecorder
    from shared import messages as m
    from shared import topics
    from shared.robot import RobotModel
    names = RobotModel(URDF).joint_names
    n = len(names)
    steps = int(duration_s * 1000)
    wall0 = 1_700_000_000 * 10**9
    with path.open("wb") as f:
        rec = McapRecorder(f, file_name=path.name)
        rec.attach("robot.urdf", "application/xml", URDF.read_bytes(), wall0)
        rec.attach("launch.toml", "application/toml", (ROOT / "shared" / "config" / "demo.toml").read_bytes(), wall0)
        k_arr = np.arange(1, n + 1)
        diag = m.DiagnosticArray(m.Header(), [m.DiagnosticStatus(m.DiagnosticStatus.OK, "sim", "running", "",
                                                                 [m.KeyValue("steps", "0")])])
        for k in range(steps):
            t_ns = k * 1_000_000
            q = 0.3 * np.sin(2 * np.pi * k_arr * k / steps)
            q[-1] = 0.015 + 0.01 * np.sin(k / 50)
            h = m.Header(m.Time.from_ns(t_ns))
            rec.write(topics.JOINT_STATES.key, m.JointState(h, list(names), q, q * 0.1, q * 0.2).encode(), wall0 + t_ns)
            rec.write(topics.COMMAND.key, m.JointCommand(h, 1, list(names), np.zeros(0), np.zeros(0), q).encode(),
                      wall0 + t_ns + 1000)
            if k % 10 == 0:
                p = m.JointTrajectoryPoint(q, q)
                rec.write(topics.CONTROLLER_STATE.key, m.ControllerState(h, "ctc", list(names), p, p, p, q,
                                                                         [False] * n).encode(), wall0 + t_ns + 2000)
                rec.write(topics.CLOCK.key, m.Clock(m.Time.from_ns(t_ns)).encode(), wall0 + t_ns + 3000)
            if k % 333 == 0:   # each service's 1 Hz diagnostics
                diag.header = h
                diag.status[0].values[0].value = str(k)
                rec.write(topics.DIAGNOSTICS.key, diag.encode(), wall0 + t_ns + 4000)
            if k % 500 == 499:
                rec.flush()
        rec.finish()
    return (steps - 1) * 1e-3


REPLAY_REPEATS = 5


def _anchor_s(mcap: Path, out: Path) -> float:
    t0 = time.perf_counter()
    done = subprocess.run([str(RERUN), "mcap", "convert", str(mcap), "-o", str(out)], env=ENV,
                          capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"rerun mcap convert failed: {done.stderr[-1000:]}")
    return elapsed


def _cli_s(mcap: Path, out: Path) -> float:
    """`python -m tools.replay FILE` as a process: interpreter start and imports included."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "tools.replay", str(mcap), "--out", str(out)],
                          cwd=ROOT, env=ENV, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"tools.replay failed: {done.stderr[-1000:]}")
    return elapsed


def replay_times(mcap: Path, repeats: int, cli: bool) -> dict[str, list[float]]:
    """Seconds per conversion of one file: ours in this process (tools.lib.rerun_log.convert, imports
    done), ours as a command (with `cli`), and the anchor as the `rerun` command a user runs. One
    untimed run of each first (the file in the page cache, lazy set-up done); then the three
    alternate, so a busy moment of the machine falls on all of them alike."""
    from tools.lib.rerun_log import convert
    times: dict[str, list[float]] = {"ours": [], "cli": [], "anchor": []}
    for i in range(-1, repeats):
        t0 = time.perf_counter()
        convert(mcap, mcap.with_name(f"ours{i}.rrd"))
        ours = time.perf_counter() - t0
        cli_s = _cli_s(mcap, mcap.with_name(f"cli{i}.rrd")) if cli else None
        anchor = _anchor_s(mcap, mcap.with_name(f"rerun{i}.rrd"))
        if i >= 0:
            times["ours"].append(ours)
            times["anchor"].append(anchor)
            if cli_s is not None:
                times["cli"].append(cli_s)
    return times


def _speed_spread(sim_s: float, samples: list[float]) -> float | None:
    """The interquartile range of the speed (sim_s / time) over the samples."""
    if len(samples) < 2:
        return None
    q1, q3 = np.percentile(sim_s / np.asarray(samples), [25, 75])
    return float(q3 - q1)


def run(quick: bool) -> list[dict]:
    rows = []
    n = 30_000 if quick else 200_000
    repeats = 1 if quick else 3
    runs = [recorder_run(n) for _ in range(repeats)]
    rates = [r["rate"] for r in runs]
    lost, gaps = sum(r["lost"] for r in runs), sum(r["gaps"] for r in runs)
    bare = [bare_run(n) for _ in range(repeats)]
    med, iqr = median_iqr(rates)
    spread = iqr if repeats > 1 else None   # one run has no spread to report
    bare_med, _ = median_iqr(bare)
    peak = max(r["peak_queue"] for r in runs)
    heard, _ = median_iqr([r["heard_rate"] for r in runs])
    rows.append(row("recorder sustained throughput, zero loss (292 B JointState, own process)", med, "msg/s", spread,
                    "bare zenoh-python subscriber (counts only)", med / bare_med,
                    f"{n} msgs x {repeats}, first heard -> last written: lost {lost}, gaps {gaps}; heard at "
                    f"{heard:,.0f} msg/s, writer queue peak {peak} (1 Hz samples); bare bus {bare_med:,.0f} msg/s; "
                    f"target >= 50,000"))

    # the demo's length (fixed costs weigh) and a longer run (the per-second cost dominates)
    replay_repeats = 1 if quick else REPLAY_REPEATS
    for duration_s in ([5.0] if quick else [6.4, 30.0]):
        with tempfile.TemporaryDirectory(prefix="mason-bench-replay-") as tmp_s:
            mcap = Path(tmp_s) / "synthetic.mcap"
            sim_s = synthetic_recording(mcap, duration_s)
            times = replay_times(mcap, replay_repeats, cli=not quick)
            t_ours, _ = median_iqr(times["ours"])
            t_anchor, _ = median_iqr(times["anchor"])
            size_mb = mcap.stat().st_size / 1e6
            anchor = "rerun mcap convert (native importer, own process), same file, alternating"

            def replay_row(how: str, t_s: float, runs: list[float], detail: str) -> dict:
                return row(f"replay to Rerun (.rrd), demo-shaped recording of {duration_s:g} s, {how}", sim_s / t_s,
                           "x real time", _speed_spread(sim_s, runs), anchor, t_anchor / t_s, detail)

            rows.append(replay_row("in process", t_ours, times["ours"],
                                   f"{sim_s:.1f} s of sim time, {size_mb:.1f} MB, median of {replay_repeats}: ours "
                                   f"{t_ours:.3f} s (fastest {min(times['ours']):.3f} s), rerun mcap convert "
                                   f"{t_anchor:.3f} s ({sim_s / t_anchor:.0f}x real time); target >= 100x"))
            if times["cli"]:
                t_cli, _ = median_iqr(times["cli"])
                rows.append(replay_row("as a command", t_cli, times["cli"],
                                       f"`python -m tools.replay FILE`, interpreter start and imports included: {t_cli:.3f} s "
                                       f"median of {replay_repeats} (fastest {min(times['cli']):.3f} s), of which "
                                       f"{t_cli - t_ours:.2f} s is not the conversion; rerun mcap convert "
                                       f"{t_anchor:.3f} s"))
    return rows


if __name__ == "__main__":
    print(json.dumps(run("--quick" in sys.argv), indent=2))
