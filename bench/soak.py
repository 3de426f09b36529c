"""Soak: the real-time loop kept busy for 10 minutes (quick: 10 s), watched for slow failures.

Router, recorder, sim, controller and planner as real processes in real time, the demo sequence sent
again as soon as it ends; reported: memory growth per service, tick timing and latency, dropped
messages and the recording's validity, beside the machine's own bare 1 kHz tick measured in the same
run. How each figure is made: docs/performance.md (The soak). Not part of `just bench` (LONG in
bench/__main__.py); `just soak` runs it and writes bench/soak.json and docs/soak.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench._stats import row
from shared import config as config_mod
from shared import nodes, service, topics
from shared.bus import Bus
from shared.config import ROOT
from shared.goal_client import GoalClient
from shared.messages import MotionStatus, MoveGoal
from shared.recording.reader import iter_messages, open_mcap, verify
from shared.recording.summary import summarize
from shared.timing import LoopStats
from tools.lib.launcher import Launcher
from tools.lib.variants import write_variant

SEQUENCE = "demo"                 # the launch file's pick-and-place sequence, looped
GOAL_TIMEOUT_S = 120.0            # one demo sequence takes about 7 s; a goal without a result by then is counted lost
BUSY_RETRY_S = 0.1                # a goal refused because the last is still winding down is sent again this soon
PAGE_MB = 4096 / 1e6              # RSS is counted in pages: the sampling resolution
BLOCKS = 5                        # stretches of the memory fit window whose slopes give the batch-means noise
# MB: a rise between one minute's median RSS and the next that is more than the allocator's own
# granularity (CPython's arenas are 1 MiB; glibc maps larger blocks on their own): something held on
STEP_MB = 1.0
RESENT = "sent again (planner still busy)"
SERVICES = ("router", "recorder", "sim", "controller", "planner")


# --- the machine's own tick ---------------------------------------------------------------------

def bare_ticks(duration_s: float, period_s: float = 0.001) -> dict[str, float]:
    """Sleep to `period_s` deadlines for `duration_s` with the sim's pacing (services/sim run_realtime)
    and nothing else; the LoopStats summary."""
    stats = LoopStats(period_s)
    next_tick = time.perf_counter()
    end = next_tick + duration_s
    while next_tick < end:
        stats.tick(next_tick, time.perf_counter())
        next_tick += period_s
        delay = next_tick - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.1:
            next_tick = time.perf_counter()
    return stats.summary()


def machine_ticks(duration_s: float, priority: int) -> dict[str, float]:
    """`bare_ticks` in a process of its own (real-time scheduling must not leak into this one, whose
    children inherit it), scheduled as the sim is; `realtime` says whether SCHED_FIFO was granted."""
    out = subprocess.run([sys.executable, "-m", "bench.soak", "--bare-ticks", str(duration_s), "--priority",
                          str(priority)], cwd=ROOT, capture_output=True, text=True, timeout=duration_s + 60)
    if out.returncode != 0:
        raise RuntimeError(f"the bare tick process failed ({out.returncode}):\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# --- keeping the arm busy -----------------------------------------------------------------------

@dataclass
class Goals:
    """What the goal loop did: outcomes by state name, and the time the arm had no goal."""
    outcomes: dict[str, int] = field(default_factory=dict)
    idle_s: float = 0.0
    aborts: list[str] = field(default_factory=list)   # the planner's reasons, for the note

    @property
    def run(self) -> int:
        return sum(n for k, n in self.outcomes.items() if k != RESENT)

    def count(self, what: str) -> None:
        self.outcomes[what] = self.outcomes.get(what, 0) + 1


def keep_busy(bus: Bus, until: threading.Event, goals: Goals) -> None:
    """Send the sequence again the moment the last goal ends, until `until` is set (the goal then
    running is let finish, so every goal has an outcome)."""
    client = GoalClient(bus, nodes.MOVE)
    idle_since = time.monotonic()
    while not until.is_set():
        result, _ = client.run(MoveGoal(named_sequence=SEQUENCE), GOAL_TIMEOUT_S)
        goals.idle_s += max(client.answered_at - idle_since, 0.0)
        idle_since = time.monotonic()
        if result is None:
            goals.count("no result")
        elif result.state == MotionStatus.REJECTED and "another goal is running" in result.message:
            goals.count(RESENT)
            until.wait(BUSY_RETRY_S)
        else:
            if result.state == MotionStatus.ABORTED:
                goals.aborts.append(result.message)
            goals.count({MotionStatus.SUCCEEDED: "succeeded", MotionStatus.ABORTED: "aborted",
                         MotionStatus.REJECTED: "rejected", MotionStatus.CANCELED: "canceled"}[result.state])


# --- memory -------------------------------------------------------------------------------------

def memory_mb(pid: int) -> tuple[float, float] | None:
    """(resident set size, its anonymous part) of a process in MB (10^6 bytes), None once it is gone.
    The rest of the RSS is file-backed: code and data of the libraries, paged in as they are first
    touched, which grows without anything leaking."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    kb = {k: int(v.split()[0]) for k, _, v in (ln.partition(":") for ln in text.splitlines())
          if k in ("VmRSS", "RssAnon")}
    if len(kb) < 2:
        return None
    return kb["VmRSS"] * 1024 / 1e6, kb["RssAnon"] * 1024 / 1e6


