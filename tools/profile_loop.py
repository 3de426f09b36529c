"""Where a lockstep step goes, in every process at once: the lockstep system launched as
bench/loop.py launches it, one sweep followed through three windows of the same length: unsampled
(the step rate, CPU per thread from /proc), perf on every thread of the sim, the controller and the
recorder together (zenoh's runtime threads are native, invisible to py-spy), then py-spy on their
Python threads together (idle threads too).

Writes into the output directory (default bench/tmp/profile/): per process py-spy's folded stacks
(`<name>.folded`, its raw format) and a flame graph drawn from them (`<name>.svg`), perf's samples
folded as thread;bucket;symbol (`<name>.perf.folded`, `<name>.perf.svg`), and `summary.json` and
`summary.md`: the samples of each process in buckets (zenoh, CDR codecs, numpy, MuJoCo, Pinocchio,
the recorder's writer, the GIL, waiting, the kernel, the rest), as shares and µs per step at the
step rate of the same window, and the messages each process sends and receives per step.

The pure core (parse_folded, bucket_of, aggregate, flame_svg, message_counts) is what the tests
check; the shell launches, samples and writes. py-spy needs root (ptrace of other processes).
"""

from __future__ import annotations

import argparse
import html
import json
import linecache
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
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
# goes by its innermost frames (np.frombuffer called from a codec is numpy's time, a codec called
# from a zenoh callback is the codec's): see bucket_of.
GIL = "interpreter: GIL / thread hand-over"
WAITING = "sleeping / waiting"
OTHER = "Python: services' own code and interpreter"
GIL_RE = re.compile(r"SuspendGIL|GILGuard|^(take_gil|drop_gil|PyEval_RestoreThread|PyEval_AcquireThread|PyGILState_Ensure|"
                    r"_PyEval_EvalFrameDefault.*eval_breaker|PyEval_SaveThread)\b")
WAIT_RE = re.compile(r"^(pthread_cond_(timed)?wait|__pthread_cond_wait|__futex_abstimed_wait\w*|futex_wait\w*|"
                     r"epoll_wait|__GI_epoll_wait|e?poll|ppoll|select|pselect6?|nanosleep|clock_nanosleep|"
                     r"__GI___clock_nanosleep|sem_(timed|clock)?wait|do_futex_wait\w*|time_sleep|"
                     r"PyThread_acquire_lock_timed|lock_PyThread_acquire_lock|acquire_timed)\b"
                     r"|4park\w*|park_timeout|recv_sync|recv_deadline|9recv_timeout"
                     r"|^(\w+\.)*(wait|get|sleep|_wait_for_tstate_lock|join|select|poll) "
                     r"\((?:[^()]*/)?(threading|queue|selectors)\.py")
# without native frames a zenoh callback thread idle in its native receive shows only its Python root
IDLE_LEAF_RE = re.compile(r"^Thread\.run \((?:[^()]*/)?threading\.py")
# native frames (py-spy --native), by their library or symbol
NATIVE: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("MuJoCo mj_step", re.compile(r"^mj\w*|mujoco", re.IGNORECASE)),
    ("Pinocchio", re.compile(r"pinocchio", re.IGNORECASE)),
    ("numpy", re.compile(r"[(/]numpy/|_multiarray_umath|_umath_linalg|openblas", re.IGNORECASE)),
    ("recorder writer / compression", re.compile(r"zstd|lz4", re.IGNORECASE)),
    ("zenoh-python put / callback", re.compile(r"zenoh|tokio|flume", re.IGNORECASE)),
)
# the innermost Python frame, by the source line it is on (a call into a library shows as the
# calling line without native frames), then by its file
LINE: tuple[tuple[str, re.Pattern[str]], ...] = (
    (WAITING, re.compile(r"\btime\.sleep\(|\.wait\(|\.get\(timeout")),
    ("MuJoCo mj_step", re.compile(r"\bmujoco\.")),
    ("Pinocchio", re.compile(r"\bpin\.")),
    ("numpy", re.compile(r"\bnp\.|\bnumpy\.")),
)
FILE: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("numpy", re.compile(r"[(/]numpy/")),
    ("recorder writer / compression", re.compile(r"[(/](shared/recording/|mcap/|services/recorder/core\.py)")),
    ("CDR encode / decode", re.compile(r"[(/]shared/(messages|rosidl|cdr)\.py")),
    ("zenoh-python put / callback", re.compile(r"[(/](zenoh/|shared/(bus|rmw)\.py)")),
)
PY_FRAME = re.compile(r"\((?P<file>[^():]+\.py):(?P<line>\d+)\)$")
BUCKETS: tuple[str, ...] = ("MuJoCo mj_step", "Pinocchio", "numpy", "recorder writer / compression",
                            "CDR encode / decode", "zenoh-python put / callback", GIL, WAITING, OTHER)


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


