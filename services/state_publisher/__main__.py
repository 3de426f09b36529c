"""state_publisher: the arm's transforms and its URDF for ROS 2 viewers, as robot_state_publisher gives them.

Reads  joint_states (from the sim or the servo bridge), sim/bricks (a wall scene's brick poses).
Writes robot_description (the URDF's text, transient local: a viewer that starts later still gets
       it), tf_static (the fixed joints, and world -> the URDF's root, transient local), tf (every
       movable joint, parent link -> child link, at most `state_publisher.rate_hz`, stamped like
       the joint state; and each brick in the world frame as the sim reports it).
So rviz2's RobotModel and TF displays (fixed frame `world` or `base_link`) show the arm and the
bricks with nothing but rmw_zenoh on the ROS 2 side. Off the control loop: it decodes a joint state
only when a transform is due, and a malformed one is counted and dropped.
"""

from __future__ import annotations

import logging
import sys
import threading

import zenoh

from services.state_publisher.core import TfTree
from shared import nodes, service, topics
from shared.bus import Bus
from shared.config import Config
from shared.messages import (
    DecodeError,
    DiagnosticArray,
    DiagnosticStatus,
    Header,
    JointState,
    KeyValue,
    String,
    TFMessage,
    Time,
    stamp_ns_of,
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
        self.next_ns = 0
        self.published = 0
        self.lock = threading.Lock()
        self.pub_tf = bus.publisher(topics.TF)
        self.pub_diag = bus.publisher(topics.DIAGNOSTICS)
        self.pub_static = bus.latched_publisher(topics.TF_STATIC)
        self.pub_description = bus.latched_publisher(topics.ROBOT_DESCRIPTION)
        self.pub_description.put(String(cfg.robot.urdf_path.read_text()))
        self.pub_static.put(self.tree.static(Time()))
        bus.subscribe_raw(topics.JOINT_STATES.key, self.on_state)
        bus.declare_subscriptions([topics.JOINT_STATES])
        bus.subscribe(topics.BRICKS, self.on_bricks)

    def on_state(self, sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        stamp = stamp_ns_of(data)   # without decoding the rest: most states are not due
        with self.lock:
            if stamp is None or (self.next_ns and self.next_ns - self.period_ns < stamp < self.next_ns):
                return
            try:
                tf = self.tree.moving(JointState.decode(data))
            except (DecodeError, ValueError) as exc:
                self.bus.drop(topics.JOINT_STATES, exc)
                return
            self.next_ns = stamp + self.period_ns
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
    while not stop.wait(1.0):
        shell.diagnostics()


def main(argv: list[str] | None = None) -> int:
    return service.main("state_publisher", (__doc__ or "").splitlines()[0], READS, WRITES, run, argv)


if __name__ == "__main__":
    sys.exit(main())
