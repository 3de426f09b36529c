"""mason chaos: the motion demo and a wall in real time while a seeded schedule of faults hits the services.

    just chaos --minutes 30 --seed 1        the README's Reliability figures

Faults one at a time (kill -9, SIGSTOP, the sim's host's link cut), each announced on /diagnostics;
at the end the run's recording is checked for joint limits, goal results, coverage and validity.
Exit 0 when all hold; the report is printed and written beside the recording (`<run>.chaos.json`).
The schedule, the checks and a run's figures: docs/chaos.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from shared import config as config_mod
from shared import nodes, topics
from shared.config import ROOT
from shared.goal_client import STATE_NAMES, GoalClient
from shared.messages import (
    BuildWallGoal,
    DiagnosticArray,
    DiagnosticStatus,
    Header,
    JointState,
    KeyValue,
    MotionStatus,
    MoveGoal,
    Time,
)
from shared.recording.reader import BadInput, open_mcap
from shared.recording.split import RecordingFiles, recording_files
from shared.recording.summary import summarize_recording
from tools.lib.variants import free_port, write_variant

TARGETS = ("router", "recorder", "sim", "controller", "planner", "state_publisher")
START_S = 10.0                 # the first fault after this, with the first goal running
GAP_S = (6.0, 14.0)            # between the end of one fault and the next
STOP_S = (0.5, 2.5)
CUT_S = (0.5, 3.0)
SETTLE_S = 15.0                # no new fault this close to the end: the last restarts settle
CAUSE_WINDOW_S = 15.0          # a recorded gap this soon after a fault's end is the fault's doing
SIM_TOPICS = ("/joint_states", "/clock")   # what the sim numbers (one publisher each)
LIMIT_TOL_RAD = 0.005          # the sim's joint limits are constraints, met to within this
MOVE_TIMEOUT_S, WALL_TIMEOUT_S = 120.0, 300.0
SEQUENCE = "chaos"
# the motion demo's moves (shared/config/demo.toml) above the wall's scene: its pick and place
# would reach into the scene's feeder and wall
POSES = {"home": {"shoulder_yaw": 0.0, "shoulder_pitch": 0.0, "elbow_pitch": 0.0, "wrist_pitch": 0.0,
                  "wrist_roll": 0.0, "gripper": 0.02},
         "above_pick": {"shoulder_yaw": 0.5329, "shoulder_pitch": 0.3102, "elbow_pitch": -0.4268,
                        "wrist_pitch": 1.6873, "wrist_roll": 0.0},
         "above_place": {"shoulder_yaw": -0.5479, "shoulder_pitch": 0.3102, "elbow_pitch": -0.4268,
                         "wrist_pitch": 1.6873, "wrist_roll": 0.0},
         "grip": {"gripper": 0.0}, "release": {"gripper": 0.02}}


# --- the schedule (pure) ------------------------------------------------------------------------

@dataclass
class Fault:
    at_s: float                 # after the start of the run
    kind: str                   # "kill", "stop" (SIGSTOP, then SIGCONT) or "cut" (the sim host's link)
    target: str
    duration_s: float = 0.0     # stop and cut: how long
    done: str = ""              # what happened: "made", or why not ("recorder not running")
    wall_ns: int = 0            # when it was made

    def describe(self) -> str:
        what = {"kill": "kill -9", "stop": "SIGSTOP", "cut": "cut the link of the host of"}[self.kind]
        return f"{what} {self.target}" + (f" for {self.duration_s:.1f} s" if self.duration_s else "")


def plan(seed: int, duration_s: float, netns: bool) -> list[Fault]:
    """The faults of a run of `duration_s`, from `seed` alone: the same seed, the same schedule."""
    rng = random.Random(seed)
    kinds = ["kill", "stop", "cut"] if netns else ["kill", "stop"]
    out: list[Fault] = []
    t = START_S
    while True:
        kind = rng.choice(kinds)
        target = "sim" if kind == "cut" else rng.choice(TARGETS)
        d = round(rng.uniform(*(CUT_S if kind == "cut" else STOP_S)), 2) if kind != "kill" else 0.0
        if t + d > duration_s - SETTLE_S:
            return out
        out.append(Fault(round(t, 2), kind, target, d))
        t += d + rng.uniform(*GAP_S)


# --- the checks on the recording (pure but for reading files) ------------------------------------

@dataclass
class Coverage:
    numbered: int = 0          # messages the sim numbered from the first recorded to the last, per process
    recorded: int = 0
    in_marked_gaps: int = 0    # missed, in a gap the recorder marked, with a recorded cause
    while_away: int = 0        # missed while the recorder was away (counted from the numbers)
    away_uncounted: int = 0    # outages over which the sim restarted too: what it sent cannot be counted
    unexplained: int = 0       # missed where the recording does not say why
    problems: list[str] = field(default_factory=list)   # each unexplained gap, in words
    sim_restarts: int = 0      # the numbers started over: a new sim
    causes: Counter[str] = field(default_factory=Counter)   # what explained the marked gaps


def _messages(path: Path, wanted: tuple[str, ...]) -> Iterator[tuple[str, Any]]:
    with open_mcap(path) as reader:
        for _, channel, msg in reader.iter_messages(topics=list(wanted), log_time_order=False):
            yield channel.topic, msg


def chaos_events(info: dict[str, Any], files: RecordingFiles) -> list[tuple[int, int, str]]:
    """(from ns, to ns, what) receipt-time windows that explain a gap: the recorded chaos
    announcements (to the fault's end plus CAUSE_WINDOW_S), the sim saying it dropped messages the
    bus would not take (its messages_unsent rising between two diagnostics), and services leaving."""
    out = []
    window_ns = int(CAUSE_WINDOW_S * 1e9)
    for path in files.paths:
        unsent: tuple[int, int] | None = None   # the sim's last (log ns, messages_unsent)
        with open_mcap(path) as reader:
            for _, _, msg in reader.iter_messages(topics=["/diagnostics"], log_time_order=False):
                for st in DiagnosticArray.decode(msg.data).status:
                    kv = {v.key: v.value for v in st.values}
                    if st.name == "chaos":
                        d = float(kv.get("duration_s", "0"))
                        out.append((msg.log_time - 10**9, msg.log_time + int(d * 1e9) + window_ns, st.message))
                    elif st.name == "sim" and kv.get("messages_unsent", "").isdigit():
                        n = int(kv["messages_unsent"])
                        if unsent is not None and n > unsent[1]:
                            out.append((unsent[0], msg.log_time + window_ns,
                                        f"the sim dropped {n - unsent[1]} message(s) the bus would not take"))
                        unsent = (msg.log_time, n)
    for e in info.get("peers", []):
        if not e["alive"]:
            t = e["log_time_ns"]
            out.append((t - int(CAUSE_WINDOW_S * 1e9), t + int(CAUSE_WINDOW_S * 1e9), f"{e['service']} left"))
    return out


def coverage(files: RecordingFiles, info: dict[str, Any]) -> Coverage:
    """Every message the sim numbered, from each file's sequence numbers: recorded, or missed where
    the recording says why (module docstring: coverage)."""
    cov = Coverage()
    marked = {(g["topic"], g["received_sn"]) for g in info["gaps"]}
    causes = chaos_events(info, files)
    outages = info.get("outages", [])
    for topic in SIM_TOPICS:
        for i, path in enumerate(files.paths):
            prev: int | None = None
            for _, msg in _messages(path, (topic,)):
                cov.recorded += 1
                sn = msg.sequence
                if prev is not None and sn <= prev:
                    cov.sim_restarts += topic == "/joint_states"
                elif prev is not None and sn > prev + 1:
                    missed = sn - prev - 1
                    why = [w for a, b, w in causes if a <= msg.log_time <= b]
                    if (topic, sn) in marked and why:
                        cov.in_marked_gaps += missed
                        cov.causes[why[0].split(" for ")[0]] += missed
                    else:
                        cov.unexplained += missed
                        mark = "(marked, no recorded cause)" if (topic, sn) in marked else "(not marked)"
                        cov.problems.append(f"{topic}: {missed} message(s) before sequence {sn} in {path.name} {mark}")
                prev = sn
            if i < len(outages):
                n = outages[i]["missed"].get(topic)
                if n is None:
                    cov.away_uncounted += 1
                else:
                    cov.while_away += n
    cov.numbered = cov.recorded + cov.in_marked_gaps + cov.while_away + cov.unexplained
    return cov


def worst_limit_excursion(files: RecordingFiles, urdf: Path) -> tuple[float, str]:
    """The farthest any joint state went beyond its URDF position limits (rad or m), and where."""
    from shared.robot import RobotModel

    model = RobotModel(urdf)
    lower = dict(zip(model.joint_names, model.lower, strict=True))
    upper = dict(zip(model.joint_names, model.upper, strict=True))
    worst, where = 0.0, "-"
    for path in files.paths:
        for _, msg in _messages(path, ("/joint_states",)):
            js = JointState.decode(msg.data)
            for name, q in zip(js.name, js.position, strict=False):   # a recording is read as it is
                if name in lower:
                    over = max(lower[name] - q, q - upper[name])
                    if over > worst:
                        worst, where = float(over), f"{name} {q:.4f} at {msg.log_time * 1e-9:.3f} s"
    return worst, where


def rosbags_read(path: Path) -> int:
    """Every message of a file deserialised by rosbags with the types its schemas define."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    n = 0
    with Reader(path) as bag:
        for conn in bag.connections:
            if conn.msgdef.data:
                store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        for conn, _t, raw in bag.messages():
            if conn.msgdef.data:
                store.deserialize_cdr(raw, conn.msgtype)
            n += 1
    return n


def rerun_check(path: Path) -> tuple[bool, str]:
    rerun = Path(sys.executable).with_name("rerun")
    out = subprocess.run([str(rerun), "mcap", "check", str(path)], capture_output=True, text=True, timeout=600,
                         env={**os.environ, "CI": "1"})
    said = (out.stdout + out.stderr).strip().splitlines()
    return out.returncode == 0, said[-1] if said else ""


# --- the shell: a host, the operator, the faults ------------------------------------------------

def sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True)


