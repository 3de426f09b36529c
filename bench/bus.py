"""Bus baseline: bare zenoh-python ping-pong between two processes, the physical limit of the loop.

The payload has the size of an encoded JointState of the Reactor; the waiting side blocks on a
threading.Event, as the services do. No encoding, no physics, no control law. It runs with both
kinds of put, express (written on the caller's thread) and queued (the services' choice,
shared/bus.py), and the faster is the baseline: the loop is held against the best the bus does.

The same queued ping-pong runs once more in ROS 2's wire format (rmw_zenoh's long keys with the
type and its hash, a fresh 33-byte attachment on every put, as shared/bus.py sends them): the
ratio of the two is what the format costs a message, measured side by side.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from bench._stats import median_iqr, row
from shared.config import ROOT
from tools.lib.variants import free_port

PAYLOAD_BYTES = 292   # an encoded sensor_msgs/JointState with 6 joints
JOINT_STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"


def _keys(wire: bool) -> tuple[str, str]:
    """(ping key, pong key): short ones, or rmw_zenoh data keys."""
    if not wire:
        return "bench/ping", "bench/pong"
    ping, pong = (f"0/bench/{n}/sensor_msgs::msg::dds_::JointState_/{JOINT_STATE_HASH}" for n in ("ping", "pong"))
    return ping, pong


def _attach(wire: bool, sn: int, gid: bytes) -> bytes | None:
    from shared import rmw
    return rmw.attachment(sn, time.time_ns(), gid) if wire else None


def _config(listen: str | None, connect: str | None) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        c.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps([connect]))
    return c


def pong(endpoint: str, express: bool, wire: bool = False) -> None:
    ping_key, pong_key = _keys(wire)
    gid, sn = bytes(range(16)), iter(range(1, 1 << 62))
    with zenoh.open(_config(None, endpoint)) as s:
        pub = s.declare_publisher(pong_key, express=express, congestion_control=zenoh.CongestionControl.BLOCK)
        s.declare_subscriber(ping_key, lambda smp: pub.put(smp.payload, attachment=_attach(wire, next(sn), gid)))
        print("ready", flush=True)
        sys.stdin.read()   # until the parent closes our stdin


def ping_pong(round_trips: int, repeats: int, express: bool = False, wire: bool = False) -> list[float]:
    """Median round-trip time (s) of each repeat."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ping_key, pong_key = _keys(wire)
    gid, sn = bytes(range(16, 32)), iter(range(1, 1 << 62))
    with zenoh.open(_config(endpoint, None)) as s:
        child = subprocess.Popen([sys.executable, "-m", "bench.bus", "pong", endpoint, str(int(express)),
                                  str(int(wire))], cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert child.stdout is not None and child.stdout.readline().strip() == "ready"
            got = threading.Event()
            s.declare_subscriber(pong_key, lambda smp: got.set())
            pub = s.declare_publisher(ping_key, express=express, congestion_control=zenoh.CongestionControl.BLOCK)
            payload = bytes(PAYLOAD_BYTES)
            deadline = time.monotonic() + 10
            while not got.is_set():   # until the route exists both ways
                pub.put(payload, attachment=_attach(wire, next(sn), gid))
                got.wait(0.05)
                if time.monotonic() > deadline:
                    raise RuntimeError("ping-pong peer never answered")
            medians = []
            for _ in range(repeats):
                rtts = np.empty(round_trips)
                for i in range(round_trips):
                    got.clear()
                    t0 = time.perf_counter()
                    pub.put(payload, attachment=_attach(wire, next(sn), gid))
                    if not got.wait(1.0):
                        raise RuntimeError("a ping went unanswered for 1 s")
                    rtts[i] = time.perf_counter() - t0
                medians.append(float(np.median(rtts)))
            return medians
        finally:
            assert child.stdin is not None
            child.stdin.close()
            child.wait(10)


def baseline(quick: bool) -> tuple[float, float]:
    """(median round trip s, IQR) of the bare bus: the faster of express and queued puts."""
    return min(measure(quick).values())


def measure(quick: bool) -> dict[str, tuple[float, float]]:
    n, repeats = (300, 2) if quick else (3000, 7)
    return {"express": median_iqr(ping_pong(n, repeats, express=True)),
            "queued": median_iqr(ping_pong(n, repeats, express=False))}


def wire_cost(quick: bool) -> tuple[float, float, float]:
    """(plain round trip s, ROS 2 wire round trip s, their ratio): queued puts, interleaved runs."""
    n, repeats = (300, 2) if quick else (3000, 5)
    plain, wire = [], []
    for _ in range(repeats):   # alternating, so a busy moment of the machine falls on both
        plain += ping_pong(n, 1, wire=False)
        wire += ping_pong(n, 1, wire=True)
    p, w = float(np.median(plain)), float(np.median(wire))
    return p, w, w / p


def put_cost(quick: bool) -> tuple[float, float]:
    """Median µs of one put in this process, plain and in the ROS 2 wire format (the attachment built
    per put, as shared.bus does), with nobody subscribed: the format's own cost on the sending side."""
    n, repeats = (2000, 3) if quick else (20000, 7)
    gid, payload = bytes(16), bytes(PAYLOAD_BYTES)
    plain, wire = [], []
    with zenoh.open(_config(None, None)) as s:
        p_plain, p_wire = s.declare_publisher(_keys(False)[0]), s.declare_publisher(_keys(True)[0])
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(n):
                p_plain.put(payload)
            t1 = time.perf_counter()
            for i in range(n):
                p_wire.put(payload, attachment=_attach(True, i + 1, gid))
            t2 = time.perf_counter()
            plain.append((t1 - t0) / n * 1e6)
            wire.append((t2 - t1) / n * 1e6)
    return float(np.median(plain)), float(np.median(wire))


def run(quick: bool) -> list[dict]:
    kinds = measure(quick)
    best = min(kinds, key=lambda k: kinds[k][0])
    rows = [row(f"bus ping-pong round trip, {kind} put", rtt * 1e6, "µs", spread * 1e6,
                note=f"{PAYLOAD_BYTES}-byte payload, 2 processes") for kind, (rtt, spread) in kinds.items()]
    rows.append(row("bus ping-pong rate", 1.0 / kinds[best][0], "round trips/s", None,
                    note=f"1 / median round trip of the faster ({best}); the loop's baseline"))
    put_plain, put_wire = put_cost(quick)
    rows.append(row("put, ROS 2 wire format", put_wire, "µs", None, baseline=f"plain put ({put_plain:.2f} µs)",
                    ratio=put_wire / put_plain, note="rmw_zenoh key and its 33-byte attachment built per put, "
                                                      "nobody subscribed, one process"))
    plain, wire, ratio = wire_cost(quick)
    rows.append(row("bus ping-pong round trip, ROS 2 wire format / plain", ratio, "x", None,
                    note=f"rmw_zenoh keys and a 33-byte attachment per put: {wire * 1e6:.0f} µs against "
                         f"{plain * 1e6:.0f} µs, queued puts, interleaved runs"))
    return rows


if __name__ == "__main__":
    if sys.argv[1:2] == ["pong"]:
        pong(sys.argv[2], sys.argv[3] == "1", sys.argv[4:5] == ["1"])
