"""Where a lockstep step goes, in every process at once: the lockstep system launched as
bench/loop.py launches it, a sweep followed for a while, and py-spy sampling the sim, the controller
and the recorder together (native frames, idle threads too).

Writes into the output directory (default bench/tmp/profile/): per process its folded stacks
(`<name>.folded`, py-spy's raw format) and a flame graph drawn from them (`<name>.svg`), and
`summary.json` and `summary.md`: the samples of each process in buckets (zenoh, CDR codecs, numpy,
MuJoCo, Pinocchio, the recorder's writer, the GIL, waiting, the rest), as shares and µs per step
at the step rate of the same run, and the messages each process sends and receives per step.

The pure core (parse_folded, bucket_of, aggregate, flame_svg, message_counts) is what the tests
check; the shell launches, samples and writes. py-spy needs root (ptrace of other processes).
"""

from __future__ import annotations

import argparse
import html
import json
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shared.config import ROOT

DEFAULT_OUT = ROOT / "bench" / "tmp" / "profile"
PROFILED = ("sim", "controller", "recorder")
SERVICES = ("router", "recorder", "sim", "controller")   # as bench/loop.py launches them
WARMUP_S = 1.5    # of motion before sampling starts, so start-up is not in the profile

# Buckets, in the order the summary lists them. A stack waiting for the GIL, or waiting at all, is
# told by any frame on it (those are leaf-side native frames under any caller); every other stack
# goes to the bucket of its innermost frame that one of COMPUTE matches (np.frombuffer called from
# a codec is numpy's time, a codec called from a zenoh callback is the codec's).
GIL = "interpreter: GIL / thread hand-over"
WAITING = "sleeping / waiting"
OTHER = "Python: services' own code and interpreter"
GIL_RE = re.compile(r"^(take_gil|drop_gil|PyEval_RestoreThread|PyEval_AcquireThread|PyGILState_Ensure|"
                    r"_PyEval_EvalFrameDefault.*eval_breaker|PyEval_SaveThread)\b")
WAIT_RE = re.compile(r"^(pthread_cond_(timed)?wait|__pthread_cond_wait|__futex_abstimed_wait\w*|futex_wait\w*|"
                     r"epoll_wait|__GI_epoll_wait|e?poll|ppoll|select|pselect6?|nanosleep|clock_nanosleep|"
                     r"__GI___clock_nanosleep|sem_(timed|clock)?wait|do_futex_wait\w*|time_sleep|"
                     r"PyThread_acquire_lock_timed|lock_PyThread_acquire_lock|acquire_timed)\b"
                     r"|^(wait|get|sleep|_wait_for_tstate_lock|join) \((threading|queue|selectors)\.py")
COMPUTE: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("MuJoCo mj_step", re.compile(r"^mj\w*|libmujoco|\(mujoco/", re.IGNORECASE)),
    ("Pinocchio", re.compile(r"pinocchio", re.IGNORECASE)),
    ("numpy", re.compile(r"\(numpy/|_multiarray_umath|_umath_linalg|libopenblas|libscipy_openblas", re.IGNORECASE)),
    ("recorder writer / compression", re.compile(r"\(shared/recording/|\(mcap/|zstd|lz4|\(services/recorder/core\.py",
                                                 re.IGNORECASE)),
    ("CDR encode / decode", re.compile(r"\(shared/(messages|rosidl|cdr)\.py")),
    ("zenoh-python put / callback", re.compile(r"zenoh|tokio|flume|\(shared/(bus|rmw)\.py", re.IGNORECASE)),
)
BUCKETS: tuple[str, ...] = (*(name for name, _ in COMPUTE), GIL, WAITING, OTHER)


class BadInput(ValueError):
    """A folded-stacks line that is not `frame;frame;... count`."""


def parse_folded(text: str) -> Counter[tuple[str, ...]]:
    """py-spy's raw (folded) output: one `frame;frame;...;leaf count` per line, root first."""
    stacks: Counter[tuple[str, ...]] = Counter()
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        stack, sep, count = line.rstrip().rpartition(" ")
        if not sep or not count.isdigit() or not stack:
            raise BadInput(f"line {n}: expected 'frame;frame;... count', got {line[:80]!r}")
        stacks[tuple(stack.split(";"))] += int(count)
    return stacks


def bucket_of(stack: Sequence[str]) -> str:
    """The bucket of one stack (root first); see GIL, WAITING and COMPUTE for the rules."""
    frames = [f.strip() for f in stack if not f.startswith("thread (") and not f.startswith("process ")]
    if any(GIL_RE.search(f) for f in frames):
        return GIL
    if any(WAIT_RE.search(f) for f in frames):
        return WAITING
    for frame in reversed(frames):
        for name, rule in COMPUTE:
            if rule.search(frame):
                return name
    return OTHER