def source_line(path: str, line: int) -> str:
    """The text of a line of a source file (absolute, or relative to the project), "" for none."""
    f = Path(path) if Path(path).is_absolute() else ROOT / path
    return linecache.getline(str(f), line) if f.is_file() else ""


def bucket_of(stack: Sequence[str], line_of: Callable[[str, int], str] = source_line) -> str:
    """The bucket of one stack (root first): a GIL or waiting frame anywhere on it decides, then
    the frames from the leaf up to the innermost Python frame: a native frame of a known library,
    else that Python frame's source line (LINE), else its file (FILE), else OTHER."""
    frames = [f.strip() for f in stack if not f.startswith("thread (") and not f.startswith("process ")]
    if any(GIL_RE.search(f) for f in frames):
        return GIL
    if any(WAIT_RE.search(f) for f in frames) or (frames and IDLE_LEAF_RE.search(frames[-1])):
        return WAITING
    for frame in reversed(frames):
        py = PY_FRAME.search(frame)
        if py is None:
            for name, rule in NATIVE:
                if rule.search(frame):
                    return name
            continue
        text = line_of(py.group("file"), int(py.group("line")))
        for name, rule in LINE:
            if rule.search(text):
                return name
        for name, rule in FILE:
            if rule.search(frame):
                return name
        return OTHER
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

    @property
    def busy(self) -> int:
        """Samples of a thread doing something (not waiting)."""
        return self.total - self.samples.get(WAITING, 0)

    def busy_share(self, bucket: str) -> float:
        """The bucket's share of the busy samples (0 for WAITING itself)."""
        return self.samples.get(bucket, 0) / self.busy if bucket != WAITING and self.busy else 0.0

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
# perf: on-CPU samples of every thread, the native ones py-spy cannot see (zenoh's runtime threads)

PERF_LINE = re.compile(r"^\s*(?P<comm>.+?)\s+(?P<pid>\d+)/(?P<tid>\d+)\s+[0-9a-f]+\s+(?P<sym>.*?)\s+\((?P<dso>[^()]*)\)\s*$")
# by the leaf's library (its file name); the kernel's samples by what its symbol does
KERNEL_SWITCH = "kernel: context switch, wake-up, futex"
KERNEL_NET = "kernel: sockets, TCP over loopback"
KERNEL_OTHER = "kernel: other (syscall entry, interrupts, memory)"
KERNEL_SWITCH_RE = re.compile(r"finish_task_switch|__schedule|schedule|try_to_wake_up|ttwu|futex|_raw_spin_unlock_irq|"
                              r"enqueue_task|dequeue_task|pick_next|update_curr|wake_up|select_task_rq|"
                              r"psi_|switch_mm|__switch_to|epoll|ep_poll", re.IGNORECASE)
