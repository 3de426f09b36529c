"""The launcher: start the services of a launch file as separate OS processes and look after them.

Each service runs as `python -m services.<name> --config FILE`; its log lines are prefixed with its
name. Start order is the file's `launch.services`; each service must be ready before the next starts
(the router by its open port, a node by its node token in the ROS graph, which it declares once it
can do its work: shared/nodes.py; the recorder also by its output path), so nothing is published
unrecorded and a service that fails on start stops the launch. A service
that dies is reported (and restarted under `launch.restart = "on-failure"`). Stopping sends SIGINT
in reverse order, recorder and router last, so the recording is finished; stragglers are killed.

`virtual_servos` in `launch.services` is not a service but tools/virtual_servos.py serving the
servo chain on a pty behind `servo_bridge.port` (ready when it says "ready"); it is left out when
that port is a /dev device, so one launch file drives the virtual chain or the real arm.
"""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from shared import config as config_mod
from shared import nodes
from shared.config import ROOT, Config

if TYPE_CHECKING:
    from shared.bus import Bus

STOP_TIMEOUT_S = 15.0
QUICK_EXIT_S = 10.0        # a service that dies sooner after its start is restarted later each time
RESTART_DELAYS_S = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)   # by how many quick exits in a row


def exit_reason(code: int, lines: list[str]) -> str:
    """Why a process ended, in words: its signal, or its code and its last error line."""
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    errors = [ln for ln in lines if " ERROR " in ln]
    last = errors[-1].split(" ERROR ", 1)[1].strip() if errors else ""
    return f"exited with code {code}" + (f": {last}" if last else "")


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen[str]
    lines: list[str] = field(default_factory=list)
    restarts: int = 0
    quick_exits: int = 0     # exits in a row, each within QUICK_EXIT_S of its start
    started: float = field(default_factory=time.monotonic)