class Host:
    """Another host on this machine: a network namespace joined to this one by a veth pair."""

    def __init__(self, tag: str):
        self.ns, self.here, self.there = f"chaos{tag}", f"vc{tag}h", f"vc{tag}n"
        octet = int(tag) % 250 + 1
        self.here_ip, self.there_ip = f"10.232.{octet}.1", f"10.232.{octet}.2"

    def __enter__(self) -> Host:
        sh("ip", "netns", "add", self.ns)
        try:
            sh("ip", "link", "add", self.here, "type", "veth", "peer", "name", self.there)
            sh("ip", "link", "set", self.there, "netns", self.ns)
            sh("ip", "addr", "add", f"{self.here_ip}/30", "dev", self.here)
            sh("ip", "link", "set", self.here, "up")
            for cmd in (("ip", "addr", "add", f"{self.there_ip}/30", "dev", self.there),
                        ("ip", "link", "set", self.there, "up"), ("ip", "link", "set", "lo", "up")):
                sh("ip", "netns", "exec", self.ns, *cmd)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        subprocess.run(["ip", "netns", "del", self.ns], capture_output=True)   # takes the veth pair with it
        subprocess.run(["ip", "link", "del", self.here], capture_output=True)

    def link(self, up: bool) -> None:
        sh("ip", "link", "set", self.here, "up" if up else "down")

    @property
    def prefix(self) -> list[str]:
        return ["ip", "netns", "exec", self.ns]


