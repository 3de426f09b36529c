"""A running mason system as a ROS 2 node on rmw_zenoh sees it.

The client here is written with plain zenoh-python and nothing but rmw_zenoh's published wire format
(docs/design.md of ros2/rmw_zenoh): it does not import mason's bus, wire or message modules. It finds
mason's nodes and topics from the graph tokens, as `ros2 node list` and `ros2 topic list -t` do,
decodes /joint_states with rosbags' CDR codec, sends goals to mason's actions (the controller's
FollowJointTrajectory, the planner's Move), and publishes topics that mason's nodes subscribe to.
"""

from __future__ import annotations

import re
import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import xxhash
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from shared.config import ROOT
from tests.conftest import wait_until, write_config
from tools.lib.launcher import Launcher

pytestmark = pytest.mark.processes   # services, the router or tools as processes

DOMAIN = 17
# sensor_msgs/msg/JointState's type hash as ROS 2 computes it (seen in rmw_zenoh's keys)
JOINT_STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
MSGS = ROOT / "shared" / "msgs"   # the .msg files a ROS 2 workspace would build mason_msgs from


def ros_session(port: int) -> zenoh.Session:
    """A session configured as rmw_zenoh configures a node's: a peer of the router, no multicast."""
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    c.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    c.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(c)


def graph(session: zenoh.Session) -> list[list[str]]:
    """Every graph token of the domain, split into its chunks (rmw_zenoh's liveliness_utils)."""
    return [str(r.ok.key_expr).split("/") for r in session.liveliness().get(f"@ros2_lv/{DOMAIN}/**", timeout=2.0)
            if r.ok is not None]


def graph_when(session: zenoh.Session, node: str, *topics: str) -> list[list[str]]:
    """The graph once it shows `node` with an endpoint on each of `topics` (a new session learns
    the graph in a moment, not at once)."""
    def complete() -> list[list[str]] | None:
        t = graph(session)
        seen = {name(x[9]) for x in t if x[8] == node and len(x) > 9}
        return t if set(topics) <= seen else None

    return wait_until(complete, 10, f"{node} on {', '.join(topics)} in the graph")


def name(chunk: str) -> str:
    return "/" if chunk == "%" else chunk.replace("%", "/")


def ros_type(dds: str) -> str:
    pkg, kind, _, t = dds.split("::")
    return f"{pkg}/{kind}/{t[:-1]}"


def node_list(tokens: list[list[str]]) -> list[str]:
    return sorted({f"{name(t[7]).rstrip('/')}/{t[8]}" for t in tokens if t[5] == "NN"})


def topic_list(tokens: list[list[str]]) -> dict[str, set[str]]:
    """What `ros2 topic list -t` shows: hidden names (a part starting with `_`) left out, as it does."""
    out: dict[str, set[str]] = defaultdict(set)
    for t in tokens:
        if t[5] in ("MP", "MS") and not any(part.startswith("_") for part in name(t[9]).split("/")):
            out[name(t[9])].add(ros_type(t[10]))
    return out


def action_list(tokens: list[list[str]]) -> dict[str, str]:
    """What `ros2 action list -t` shows: each action by its send_goal server, the type from its type's name."""
    return {name(t[9]).removesuffix("/_action/send_goal"): ros_type(t[10]).removesuffix("_SendGoal")
            for t in tokens if t[5] == "SS" and name(t[9]).endswith("/_action/send_goal")}


def endpoints(tokens: list[list[str]], kind: str, topic: str) -> list[list[str]]:
    return [t for t in tokens if t[5] == kind and name(t[9]) == topic]


@pytest.fixture(scope="module")
def system(tmp_path_factory: Any):
    tmp = tmp_path_factory.mktemp("ros2")
    cfg = write_config(tmp, {"bus": {"domain_id": DOMAIN, "namespace": ""},
                             "planner": {"sequences": {"nod": ["above_pick", "home"]}}})
    launcher = Launcher(cfg, echo=False)
    launcher.start()
    try:
        yield launcher
    finally:
        launcher.stop()


@pytest.fixture
def ros(system: Launcher):
    port = int(system.cfg.bus.connect[0].rsplit(":", 1)[1])
    with ros_session(port) as s:
        yield s