class Launcher:
    def __init__(self, config_path: str | Path, *, services: list[str] | None = None,
                 extra_args: dict[str, list[str]] | None = None, echo: bool = True,
                 hosts: dict[str, tuple[list[str], Path]] | None = None):
        self.config_path = str(config_path)
        self.cfg: Config = config_mod.load(config_path)
        self.services = services if services is not None else list(self.cfg.launch.services)
        self.notes: list[str] = []
        port = self.cfg.servo_bridge.port
        if "virtual_servos" in self.services and port.startswith("/dev/"):
            # a real adapter is always a /dev device: the same launch file drives the real arm, and
            # the virtual chain never puts a link into /dev
            self.services.remove("virtual_servos")
            self.notes.append(f"servo_bridge.port {port} is a device: the real arm is used, no virtual servo chain")
        self.extra_args = extra_args or {}
        # a service on another host: the command that runs it there (e.g. `ip netns exec NS`) and
        # the launch file it reads there (its own bus endpoints)
        self.hosts = hosts or {}
        self.echo = echo
        self.procs: dict[str, Proc] = {}
        self.stopping = False
        self.recording_path: Path | None = None   # the recording being written (the newest)
        self.recordings: list[Path] = []           # every file of the run, a restarted recorder's too
        self.recovered: dict[Path, Path] = {}       # a killed recorder's file -> its recovered copy (at stop)
        self.run_id = uuid.uuid4().hex              # in the mason metadata of every file of the run
        self._recorder_left = ""                    # why the last recorder ended, for its successor's file
        self._pending: dict[str, tuple[float, Proc]] = {}   # restarts waiting out their delay
        self.failures: list[str] = []
        self._lock = threading.Lock()
        self._watch = threading.Thread(target=self._watchdog, daemon=True)
        self._graph: Any = None          # a bus session that watches the node tokens (not a node itself)
        self._in_graph: set[str] = set()
        self._graph_lock = threading.Lock()

    def _say(self, name: str, line: str) -> None:
        if self.echo:
            sys.stdout.write(f"[{name:<10}] {line}\n")
            sys.stdout.flush()

    def _command(self, name: str) -> list[str]:
        extra = self.extra_args.get(name, [])
        if name == "virtual_servos":
            # the servo chain on a pty behind servo_bridge.port, for the bridge to open like an adapter
            sb, run = self.cfg.servo_bridge, self.cfg.run
            cmd = [sys.executable, "-m", "tools.virtual_servos", "--link", sb.port, "--servo-map",
                   str(sb.servo_map_path), "--baud", str(sb.baud), "--no-stdin"]
            if run.time_mode == "realtime" and run.realtime_priority:
                # hardware is never preempted: the emulated wire one step above the bridge, sleeping
                # to its deadlines (a busy-wait at that priority would keep the bridge off its core)
                cmd += ["--realtime-priority", str(min(99, run.realtime_priority + 1))]
            return cmd + extra
        if name == "recorder":
            extra = [*extra, "--run-id", self.run_id]
            if self.recordings:   # a restart: the run's next file, naming the one it follows and why
                from shared.recording.split import segment_path

                extra += ["--output", str(segment_path(self.recordings[0], len(self.recordings))),
                          "--follows", str(self.recordings[-1]), "--follows-reason", self._recorder_left]
        prefix, config = self.hosts.get(name, ([], self.config_path))
        return [*prefix, sys.executable, "-m", f"services.{name}", "--config", str(config), *extra]

    def _spawn(self, name: str) -> Proc:
        cmd = self._command(name)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        popen = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True, bufsize=1, start_new_session=True)
        proc = Proc(name, popen)
        threading.Thread(target=self._pump, args=(proc,), daemon=True).start()
        return proc

    def _pump(self, proc: Proc) -> None:
        assert proc.popen.stdout is not None
        for raw in proc.popen.stdout:
            line = raw.rstrip("\n")
            proc.lines.append(line)
            m = re.search(r"recording to (\S+)", line)
            if m:
                self.recording_path = Path(m.group(1))
                self.recordings.append(self.recording_path)
            self._say(proc.name, line)

    def _wait_ready(self, proc: Proc, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if proc.popen.poll() is not None:
                raise RuntimeError(f"{proc.name} exited with code {proc.popen.returncode} while starting:\n  "
                                   + "\n  ".join(proc.lines[-10:]))
            if proc.name == "router" and self._router_port_open():
                return
            if proc.name == "virtual_servos" and "ready" in proc.lines:
                return
            if proc.name in nodes.BY_NAME and proc.name in self._nodes() and (
                    proc.name != "recorder" or self.recording_path is not None):
                return
            time.sleep(0.02)
        raise RuntimeError(f"{proc.name} not ready after {timeout_s:.0f} s")

    def _nodes(self) -> set[str]:
        """The nodes of this launch's namespace in the ROS graph now."""
        if self._graph is None:
            from shared.bus import Bus

            def on_change(name: str, alive: bool) -> None:
                with self._graph_lock:
                    (self._in_graph.add if alive else self._in_graph.discard)(name)

            self._graph = Bus(dataclasses.replace(self.cfg.bus, await_services=[]), "launch", announce=False)
            self._graph.watch_services(on_change)
        with self._graph_lock:
            return set(self._in_graph)

    def _router_port_open(self) -> bool:
        for ep in self.cfg.bus.router_listen:
            m = re.fullmatch(r"tcp/([\d.]+|\[[^\]]+\]|localhost):(\d+)", ep)
            if not m:
                return True   # not a TCP endpoint we can probe: trust the process
            try:
                with socket.create_connection((m.group(1).strip("[]"), int(m.group(2))), timeout=0.2):
                    return True
            except OSError:
                return False
        return True

    def start(self) -> Launcher:
        for note in self.notes:
            self._say("launch", note)
        for name in self.services:
            proc = self._spawn(name)
            self.procs[name] = proc
            self._wait_ready(proc, self.cfg.launch.ready_timeout_s)
        self._watch.start()
        return self

    def _watchdog(self) -> None:
        while not self.stopping:
            for name, proc in list(self.procs.items()):
                code = proc.popen.poll()
                if code is None or self.stopping or name in self._pending:
                    continue
                with self._lock:
                    if self.stopping or self.procs.get(name) is not proc:
                        continue
                    why = exit_reason(code, proc.lines)
                    self._say("launch", f"{name} exited with code {code}" + (f" ({why})" if code < 0 else ""))
                    self.failures.append(f"{name} exited with code {code}")
                    if name == "recorder":
                        self._recorder_left = why
                    if self.cfg.launch.restart == "on-failure" and code != 0:
                        # one that keeps dying at once (a full disk, a missing device) is retried ever later
                        quick = time.monotonic() - proc.started < QUICK_EXIT_S
                        proc.quick_exits = proc.quick_exits + 1 if quick else 0
                        delay = RESTART_DELAYS_S[min(proc.quick_exits, len(RESTART_DELAYS_S) - 1)]
                        self._pending[name] = (time.monotonic() + delay, proc)
                        if delay:
                            self._say("launch", f"{name} exited {proc.quick_exits} time(s) in a row within "
                                                f"{QUICK_EXIT_S:.0f} s of starting: restarting it in {delay:.1f} s")
                    else:
                        del self.procs[name]
            for name, (due, proc) in list(self._pending.items()):
                with self._lock:
                    if self.stopping or time.monotonic() < due:
                        continue
                    del self._pending[name]
                    new = self._spawn(name)
                    new.restarts, new.quick_exits = proc.restarts + 1, proc.quick_exits
                    self.procs[name] = new
                    self._say("launch", f"restarted {name} (restart {new.restarts})")
            time.sleep(0.05)

    def alive(self, name: str) -> bool:
        p = self.procs.get(name)
        return p is not None and p.popen.poll() is None

    def stop(self) -> dict[str, int | None]:
        """SIGINT every service in reverse start order; returns the exit codes."""
        self.stopping = True
        codes: dict[str, int | None] = {}
        for name in reversed(self.services):
            proc = self.procs.get(name)
            if proc is None:
                continue
            if proc.popen.poll() is None:
                proc.popen.send_signal(signal.SIGINT)
            try:
                codes[name] = proc.popen.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._say("launch", f"{name} did not stop within {STOP_TIMEOUT_S:.0f} s: killing it")
                proc.popen.kill()
                codes[name] = proc.popen.wait()
        if self._graph is not None:
            self._graph.close()
            self._graph = None
        self._recover_killed()
        return codes

    def _recover_killed(self) -> None:
        """A killed recorder's file ends without its summary: rewrite it whole beside it (its
        `.recovered.mcap`), so that every tool reads the run's files as one."""
        from shared.recording.reader import BadInput, check_mcap
        from shared.recording.recover import recover
        from shared.recording.split import RECOVERED_SUFFIX

        for path in self.recordings:
            files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
            for f in files:
                if f.name.endswith(RECOVERED_SUFFIX) or f.with_name(f.stem + RECOVERED_SUFFIX).exists():
                    continue
                try:
                    check_mcap(f)   # its closing magic is there: finished (no need to read it all)
                    continue
                except BadInput:
                    pass
                try:
                    r = recover(f, keep_empty=True)
                except BadInput as exc:
                    self._say("launch", f"could not recover {f}: {exc}")
                    continue
                if r.output is not None:
                    self.recovered[f] = r.output
                    self._say("launch", f"{f} was left unfinished: recovered into {r.output}")

    def __enter__(self) -> Launcher:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


R = TypeVar("R")


@dataclass
class Session(Generic[R]):
    """What one launched run gave: the goal's final status, how long it took, the recording."""
    result: R | None
    wall_s: float
    recording: Path | None
    exit_codes: dict[str, int | None]

    def failed(self) -> str | None:
        """Why the run gave nothing to report on, or None."""
        if self.result is None or self.recording is None or not Path(self.recording).exists():
            msg = getattr(self.result, "message", "none")
            return f"FAILED (result {msg}, recording {self.recording}, exits {self.exit_codes})"
        return None

    def outcome(self) -> tuple[R, Path]:
        """The result and the recording of a run that did not fail; RuntimeError for one that did."""
        if self.result is None or self.recording is None:
            raise RuntimeError(f"the run has no outcome: {self.failed()}")
        return self.result, self.recording


def run_goal(launcher: Launcher, who: str, send: Callable[[Bus], tuple[R | None, float]]) -> Session[R]:
    """Start the launch, open a bus session named `who`, let `send(bus)` run a goal to its end, stop
    everything (recording finished) and say what came of it. Start-up failures are reported, not raised."""
    from shared.bus import Bus

    result: R | None = None
    wall_s = 0.0
    try:
        launcher.start()
        with Bus(launcher.cfg.bus, who) as bus:
            result, wall_s = send(bus)
    except (RuntimeError, TimeoutError) as exc:
        print(f"mason {who}: {exc}", file=sys.stderr)
    finally:
        codes = launcher.stop()
    return Session(result, wall_s, launcher.recording_path, codes)


SECURE_CONFIG = config_mod.ROOT / "shared" / "config" / "secure.toml"


def ensure_certificates(config: str | Path) -> list[Path]:
    """The certificates a secure launch file names, made (tools/lib/pki.py) where any is missing;
    ConfigError when the file is not in secure mode. Returns the files written."""
    import tomllib

    from shared.security import IDENTITIES
    from tools.lib import pki

    try:
        tls = tomllib.loads(Path(config).read_text()).get("bus", {}).get("tls", {})
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise config_mod.ConfigError(f"{config}: {exc}") from None
    if not tls.get("enabled", False):
        raise config_mod.ConfigError(f"{config}: --secure needs a launch file with bus.tls.enabled = true "
                                     f"(shared/config/secure.toml is one)")
    paths = config_mod.TlsConfig(**{k: v for k, v in tls.items() if k in ("ca", "certs")})
    d = paths.certs_path
    needed = [paths.ca_path] + [d / f"{i}.{ext}" for i in IDENTITIES for ext in ("pem", "key")]
    if all(p.is_file() for p in needed):
        return []
    return pki.generate(d)
