"""View a running system live in Rerun: subscribe to the bus and stream what the replay draws.

    mason view [--config FILE] [--spawn | --connect URL | --serve | --save RRD] [--period S]

The same entities and blueprint as `mason replay` (tools/replay.py), on the `sim_time` timeline:
the arm moved by joint_states, the tool path, desired vs actual positions and velocities,
tracking error, efforts, and planner, controller, diagnostics and gap logs as text. It is its own
process and never slows the control loop: the bus callbacks only append the payload to a queue;
a worker thread decodes what arrived every `--period` (default 0.05 s) as columns (the replay's
columnar decoder) and sends it with Rerun's columnar API, so a viewer that cannot keep up grows its
own queue and does not hold up the sim.

Sinks: `--spawn` starts a native viewer (the default where there is a display), `--connect URL`
streams to a running one (`rerun` listens on rerun+http://127.0.0.1:9876/proxy), `--serve` serves
the web viewer (the default without a display) and prints its address, `--save RRD` writes a file.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
import uuid
from collections import defaultdict, deque
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import rerun as rr
from rerun.urdf import UrdfTree

from services.recorder.core import GAPS_KEY
from shared import config as config_mod
from shared import service, topics
from shared.messages import DiagnosticArray
from shared.robot import RobotModel
from tools import replay

log = logging.getLogger("mason.view")
SERIES_KEYS = (topics.JOINT_STATES.key, topics.CONTROLLER_STATE.key)
EVENT_KEYS = (topics.GOAL_STATUS.key, topics.CONTROLLER_STATUS.key, topics.DIAGNOSTICS.key)
PATH_PERIOD_S = 0.02      # tool path points at <= 50 Hz of sim time: FK per point is the cost
PATH_POINTS = 3000        # the drawn path keeps the latest this many points


class LiveView:
    """Turns batches of raw payloads into Rerun columns; no bus and no threads of its own."""

    def __init__(self, stream: rr.RecordingStream, urdf: Path, tool_frame: str):
        self.stream = stream
        self.tree: UrdfTree | None = None
        self.model: RobotModel | None = None
        try:
            stream.log_file_from_path(urdf, static=True)
            self.tree = UrdfTree.from_file_path(urdf)
            self.model = RobotModel(urdf, tool_frame)
        except (ValueError, RuntimeError, OSError) as exc:
            log.warning("no 3D robot or tool path from %s: %s", urdf, exc)
        self.path: deque[np.ndarray] = deque(maxlen=PATH_POINTS)
        self._last_path_t = -np.inf
        self.messages = 0

    def batch(self, items: list[tuple[str, bytes]]) -> None:
        rec = replay.Recording()
        payloads: dict[str, replay.Payloads] = defaultdict(replay.Payloads)
        for key, data in items:
            payloads[key].add_bytes(data, 0)
        self.messages += len(items)
        for key, p in payloads.items():
            topic = topics.lookup(key)
            msgtype = topic.msgtype if topic else "diagnostic_msgs/DiagnosticArray"   # the gaps channel
            if key in replay.SERIES:
                replay.take_series(rec, key, msgtype, p, "/" + key)
                continue
            cls = topic.type if topic else DiagnosticArray
            for data in p.messages():
                try:
                    replay.take_event(rec, key, cls.decode(data))
                except ValueError:
                    continue   # a malformed message: the services count those; the view skips it
        series = {pattern: replay.per_joint(rows) for pattern, rows in rec.rows.items()}
        if self.tree is not None:
            replay.log_joint_transforms(self.stream, self.tree, series.get("position/{}/measured", {}))
        self._tool(rec.rows.get("position/{}/measured", []))
        replay.log_series_and_logs(self.stream, series, rec.logs)

    def _tool(self, rows: list[replay.Block]) -> None:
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
        frame = rr.CoordinateFrame(self.tree.root_link().name)
        self.stream.send_columns("tool/position", replay.time_columns(np.array(t_new)),
                                 rr.Points3D.columns(positions=xyz, radii=[0.006] * len(xyz)))
        self.stream.log("tool/path", rr.LineStrips3D([np.array(self.path)], radii=0.002, colors=[[255, 200, 0]]),
                        frame, static=True)


def open_sink(stream: rr.RecordingStream, args: argparse.Namespace, blueprint: Any) -> str:
    if args.save:
        stream.save(args.save, default_blueprint=blueprint)
        return f"saving to {args.save}"
    if args.connect:
        stream.connect_grpc(args.connect, default_blueprint=blueprint)
        return f"streaming to {args.connect}"
    if args.spawn or (not args.serve and replay.has_display()):
        stream.spawn(default_blueprint=blueprint)
        return "streaming to a spawned viewer"
    url = stream.serve_grpc(default_blueprint=blueprint)
    rr.serve_web_viewer(connect_to=url, open_browser=False)
    return f"serving the web viewer on http://localhost:9090 (data at {url})"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason view", description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(config_mod.DEFAULT_CONFIG), help="launch file whose bus to watch")
    sink = p.add_mutually_exclusive_group()
    sink.add_argument("--spawn", action="store_true", help="start a native viewer (default with a display)")
    sink.add_argument("--connect", metavar="URL", help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    sink.add_argument("--serve", action="store_true", help="serve the web viewer (default without a display)")
    sink.add_argument("--save", metavar="RRD", help="write an .rrd file instead")
    sink.add_argument("--foxglove", action="store_true", help="serve Foxglove's WebSocket protocol instead (docs/foxglove.md)")
    p.add_argument("--host", default="127.0.0.1", help="with --foxglove: the address to listen on (loopback by default)")
    p.add_argument("--port", type=int, default=8765, help="with --foxglove: the port (0: any free one)")
    p.add_argument("--period", type=float, default=0.05, help="seconds between batches sent to the viewer")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="view: %(message)s", stream=sys.stderr)
    if args.foxglove:
        from tools import foxglove_live
        return foxglove_live.main(args.config, args.host, args.port)
    try:
        cfg = config_mod.load(args.config)
    except config_mod.ConfigError as exc:
        print(f"view: error: {exc}", file=sys.stderr)
        return 2
    from shared.bus import Bus

    stop = threading.Event()
    service.stop_on_signals(stop)
    stream = rr.RecordingStream("mason", recording_id=uuid.uuid4())
    joints = RobotModel(cfg.robot.urdf_path).joint_names
    robot = UrdfTree.from_file_path(cfg.robot.urdf_path).name
    where = open_sink(stream, args, replay.blueprint(robot, joints))
    stream.send_recording_name(f"{cfg.run.name} (live)")
    stream.log("run/launch.toml", rr.TextDocument(cfg.source), static=True)
    view = LiveView(stream, cfg.robot.urdf_path, cfg.robot.tool_frame)
    inbox: deque[tuple[str, bytes]] = deque()
    with Bus.for_tool(cfg.bus, "view") as bus:
        for key in (*SERIES_KEYS, *EVENT_KEYS, GAPS_KEY):
            bus.subscribe_raw(key, lambda s, k=key: inbox.append((k, s.payload.to_bytes())))
        log.info("ready: %s; Ctrl-C stops", where)
        next_note = time.monotonic() + 1.0
        while not stop.wait(args.period):
            items = [inbox.popleft() for _ in range(len(inbox))]
            if items:
                view.batch(items)
            if time.monotonic() > next_note:
                log.info("streamed %d messages", view.messages)
                next_note = time.monotonic() + 1.0
        items = [inbox.popleft() for _ in range(len(inbox))]
        if items:
            view.batch(items)
    stream.flush()
    stream.disconnect()
    log.info("stopped after %d messages", view.messages)
    return 0


if __name__ == "__main__":
    sys.exit(main())