KERNEL_NET_RE = re.compile(r"tcp|ip_|ipv|sock|skb|net_|netif|loopback|napi|inet|__dev_queue|dst_|sk_", re.IGNORECASE)
PERF_BUCKETS: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("zenoh (Rust, native)", re.compile(r"zenoh")),
    ("kernel", re.compile(r"kernel|vmlinux|\[vdso\]")),
    ("MuJoCo", re.compile(r"mujoco")),
    ("Pinocchio", re.compile(r"pinocchio|boost|hpp-fcl|coal", re.IGNORECASE)),
    ("numpy", re.compile(r"numpy|openblas|_umath", re.IGNORECASE)),
    ("libc (malloc, memcpy, locks)", re.compile(r"libc\.so|libm\.so|ld-linux|libstdc")),
    ("Python interpreter (libpython)", re.compile(r"libpython|^python3")),
)
PERF_OTHER = "other native (extension modules)"


def perf_thread(comm: str) -> str:
    """A thread kind from its name: zenoh's runtime threads are numbered (rx-0, tx-1, ...)."""
    return re.sub(r"[-_]?\d+$", "", comm.strip()) or comm


def perf_bucket(dso: str, sym: str = "") -> str:
    """The bucket of a perf sample from its leaf's library (a path or a name) and symbol."""
    lib = Path(dso).name if dso.startswith("/") else dso
    for name, rule in PERF_BUCKETS:
        if rule.search(lib):
            if name != "kernel":
                return name
            return (KERNEL_SWITCH if KERNEL_SWITCH_RE.search(sym) else KERNEL_NET if KERNEL_NET_RE.search(sym)
                    else KERNEL_OTHER)
    return PERF_OTHER


def parse_perf(text: str) -> Counter[tuple[str, str, str]]:
    """`perf script -F comm,pid,tid,ip,sym,dso` lines (no call chains) into samples per
    (thread kind, bucket, leaf symbol); lines of another shape are skipped, as perf prints notes."""
    out: Counter[tuple[str, str, str]] = Counter()
    for line in text.splitlines():
        m = PERF_LINE.match(line)
        if m:
            dso = m.group("dso")
            sym = m.group("sym")
            out[(perf_thread(m.group("comm")), perf_bucket(dso, sym), f"{sym} ({Path(dso).name})")] += 1
    return out


def perf_folded(samples: Counter[tuple[str, str, str]]) -> Counter[tuple[str, ...]]:
    """perf's samples as folded stacks thread;bucket;symbol, for a flame graph of the same kind."""
    return Counter({(f"thread {t}", b, sym): n for (t, b, sym), n in samples.items()})


# ------------------------------------------------------------------------------------------------
# the flame graph: root at the bottom, each frame as wide as its samples, its bucket's colour

_COLOURS = {"MuJoCo mj_step": (60, 150, 90), "Pinocchio": (70, 170, 170), "numpy": (80, 120, 210),
            "recorder writer / compression": (170, 110, 200), "CDR encode / decode": (230, 170, 60),
            "zenoh-python put / callback": (220, 90, 70), GIL: (150, 150, 150), WAITING: (200, 200, 215),
            OTHER: (235, 200, 120)}
_FRAME_H = 16


def _colour(bucket: str) -> tuple[int, int, int]:
    h = zlib.crc32(bucket.encode())
    return _COLOURS.get(bucket, (120 + h % 120, 120 + (h >> 8) % 120, 120 + (h >> 16) % 120))