def test_ros2_node_list_and_topic_list_show_mason(ros: zenoh.Session) -> None:
    tokens = wait_until(lambda: (t := graph(ros)) and {"/sim", "/controller", "/planner", "/recorder"}
                        <= set(node_list(t)) and t, 15, "mason's nodes in the graph")
    topics = topic_list(tokens)
    listing = "\n".join(f"{n} [{', '.join(sorted(ts))}]" for n, ts in sorted(topics.items()))
    actions = action_list(tokens)
    print("ros2 node list:\n" + "\n".join(node_list(tokens)) + "\n\nros2 topic list -t:\n" + listing
          + "\n\nros2 action list -t:\n" + "\n".join(f"{a} [{t}]" for a, t in sorted(actions.items())))
    assert actions == {"/controller/follow_joint_trajectory": "control_msgs/action/FollowJointTrajectory",
                       "/planner/move": "mason_msgs/action/Move", "/planner/build_wall": "mason_msgs/action/BuildWall"}
    assert topics["/joint_states"] == {"sensor_msgs/msg/JointState"}
    assert topics["/clock"] == {"rosgraph_msgs/msg/Clock"}
    assert topics["/diagnostics"] == {"diagnostic_msgs/msg/DiagnosticArray"}
    assert topics["/controller/command"] == {"mason_msgs/msg/JointCommand"}
    assert topics["/planner/goal"] == {"mason_msgs/msg/MotionGoal"}   # accepted goals, for the record
    assert topics["/robot_description"] == {"std_msgs/msg/String"} and topics["/tf"] == {"tf2_msgs/msg/TFMessage"}
    # ros2 topic info -v /joint_states: one publisher (the sim), reliable keep-all; its subscribers
    pubs, subs = endpoints(tokens, "MP", "/joint_states"), endpoints(tokens, "MS", "/joint_states")
    assert [t[8] for t in pubs] == ["sim"] and {"controller", "planner", "recorder"} <= {t[8] for t in subs}
    assert pubs[0][11] == JOINT_STATE_HASH and pubs[0][12] == "::2,:,:,:,,"   # reliable, volatile, keep all
    # an endpoint shares its node's session id and node id (how the graph cache ties them together)
    node = next(t for t in tokens if t[5] == "NN" and t[8] == "sim")
    assert (pubs[0][2], pubs[0][3]) == (node[2], node[3]) and node[4] == node[3] and node[6] == "%"


def test_joint_states_decode_with_rosbags_and_carry_rmw_zenohs_attachment(ros: zenoh.Session) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    got: list[tuple[Any, bytes]] = []
    done = threading.Event()

    def on_sample(s: zenoh.Sample) -> None:
        att = s.attachment
        got.append((store.deserialize_cdr(s.payload.to_bytes(), "sensor_msgs/msg/JointState"),
                    b"" if att is None else att.to_bytes()))
        if len(got) >= 50:
            done.set()

    key = f"{DOMAIN}/joint_states/sensor_msgs::msg::dds_::JointState_/{JOINT_STATE_HASH}"
    sub = ros.declare_subscriber(key, on_sample)
    assert done.wait(20), f"only {len(got)} joint states on {key}"
    sub.undeclare()
    msgs = got[:50]
    assert list(msgs[0][0].name) == ["shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll",
                                     "gripper"]
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m, _ in msgs]
    assert stamps == sorted(stamps)   # (an idle lockstep sim repeats its state until it is commanded)
    # 33 bytes: int64 sequence number, int64 source timestamp, the GID as a 16-byte sequence
    parsed = [struct.unpack("<qqB16s", att) for _, att in msgs if len(att) == 33]
    assert len(parsed) == len(msgs), "a sample without rmw_zenoh's attachment: a ROS 2 subscriber drops it"
    seqs = [p[0] for p in parsed]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "sequence numbers in steps of one"
    assert {p[2] for p in parsed} == {16} and len({p[3] for p in parsed}) == 1
    assert abs(parsed[-1][1] - time.time_ns()) < 30e9, "source timestamps are ns since the epoch"
    # the GID is the XXH3-128 of the publisher's graph token, as rmw_zenoh derives it
    (token,) = endpoints(graph_when(ros, "sim", "/joint_states"), "MP", "/joint_states")
    assert parsed[0][3] == xxhash.xxh3_128_intdigest("/".join(token).encode()).to_bytes(16, "little")


