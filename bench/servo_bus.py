"""Servo bus: the bridge's loop rate with the Reactor's 8 servos at 1 Mbps, return delay 0, against
the wire-time limit, and the command-to-servo latency.

The service's own ServoBridge on pyserial against the virtual chain (tools/virtual_servos.py) in its
own process with the wire's timing, at normal and at real-time priority. Wire limit = baud / (10 x
bytes per cycle), the rate of a wire never idle; the method in full: docs/performance.md (The servo bus).
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import serial

from bench._stats import median_iqr, row
from services.servo_bridge import servo_map
from services.servo_bridge.core import BridgeCore, ServoBridge
from services.servo_bridge.dxl import DynamixelBus
from shared.config import ROOT
from shared.messages import Header, JointCommand

BAUD = 1_000_000
SERVO_MAP = ROOT / "shared" / "config" / "reactor_servos.toml"
MX_SERVO_MAP = ROOT / "shared" / "config" / "reactor_mx64_servos.toml"
URDF = ROOT / "shared" / "robots" / "phantomx_reactor.urdf"


class Chain:
    """The virtual chain as a child process, driven through its stdin commands."""

    def __init__(self, link: Path, wire_timing: bool = True, servo_map: Path = SERVO_MAP, realtime_priority: int = 0):
        args = [sys.executable, "-m", "tools.virtual_servos", "--link", str(link), "--baud", str(BAUD),
                "--servo-map", str(servo_map)]
        if not wire_timing:
            args.append("--no-wire-timing")
        if realtime_priority:
            # the emulated wire above the bridge: hardware is never preempted; at real-time priority
            # it sleeps to its deadlines (a busy-wait there would keep the bridge off its core)
            args += ["--realtime-priority", str(min(99, realtime_priority + 1))]
        self.proc = subprocess.Popen(args, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.strip() == "ready":
                break
        else:
            raise RuntimeError("the virtual servo chain did not start")

    def ask(self, command: str) -> str:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return self.proc.stdout.readline().strip()

    def close(self) -> None:
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.close()
            self.proc.wait(5)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()


def _command(smap: servo_map.ServoMap, q: list[float]) -> JointCommand:
    """A position command (AX-12A) or, for a current-mode map, the same numbers as efforts in N m."""
    if smap.servo_model.modes[0] == "current":
        return JointCommand(Header(), JointCommand.MODE_EFFORT, smap.joint_names, np.zeros(0), np.zeros(0),
                            0.1 * np.asarray(q, float))
    return JointCommand(Header(), JointCommand.MODE_POSITION, smap.joint_names, np.asarray(q, float),
                        np.zeros(0), np.zeros(0))


def _realtime(priority: int) -> bool:
    """SCHED_FIFO for this thread (and the threads it starts), as the bridge service runs in realtime
    mode (run.realtime_priority); False where it is refused."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, AttributeError, OSError):
        return False
    return True


def measure(duration_s: float, repeats: int, wire_timing: bool = True, latency: bool = True,
            map_path: Path = SERVO_MAP, realtime_priority: int = 0) -> dict:
    smap = servo_map.load(map_path, URDF)
    policy = os.sched_getscheduler(0), os.sched_getparam(0)
    realtime = bool(realtime_priority) and _realtime(realtime_priority)
    with tempfile.TemporaryDirectory() as tmp:
        link = Path(tmp) / "servos"
        chain = Chain(link, wire_timing, map_path, realtime_priority if realtime else 0)
        try:
            port = serial.Serial(str(link), BAUD, timeout=0.05)
            core = BridgeCore(smap, command_timeout_s=1.0)
            bridge = ServoBridge(DynamixelBus(port, smap.servo_model.protocol, reply_timeout_s=0.05), core)
            bridge.start()
            rates, bytes_per_cycle = [], []
            inbox: list[tuple[JointCommand, float] | None] = [None]
            sent: list[tuple[float, int]] = []      # (time the command arrived, servo 1 goal it asks for)
            stop = threading.Event()
            rng = random.Random(0)

            def commander() -> None:
                k = 0
                while not stop.is_set():
                    k += 1
                    q = 0.3 * (1 if k % 2 else -1) + 0.001 * k % 0.2
                    cmd = _command(smap, [q, 0, 0, 0, 0, 0.01])
                    goal = servo_map.safe_goals(smap, cmd.position).position_counts[1]
                    t = time.monotonic()
                    inbox[0] = (cmd, t)
                    sent.append((t, goal))
                    stop.wait(rng.uniform(0.005, 0.015))

            core.accept(_command(smap, [0, 0, 0, 0, 0, 0.01]), time.monotonic())
            taken = None
            for rep in range(repeats + 1):          # the first repeat warms up and is not counted
                th = threading.Thread(target=commander, daemon=True) if latency and rep == repeats else None
                if th:
                    sent.clear()
                    stop.clear()
                    th.start()
                b0 = bridge.dxl.bytes_in + bridge.dxl.bytes_out
                n, t0 = 0, time.perf_counter()
                while time.perf_counter() - t0 < duration_s:
                    # what the service's loop does: read all, take the newest command, write the
                    # goals, encode the state (while the SYNC_WRITE is on the wire)
                    bridge.cycle_read()
                    item = inbox[0]
                    if item is not None and item is not taken:
                        taken = item
                        core.accept(*item)
                    bridge.cycle_write(time.monotonic())
                    core.joint_state(0).encode()
                    n += 1
                dt = time.perf_counter() - t0
                if th:
                    stop.set()
                    th.join()
                if rep > 0 or repeats == 0:
                    rates.append(n / dt)
                    bytes_per_cycle.append((bridge.dxl.bytes_in + bridge.dxl.bytes_out - b0) / n)
            errors = sum(bridge.dxl.errors.values())
            timing = json.loads(chain.ask("timing"))
            wire_bytes = bridge.wire_bytes_per_cycle()
            lat_ms: list[float] = []
            if latency:
                goals = [(t, g) for t, i, g in json.loads(chain.ask("goals")) if i == 1]
                j = 0
                for t_cmd, g in sent:
                    while j < len(goals) and goals[j][0] < t_cmd:
                        j += 1
                    k = j
                    while k < len(goals) and goals[k][1] != g:
                        k += 1
                    # a command replaced in the inbox before a cycle took it is never sent: its goal
                    # turning up again much later (the commander repeats values) is not its latency
                    if k < len(goals) and goals[k][0] - t_cmd < 0.1:
                        lat_ms.append((goals[k][0] - t_cmd) * 1e3)
            bridge.torque_off()
            port.close()
        finally:
            chain.close()
            if realtime:     # the benchmarks after this one run as they were
                os.sched_setscheduler(0, *policy)
    return {"rates": rates, "bytes_per_cycle": float(np.median(bytes_per_cycle)), "wire_bytes": wire_bytes,
            "errors": errors, "latency_ms": lat_ms, "faults": [f.message for f in core.faults], "realtime": realtime,
            "chain_timing": timing}


