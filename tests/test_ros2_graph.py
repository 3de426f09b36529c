"""A running mason system as a ROS 2 node on rmw_zenoh sees it.

The client here is written with plain zenoh-python and nothing but rmw_zenoh's published wire format
(docs/design.md of ros2/rmw_zenoh): it does not import mason's bus, wire or message modules. It finds
mason's nodes and topics from the graph tokens, as `ros2 node list` and `ros2 topic list -t` do,
decodes /joint_states with rosbags' CDR codec, and publishes a goal that mason's planner carries out.
"""

from __future__ import annotations

import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

from shared.config import ROOT
from tests.conftest import wait_until, write_config
from tools.launch import Launcher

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


def name(chunk: str) -> str:
    return "/" if chunk == "%" else chunk.replace("%", "/")


def ros_type(dds: str) -> str:
    pkg, kind, _, t = dds.split("::")
    return f"{pkg}/{kind}/{t[:-1]}"


def node_list(tokens: list[list[str]]) -> list[str]:
    return sorted({f"{name(t[7]).rstrip('/')}/{t[8]}" for t in tokens if t[5] == "NN"})


def topic_list(tokens: list[list[str]]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = defaultdict(set)
    for t in tokens:
        if t[5] in ("MP", "MS"):
            out[name(t[9])].add(ros_type(t[10]))
    return out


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
    print("ros2 node list:\n" + "\n".join(node_list(tokens)) + "\n\nros2 topic list -t:\n" + listing)
    assert topics["/joint_states"] == {"sensor_msgs/msg/JointState"}
    assert topics["/clock"] == {"rosgraph_msgs/msg/Clock"}
    assert topics["/diagnostics"] == {"diagnostic_msgs/msg/DiagnosticArray"}
    assert topics["/controller/command"] == {"mason_msgs/msg/JointCommand"}
    assert topics["/planner/goal"] == {"mason_msgs/msg/MotionGoal"}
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
    (token,) = [t for t in graph(ros) if t[5] == "MP" and name(t[9]) == "/joint_states"]
    assert parsed[0][3] == xxhash.xxh3_128_intdigest("/".join(token).encode()).to_bytes(16, "little")


def test_a_goal_published_by_a_ros2_node_is_carried_out(ros: zenoh.Session) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    for t in ("MotionGoal", "MotionStatus"):
        store.register(get_types_from_msg((MSGS / "mason_msgs" / f"{t}.msg").read_text(), f"mason_msgs/msg/{t}"))
    tokens = graph(ros)
    # the types' hashes as the planner's own endpoint tokens give them
    (goal_sub,) = [t for t in endpoints(tokens, "MS", "/planner/goal") if t[8] == "planner"]
    (status_pub,) = endpoints(tokens, "MP", "/planner/status")
    results: list[Any] = []
    arrived = threading.Event()

    def on_status(s: zenoh.Sample) -> None:
        st = store.deserialize_cdr(s.payload.to_bytes(), "mason_msgs/msg/MotionStatus")
        if st.goal_id == "from-ros" and st.state >= 2:
            results.append(st)
            arrived.set()

    sub = ros.declare_subscriber(f"{DOMAIN}/planner/status/{status_pub[10]}/{status_pub[11]}", on_status)
    pub = ros.declare_publisher(f"{DOMAIN}/planner/goal/{goal_sub[10]}/{goal_sub[11]}")
    wait_until(lambda: pub.matching_status.matching, 10, "the planner's subscription")
    T = store.types
    goal = T["mason_msgs/msg/MotionGoal"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
        goal_id="from-ros", profile="time", joint_names=[], waypoints=[], named_sequence="nod")
    gid = bytes(range(16))
    pub.put(bytes(store.serialize_cdr(goal, "mason_msgs/msg/MotionGoal")),
            attachment=struct.pack("<qqB16s", 1, time.time_ns(), 16, gid))
    assert arrived.wait(120), "no result for the goal"
    sub.undeclare()
    assert results[0].state == 2, results[0].message   # SUCCEEDED


def test_estop_says_which_nodes_heard_it(system: Launcher) -> None:
    run = subprocess.run([sys.executable, "-m", "tools.estop", "--config", system.config_path, "--reset"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "reset (heard by " in run.stdout and "/sim" in run.stdout and "/controller" in run.stdout, run.stdout


def test_estop_with_nothing_running_says_so(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, {"bus": {"wait_timeout_s": 2.0}})
    run = subprocess.run([sys.executable, "-m", "tools.estop", "--config", str(cfg)],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and "nothing on the bus subscribes" in run.stdout and "sim" in run.stdout, run.stdout