def flame_svg(stacks: Counter[tuple[str, ...]], title: str, width: int = 1600, min_px: float = 0.5,
              classify: Callable[[Sequence[str]], str] = bucket_of) -> str:
    """An SVG flame graph of folded stacks; a frame is coloured by the bucket of the stacks it holds
    the most samples of, and its tooltip gives its samples and share."""
    tree: dict[str, Any] = {"n": 0, "kids": {}, "b": Counter()}
    present: Counter[str] = Counter()
    for stack, n in stacks.items():
        b = classify(stack)
        present[b] += n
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
                r, g, bl = _colour(kid["b"].most_common(1)[0][0])
                shade = zlib.crc32(frame.encode()) % 25   # neighbours told apart
                tip = html.escape(f"{frame}: {kid['n']} samples, {100 * kid['n'] / total:.2f} %")
                label = html.escape(frame[: int(w / 7)]) if w > 30 else ""
                rects.append(f'<g><title>{tip}</title><rect x="{x:.1f}" y="LEVEL{level}" width="{w:.1f}" '
                             f'height="{_FRAME_H - 1}" fill="rgb({min(r + shade, 255)},{min(g + shade, 255)},'
                             f'{bl})"/><text x="{x + 2:.1f}" y="LEVEL{level}T" font-size="11">{label}</text></g>')
                walk(kid, x, level + 1)
            x += w

    walk(tree, 0.0, 0)
    shown = [b for b, _ in present.most_common()]   # the legend: the buckets drawn, largest first
    legend_h = 20 * (len(shown) // 4 + 1)
    height = (depth[0] + 2) * _FRAME_H + 30 + legend_h
    svg = "\n".join(rects)
    for level in range(depth[0] + 1, -1, -1):   # root at the bottom
        y = height - legend_h - (level + 1) * _FRAME_H
        svg = svg.replace(f'"LEVEL{level}T"', f'"{y + _FRAME_H - 4}"').replace(f'"LEVEL{level}"', f'"{y}"')
    legend = "".join(f'<rect x="{10 + 390 * (i % 4)}" y="{height - legend_h + 4 + 20 * (i // 4)}" width="14" '
                     f'height="14" fill="rgb{c}"/><text x="{30 + 390 * (i % 4)}" '
                     f'y="{height - legend_h + 16 + 20 * (i // 4)}" font-size="12">{html.escape(b)}</text>'
                     for i, (b, c) in enumerate((b, _colour(b)) for b in shown))
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
            f'font-family="monospace"><rect width="100%" height="100%" fill="white"/>'
            f'<text x="10" y="20" font-size="15">{html.escape(title)}</text>\n{svg}\n{legend}</svg>\n')


# ------------------------------------------------------------------------------------------------
# the shell