def thread_of(stack: Sequence[str]) -> str:
    """The thread's name from py-spy's `thread (TID): NAME` root frame (`-t`), else "all"."""
    m = re.match(r"thread \(\w+\): (.*)", stack[0]) if stack else None
    return m.group(1) if m else "all"


@dataclass(frozen=True)
class Buckets:
    samples: dict[str, int]                  # per bucket
    by_thread: dict[str, dict[str, int]]     # thread name -> bucket -> samples
    total: int

    def share(self, bucket: str) -> float:
        return self.samples.get(bucket, 0) / self.total if self.total else 0.0

    def us_per_step(self, bucket: str, rate_hz: float, steps: int) -> float:
        """Thread time in the bucket per step: each sample stands for 1/rate_hz s of one thread."""
        if steps <= 0 or rate_hz <= 0:
            raise ValueError(f"need steps > 0 and a sampling rate > 0, got {steps} and {rate_hz}")
        return self.samples.get(bucket, 0) / rate_hz / steps * 1e6


def aggregate(stacks: Counter[tuple[str, ...]]) -> Buckets:
    """Samples per bucket, overall and per thread."""
    samples: Counter[str] = Counter()
    by_thread: dict[str, Counter[str]] = {}
    for stack, n in stacks.items():
        b = bucket_of(stack)
        samples[b] += n
        by_thread.setdefault(thread_of(stack), Counter())[b] += n
    return Buckets({b: samples[b] for b in BUCKETS if samples[b]},
                   {t: dict(c) for t, c in sorted(by_thread.items(), key=lambda kv: -sum(kv[1].values()))},
                   sum(samples.values()))


def message_counts(published: Iterable[str], received: Iterable[str], per_topic: dict[str, int],
                   steps: int) -> dict[str, float]:
    """Messages per step a process sends (its topics') and receives (its subscriptions'), from the
    counts per topic of the recording over `steps` steps."""
    if steps <= 0:
        raise ValueError(f"need steps > 0, got {steps}")
    sent = sum(per_topic.get(t, 0) for t in set(published))
    got = sum(per_topic.get(t, 0) for t in set(received))
    return {"sent_per_step": sent / steps, "received_per_step": got / steps}


# ------------------------------------------------------------------------------------------------
# the flame graph: root at the bottom, each frame as wide as its samples, its bucket's colour

_COLOURS = {"MuJoCo mj_step": (60, 150, 90), "Pinocchio": (70, 170, 170), "numpy": (80, 120, 210),
            "recorder writer / compression": (170, 110, 200), "CDR encode / decode": (230, 170, 60),
            "zenoh-python put / callback": (220, 90, 70), GIL: (150, 150, 150), WAITING: (200, 200, 215),
            OTHER: (235, 200, 120)}
_FRAME_H = 16


def flame_svg(stacks: Counter[tuple[str, ...]], title: str, width: int = 1600, min_px: float = 0.5) -> str:
    """An SVG flame graph of folded stacks; a frame is coloured by the bucket of the stacks it holds
    the most samples of, and its tooltip gives its samples and share."""
    tree: dict[str, Any] = {"n": 0, "kids": {}, "b": Counter()}
    for stack, n in stacks.items():
        b = bucket_of(stack)
        node = tree
        node["n"] += n
        for frame in stack:
            node = node["kids"].setdefault(frame, {"n": 0, "kids": {}, "b": Counter()})
            node["n"] += n
            node["b"][b] += n
    total = max(tree["n"], 1)
    depth = [0]
    rects: list[str] = []

    def walk(node: dict[str, Any], x: float, level: int) -> None:
        for frame, kid in sorted(node["kids"].items()):
            w = kid["n"] / total * width
            if w >= min_px:
                depth[0] = max(depth[0], level + 1)
                r, g, bl = _COLOURS[kid["b"].most_common(1)[0][0]]
                shade = zlib.crc32(frame.encode()) % 25   # neighbours told apart
                tip = html.escape(f"{frame}: {kid['n']} samples, {100 * kid['n'] / total:.2f} %")
                label = html.escape(frame[: int(w / 7)]) if w > 30 else ""
                rects.append(f'<g><title>{tip}</title><rect x="{x:.1f}" y="LEVEL{level}" width="{w:.1f}" '
                             f'height="{_FRAME_H - 1}" fill="rgb({min(r + shade, 255)},{min(g + shade, 255)},'
                             f'{bl})"/><text x="{x + 2:.1f}" y="LEVEL{level}T" font-size="11">{label}</text></g>')
                walk(kid, x, level + 1)
            x += w

    walk(tree, 0.0, 0)
    legend_h = 20 * (len(_COLOURS) // 4 + 1)
    height = (depth[0] + 2) * _FRAME_H + 30 + legend_h
    svg = "\n".join(rects)
    for level in range(depth[0] + 1, -1, -1):   # root at the bottom
        y = height - legend_h - (level + 1) * _FRAME_H
        svg = svg.replace(f'"LEVEL{level}T"', f'"{y + _FRAME_H - 4}"').replace(f'"LEVEL{level}"', f'"{y}"')
    legend = "".join(f'<rect x="{10 + 390 * (i % 4)}" y="{height - legend_h + 4 + 20 * (i // 4)}" width="14" '
                     f'height="14" fill="rgb{c}"/><text x="{30 + 390 * (i % 4)}" '
                     f'y="{height - legend_h + 16 + 20 * (i // 4)}" font-size="12">{html.escape(b)}</text>'
                     for i, (b, c) in enumerate(_COLOURS.items()))
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
            f'font-family="monospace"><rect width="100%" height="100%" fill="white"/>'
            f'<text x="10" y="20" font-size="15">{html.escape(title)}</text>\n{svg}\n{legend}</svg>\n')