# control_msgs 5.x (Jazzy): the hashes of the action's services and feedback, as rosidl makes them
FJT = "control_msgs/action/FollowJointTrajectory"
MOVE = "mason_msgs/action/Move"
FJT_HASHES = {"send_goal": "RIHS01_b13789dddc325a7a962825c45e28c77d37237ec129dd0c34dc5994562938c57f",
              "get_result": "RIHS01_e3ceb38e3e1867c8dc0f46014df26e90eb93422f27e9e97f936e07f94be4bc8b",
              "cancel_goal": "RIHS01_573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a",
              "feedback": "RIHS01_80398fcb9674a79081a9906e2ccf0c804dd7cb15e22e362e606ee87186beab71",
              "status": "RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e"}
UPSTREAM = ROOT / "tests" / "upstream_interfaces"
ACTION_ENTITIES = tuple(f"/controller/follow_joint_trajectory/_action/{e}" for e in FJT_HASHES)


def register_action(store: Any, action: str, text: str) -> None:
    """Teach rosbags' codec an action's parts and the messages rosidl wraps them in."""
    goal, result, feedback = text.split("\n---\n")
    uuid = "unique_identifier_msgs/UUID goal_id\n"
    types: dict[str, Any] = {}
    for suffix, part in (("_Goal", goal), ("_Result", result), ("_Feedback", feedback),
                         ("_SendGoal_Request", uuid + f"{action}_Goal goal"),
                         ("_SendGoal_Response", "bool accepted\nbuiltin_interfaces/Time stamp"),
                         ("_GetResult_Request", uuid), ("_GetResult_Response", f"int8 status\n{action}_Result result"),
                         ("_FeedbackMessage", uuid + f"{action}_Feedback feedback")):
        types |= get_types_from_msg(part, action + suffix)
    store.register(types)


def action_typestore(version: str = "FollowJointTrajectory.jazzy.action") -> Any:
    """rosbags' codec taught FollowJointTrajectory's parts from an upstream definition (Jazzy's, or
    control_msgs 6.3's: `FollowJointTrajectory.action`)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for name in ("JointTolerance", "JointComponentTolerance"):
        types |= get_types_from_msg((UPSTREAM / "control_msgs" / "msg" / f"{name}.msg").read_text(), f"control_msgs/msg/{name}")
    store.register(types)
    text = (UPSTREAM / "control_msgs" / "action" / version).read_text()
    # rosbags would look for the action's own package types under control_msgs/action/
    register_action(store, FJT, re.sub(r"^(Joint\w*Tolerance)", r"control_msgs/msg/\1", text, flags=re.MULTILINE))
    return store


def move_typestore() -> Any:
    """rosbags' codec taught mason's Move action from the .action and .msg files a ROS 2 workspace
    would build mason_msgs from."""
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg((MSGS / "mason_msgs" / "MotionStatus.msg").read_text(), "mason_msgs/msg/MotionStatus"))
    text = (MSGS / "mason_msgs" / "Move.action").read_text()
    register_action(store, MOVE, re.sub(r"^MotionStatus", "mason_msgs/msg/MotionStatus", text, flags=re.MULTILINE))
    return store


class RosActionClient:
    """An action client from the wire format: queries with rmw_zenoh's attachment."""

    def __init__(self, session: zenoh.Session, tokens: list[list[str]], action: str, store: Any = None):
        self.session, self.store, self.sn = session, store or action_typestore(), 0
        self.keys, self.others = {}, {}
        for t in tokens:
            if t[5] in ("SS", "MP") and name(t[9]).startswith(action + "/_action/"):
                entity = name(t[9]).rsplit("/", 1)[1]
                key = (f"{DOMAIN}/{name(t[9])[1:]}/{t[10]}/{t[11]}", t)
                # a second feedback publisher: another version's type (control_msgs 6.3's for FJT)
                if entity == "feedback" and t[11] != FJT_HASHES["feedback"] and action.endswith("trajectory"):
                    self.others[entity] = key
                else:
                    self.keys[entity] = key
        self.gid = bytes(16 * [7])

    def call(self, entity: str, request: Any, typename: str, reply_type: str, timeout_s: float = 10.0) -> Any:
        self.sn += 1
        replies = self.session.get(self.keys[entity][0], payload=bytes(self.store.serialize_cdr(request, typename)),
                                   attachment=struct.pack("<qqB16s", self.sn, time.time_ns(), 16, self.gid),
                                   target=zenoh.QueryTarget.ALL_COMPLETE, timeout=timeout_s)
        for r in replies:
            assert r.ok is not None, r.err
            sn, _, _, gid = struct.unpack("<qqB16s", r.ok.attachment.to_bytes())
            assert (sn, gid) == (self.sn, self.gid), "the reply echoes the request's number and the client's GID"
            return self.store.deserialize_cdr(r.ok.payload.to_bytes(), reply_type)
        raise AssertionError(f"no reply on {entity}")

    def goal(self, uuid: bytes, positions: list[list[float]], times_s: list[float], names: list[str]) -> Any:
        T = self.store.types
        dur = lambda t: T["builtin_interfaces/msg/Duration"](sec=int(t), nanosec=round((t % 1) * 1e9))  # noqa: E731
        import numpy as np
        points = [T["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=np.array(p, float), velocities=np.zeros(len(p)), accelerations=np.zeros(len(p)),
            effort=np.zeros(0), time_from_start=dur(t)) for p, t in zip(positions, times_s)]
        header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="")
        trajectory = T["trajectory_msgs/msg/JointTrajectory"](header=header, joint_names=names, points=points)
        multi = T["trajectory_msgs/msg/MultiDOFJointTrajectory"](header=header, joint_names=[], points=[])
        goal = T[f"{FJT}_Goal"](trajectory=trajectory, multi_dof_trajectory=multi, path_tolerance=[],
                                 component_path_tolerance=[], goal_tolerance=[], component_goal_tolerance=[],
                                 goal_time_tolerance=dur(0.0))
        return T[f"{FJT}_SendGoal_Request"](goal_id=T["unique_identifier_msgs/msg/UUID"](
            uuid=np.frombuffer(uuid, np.uint8).copy()), goal=goal)