@dataclass
class Goal:
    kind: str                  # "move" or "wall"
    state: str                 # succeeded, aborted, ..., "no result", "not sent"
    message: str
    wall_s: float


def operate(bus: Any, launcher: Any, spec_toml: str, until: threading.Event, goals: list[Goal]) -> None:
    """Goals one after the other until `until`: a wall whenever the sim is fresh, else the moves."""
    move, wall = GoalClient(bus, nodes.MOVE), GoalClient(bus, nodes.BUILD_WALL)
    wall_for = -1   # the sim's restart count the last wall was sent for
    while not until.is_set():
        sim = launcher.procs.get("sim")
        restarts = sim.restarts if sim is not None else wall_for
        kind = "wall" if restarts != wall_for else "move"
        client, goal, timeout_s = (wall, BuildWallGoal(spec_toml=spec_toml), WALL_TIMEOUT_S) if kind == "wall" \
            else (move, MoveGoal(named_sequence=SEQUENCE), MOVE_TIMEOUT_S)
        t0 = time.monotonic()
        try:
            result, wall_s = client.run(goal, timeout_s)
        except TimeoutError as exc:   # no planner to send it to (it is restarting): not a goal yet
            goals.append(Goal(kind, "not sent", str(exc), time.monotonic() - t0))
            until.wait(1.0)
            continue
        if kind == "wall":
            wall_for = restarts
        if result is None:
            goals.append(Goal(kind, "no result", f"none within {timeout_s:.0f} s", wall_s))
            continue
        goals.append(Goal(kind, STATE_NAMES[result.state], result.message, wall_s))
        if result.state == MotionStatus.REJECTED:
            until.wait(1.0)   # refused (the recorder away, the arm not ready): ask again shortly