# ------------------------------------------------------------------------------------------------
# the shell


def _pyspy() -> str:
    exe = Path(sys.executable).with_name("py-spy")
    found = str(exe) if exe.exists() else shutil.which("py-spy")
    if found is None:
        raise SystemExit("mason profile-loop: py-spy not found (it is in the venv's dev dependencies)")
    return found


def profile(duration_s: float, rate_hz: int, out: Path) -> dict[str, Any]:
    """Launch the lockstep system, follow a sweep, sample PROFILED for duration_s; returns the summary."""
    from bench.loop import cpu_s, sweep
    from shared import config as config_mod
    from shared import nodes, topics
    from shared.bus import Bus
    from shared.follow import TrajectoryFollower
    from shared.recording.reader import iter_messages
    from shared.robot import RobotModel
    from tools.lib.launcher import Launcher
    from tools.lib.variants import write_variant

    pyspy = _pyspy()
    tmp = Path(tempfile.mkdtemp(prefix="mason-profile-"))
    cfg_path = write_variant(tmp, {"run": {"time_mode": "lockstep", "name": "profile-lockstep"},
                                   "launch": {"services": list(SERVICES)}})
    cfg = config_mod.load(cfg_path)
    model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    launcher = Launcher(cfg_path, echo=False)
    out.mkdir(parents=True, exist_ok=True)
    done = threading.Event()
    window_ns = [0, 0]
    cpu_used: dict[str, float] = {}
    try:
        launcher.start()
        with Bus(cfg.bus, "profile-probe", announce=False) as probe:   # closed before the run, as the bench's
            state0 = probe.wait_for(probe.latest(topics.JOINT_STATES), "joint states")
        with Bus(cfg.bus, "profile") as bus:
            follower = TrajectoryFollower(bus, record=False)
            # longer than the sampling at any plausible rate; the goal is canceled once it is over
            traj = sweep(model, WARMUP_S + 4 * duration_s + 5, stamp_ns=state0.header.stamp.ns + 1)
            follow = threading.Thread(target=follower.follow, args=(traj, 60 + 10 * duration_s, done.is_set),
                                      daemon=True)
            follow.start()
            time.sleep(WARMUP_S)
            pids = {name: launcher.procs[name].popen.pid for name in PROFILED}
            cpu0 = {name: cpu_s(pid) for name, pid in pids.items()}
            window_ns[0] = time.time_ns()
            spies = {name: subprocess.Popen(
                [pyspy, "record", "--native", "--idle", "--threads", "--pid", str(pid), "--format", "raw",
                 "--duration", str(round(duration_s)), "--rate", str(rate_hz), "-o", str(out / f"{name}.folded")],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for name, pid in pids.items()}
            logs = {name: spy.communicate()[0] for name, spy in spies.items()}
            window_ns[1] = time.time_ns()
            cpu_used = {name: cpu_s(pid) - cpu0[name] for name, pid in pids.items()}
            done.set()
            follow.join(30)
    finally:
        done.set()
        launcher.stop()
    for name, spy in spies.items():
        if spy.returncode != 0 or not (out / f"{name}.folded").exists():
            raise RuntimeError(f"py-spy on {name} failed (code {spy.returncode}):\n{logs[name][-2000:]}")
    assert launcher.recording_path is not None
    per_topic: Counter[str] = Counter()
    stamps: list[int] = []
    for key, msg, log_ns, _ in iter_messages(launcher.recording_path):
        if window_ns[0] <= log_ns <= window_ns[1]:
            per_topic[key] += 1
            if key == topics.JOINT_STATES.key:
                stamps.append(msg.header.stamp.ns)
    steps = len(set(stamps))
    if steps < 10:
        raise RuntimeError(f"only {steps} steps recorded in the sampling window: the loop did not run")
    wall_s = (window_ns[1] - window_ns[0]) * 1e-9
    summary: dict[str, Any] = {
        "duration_s": wall_s, "rate_hz": rate_hz, "steps": steps, "steps_per_s": steps / wall_s,
        "sim_s": (max(stamps) - min(stamps)) * 1e-9, "recording": str(launcher.recording_path),
        "messages_per_step_by_topic": {k: n / steps for k, n in sorted(per_topic.items())}, "processes": {}}
    for name in PROFILED:
        stacks = parse_folded((out / f"{name}.folded").read_text())
        b = aggregate(stacks)
        node = nodes.node(name)
        counts = message_counts([t.key for t in node.publishes], [t.key for t in node.subscribes], per_topic, steps)
        summary["processes"][name] = {
            "samples": b.total, "cpu_us_per_step": cpu_used[name] / steps * 1e6,
            "buckets": {k: {"samples": n, "share": b.share(k), "us_per_step": b.us_per_step(k, rate_hz, steps)}
                        for k, n in b.samples.items()},
            "threads": {t: sum(c.values()) for t, c in b.by_thread.items()},
            "busy_threads": {t: {k: v for k, v in c.items() if k != WAITING} for t, c in b.by_thread.items()
                             if sum(v for k, v in c.items() if k != WAITING) > 0.02 * b.total},
            "messages": counts | {"sent_per_sim_s": counts["sent_per_step"] * steps / summary["sim_s"],
                                  "received_per_sim_s": counts["received_per_step"] * steps / summary["sim_s"]}}
        title = (f"{name}: {b.total} samples at {rate_hz} Hz over {wall_s:.1f} s, {steps / wall_s:,.0f} steps/s "
                 f"(lockstep, py-spy --native --idle)")
        (out / f"{name}.svg").write_text(flame_svg(stacks, title))
    return summary


def summary_md(s: dict[str, Any]) -> str:
    """The summary as Markdown tables: buckets per process, then messages per step."""
    lines = [f"{s['steps']} steps in {s['duration_s']:.1f} s = {s['steps_per_s']:,.0f} steps/s while sampled "
             f"at {s['rate_hz']} Hz", "", "| bucket | " + " | ".join(s["processes"]) + " |",
             "|---|" + "---:|" * len(s["processes"])]
    for b in BUCKETS:
        cells = []
        for p in s["processes"].values():
            v = p["buckets"].get(b)
            cells.append(f"{100 * v['share']:.1f} % · {v['us_per_step']:.0f} µs" if v else "-")
        lines.append(f"| {b} | " + " | ".join(cells) + " |")
    lines.append("| CPU per step (/proc) | " + " | ".join(f"{p['cpu_us_per_step']:.0f} µs"
                                                          for p in s["processes"].values()) + " |")
    lines += ["", "| process | sent / step | received / step |", "|---|---:|---:|"]
    lines += [f"| {n} | {p['messages']['sent_per_step']:.2f} | {p['messages']['received_per_step']:.2f} |"
              for n, p in s["processes"].items()]
    lines += ["", "| topic | messages / step |", "|---|---:|"]
    lines += [f"| {k} | {v:.3f} |" for k, v in s["messages_per_step_by_topic"].items()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mason profile-loop", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of wall time to sample (default 20)")
    ap.add_argument("--rate", type=int, default=200, help="py-spy samples per second (default 200)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output directory (default {DEFAULT_OUT})")
    args = ap.parse_args(argv)
    if args.duration < 1 or args.rate < 1:
        ap.error("--duration must be at least 1 s and --rate at least 1 Hz")
    s = profile(args.duration, args.rate, args.out)
    (args.out / "summary.json").write_text(json.dumps(s, indent=2) + "\n")
    md = summary_md(s)
    (args.out / "summary.md").write_text(md)
    print(md + f"\nflame graphs and folded stacks in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
