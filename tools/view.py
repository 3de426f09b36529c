"""View a running system live in Rerun: what the replay draws (tools/lib/viewmodel.py), as it happens.

    mason view [--config FILE] [--spawn | --connect URL | --serve [--bind IP] | --save RRD | --foxglove] [--period S]

The arm moved by joint_states, the tool path, the plots, the wall (planned bricks, the sim's
bricks) and the logs, on the `sim_time` timeline. The bus callbacks only queue payloads; a worker
decodes them every `--period` seconds as columns and sends them, so a slow viewer never holds up
the sim. `--serve` starts Rerun's web viewer on this host (loopback unless `--bind`) and prints
the address that opens it on this run's data.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
import uuid
from collections import defaultdict, deque
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import rerun as rr
from rerun.urdf import UrdfTree

from services.recorder.core import goodbye_of
from shared import config as config_mod
from shared import service, topics
from shared.messages import DecodeError, DiagnosticArray, TFMessage, WallGoal
from shared.recording.format import peer_event
from shared.robot import RobotModel
from tools.lib import rerun_log as replay
from tools.lib import rerun_read
from tools.lib import viewmodel as vm
from tools.lib.replay_wall import WallDrawer
from tools.lib.webviewer import WebViewer

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger("mason.view")
WALL_KEYS = (topics.BRICKS.key, topics.WALL_GOAL.key)
PATH_PERIOD_S = 0.02      # tool path points at <= 50 Hz of sim time: FK per point is the cost
PATH_POINTS = 3000        # the drawn path keeps the latest this many points
BRICKS_PERIOD_S = 0.04    # bricks drawn at up to 25 Hz of sim time, as in the replay
PLOT_PERIOD_S = 0.04      # plots and the arm live at <= 25 Hz of sim time (the replay has every sample)
PATH_EVERY_S = 1.0        # the whole tool path again at most once a second of wall time


class LiveView:
    """Turns batches of raw payloads into Rerun entities; no bus and no threads of its own."""

    def __init__(self, stream: rr.RecordingStream, urdf: Path, tool_frame: str):
        self.stream = stream
        self.tree: UrdfTree | None = None
        self.model: RobotModel | None = None
        base = None
        try:
            stream.log_file_from_path(urdf, static=True)
            self.tree = UrdfTree.from_file_path(urdf)
            self.model = RobotModel(urdf, tool_frame)
            base = self.tree.root_link().name
            stream.log("tool/position", rr.CoordinateFrame(base), static=True)
        except (ValueError, RuntimeError, OSError) as exc:
            log.warning("no 3D robot or tool path from %s: %s", urdf, exc)
        self.wall = WallDrawer(stream, base)
        self.path: deque[np.ndarray] = deque(maxlen=PATH_POINTS)
        self._last_path_t = -np.inf
        self._last_bricks_t = -np.inf
        self._path_sent = -np.inf
        self.goodbyes: set[str] = set()
        self.messages = 0
        self.latest_s = 0.0   # the newest sim time sent to the viewer

    def batch(self, items: list[tuple[str, bytes]]) -> None:
        rec = rerun_read.Recording()
        payloads: dict[str, rerun_read.Payloads] = defaultdict(rerun_read.Payloads)
        for key, data in items:
            payloads[key].add_bytes(data, 0)
        self.messages += len(items)
        for key, p in payloads.items():
            topic = topics.lookup(key)
            if key in vm.SERIES and topic is not None:
                replay.take_series(rec, key, topic.msgtype, p, "/" + key)
                continue
            for data in p.messages():
                try:
                    self._event(rec, key, topic.type if topic else DiagnosticArray, data)
                except DecodeError:
                    continue   # a malformed message: the services count those; the view skips it
        series = {pattern: replay.per_joint(rows) for pattern, rows in rec.rows.items()}
        measured = series.get(vm.MEASURED, {})
        plotted = {pattern: self._thin(by_joint) for pattern, by_joint in series.items()}
        if self.tree is not None:
            replay.log_joint_transforms(self.stream, self.tree, plotted.get(vm.MEASURED, {}))
        self._tool(rec.rows.get(vm.MEASURED, []))
        replay.log_series_and_logs(self.stream, plotted, rec.logs)
        for t, _ in measured.values():
            if len(t):
                self.latest_s = max(self.latest_s, float(t[-1]))

    def _thin(self, by_joint: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """At most one sample per PLOT_PERIOD_S: a browser drawing in software cannot take 1 kHz per series."""
        out = {}
        for name, (t, v) in by_joint.items():
            keep = replay.decimate(t, PLOT_PERIOD_S)
            out[name] = (t[keep], v[keep])
        return out

    def _event(self, rec: rerun_read.Recording, key: str, cls: Any, data: bytes) -> None:
        if key == topics.BRICKS.key:
            tf = TFMessage.decode(data)
            t = max((tr.header.stamp.ns for tr in tf.transforms), default=0) * 1e-9
            if t - self._last_bricks_t >= BRICKS_PERIOD_S:
                self._last_bricks_t = t
                self.wall.bricks(tf, self.wall.errors_mm(tf))   # live: a brick in a place shows its error now
            return
        if key == topics.WALL_GOAL.key:
            self.wall.goal(WallGoal.decode(data))
            return
        if key == topics.DIAGNOSTICS.key and (name := goodbye_of(data)):
            self.goodbyes.add(name)
        replay.take_event(rec, key, cls.decode(data))

    def peer(self, name: str, alive: bool) -> None:
        """A service joined or left the bus: after its goodbye a stop, without one a crash or a cut."""
        said = not alive and name in self.goodbyes
        self.goodbyes.discard(name)
        event = DiagnosticArray.decode(peer_event(name, alive, round(self.latest_s * 1e9), said))   # the recorder's words
        logs: dict[str, list[tuple[float, str, str]]] = defaultdict(list)
        for path, t, text, level in vm.log_entries(vm.PEERS_KEY, event):
            logs[path].append((t, text, level))
        replay.log_series_and_logs(self.stream, {}, logs)

    def _tool(self, rows: list[rerun_read.Block]) -> None:
        if self.model is None or self.tree is None or not rows:
            return
        t_new, xyz_new = [], []
        for t_arr, names, values in rows:
            for i in np.argsort(t_arr):
                if t_arr[i] - self._last_path_t < PATH_PERIOD_S:
                    continue
                q = self.model.vector({n: float(v) for n, v in zip(names, values[i]) if n in self.model.index})
                self._last_path_t = float(t_arr[i])
                t_new.append(self._last_path_t)
                xyz_new.append(self.model.tool_pose(q).translation)
        if not t_new:
            return
        xyz = np.array(xyz_new)
        self.path.extend(xyz)
        self.stream.send_columns("tool/position", replay.time_columns(np.array(t_new)),
                                 rr.Points3D.columns(positions=xyz, radii=[0.006] * len(xyz)))
        if time.monotonic() - self._path_sent >= PATH_EVERY_S:   # static: each one replaces the last whole
            self._path_sent = time.monotonic()
            self.stream.log("tool/path", rr.LineStrips3D([np.array(self.path)], radii=0.002, colors=[[255, 200, 0]]),
                            rr.CoordinateFrame(self.tree.root_link().name), static=True)


def open_sink(stream: rr.RecordingStream, args: argparse.Namespace, blueprint: Any) -> tuple[str, Any]:
    """Connect the stream where the flags say; (what to tell the user, the web viewer to close or None)."""
    if args.save:
        stream.save(args.save, default_blueprint=blueprint)
        return f"saving to {args.save}", None
    if args.connect:
        stream.connect_grpc(args.connect, default_blueprint=blueprint)
        return f"streaming to {args.connect}", None
    if args.spawn or (not args.serve and replay.has_display()):
        stream.spawn(default_blueprint=blueprint)
        return "streaming to a spawned viewer", None
    web = WebViewer(bind=args.bind, web_port=args.web_port)
    stream.connect_grpc(web.proxy, default_blueprint=blueprint)
    return f"open {web.url} (the web viewer on this run; data at {web.proxy})", web


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason view", description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(config_mod.DEFAULT_CONFIG), help="launch file whose bus to watch")
    sink = p.add_mutually_exclusive_group()
    sink.add_argument("--spawn", action="store_true", help="start a native viewer (default with a display)")
    sink.add_argument("--connect", metavar="URL", help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    sink.add_argument("--serve", action="store_true", help="serve the web viewer (default without a display)")
    sink.add_argument("--save", metavar="RRD", help="write an .rrd file instead")
    sink.add_argument("--foxglove", action="store_true", help="serve Foxglove's WebSocket protocol instead (docs/foxglove.md)")
    p.add_argument("--bind", default="127.0.0.1", help="with --serve or --foxglove: the address to listen on "
                   "(default loopback only)")
    p.add_argument("--web-port", type=int, default=9090, help="with --serve: the web viewer's HTTP port (0: any free)")
    p.add_argument("--port", type=int, default=8765, help="with --foxglove: the WebSocket port (0: any free)")
    p.add_argument("--period", type=float, default=0.05, help="seconds between batches sent to the viewer")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="view: %(message)s", stream=sys.stderr)
    if args.foxglove:
        from tools.lib import foxglove_live
        return foxglove_live.main(args.config, args.bind, args.port)
    try:
        cfg = config_mod.load(args.config)
    except config_mod.ConfigError as exc:
        print(f"view: error: {exc}", file=sys.stderr)
        return 2
    from shared.bus import Bus

    stop = threading.Event()
    service.stop_on_signals(stop)
    stream = rr.RecordingStream("mason", recording_id=uuid.uuid4())
    stream.set_log_time_enabled(False)   # one timeline, sim_time, as in the replay
    kinds = vm.joint_kinds(cfg.robot.urdf_path)
    robot = UrdfTree.from_file_path(cfg.robot.urdf_path).name
    try:
        where, child = open_sink(stream, args, vm.blueprint(robot, kinds, live=True))
    except RuntimeError as exc:
        print(f"view: error: {exc}", file=sys.stderr)
        return 1
    try:
        stream.send_recording_name(f"{cfg.run.name} (live)")
        stream.log("run/launch.toml", rr.TextDocument(cfg.source), static=True)
        vm.series_styles(stream, list(kinds))
        view = LiveView(stream, cfg.robot.urdf_path, cfg.robot.tool_frame)
        inbox: deque[tuple[str, bytes]] = deque()
        peers: deque[tuple[str, bool]] = deque()
        with Bus.for_tool(cfg.bus, "view") as bus:
            keys = (*vm.SERIES, *(vm.EVENTS - {vm.PEERS_KEY}), *WALL_KEYS)
            for key in dict.fromkeys(keys):
                def queue_sample(s: zenoh.Sample, k: str = key) -> None:
                    inbox.append((k, s.payload.to_bytes()))

                bus.subscribe_raw(key, queue_sample)
            bus.watch_services(lambda name, alive: peers.append((name, alive)))
            log.info("ready: %s; Ctrl-C stops", where)
            next_note = time.monotonic() + 1.0
            while not stop.wait(args.period):
                _drain(view, inbox, peers)
                if time.monotonic() > next_note:
                    log.info("streamed %d messages, sim time %.2f s", view.messages, view.latest_s)
                    next_note = time.monotonic() + 1.0
            _drain(view, inbox, peers)
        stream.flush()
        stream.disconnect()
        log.info("stopped after %d messages", view.messages)
    finally:
        if child is not None:
            child.close()
    return 0


def _drain(view: LiveView, inbox: deque[tuple[str, bytes]], peers: deque[tuple[str, bool]]) -> None:
    items = [inbox.popleft() for _ in range(len(inbox))]
    if items:
        view.batch(items)
    for _ in range(len(peers)):
        view.peer(*peers.popleft())


if __name__ == "__main__":
    sys.exit(main())