def announce(pub: Any, fault: Fault) -> None:
    values = [KeyValue("kind", fault.kind), KeyValue("target", fault.target),
              KeyValue("duration_s", f"{fault.duration_s:g}")]
    pub.put(DiagnosticArray(Header(Time.from_ns(time.time_ns())), [
        DiagnosticStatus(DiagnosticStatus.WARN, "chaos", fault.describe(), "chaos", values)]))


def make(fault: Fault, launcher: Any, host: Host | None, stop: threading.Event) -> None:
    """Make one fault on whatever process runs the target now."""
    proc = launcher.procs.get(fault.target)
    if fault.kind != "cut" and (proc is None or proc.popen.poll() is not None):
        fault.done = f"{fault.target} not running"
        return
    fault.wall_ns = time.time_ns()
    if fault.kind == "kill":
        os.kill(proc.popen.pid, signal.SIGKILL)
    elif fault.kind == "stop":
        os.kill(proc.popen.pid, signal.SIGSTOP)
        try:
            stop.wait(fault.duration_s)
        finally:
            os.kill(proc.popen.pid, signal.SIGCONT)
    else:
        assert host is not None
        host.link(False)
        try:
            stop.wait(fault.duration_s)
        finally:
            host.link(True)
    fault.done = "made"


def launch_files(tmp: Path, host: Host | None) -> tuple[Path, Path | None]:
    """The run's launch file and, with a host, the sim's (the router also listens on the veth)."""
    port = free_port()
    local = [f"tcp/127.0.0.1:{port}"]
    listen = local + ([f"tcp/{host.here_ip}:{port}"] if host else [])
    over: dict[str, Any] = {
        "run": {"time_mode": "realtime", "name": "chaos"},
        "bus": {"connect": local, "router_listen": listen, "namespace": f"/chaos{port}"},
        "launch": {"restart": "on-failure"},
        "recorder": {"required": True},
        "planner": {"poses": POSES, "sequences": {SEQUENCE: ["home", "above_pick", "grip", "above_place", "release",
                                                             "home"]}}}
    cfg = write_variant(tmp, over, "chaos.toml", base=ROOT / "shared" / "config" / "bricklaying.toml")
    if host is None:
        return cfg, None
    import tomllib

    import tomli_w

    data = tomllib.loads(cfg.read_text())
    data["bus"]["connect"] = [f"tcp/{host.here_ip}:{port}"]
    data["bus"]["listen"] = [f"tcp/{host.there_ip}:0"]
    sim_cfg = tmp / "chaos-sim-host.toml"
    sim_cfg.write_bytes(tomli_w.dumps(data).encode())
    return cfg, sim_cfg


@dataclass
class Report:
    seed: int
    minutes: float
    netns: bool
    recording: list[str]
    faults: list[dict[str, Any]]
    goals: dict[str, int]
    goal_reasons: dict[str, int]
    limit_excursion_rad: float
    limit_where: str
    coverage: dict[str, Any]
    recorder_away: list[dict[str, Any]]
    valid: dict[str, Any]
    restarts: dict[str, int]
    failures: list[str]
    json_path: str = ""          # where the report is written

    @property
    def passed(self) -> bool:
        return not self.failures


