"""state_publisher: the arm's transforms and its URDF for ROS 2 viewers, as robot_state_publisher gives them.

Reads  joint_states (from the sim or the servo bridge), sim/bricks (a wall scene's brick poses).
Writes robot_description (the URDF's text, transient local: a viewer that starts later still gets
       it), tf_static (the fixed joints, and world -> the URDF's root, transient local), tf (every
       movable joint, parent link -> child link, at most `state_publisher.rate_hz`, stamped like
       the joint state; and each brick in the world frame as the sim reports it).
So rviz2's RobotModel and TF displays (fixed frame `world` or `base_link`) show the arm and the
bricks with nothing but rmw_zenoh on the ROS 2 side. Off the control loop: it reads the newest joint
state four times a period (Zenoh holds only the newest; nothing runs per message), and a malformed
one is counted and dropped.
"""

from __future__ import annotations

import logging
import sys
import threading
import time

from services.state_publisher.core import TfTree
from shared import nodes, service, topics
from shared.bus import Bus
from shared.config import Config
from shared.messages import (
    DiagnosticArray,
    DiagnosticStatus,
    Header,
    KeyValue,
    String,
    TFMessage,
    Time,
)
from shared.robot import RobotModel

log = logging.getLogger("mason.state_publisher")
READS = nodes.STATE_PUBLISHER.subscribes
WRITES = nodes.STATE_PUBLISHER.publishes


class StatePublisherShell:
    def __init__(self, cfg: Config, bus: Bus):
        self.bus = bus
        self.tree = TfTree(RobotModel(cfg.robot.urdf_path, cfg.robot.tool_frame))
        self.period_ns = int(1e9 / cfg.state_publisher.rate_hz)
        # looked at four times a period (at most every 0.5 ms): a transform is stamped like the
        # newest joint state and goes out within a quarter period of it
        self.poll_s = max(0.0005, 0.25 / cfg.state_publisher.rate_hz)
        self.next_ns = 0
        self.published = 0
        self.seen = 0
        self.lock = threading.Lock()
        self.pub_tf = bus.publisher(topics.TF)
        self.pub_diag = bus.publisher(topics.DIAGNOSTICS)
        self.pub_static = bus.latched_publisher(topics.TF_STATIC)
        self.pub_description = bus.latched_publisher(topics.ROBOT_DESCRIPTION)
        self.pub_description.put(String(cfg.robot.urdf_path.read_text()))
        self.pub_static.put(self.tree.static(Time()))
        # the newest joint state when a transform is due, not each of the 1,000 a second
        self.states = bus.newest(topics.JOINT_STATES)
        bus.subscribe(topics.BRICKS, self.on_bricks)

    def poll(self) -> None:
        """Publish the transforms of the newest joint state if one is due: a period after the last
        one's stamp (at most rate_hz), or at once when the stamp went back (a sim started again)."""
        count = self.states.count
        js = self.states.value
        if count == self.seen or js is None:
            return
        self.seen = count
        stamp = js.header.stamp.ns
        if self.next_ns - self.period_ns <= stamp < self.next_ns:
            return
        try:
            tf = self.tree.moving(js)
        except ValueError as exc:
            self.bus.drop(topics.JOINT_STATES, exc)
            return
        self.next_ns = stamp + self.period_ns
        with self.lock:
            self.published += 1
        self.pub_tf.put(tf)

    def on_bricks(self, msg: TFMessage) -> None:
        self.pub_tf.put(msg)

    def diagnostics(self) -> None:
        with self.lock:
            values = {"tf_published": str(self.published), "messages_dropped": str(sum(self.bus.dropped.values()))}
        status = DiagnosticStatus(DiagnosticStatus.OK, "state_publisher", "running", "",
                                  [KeyValue(k, v) for k, v in values.items()])
        self.pub_diag.put(DiagnosticArray(Header(), [status]))


def run(cfg: Config, bus: Bus, stop: threading.Event) -> None:
    shell = StatePublisherShell(cfg, bus)
    service.ready(bus, log, "%d links, %s at the root, /tf at %g Hz", len(shell.tree.joints) + 1, shell.tree.root_link,
                  cfg.state_publisher.rate_hz)
    next_diag = time.monotonic() + 1.0
    while not stop.wait(shell.poll_s):
        shell.poll()
        if time.monotonic() >= next_diag:
            shell.diagnostics()
            next_diag += 1.0


def main(argv: list[str] | None = None) -> int:
    return service.main("state_publisher", (__doc__ or "").splitlines()[0], READS, WRITES, run, argv)


if __name__ == "__main__":
    sys.exit(main())
