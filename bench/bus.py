"""Bus baseline: bare zenoh-python ping-pong between two processes, the physical limit of the loop.

The payload has the size of an encoded JointState of the Reactor; the waiting side blocks on a
threading.Event, as the services do. No encoding, no physics, no control law. It runs with both
kinds of put, express (written on the caller's thread) and queued (the services' choice,
shared/bus.py), and the faster is the baseline: the loop is held against the best the bus does.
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
from tools.variants import free_port

PAYLOAD_BYTES = 292   # an encoded sensor_msgs/JointState with 6 joints


def _config(listen: str | None, connect: str | None) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        c.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps([connect]))
    return c


def pong(endpoint: str, express: bool) -> None:
    with zenoh.open(_config(None, endpoint)) as s:
        pub = s.declare_publisher("bench/pong", express=express, congestion_control=zenoh.CongestionControl.BLOCK)
        s.declare_subscriber("bench/ping", lambda smp: pub.put(smp.payload))
        print("ready", flush=True)
        sys.stdin.read()   # until the parent closes our stdin


def ping_pong(round_trips: int, repeats: int, express: bool = False) -> list[float]:
    """Median round-trip time (s) of each repeat."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(_config(endpoint, None)) as s:
        child = subprocess.Popen([sys.executable, "-m", "bench.bus", "pong", endpoint, str(int(express))], cwd=ROOT,
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert child.stdout is not None and child.stdout.readline().strip() == "ready"
            got = threading.Event()
            s.declare_subscriber("bench/pong", lambda smp: got.set())
            pub = s.declare_publisher("bench/ping", express=express, congestion_control=zenoh.CongestionControl.BLOCK)
            payload = bytes(PAYLOAD_BYTES)
            deadline = time.monotonic() + 10
            while not got.is_set():   # until the route exists both ways
                pub.put(payload)
                got.wait(0.05)
                if time.monotonic() > deadline:
                    raise RuntimeError("ping-pong peer never answered")
            medians = []
            for _ in range(repeats):
                rtts = np.empty(round_trips)
                for i in range(round_trips):
                    got.clear()
                    t0 = time.perf_counter()
                    pub.put(payload)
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


def run(quick: bool) -> list[dict]:
    kinds = measure(quick)
    best = min(kinds, key=lambda k: kinds[k][0])
    rows = [row(f"bus ping-pong round trip, {kind} put", rtt * 1e6, "µs", spread * 1e6,
                note=f"{PAYLOAD_BYTES}-byte payload, 2 processes") for kind, (rtt, spread) in kinds.items()]
    rows.append(row("bus ping-pong rate", 1.0 / kinds[best][0], "round trips/s", None,
                    note=f"1 / median round trip of the faster ({best}); the loop's baseline"))
    return rows


if __name__ == "__main__":
    if sys.argv[1:2] == ["pong"]:
        pong(sys.argv[2], sys.argv[3] == "1")