def verify(files: RecordingFiles, urdf: Path, goals: list[Goal]) -> tuple[dict[str, Any], list[str]]:
    info = summarize_recording(files)
    failures = []
    worst, where = worst_limit_excursion(files, urdf)
    if worst > LIMIT_TOL_RAD:
        failures.append(f"limits: a joint went {worst * 1e3:.1f} mrad beyond its limit ({where})")
    for g in goals:
        if g.state == "no result" or (g.state not in ("succeeded", "not sent") and not g.message.strip()):
            failures.append(f"goals: a {g.kind} goal ended {g.state} without a reason")
    cov = coverage(files, info)
    failures += [f"coverage: {u}" for u in cov.problems]
    valid: dict[str, Any] = {"rosbags_messages": 0, "rerun_mcap_check": []}
    for path in files.paths:
        try:
            valid["rosbags_messages"] += rosbags_read(path)
        except Exception as exc:   # any failure of the independent reader is a finding
            failures.append(f"valid: rosbags cannot read {path.name}: {exc}")
        ok, last = rerun_check(path)
        valid["rerun_mcap_check"].append({"file": path.name, "ok": ok, "said": last})
        if not ok:
            failures.append(f"valid: rerun mcap check fails on {path.name}: {last}")
    if valid["rosbags_messages"] != info["message_count"]:
        failures.append(f"valid: rosbags read {valid['rosbags_messages']} messages of {info['message_count']}")
    checks = {"info": info, "worst": worst, "where": where, "coverage": cov, "valid": valid}
    return checks, failures


def run(minutes: float, seed: int, netns: bool, out_dir: Path | None = None, echo: bool = False) -> Report:
    from shared.bus import Bus
    from shared.wall import load_spec
    from tools.lib.launcher import Launcher

    duration_s = minutes * 60.0
    tmp = Path(tempfile.mkdtemp(prefix="mason-chaos-")) if out_dir is None else out_dir
    host_cm: Host | None = Host(str(os.getpid() % 10000)) if netns else None
    with host_cm if host_cm is not None else contextlib.nullcontext() as host:
        cfg_path, sim_cfg = launch_files(tmp, host)
        cfg = config_mod.load(cfg_path)
        hosts = {"sim": (host.prefix, sim_cfg)} if host is not None and sim_cfg is not None else {}
        launcher = Launcher(cfg_path, echo=echo, hosts=hosts)
        faults = plan(seed, duration_s, netns)
        goals: list[Goal] = []
        stop, until = threading.Event(), threading.Event()
        spec = load_spec(ROOT / cfg.sim.wall)
        try:
            launcher.start()
            with Bus(cfg.bus, "chaos") as bus:
                pub = bus.publisher(topics.DIAGNOSTICS)
                worker = threading.Thread(target=operate, args=(bus, launcher, spec.source, until, goals),
                                          name="chaos-operator", daemon=True)
                t0 = time.monotonic()
                worker.start()
                for f in faults:
                    if stop.wait(max(0.0, t0 + f.at_s - time.monotonic())):
                        break
                    announce(pub, f)
                    time.sleep(0.2)   # the announcement reaches the recorder before the fault
                    make(f, launcher, host, stop)
                    if echo:
                        print(f"[chaos     ] {time.monotonic() - t0:7.1f} s  {f.describe()}: {f.done}", flush=True)
                stop.wait(max(0.0, t0 + duration_s - time.monotonic()))
                until.set()
                worker.join(WALL_TIMEOUT_S + 30)
                _settle(launcher)
        finally:
            codes = launcher.stop()
    files = recording_files([launcher.recordings[0]])
    checks, failures = verify(files, cfg.robot.urdf_path, goals)
    if any(c not in (0, None) for c in codes.values()):
        failures.append(f"exit codes at the end: {codes}")
    cov: Coverage = checks["coverage"]
    states = Counter(f"{g.kind} {g.state}" for g in goals)
    reasons = Counter(f"{g.kind} {g.state}: {g.message}" for g in goals if g.state != "succeeded")
    restarts = {n: p.restarts for n, p in launcher.procs.items() if p.restarts}
    report = Report(seed, minutes, host_cm is not None, [str(p) for p in files.paths],
                    [asdict(f) for f in faults], dict(states), dict(reasons.most_common(12)),
                    checks["worst"], checks["where"], asdict(cov), checks["info"].get("outages", []),
                    checks["valid"], restarts, failures)
    out = files.paths[0].with_name(files.name + ".chaos.json")
    report.json_path = str(out)
    out.write_text(json.dumps(asdict(report), indent=1, default=str) + "\n")
    return report