REALTIME_PRIORITY = 50    # run.realtime_priority's default: how the bridge service runs in realtime mode


def run(quick: bool) -> list[dict]:
    duration, repeats = (0.5, 1) if quick else (3.0, 5)
    m = measure(duration, repeats)
    limit_hz = BAUD / (10 * m["wire_bytes"])
    rate, spread = median_iqr(m["rates"])
    load = os.getloadavg()[0]
    note = (f"8 AX-12A on a virtual chain with wire timing, return delay 0; {m['wire_bytes']} B/cycle on the wire "
            f"(measured {m['bytes_per_cycle']:.0f}); {m['errors']} bus errors; normal scheduling; load average "
            f"{load:.1f} on {os.cpu_count()} cores (the chain and the bridge are two processes that must both get a core)")
    turn_us = m["chain_timing"]["turnaround_p50_us"]
    note += (f"; the line idle from a reply leaving the chain to the bridge's next request read, p50 {turn_us:.0f} µs "
             f"(the software round trip: the pty both ways, the wake-ups, the bridge's own work)")
    if m["faults"]:
        note += f"; faults: {m['faults']}"
    rows = [row("servo_bus.loop_rate", rate, "Hz", spread, f"wire limit {limit_hz:.0f} Hz", rate / limit_hz, note)]
    lat = np.asarray(m["latency_ms"])
    if len(lat):
        p50, iqr = median_iqr(lat)
        cycle_ms = 1e3 / rate
        rows.append(row("servo_bus.command_to_servo_latency", p50, "ms", iqr, f"one cycle {cycle_ms:.2f} ms",
                        p50 / cycle_ms, f"command in the bridge's inbox to SYNC_WRITE received by the servo; "
                                        f"p90 {np.percentile(lat, 90):.2f} ms, max {lat.max():.2f} ms, n = {len(lat)}"))
    rt = measure(duration, repeats, latency=False, realtime_priority=REALTIME_PRIORITY)
    if rt["realtime"]:
        rrate, rspread = median_iqr(rt["rates"])
        rows.append(row("servo_bus.loop_rate_realtime", rrate, "Hz", rspread, f"wire limit {limit_hz:.0f} Hz",
                        rrate / limit_hz, f"the same loop as the service runs it in realtime mode: bridge SCHED_FIFO "
                                          f"{REALTIME_PRIORITY}, the chain one above (hardware is never preempted), "
                                          f"sleeping to its deadlines; {rt['errors']} bus errors; load average "
                                          f"{os.getloadavg()[0]:.1f} (on a busy machine it keeps its rate, on an idle "
                                          f"one it loses a little to the real-time wake-ups of a VM)"))
    if not quick:
        soft = measure(duration, repeats, wire_timing=False, latency=False)
        srate, sspread = median_iqr(soft["rates"])
        rows.append(row("servo_bus.loop_rate_no_wire_time", srate, "Hz", sspread, f"wire limit {limit_hz:.0f} Hz",
                        srate / limit_hz, "the same loop with the virtual chain answering at once: the software's own limit"))
        mx = measure(duration, repeats, latency=False, map_path=MX_SERVO_MAP)
        mx_limit = BAUD / (10 * mx["wire_bytes"])
        mrate, mspread = median_iqr(mx["rates"])
        rows.append(row("servo_bus.loop_rate_mx64_current", mrate, "Hz", mspread, f"wire limit {mx_limit:.0f} Hz",
                        mrate / mx_limit, f"8 MX-64 in current mode, Protocol 2.0: one SYNC_READ of 21 bytes and one "
                                          f"SYNC_WRITE of Goal Current per cycle, {mx['wire_bytes']} B on the wire; "
                                          f"{mx['errors']} bus errors; normal scheduling"))
    return rows


if __name__ == "__main__":
    for r in run("--quick" in sys.argv):
        print(r)