@dataclass
class Growth:
    level_mb: float          # median over the first window (the first minute of a full run)
    total_mb: float          # median over the last window minus level_mb
    slope_mb_min: float      # least squares over the second half
    noise_mb_min: float      # 2 standard errors of that slope (the larger estimate), at least one page over the window
    step_mb: float           # the largest rise between the medians of consecutive windows in the second half

    @property
    def grows(self) -> bool:
        return self.slope_mb_min > self.noise_mb_min

    def verdict(self) -> str:
        if self.grows:
            return "GROWS beyond noise"
        if self.step_mb > STEP_MB:
            return f"no steady growth beyond noise, but it rose in steps (up to {self.step_mb:.1f} MB) in the second half"
        return "no growth beyond noise"


def fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares slope of y over x and its standard error."""
    sxx = float(np.sum((x - x.mean()) ** 2))
    slope = float(np.sum((x - x.mean()) * (y - y.mean())) / sxx)
    resid = y - (y.mean() + slope * (x - x.mean()))
    return slope, math.sqrt(float(np.sum(resid ** 2)) / max(1, len(x) - 2) / sxx)


def growth(t_s: np.ndarray, mb: np.ndarray, duration_s: float) -> Growth:
    """The fit's standard error assumes independent scatter, but the heap grows and shrinks in steps
    that last many samples; the slopes of BLOCKS consecutive stretches of the fit window (batch
    means) give a second estimate that such steps do not fool. Noise is twice the larger of the two."""
    window = min(60.0, duration_s / 5)
    level = float(np.median(mb[t_s < window]))
    last = float(np.median(mb[t_s > t_s[-1] - window]))
    half = t_s >= duration_s / 2
    x, y = t_s[half] / 60.0, mb[half]
    slope, se = fit(x, y)
    blocks = [fit(bx, by)[0] for bx, by in zip(np.array_split(x, BLOCKS), np.array_split(y, BLOCKS)) if len(bx) >= 3]
    se_blocks = float(np.std(blocks, ddof=1) / math.sqrt(len(blocks))) if len(blocks) >= 3 else 0.0
    floor = PAGE_MB / (x[-1] - x[0])
    edges = np.arange(duration_s / 2, t_s[-1] + window, window)
    medians = [float(np.median(mb[(t_s >= a) & (t_s < a + window)])) for a in edges if np.any((t_s >= a) & (t_s < a + window))]
    step = max(np.diff(medians), default=0.0)
    return Growth(level, last - level, slope, max(2 * se, 2 * se_blocks, floor), float(step))


# --- the run ------------------------------------------------------------------------------------

def soak(duration_s: float, sample_s: float) -> dict:
    """Launch, keep the arm busy for `duration_s` sampling memory every `sample_s`, stop, read back."""
    tmp = Path(tempfile.mkdtemp(prefix="mason-soak-"))
    cfg_path = write_variant(tmp, {"run": {"time_mode": "realtime", "name": "soak"},
                                   "launch": {"services": list(SERVICES), "restart": "never"}})
    cfg = config_mod.load(cfg_path)
    launcher = Launcher(cfg_path, echo=False)
    goals = Goals()
    t_rel: list[float] = []
    rss: dict[str, list[float]] = {s: [] for s in SERVICES}
    anon: dict[str, list[float]] = {s: [] for s in SERVICES}
    load = [os.getloadavg()[0]]
    try:
        launcher.start()
        pids = {s: launcher.procs[s].popen.pid for s in SERVICES}
        with Bus(cfg.bus, "soak") as bus:
            until = threading.Event()
            busy = threading.Thread(target=keep_busy, args=(bus, until, goals), name="soak-goals", daemon=True)
            t0 = time.monotonic()
            busy.start()
            next_sample = t0
            while (now := time.monotonic()) - t0 < duration_s:
                got = {s: memory_mb(pid) for s, pid in pids.items()}
                gone = [s for s, v in got.items() if v is None]
                if gone:
                    raise RuntimeError(f"soak: {gone} exited {now - t0:.0f} s into the run: {launcher.failures}")
                t_rel.append(now - t0)
                for s, v in got.items():
                    rss[s].append(v[0])   # type: ignore[index]
                    anon[s].append(v[1])  # type: ignore[index]
                next_sample += sample_s
                time.sleep(max(0.0, min(next_sample, t0 + duration_s) - time.monotonic()))
            until.set()
            busy.join(GOAL_TIMEOUT_S + 5)
            soak_s = time.monotonic() - t0
            load.append(os.getloadavg()[0])
    finally:
        codes = launcher.stop()
    path = launcher.recording_path
    if path is None or launcher.failures:
        raise RuntimeError(f"soak failed: recording {path}, failures {launcher.failures}, exit codes {codes}")
    out = {"soak_s": soak_s, "goals": goals, "exit_codes": codes, "t_s": np.array(t_rel),
           "rss": {s: np.array(v) for s, v in rss.items()}, "anon": {s: np.array(v) for s, v in anon.items()},
           "load": load, "duration_s": duration_s}
    out |= read_back(path)
    shutil.rmtree(tmp, ignore_errors=True)   # a 10-minute recording is 100-200 MB; its figures are out
    return out


def read_back(path: Path) -> dict:
    """The figures in the recording: each service's last diagnostics, the sim's series, counts, validity."""
    last: dict[str, dict[str, str]] = {}
    series: list[tuple[int, float, float, float]] = []   # sim: (log ns, steps, ticks, late ticks)
    queued = 0   # the most messages the recorder's writer had waiting at a diagnostics report
    for _, diag, log_ns, _ in iter_messages(path, {topics.DIAGNOSTICS.key}):
        for s in diag.status:   # type: ignore[attr-defined]
            values = {kv.key: kv.value for kv in s.values}
            last[s.name] = values
            if s.name == "sim" and "ticks" in values:
                series.append((log_ns, float(values["steps"]), float(values["ticks"]), float(values["late_ticks"])))
            if s.name == "recorder" and values.get("messages_queued", "").isdigit():
                queued = max(queued, int(values["messages_queued"]))
    verify(path)   # every chunk's length, compression and CRC
    info = summarize(path)
    with open_mcap(path) as reader:
        stats = reader.get_summary().statistics   # type: ignore[union-attr]
    return {"diag": last, "sim_series": series, "info": info, "queued_max": queued,
            "summary_count": stats.message_count if stats else -1, "size_mb": path.stat().st_size / 1e6}


def tick_intervals(series: list[tuple[int, float, float, float]]) -> dict[str, float]:
    """From the sim's 1 Hz diagnostics after its tick statistics last started over: intervals with a
    late tick, the worst one, and the rate the loop held (steps per second of receipt time)."""
    start = 0
    for i in range(1, len(series)):
        if series[i][2] < series[i - 1][2]:
            start = i   # the statistics started over at the first command
    s = np.array(series[start:])
    if len(s) < 2:
        return {}
    late = np.diff(s[:, 3])
    span_s = (s[-1, 0] - s[0, 0]) * 1e-9
    return {"intervals": float(len(late)), "late_intervals": float(np.count_nonzero(late)),
            "worst_interval": float(late.max()), "rate_hz": (s[-1, 1] - s[0, 1]) / span_s}


def _f(d: dict[str, str], key: str) -> float:
    try:
        return float(d[key])
    except (KeyError, ValueError):
        raise RuntimeError(f"soak: no {key!r} in the diagnostics {sorted(d)}") from None


def _fmt_ticks(t: dict[str, float]) -> str:
    return f"{t['late_ticks']:.0f} of {t['ticks']:.0f} ticks > 0.5 ms late, max period {t['period_max_us']:.0f} µs"


def run(quick: bool, duration_s: float = 600.0) -> list[dict]:
    duration_s, sample_s, bare_s = (10.0, 0.5, 2.0) if quick else (duration_s, 5.0, 10.0)
    priority = config_mod.load().run.realtime_priority
    bare = [machine_ticks(bare_s, priority)]
    r = soak(duration_s, sample_s)
    duration_s = r["duration_s"]
    if not quick:
        bare.append(machine_ticks(bare_s, priority))
    sched = f"SCHED_FIFO {priority}" if all(b["realtime"] for b in bare) else "normal scheduling (SCHED_FIFO refused)"
    b_ticks = sum(b["ticks"] for b in bare)
    b_late = sum(b["late_ticks"] for b in bare)
    b_frac = b_late / b_ticks
    b_pmax = max(b["period_max_us"] for b in bare)
    when = "before and after the soak" if len(bare) > 1 else "before the soak"
    load = "load average " + " / ".join(f"{x:.1f}" for x in r["load"]) + f" on {os.cpu_count()} cores at start / end"
    rows = [
        row("machine's own 1 kHz tick (bare process): late ticks", 100 * b_frac, "%",
            note=f"{bare_s:.0f} s {when}, no bus, no work, {sched}: "
                 + "; ".join(_fmt_ticks(b) for b in bare) + f"; {load}"),
        row("machine's own 1 kHz tick: period max", b_pmax, "µs",
            note="jitter (std) " + ", ".join(f"{b['period_jitter_us']:.0f}" for b in bare) + " µs"),
    ]
    minutes = r["soak_s"] / 60
    label = f"soak {duration_s / 60:.0f} min" if not quick else f"soak {duration_s:.0f} s"
    sim, ctl, rec = r["diag"].get("sim", {}), r["diag"].get("controller", {}), r["diag"].get("recorder", {})
    ticks, late = _f(sim, "ticks"), _f(sim, "late_ticks")
    iv = tick_intervals(r["sim_series"])
    spread_note = (f"; {iv['late_intervals']:.0f} of {iv['intervals']:.0f} 1 s intervals had one (worst "
                   f"{iv['worst_interval']:.0f}); loop held {iv['rate_hz']:.1f} Hz" if iv else "")
    frac = late / ticks
    rows += [
        row(f"{label}, real-time loop: late ticks", 100 * frac, "%", baseline="machine's own 1 kHz tick",
            ratio=frac / b_frac if b_frac > 0 else None,
            note=f"{late:.0f} of {ticks:.0f} ticks > 0.5 ms late{spread_note}; goal ≤ 0.5 %"),
        row(f"{label}, real-time loop: period max", _f(sim, "period_max_us"), "µs", baseline="machine's own 1 kHz tick",
            ratio=_f(sim, "period_max_us") / b_pmax, note=f"jitter (std) {_f(sim, 'period_jitter_us'):.0f} µs"),
        row(f"{label}, state-to-command latency p50", _f(sim, "latency_p50_us"), "µs"),
        row(f"{label}, state-to-command latency p99", _f(sim, "latency_p99_us"), "µs", note="goal ≤ 1000 µs"),
        row(f"{label}, state-to-command latency max", _f(sim, "latency_max_us"), "µs",
            note=f"{_f(sim, 'answered'):.0f} commands timed"),
    ]
    t_s = r["t_s"]
    first = "first-minute" if not quick else f"first {min(60.0, duration_s / 5):.0f} s"
    for s in SERVICES:
        g = growth(t_s, r["rss"][s], duration_s)
        a = growth(t_s, r["anon"][s], duration_s)
        verdict = "quick run: start-up only, no verdict" if quick else g.verdict()
        if not quick and g.grows and not a.grows:
            verdict += " (its anonymous part does not)"
        extra = f"; the writer's queue peaked at {r['queued_max']} messages" if s == "recorder" else ""
        if not quick:   # the shape: a plateau after start-up, steps, or a steady climb
            extra += "; RSS by minute " + " ".join(f"{np.median(r['rss'][s][(t_s >= m * 60) & (t_s < m * 60 + 60)]):.1f}"
                                                   for m in range(int(duration_s // 60))) + " MB"
        rows.append(row(f"{label}, memory growth, {s}", g.slope_mb_min, "MB/min", spread=g.noise_mb_min,
                        note=f"RSS slope over the second half, noise ±{g.noise_mb_min:.3f} (spread column): {verdict}; "
                             f"total {g.total_mb:+.2f} MB from the {first} level {g.level_mb:.1f} MB; anonymous "
                             f"{a.slope_mb_min:+.3f} ± {a.noise_mb_min:.3f} MB/min, total {a.total_mb:+.2f} MB{extra}"))
    info = r["info"]
    counts = {k.lstrip("/"): v["count"] for k, v in info["topics"].items()}
    dropped = {n: _f(d, "messages_dropped") for n, d in (("sim", sim), ("controller", ctl))}
    unsent = _f(sim, "messages_unsent")   # dropped by the sim's loop sender: the bus took none for a whole queue
    missed = sum(g["missed"] for g in info["gaps"])
    steps = _f(sim, "steps")
    cmd_seen = _f(sim, "commands_received") + sum(float(v) for k, v in sim.items()
                                                  if k.startswith(f"dropped {topics.COMMAND.key}:"))
    js_diff = counts.get(topics.JOINT_STATES.key, 0) - steps
    cmd_diff = counts.get(topics.COMMAND.key, 0) - cmd_seen
    valid = info["message_count"] == r["summary_count"]
    goals: Goals = r["goals"]
    rows += [
        row(f"{label}, messages dropped by the services", sum(dropped.values()) + unsent, "messages",
            note=", ".join(f"{n} {v:.0f}" for n, v in dropped.items())
                 + f" refused (messages_dropped of the final diagnostics; the planner publishes none); "
                   f"{unsent:.0f} unsent by the sim's loop sender (messages_unsent)"),
        row(f"{label}, recorded messages lost", missed, "messages",
            note=f"{len(info['gaps'])} gaps on /recorder/gaps; recorder's last diagnostics: gaps {rec.get('gaps', '?')}, "
                 f"messages_missed {rec.get('messages_missed', '?')}; target 0"),
        row(f"{label}, joint states recorded − sim steps", js_diff, "messages",
            note=f"{counts.get(topics.JOINT_STATES.key, 0)} recorded, {steps:.0f} steps; commands recorded − "
                 f"commands the sim received: {cmd_diff:+.0f} of {cmd_seen:.0f}"),
        row(f"{label}, recording valid", 1.0 if valid else 0.0, "bool",
            note=f"every chunk CRC-checked; summary count {r['summary_count']} vs {info['message_count']} read; "
                 f"{r['size_mb']:.0f} MB, {info['message_count'] / r['soak_s']:.0f} messages/s"),
        row(f"{label}, goals run", goals.run, "goals",
            note=", ".join(f"{k} {v}" for k, v in sorted(goals.outcomes.items()))
                 + f"; the arm had no goal {100 * goals.idle_s / r['soak_s']:.1f} % of {minutes:.1f} min"
                 + (f"; first abort: {goals.aborts[0]}" if goals.aborts else "")
                 + ("" if all(c == 0 for c in r["exit_codes"].values()) else f"; exit codes {r['exit_codes']}")),
    ]
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.soak", description="the soak's bare tick baseline process")
    p.add_argument("--bare-ticks", type=float, required=True, metavar="SECONDS",
                   help="sleep to 1 ms deadlines this long and print the LoopStats summary as JSON")
    p.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority, as run.realtime_priority (0: none)")
    args = p.parse_args(argv)
    log = service.setup_logging("bare-ticks")
    granted = bool(args.priority) and service.realtime_scheduling(args.priority, log)
    service.settle_heap()   # as every service does before its loop
    print(json.dumps(bare_ticks(args.bare_ticks) | {"realtime": granted}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