def _settle(launcher: Any, timeout_s: float = 60.0) -> None:
    """Wait for restarts still pending, so every service stops cleanly (the recording finished)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not all(launcher.alive(n) for n in launcher.services
                                                  if n in launcher.procs):
        time.sleep(0.2)


def format_report(r: Report) -> str:
    made = Counter(f"{f['kind']} {f['target']}" for f in r.faults if f["done"] == "made")
    skipped = sum(1 for f in r.faults if f["done"] != "made")
    cov = r.coverage
    hosts = "a network-namespace host for the sim" if r.netns else "one host"
    causes = ", ".join(f"{k} {n}" for k, n in sorted(cov["causes"].items())) or "-"
    lines = [f"chaos: {r.minutes:g} min, seed {r.seed}, {hosts}",
             f"faults     {sum(made.values())} made ({', '.join(f'{k} {n}' for k, n in sorted(made.items()))})"
             + (f", {skipped} skipped (target not running)" if skipped else ""),
             f"restarts   {', '.join(f'{k} {n}' for k, n in sorted(r.restarts.items())) or 'none'}",
             f"goals      {', '.join(f'{k} {n}' for k, n in sorted(r.goals.items()))}"]
    lines += [f"             {n} x {why}" for why, n in r.goal_reasons.items()]
    lines += [f"limits     worst excursion {r.limit_excursion_rad * 1e3:.3f} mrad ({r.limit_where}); bound "
              f"{LIMIT_TOL_RAD * 1e3:.0f} mrad",
              f"coverage   {cov['numbered']} sim messages numbered: {cov['recorded']} recorded, "
              f"{cov['in_marked_gaps']} in marked gaps with a recorded cause, {cov['while_away']} while the "
              "recorder was away"
              + (f" ({cov['away_uncounted']} outage(s) over a sim restart: uncounted)" if cov["away_uncounted"] else "")
              + f", {cov['unexplained']} missed unexplained; the sim restarted {cov['sim_restarts']} time(s)",
              f"             marked gaps by cause: {causes}",
              f"recorder   {len(r.recording)} file(s); away {len(r.recorder_away)} time(s)"
              + "".join(f"; {o['away_s']:.2f} s ({o['reason']})" for o in r.recorder_away if o["away_s"] is not None),
              f"valid      rosbags read {r.valid['rosbags_messages']} messages; rerun mcap check "
              + ("passes on every file" if all(c["ok"] for c in r.valid["rerun_mcap_check"]) else "FAILS")]
    lines += ["", "PASSED" if r.passed else "FAILED:"] + [f"  {f}" for f in r.failures]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason chaos", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=5.0, help="how long the faults go on (default 5)")
    p.add_argument("--seed", type=int, default=1, help="the schedule's seed (default 1)")
    p.add_argument("--no-netns", action="store_true", help="no network-namespace host (no link cuts): where `ip netns` "
                                                           "is not allowed")
    p.add_argument("--quiet", action="store_true", help="no service output, only the report")
    args = p.parse_args(argv)
    if args.minutes <= 0 or args.minutes * 60 < START_S + SETTLE_S:
        p.error(f"--minutes must leave room for a fault: at least {(START_S + SETTLE_S) / 60:.2f}")
    try:
        report = run(args.minutes, args.seed, not args.no_netns, echo=not args.quiet)
    except subprocess.CalledProcessError as exc:
        print(f"mason chaos: cannot make the sim's host ({' '.join(exc.cmd)}: {exc.stderr.strip()}); "
              f"run as root, or pass --no-netns", file=sys.stderr)
        return 2
    except (BadInput, RuntimeError) as exc:
        print(f"mason chaos: {exc}", file=sys.stderr)
        return 1
    print(format_report(report))
    return 0 if report.passed else 1


if __name__ == "__main__":
    raise SystemExit(main())