def joint_state_now(ros: zenoh.Session) -> Any:
    store = get_typestore(Stores.ROS2_JAZZY)
    got: list[Any] = []
    sub = ros.declare_subscriber(f"{DOMAIN}/joint_states/sensor_msgs::msg::dds_::JointState_/{JOINT_STATE_HASH}",
                                 lambda s: got.append(store.deserialize_cdr(s.payload.to_bytes(), "sensor_msgs/msg/JointState")))
    wait_until(lambda: got, 10, "a joint state")
    sub.undeclare()
    return got[-1]


def test_follow_joint_trajectory_from_a_ros2_client(ros: zenoh.Session) -> None:
    import numpy as np
    tokens = graph_when(ros, "controller", *ACTION_ENTITIES)
    client = RosActionClient(ros, tokens, "/controller/follow_joint_trajectory")
    assert set(client.keys) == set(FJT_HASHES), client.keys
    for entity, h in FJT_HASHES.items():
        _, token = client.keys[entity]
        assert token[8] == "controller" and token[11] == h, (entity, token)
    assert client.keys["status"][1][12] == ":1:,1:,:,:,,", "status is reliable, transient local, depth 1"
    assert client.keys["send_goal"][1][10] == "control_msgs::action::dds_::FollowJointTrajectory_SendGoal_"
    js = joint_state_now(ros)
    names, q0 = list(js.name), np.array(js.position)
    q1 = q0.copy()
    q1[0] += 0.3
    feedback: list[Any] = []
    fb_sub = ros.declare_subscriber(client.keys["feedback"][0], lambda s: feedback.append(
        client.store.deserialize_cdr(s.payload.to_bytes(), f"{FJT}_FeedbackMessage")))
    # what a Kilted or Rolling client (control_msgs >= 6.3) subscribes to: the feedback with its index
    newer_store = action_typestore("FollowJointTrajectory.action")
    newer: list[Any] = []
    newer_sub = ros.declare_subscriber(client.others["feedback"][0], lambda s: newer.append(
        newer_store.deserialize_cdr(s.payload.to_bytes(), f"{FJT}_FeedbackMessage")))
    uuid = bytes(range(16))
    resp = client.call("send_goal", client.goal(uuid, [q0.tolist(), q1.tolist()], [0.0, 1.0], names),
                       f"{FJT}_SendGoal_Request", f"{FJT}_SendGoal_Response")
    assert resp.accepted
    T = client.store.types
    request = T[f"{FJT}_GetResult_Request"](goal_id=T["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(uuid, np.uint8).copy()))
    result = client.call("get_result", request, f"{FJT}_GetResult_Request", f"{FJT}_GetResult_Response", 60.0)
    assert result.status == 4 and result.result.error_code == 0, result   # SUCCEEDED, SUCCESSFUL
    fb_sub.undeclare()
    newer_sub.undeclare()
    ours = [f for f in feedback if bytes(f.goal_id.uuid) == uuid]
    assert len(ours) >= 10 and list(ours[-1].feedback.joint_names) == names
    assert abs(ours[-1].feedback.desired.positions[0] - q1[0]) < 0.05
    indexed = [f.feedback for f in newer if bytes(f.goal_id.uuid) == uuid]
    assert len(indexed) == len(ours) and [f.actual.positions[0] for f in indexed] == \
        [f.feedback.actual.positions[0] for f in ours]
    assert {f.index for f in indexed} == {1}, "both points given: the arm heads for the second one throughout"
    assert abs(joint_state_now(ros).position[0] - q1[0]) < 0.03, "the arm went where the goal said"
    # a late joiner gets the goal's state from the transient-local status topic
    late: list[Any] = []
    sub = zenoh.ext.declare_advanced_subscriber(ros, client.keys["status"][0], lambda s: late.append(
        client.store.deserialize_cdr(s.payload.to_bytes(), "action_msgs/msg/GoalStatusArray")),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1))
    wait_until(lambda: late, 10, "the status history")
    sub.undeclare()
    assert [(bytes(s.goal_info.goal_id.uuid), s.status) for s in late[-1].status_list if bytes(s.goal_info.goal_id.uuid) == uuid] \
        == [(uuid, 4)]


def test_a_goal_outside_the_limits_is_refused_with_the_reason(ros: zenoh.Session) -> None:
    import numpy as np
    tokens = graph_when(ros, "controller", "/controller/status", *ACTION_ENTITIES)
    client = RosActionClient(ros, tokens, "/controller/follow_joint_trajectory")
    store = get_typestore(Stores.ROS2_JAZZY)
    for t in ("TrajectoryStatus",):
        store.register(get_types_from_msg((MSGS / "mason_msgs" / f"{t}.msg").read_text(), f"mason_msgs/msg/{t}"))
    (status_pub,) = endpoints(tokens, "MP", "/controller/status")
    statuses: list[Any] = []
    sub = ros.declare_subscriber(f"{DOMAIN}/controller/status/{status_pub[10]}/{status_pub[11]}", lambda s: statuses.append(
        store.deserialize_cdr(s.payload.to_bytes(), "mason_msgs/msg/TrajectoryStatus")))
    js = joint_state_now(ros)
    q_bad = np.array(js.position)
    q_bad[2] = 3.0   # elbow_pitch far outside its limits
    uuid = bytes(range(100, 116))
    resp = client.call("send_goal", client.goal(uuid, [list(js.position), q_bad.tolist()], [0.0, 1.0], list(js.name)),
                       f"{FJT}_SendGoal_Request", f"{FJT}_SendGoal_Response")
    assert not resp.accepted
    why = wait_until(lambda: [s for s in statuses if s.goal_id == uuid.hex()], 10, "the refusal on /controller/status")[0]
    sub.undeclare()
    assert why.state == 4 and "elbow_pitch" in why.message and why.error_code == -1, why


def test_a_move_goal_from_a_ros2_action_client_is_carried_out_and_a_bad_one_refused(ros: zenoh.Session) -> None:
    import numpy as np
    entities = [f"/planner/move/_action/{e}" for e in FJT_HASHES]
    tokens = graph_when(ros, "planner", "/planner/status", *entities)
    client = RosActionClient(ros, tokens, "/planner/move", move_typestore())
    assert client.keys["send_goal"][1][10] == "mason_msgs::action::dds_::Move_SendGoal_"
    T = client.store.types
    (status_pub,) = endpoints(tokens, "MP", "/planner/status")
    record: list[Any] = []
    sub = ros.declare_subscriber(f"{DOMAIN}/planner/status/{status_pub[10]}/{status_pub[11]}", lambda s: record.append(
        client.store.deserialize_cdr(s.payload.to_bytes(), "mason_msgs/msg/MotionStatus")))
    feedback: list[Any] = []
    fb_sub = ros.declare_subscriber(client.keys["feedback"][0], lambda s: feedback.append(
        client.store.deserialize_cdr(s.payload.to_bytes(), f"{MOVE}_FeedbackMessage")))

    def request(uuid: bytes, sequence: str) -> Any:
        return T[f"{MOVE}_SendGoal_Request"](
            goal_id=T["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(uuid, np.uint8).copy()),
            goal=T[f"{MOVE}_Goal"](profile="time", joint_names=[], waypoints=[], named_sequence=sequence))

    bad = bytes(range(200, 216))
    assert not client.call("send_goal", request(bad, "nope"), f"{MOVE}_SendGoal_Request", f"{MOVE}_SendGoal_Response").accepted
    why = wait_until(lambda: [s for s in record if s.goal_id == bad.hex()], 10, "the refusal on /planner/status")[0]
    assert why.state == 4 and "unknown sequence 'nope'" in why.message, why   # REJECTED, with the reason
    uuid = bytes(range(32, 48))
    assert client.call("send_goal", request(uuid, "nod"), f"{MOVE}_SendGoal_Request", f"{MOVE}_SendGoal_Response").accepted
    get = T[f"{MOVE}_GetResult_Request"](goal_id=T["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(uuid, np.uint8).copy()))
    result = client.call("get_result", get, f"{MOVE}_GetResult_Request", f"{MOVE}_GetResult_Response", 120.0)
    sub.undeclare()
    fb_sub.undeclare()
    assert result.status == 4, result   # action_msgs' SUCCEEDED
    assert result.result.status.state == 2 and result.result.status.goal_id == uuid.hex(), result.result
    ours = [f.feedback.status for f in feedback if bytes(f.goal_id.uuid) == uuid]
    assert [s.state for s in ours][:2] == [0, 1] and ours[-1].segment_count == 2, ours   # ACCEPTED, ACTIVE ...


def test_a_trajectory_outside_a_goal_is_refused_and_counted(ros: zenoh.Session) -> None:
    """A copy of a trajectory published on /planner/trajectory (a replay, a stray node) never runs."""
    import numpy as np
    js = joint_state_now(ros)
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    q1 = np.array(js.position)
    q1[0] += 0.4
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="")
    points = [T["trajectory_msgs/msg/JointTrajectoryPoint"](positions=np.array(q, float), velocities=np.zeros(6),
                                                             accelerations=np.zeros(0), effort=np.zeros(0),
                                                             time_from_start=T["builtin_interfaces/msg/Duration"](sec=t, nanosec=0))
              for q, t in ((js.position, 0), (q1, 1))]
    traj = T["trajectory_msgs/msg/JointTrajectory"](header=header, joint_names=list(js.name), points=points)
    (sub_token,) = [t for t in endpoints(graph_when(ros, "controller", "/planner/trajectory"), "MS",
                                         "/planner/trajectory") if t[8] == "controller"]
    pub = ros.declare_publisher(f"{DOMAIN}/planner/trajectory/{sub_token[10]}/{sub_token[11]}")
    wait_until(lambda: pub.matching_status.matching, 10, "the controller's subscription")
    for k in range(3):
        pub.put(bytes(store.serialize_cdr(traj, "trajectory_msgs/msg/JointTrajectory")),
                attachment=struct.pack("<qqB16s", k + 1, time.time_ns(), 16, bytes(16)))
    diag: list[Any] = []
    (dpub,) = [t for t in endpoints(graph_when(ros, "controller", "/diagnostics"), "MP", "/diagnostics")
               if t[8] == "controller"]
    dsub = ros.declare_subscriber(f"{DOMAIN}/diagnostics/{dpub[10]}/{dpub[11]}", lambda s: diag.append(
        store.deserialize_cdr(s.payload.to_bytes(), "diagnostic_msgs/msg/DiagnosticArray")))

    def refused() -> int:
        for d in diag:
            for st in d.status:
                if st.name == "controller":
                    return int({kv.key: kv.value for kv in st.values}["trajectories_refused_not_goals"])
        return 0

    assert wait_until(lambda: refused() >= 3, 10, "the controller's count of refused trajectories")
    # all three taken and refused: had one been followed, the arm would be on its way by now
    assert abs(joint_state_now(ros).position[0] - js.position[0]) < 0.01, "the arm did not move"
    dsub.undeclare()


def latched(ros: zenoh.Session, token: list[str], typename: str) -> Any:
    """What a transient-local ROS 2 subscription that joins now receives first: the publisher's cache."""
    store = get_typestore(Stores.ROS2_JAZZY)
    got: list[Any] = []
    sub = zenoh.ext.declare_advanced_subscriber(
        ros, f"{DOMAIN}/{name(token[9])[1:]}/{token[10]}/{token[11]}",
        lambda s: got.append(store.deserialize_cdr(s.payload.to_bytes(), typename)),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1))
    wait_until(lambda: got, 10, f"the history of {name(token[9])}")
    sub.undeclare()
    return got[-1]


def test_rviz2_gets_the_robot_description_and_the_transforms(ros: zenoh.Session, system: Launcher) -> None:
    tokens = graph_when(ros, "state_publisher", "/tf", "/tf_static", "/robot_description")
    (desc,) = endpoints(tokens, "MP", "/robot_description")
    (static,) = endpoints(tokens, "MP", "/tf_static")
    assert desc[12] == static[12] == ":1:,1:,:,:,,", "transient local, depth 1, as robot_state_publisher offers them"
    assert latched(ros, desc, "std_msgs/msg/String").data == system.cfg.robot.urdf_path.read_text()
    fixed = {t.child_frame_id: t.header.frame_id for t in latched(ros, static, "tf2_msgs/msg/TFMessage").transforms}
    assert fixed == {"base_link": "world", "gripper_guide_link": "wrist_2_link", "tool_link": "gripper_guide_link"}
    store = get_typestore(Stores.ROS2_JAZZY)
    (tf,) = endpoints(tokens, "MP", "/tf")
    got: list[Any] = []
    sub = ros.declare_subscriber(f"{DOMAIN}/tf/{tf[10]}/{tf[11]}", lambda s: got.append(
        store.deserialize_cdr(s.payload.to_bytes(), "tf2_msgs/msg/TFMessage")))
    # in lockstep the sim steps only while commanded: give the arm a move so time runs
    client = RosActionClient(ros, graph_when(ros, "controller", *ACTION_ENTITIES), "/controller/follow_joint_trajectory")
    js = joint_state_now(ros)
    q1 = list(js.position)
    q1[0] -= 0.2
    assert client.call("send_goal", client.goal(bytes(range(50, 66)), [list(js.position), q1], [0.0, 1.0], list(js.name)),
                       f"{FJT}_SendGoal_Request", f"{FJT}_SendGoal_Response").accepted
    wait_until(lambda: len(got) >= 20, 20, "20 /tf messages")
    sub.undeclare()
    frames = {(t.header.frame_id, t.child_frame_id) for m in got for t in m.transforms}
    assert frames == {("base_link", "shoulder_link"), ("shoulder_link", "bicep_link"), ("bicep_link", "forearm_link"),
                      ("forearm_link", "wrist_1_link"), ("wrist_1_link", "wrist_2_link"),
                      ("gripper_guide_link", "gripper_finger_left_link"),
                      ("gripper_guide_link", "gripper_finger_right_link")}, frames
    stamps = [m.transforms[0].header.stamp.sec * 10**9 + m.transforms[0].header.stamp.nanosec for m in got]
    steps = np.diff(sorted(set(stamps)))
    assert steps.size and steps.min() >= 19_000_000, "at most 50 Hz of simulated time"


def test_estop_says_which_nodes_heard_it(system: Launcher) -> None:
    run = subprocess.run([sys.executable, "-m", "tools.estop", "--config", system.config_path, "--reset"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "reset (heard by " in run.stdout and "/sim" in run.stdout and "/controller" in run.stdout, run.stdout


def test_estop_with_nothing_running_says_so(tmp_path: Path, services: Any) -> None:
    """A router and no node: the e-stop reached nobody (without a router it says it cannot reach
    one: tests/test_tools_without_a_bus.py)."""
    cfg = write_config(tmp_path, {"bus": {"wait_timeout_s": 2.0}})
    services("router", cfg).wait_output("router listening")
    run = subprocess.run([sys.executable, "-m", "tools.estop", "--config", str(cfg)],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and "nothing on the bus subscribes" in run.stdout and "sim" in run.stdout, run.stdout


STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"   # rmw_zenoh's design.md


def test_the_recorder_records_another_nodes_topic_and_lists_what_it_skips(ros: zenoh.Session,
                                                                         system: Launcher) -> None:
    """Last in this module: it stops the system to read the recording."""
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    talker = ros.declare_publisher(f"{DOMAIN}/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
    odd = ros.declare_publisher(f"{DOMAIN}/imu/sensor_msgs::msg::dds_::Imu_/RIHS01_{'ab' * 32}")
    zid = str(ros.info.zid())
    tokens = [ros.liveliness().declare_token(t) for t in (
        f"@ros2_lv/{DOMAIN}/{zid}/0/0/NN/%/%/talker",
        f"@ros2_lv/{DOMAIN}/{zid}/0/1/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,",
        f"@ros2_lv/{DOMAIN}/{zid}/0/2/MP/%/%/talker/%imu/sensor_msgs::msg::dds_::Imu_/RIHS01_{'ab' * 32}/::,10:,:,:,,")]
    # the recorder joins the topic: `ros2 topic info /chatter` lists it among the subscriptions
    wait_until(lambda: any(t[5] == "MS" and t[8] == "recorder" and name(t[9]) == "/chatter" for t in graph(ros)), 10,
               "the recorder's subscription to /chatter")
    written = [0]   # the recorder's own count of /chatter messages written (its diagnostics)

    def on_recorder_diag(s: Any) -> None:
        for st in store.deserialize_cdr(s.payload.to_bytes(), "diagnostic_msgs/msg/DiagnosticArray").status:
            if st.name == "recorder":
                written[0] = max(written[0], int({kv.key: kv.value for kv in st.values}.get("written chatter", 0)))

    (rpub,) = [t for t in endpoints(graph_when(ros, "recorder", "/diagnostics"), "MP", "/diagnostics")
               if t[8] == "recorder"]
    rsub = ros.declare_subscriber(f"{DOMAIN}/diagnostics/{rpub[10]}/{rpub[11]}", on_recorder_diag)
    for k, text in enumerate(("hello", "from", "ros 2")):
        # /imu first: one session, one lane, so the recorder has it before the /chatter message after it
        odd.put(b"\x00\x01\x00\x00", attachment=struct.pack("<qqB16s", k + 1, time.time_ns(), 16, bytes(range(16))))
        talker.put(bytes(store.serialize_cdr(T["std_msgs/msg/String"](data=text), "std_msgs/msg/String")),
                   attachment=struct.pack("<qqB16s", k + 1, time.time_ns(), 16, bytes(16)))
    wait_until(lambda: written[0] >= 3, 10, "the recorder's diagnostics to count the 3 /chatter messages written")
    rsub.undeclare()
    system.stop()
    del tokens
    from mcap.reader import make_reader
    with open(system.recording_path, "rb") as f:
        reader = make_reader(f)
        got = [(s.name, store.deserialize_cdr(m.data, "std_msgs/msg/String").data)
               for s, c, m in reader.iter_messages(topics=["/chatter"])]
        skipped = {m.name: m.metadata for m in reader.iter_metadata()}["mason.skipped"]
    assert got == [("std_msgs/msg/String", t) for t in ("hello", "from", "ros 2")]
    assert skipped["/imu"].startswith("3 messages: no definition of sensor_msgs/msg/Imu"), skipped
    info = subprocess.run([sys.executable, "-m", "tools.mcapinfo", str(system.recording_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert "not recorded" in info.stdout and "/imu" in info.stdout and "no definition of sensor_msgs/msg/Imu" in info.stdout