def _tool(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    found = str(exe) if exe.exists() else shutil.which(name)
    if found is None:
        hint = {"perf": " (Debian: apt-get install linux-perf)", "py-spy": " (tools/setup.sh installs it)"}
        raise SystemExit(f"mason profile-loop: {name} not found{hint.get(name, '')}")
    return found


def _run_timed(cmds: dict[str, list[str]], duration_s: float) -> tuple[dict[str, str], tuple[int, int]]:
    """Run the samplers together; (their output, the sampling window's start and end, epoch ns). The
    window ends when the first of them ends and is `duration_s` long: py-spy takes seconds to attach."""
    procs = {name: subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for name, cmd in cmds.items()}
    ends: list[int] = []
    logs: dict[str, str] = {}
    for name, proc in procs.items():
        logs[name] = proc.communicate()[0]
        ends.append(time.time_ns())
        if proc.returncode != 0:
            raise RuntimeError(f"{cmds[name][0]} on {name} failed (code {proc.returncode}):\n{logs[name][-2000:]}")
    end_ns = min(ends)
    return logs, (end_ns - int(duration_s * 1e9), end_ns)


def _threads_cpu_s(pid: int) -> dict[str, float]:
    """CPU time (s) so far per thread kind of a process, from /proc/PID/task."""
    import os

    cpu: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            comm = (task / "comm").read_text().strip()
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue   # a thread that ended meanwhile
        kind = perf_thread(comm)
        cpu[kind] = cpu.get(kind, 0.0) + (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return cpu


PHASES = ("bare", "perf", "py-spy")


def profile(duration_s: float, rate_hz: int, out: Path, native: bool = False) -> dict[str, Any]:
    """Launch the lockstep system and follow one sweep through three windows: none sampled (the
    step rate without a profiler), perf on every thread, py-spy on the Python threads; returns the
    summary. py-spy's native frames need it to stop each process per sample, which slows a lockstep
    loop ten- to twentyfold; without them it reads the stacks of running processes (`--nonblocking`)."""
    from bench.bus import baseline
    from bench.loop import sweep
    from shared import config as config_mod
    from shared import nodes, topics
    from shared.bus import Bus
    from shared.follow import TrajectoryFollower
    from shared.recording.reader import iter_messages
    from shared.robot import RobotModel
    from tools.lib.launcher import Launcher
    from tools.lib.variants import write_variant

    pyspy, perf = _tool("py-spy"), _tool("perf")
    pingpong_per_s = 1.0 / baseline(False)[0]   # the bare bus right before, on the same machine
    tmp = Path(tempfile.mkdtemp(prefix="mason-profile-"))
    cfg_path = write_variant(tmp, {"run": {"time_mode": "lockstep", "name": "profile-lockstep"},
                                   "launch": {"services": list(SERVICES)}})
    cfg = config_mod.load(cfg_path)
    model = RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame, cfg.robot.armature)
    launcher = Launcher(cfg_path, echo=False)
    out.mkdir(parents=True, exist_ok=True)
    done = threading.Event()
    windows: dict[str, tuple[int, int]] = {}
    threads_cpu: dict[str, dict[str, float]] = {}
    secs = round(duration_s)
    try:
        launcher.start()
        with Bus(cfg.bus, "profile-probe", announce=False) as probe:   # closed before the run, as the bench's
            state0 = probe.wait_for(probe.latest(topics.JOINT_STATES), "joint states")
        with Bus(cfg.bus, "profile") as bus:
            follower = TrajectoryFollower(bus, record=False)
            # longer than the three windows at several times the bare ping-pong's rate; canceled after
            sim_s = 3 * (WARMUP_S + 3 * duration_s + 10)
            traj = sweep(model, sim_s, stamp_ns=state0.header.stamp.ns + 1, dt_s=0.05)
            follow = threading.Thread(target=follower.follow, args=(traj, 60 + 10 * duration_s, done.is_set),
                                      daemon=True)
            follow.start()
            time.sleep(WARMUP_S)
            pids = {name: launcher.procs[name].popen.pid for name in PROFILED}
            before = {name: _threads_cpu_s(pid) for name, pid in pids.items()}
            t0 = time.time_ns()
            time.sleep(duration_s)
            windows["bare"] = (t0, time.time_ns())
            after = {name: _threads_cpu_s(pid) for name, pid in pids.items()}
            threads_cpu = {n: {t: (after[n].get(t, 0.0) - before[n].get(t, 0.0)) for t in after[n]} for n in pids}
            windows["perf"] = _run_timed(
                {name: [perf, "record", "-e", "cpu-clock", "-F", str(rate_hz), "-p", str(pid), "-o",
                        str(out / f"{name}.perf.data"), "--", "sleep", str(secs)] for name, pid in pids.items()},
                secs)[1]
            windows["py-spy"] = _run_timed(
                {name: [pyspy, "record", *(["--native"] if native else ["--nonblocking"]), "--idle", "--threads",
                        "--full-filenames", "--pid", str(pid), "--format", "raw",
                        "--duration", str(secs), "--rate", str(rate_hz), "-o", str(out / f"{name}.folded")]
                 for name, pid in pids.items()}, secs)[1]
            done.set()
            follow.join(30)
    finally:
        done.set()
        launcher.stop()
    assert launcher.recording_path is not None
    per_topic: dict[str, Counter[str]] = {ph: Counter() for ph in windows}
    stamps: dict[str, set[int]] = {ph: set() for ph in windows}
    for key, msg, log_ns, _ in iter_messages(launcher.recording_path):
        for ph, (lo, hi) in windows.items():
            if lo <= log_ns <= hi:
                per_topic[ph][key] += 1
                if key == topics.JOINT_STATES.key:
                    stamps[ph].add(msg.header.stamp.ns)
    steps = {ph: len(st) for ph, st in stamps.items()}
    if min(steps.values()) < 10:
        raise RuntimeError(f"steps recorded per window {steps}: the loop did not run")
    wall = {ph: (hi - lo) * 1e-9 for ph, (lo, hi) in windows.items()}
    rate = {ph: steps[ph] / wall[ph] for ph in windows}
    n_bare = steps["bare"]
    summary: dict[str, Any] = {
        "duration_s": duration_s, "rate_hz": rate_hz, "pyspy_native": native, "pingpong_per_s": pingpong_per_s,
        "ratio_to_pingpong": {ph: r / pingpong_per_s for ph, r in rate.items()}, "steps": steps, "steps_per_s": rate,
        "recording": str(launcher.recording_path),
        "messages_per_step_by_topic": {k: n / n_bare for k, n in sorted(per_topic["bare"].items())}, "processes": {}}
    for name in PROFILED:
        node = nodes.node(name)
        counts = message_counts([t.key for t in node.publishes], [t.key for t in node.subscribes],
                                per_topic["bare"], n_bare)
        perf_text = subprocess.run([perf, "script", "-F", "comm,pid,tid,ip,sym,dso", "-i",
                                    str(out / f"{name}.perf.data")], capture_output=True, text=True).stdout
        psamples = parse_perf(perf_text)
        (out / f"{name}.perf.folded").write_text("".join(f"{';'.join(st)} {n}\n"
                                                        for st, n in perf_folded(psamples).items()))
        pbuckets: Counter[str] = Counter()
        pthreads: Counter[str] = Counter()
        for (t, bk, _), n in psamples.items():
            pbuckets[bk] += n
            pthreads[t] += n
        ptotal = sum(pbuckets.values())
        stacks = parse_folded((out / f"{name}.folded").read_text())
        b = aggregate(stacks)
        summary["processes"][name] = {
            "cpu_us_per_step_bare": {t: v / n_bare * 1e6 for t, v in sorted(threads_cpu[name].items(),
                                                                           key=lambda kv: -kv[1])},
            "perf": {"samples": ptotal,
                     "buckets": {k: {"share": n / ptotal, "us_per_step": n / rate_hz / steps["perf"] * 1e6}
                                 for k, n in pbuckets.most_common()},
                     "threads": {k: {"share": n / ptotal, "us_per_step": n / rate_hz / steps["perf"] * 1e6}
                                 for k, n in pthreads.most_common()},
                     "top_symbols": [[f"{t}: {sym}", n / ptotal] for (t, _, sym), n in psamples.most_common(15)]},
            "pyspy": {"samples": b.total,
                      "busy_samples": b.busy,
                      "buckets": {k: {"samples": n, "share": b.share(k), "busy_share": b.busy_share(k),
                                      "us_per_step": b.us_per_step(k, rate_hz, steps["py-spy"])}
                                  for k, n in b.samples.items()},
                      "threads": {t: sum(c.values()) for t, c in b.by_thread.items()},
                      "busy_threads": {t: {k: v for k, v in c.items() if k != WAITING}
                                       for t, c in b.by_thread.items()
                                       if sum(v for k, v in c.items() if k != WAITING) > 0.01 * b.total}},
            "messages": counts | {"sent_per_sim_s": counts["sent_per_step"] * 1000.0,
                                  "received_per_sim_s": counts["received_per_step"] * 1000.0}}
        mode = "--native" if native else "--nonblocking"
        busy = Counter({st: n for st, n in stacks.items() if bucket_of(st) != WAITING})   # idle hides the rest
        title = (f"{name}: py-spy {mode}, the {b.busy} busy samples of {b.total} at {rate_hz} Hz over {wall['py-spy']:.0f} s, "
                 f"{rate['py-spy']:,.0f} steps/s while sampled (lockstep)")
        (out / f"{name}.svg").write_text(flame_svg(busy, title))
        title = (f"{name}: perf on-CPU samples of every thread, {ptotal} at {rate_hz} Hz over {wall['perf']:.0f} s, "
                 f"{rate['perf']:,.0f} steps/s while sampled (lockstep)")
        (out / f"{name}.perf.svg").write_text(flame_svg(perf_folded(psamples), title, classify=lambda st: st[1]))
    return summary


def _cell(v: dict[str, float] | None) -> str:
    return f"{100 * v['share']:.1f} % · {v['us_per_step']:.0f} µs" if v else "-"


def summary_md(s: dict[str, Any]) -> str:
    """The summary as Markdown tables: step rates, CPU per thread, buckets per process, messages."""
    procs = s["processes"]
    head = "| | " + " | ".join(procs) + " |\n|---|" + "---:|" * len(procs)
    lines = ["steps/s: " + ", ".join(f"{ph} {r:,.0f} ({s['steps'][ph]} steps, {s['ratio_to_pingpong'][ph]:.2f}x)"
                                     for ph, r in s["steps_per_s"].items())
             + f"; bare bus ping-pong {s['pingpong_per_s']:,.0f} round trips/s right before",
             "", "CPU per step by thread kind, unsampled window (/proc, µs)", "", head]
    kinds = sorted({t for p in procs.values() for t in p["cpu_us_per_step_bare"]},
                   key=lambda t: -sum(p["cpu_us_per_step_bare"].get(t, 0) for p in procs.values()))
    for t in kinds:
        lines.append(f"| {t} | " + " | ".join(f"{p['cpu_us_per_step_bare'].get(t, 0):.0f}" for p in procs.values()) + " |")
    lines.append("| **all** | " + " | ".join(f"{sum(p['cpu_us_per_step_bare'].values()):.0f}"
                                           for p in procs.values()) + " |")
    lines += ["", "perf, on-CPU samples of every thread by code (share · µs per step)", "", head]
    for k in sorted({k for p in procs.values() for k in p["perf"]["buckets"]}):
        lines.append(f"| {k} | " + " | ".join(_cell(p["perf"]["buckets"].get(k)) for p in procs.values()) + " |")
    lines += ["", "perf, on-CPU samples by thread kind", "", head]
    for k in sorted({k for p in procs.values() for k in p["perf"]["threads"]}):
        lines.append(f"| {k} | " + " | ".join(_cell(p["perf"]["threads"].get(k)) for p in procs.values()) + " |")
    lines += ["", "py-spy, Python threads by bucket (share of busy samples · thread-µs per step; waiting: share of "
              "all samples)", "", head]
    for bk in BUCKETS:
        cells = [_cell(None if v is None else {"share": v["share"] if bk == WAITING else v["busy_share"],
                                               "us_per_step": v["us_per_step"]})
                 for v in (p["pyspy"]["buckets"].get(bk) for p in procs.values())]
        lines.append(f"| {bk} | " + " | ".join(cells) + " |")
    lines += ["", "| process | sent / step | received / step |", "|---|---:|---:|"]
    lines += [f"| {n} | {p['messages']['sent_per_step']:.2f} | {p['messages']['received_per_step']:.2f} |"
              for n, p in procs.items()]
    lines += ["", "| topic | messages / step |", "|---|---:|"]
    lines += [f"| {k} | {v:.3f} |" for k, v in s["messages_per_step_by_topic"].items()]
    for n, p in procs.items():
        lines += ["", f"{n}: top perf symbols", ""] + [f"- {100 * sh:.1f} % {sym}" for sym, sh in p["perf"]["top_symbols"]]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mason profile-loop", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of wall time to sample (default 20)")
    ap.add_argument("--rate", type=int, default=200, help="py-spy samples per second (default 200)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output directory (default {DEFAULT_OUT})")
    ap.add_argument("--native", action="store_true",
                    help="py-spy with native frames (stops each process per sample: the loop runs far slower)")
    args = ap.parse_args(argv)
    if args.duration < 1 or args.rate < 1:
        ap.error("--duration must be at least 1 s and --rate at least 1 Hz")
    s = profile(args.duration, args.rate, args.out, args.native)
    (args.out / "summary.json").write_text(json.dumps(s, indent=2) + "\n")
    md = summary_md(s)
    (args.out / "summary.md").write_text(md)
    print(md + f"\nflame graphs and folded stacks in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
