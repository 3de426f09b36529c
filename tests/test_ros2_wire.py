"""rmw_zenoh's wire format without ROS 2: type hashes against published values, mason's standard
types against their upstream definitions, keys, graph tokens, QoS strings and attachments against
rmw_zenoh's examples and zenoh's own serializer.

The upstream definitions are in tests/upstream_interfaces (SOURCES.md names where each comes from);
KNOWN_HASHES.md there names where each expected hash below was published.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import zenoh
import zenoh.ext

from shared import messages, nodes, rmw, rosidl, topics
from shared import messages as m
from shared.config import ROOT
from shared.rosidl import InterfaceError, Library

UPSTREAM = Library([Path(__file__).parent / "upstream_interfaces"])

# (type, hash): rmw_zenoh docs/design.md (String, AddTwoInts); JointState as rmw_zenoh keys show it;
# the services' and actions' parts from the type description JSON files rosidl ships in Jazzy,
# Kilted and Lyrical (quoted in KNOWN_HASHES.md)
GOLDEN = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "example_interfaces/srv/AddTwoInts": "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a",
    "sensor_msgs/msg/JointState": "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "example_interfaces/srv/AddTwoInts_Event":
        "RIHS01_32c1d140259c71e5c355115942bcb31df98b4330e4d906b1b75ccb1c9b3ce6c8",
    "service_msgs/msg/ServiceEventInfo": "RIHS01_41bcbbe07a75c9b52bc96bfd5c24d7f0fc0a08c0cb7921b3373c5732345a6f45",
    "example_interfaces/action/Fibonacci": "RIHS01_9508051da1ea4658de144b09bd0690ff3de52104683d847aed764d2915906f51",
    "example_interfaces/action/Fibonacci_Goal":
        "RIHS01_226cb437e4355dcd3e914f930382a3b0cc1da81545bd319ed554e95a03255f51",
    "example_interfaces/action/Fibonacci_SendGoal":
        "RIHS01_d1a57fb2a4afe8c21e34fb10db206f16ce6729b28531141472df92277c55b557",
    "example_interfaces/action/Fibonacci_SendGoal_Event":
        "RIHS01_d5e5b312dbf847307b0e876c2ecc9d80258e95b0d17f8f7bfc581c4a29c83484",
    "example_interfaces/action/Fibonacci_GetResult":
        "RIHS01_1b0de0d5d29dc955d92f546706568428632771db13ec84c15ec1c1a59f424a57",
    "example_interfaces/action/Fibonacci_GetResult_Event":
        "RIHS01_ac4e9cdb954c2e192c9f0753d46f59ab6f0101d5fb5b9542fd8ab2906e40c4d9",
}


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_type_hashes_reproduce_the_published_values(name: str) -> None:
    assert UPSTREAM.type_hash(name) == GOLDEN[name]


def standard_types() -> list[str]:
    """Every type under shared/msgs that is not mason's own, as "pkg/msg/T"."""
    return sorted(f"{p.parent.name}/msg/{p.stem}" for p in rosidl.MSG_ROOT.glob("*/*.msg")
                  if p.parent.name != "mason_msgs")


@pytest.mark.parametrize("name", standard_types())
def test_mason_standard_types_are_the_upstream_ones_field_for_field(name: str) -> None:
    ours, theirs = rosidl.LIBRARY.struct(name), UPSTREAM.struct(name)
    assert ours.fields == theirs.fields
    assert ours.constants == theirs.constants
    assert rosidl.LIBRARY.type_hash(name) == UPSTREAM.type_hash(name)


def test_every_topic_type_has_a_hash_and_standard_ones_equal_a_ros_nodes() -> None:
    for topic in topics.ALL + topics.WALL + topics.ROS + topics.MOBILE:
        h = topic.type_hash
        assert h.startswith("RIHS01_") and len(h) == len("RIHS01_") + 64, topic
        if not topic.type_name.startswith("mason_msgs/"):
            assert h == UPSTREAM.type_hash(topic.type_name), topic
    assert topics.JOINT_STATES.type_hash == GOLDEN["sensor_msgs/msg/JointState"]


def test_the_parser_reads_every_field_form() -> None:
    s = rosidl.parse_struct("int32 A=1\nstring<=8 name  # c\nfloat64[3] xyz\nuint8[<=4] few 0\n"
                            "Other[] more\ngeometry_msgs/Vector3 v\nstring s \"a # not a comment\"\n", "pkg/msg/T")
    assert [(f.name, f.type_id(), f.capacity, f.string_capacity, f.base) for f in s.fields] == [
        ("name", 21, 0, 8, "string"), ("xyz", 11 + 48, 3, 0, "float64"), ("few", 3 + 96, 4, 0, "uint8"),
        ("more", 1 + 144, 0, 0, "pkg/msg/Other"), ("v", 1, 0, 0, "geometry_msgs/msg/Vector3"), ("s", 17, 0, 0, "string")]
    assert s.constants == (rosidl.Constant("A", "int32", "1"),)
    empty = rosidl.parse_struct("# nothing\n", "std_msgs/msg/Empty")
    assert [f.name for f in empty.fields] == ["structure_needs_at_least_one_member"]


@pytest.mark.parametrize("text, error", [
    ("int32", "cannot parse"), ("float64<=3 x", "only strings take a bound"),
    ("float64[] X=1", "must be of a primitive"),
])
def test_bad_definitions_are_refused_with_the_line(text: str, error: str) -> None:
    with pytest.raises(InterfaceError, match=error):
        rosidl.parse_struct(text, "pkg/msg/T")


def test_unknown_types_and_names_are_refused_clearly() -> None:
    with pytest.raises(InterfaceError, match="no definition of nope_msgs/msg/X"):
        rosidl.LIBRARY.type_hash("nope_msgs/msg/X")
    with pytest.raises(InterfaceError, match="not a full interface name"):
        rosidl.LIBRARY.type_hash("sensor_msgs/JointState")
    with pytest.raises(InterfaceError, match="expected 2 sections"):
        rosidl.parse_interface("int32 a\n", "pkg/srv/S")


# --- keys, tokens, attachments -------------------------------------------------------------------

STRING_HASH = GOLDEN["std_msgs/msg/String"]


def test_data_keys_are_rmw_zenohs() -> None:
    assert rmw.data_key(0, "/joint_states", "sensor_msgs/msg/JointState", GOLDEN["sensor_msgs/msg/JointState"]) == (
        "0/joint_states/sensor_msgs::msg::dds_::JointState_/" + GOLDEN["sensor_msgs/msg/JointState"])
    # design.md: "the topic name ... stripped of its leading slash", nested names keep theirs
    key = rmw.data_key(2, "/robot1/chatter", "std_msgs/msg/String", STRING_HASH)
    assert key == f"2/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rmw.parse_data_key(key) == rmw.DataKey(2, "/robot1/chatter", "std_msgs/msg/String", STRING_HASH)
    assert rmw.dds_type_name("example_interfaces/srv/AddTwoInts") == "example_interfaces::srv::dds_::AddTwoInts_"
    for bad in ("mason/joint_states", "0/x/std_msgs::msg::String_/RIHS01_00", "0/x/y"):
        with pytest.raises(rmw.WireError):
            rmw.parse_data_key(bad)


def test_graph_tokens_are_rmw_zenohs() -> None:
    # the subscription token of rmw_zenoh's docs/design.md, built and parsed back
    zid = "aac3178e146ba6f1fc6e6a4085e77f21"
    listener = rmw.Entity(2, zid, 0, 10, rmw.SUBSCRIPTION, "", "listener", name="/chatter",
                          type_name="std_msgs/msg/String", type_hash=STRING_HASH, qos=rmw.Qos(depth=10))
    token = f"@ros2_lv/2/{zid}/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,"
    assert listener.token() == token
    assert rmw.parse_token(token) == listener
    node = rmw.Entity(2, zid, 0, 0, rmw.NODE, "/robot1", "talker")
    assert node.token() == f"@ros2_lv/2/{zid}/0/0/NN/%/%robot1/talker"
    assert rmw.parse_token(node.token()) == node
    for bad in ("@ros2_lv/2/z/0/0/XX/%/%/n", "mason/alive/sim", "@ros2_lv/2/z/a/0/NN/%/%/n", token + "/extra"):
        with pytest.raises(rmw.WireError):
            rmw.parse_token(bad)


def test_graph_key_expressions_select_a_namespace_and_a_node() -> None:
    assert rmw.graph_key(0, "", kind=rmw.NODE) == "@ros2_lv/0/*/*/*/NN/*/%/*"
    assert rmw.graph_key(3, "/cell1", node="sim") == "@ros2_lv/3/*/*/*/*/*/%cell1/sim/**"


def test_attachment_bytes_are_zenohs_serialization() -> None:
    gid = bytes(range(16))
    ours = rmw.attachment(7, 1_700_000_000_123_456_789, gid)
    theirs = zenoh.ext.z_serialize((zenoh.ext.Int64(7), zenoh.ext.Int64(1_700_000_000_123_456_789), gid)).to_bytes()
    assert ours == theirs and len(ours) == 33
    assert rmw.parse_attachment(ours) == rmw.Attachment(7, 1_700_000_000_123_456_789, gid)
    sn, ts, got = zenoh.ext.z_deserialize(tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], zenoh.ZBytes(ours))
    assert (int(sn), int(ts), got) == (7, 1_700_000_000_123_456_789, gid)
    for bad in (ours[:-1], ours[:16] + b"\x0f" + ours[17:] + b"\x00"):
        with pytest.raises(rmw.WireError):
            rmw.parse_attachment(bad)


@pytest.mark.parametrize("name, expected", [("", ""), ("/", ""), ("/mason", "/mason"), ("/cell_1/arm/", "/cell_1/arm")])
def test_namespaces(name: str, expected: str) -> None:
    assert rmw.check_namespace(name) == expected


@pytest.mark.parametrize("name", ["mason", "/1cell", "/a b", "/a//b", "/a-b"])
def test_bad_namespaces_are_refused(name: str) -> None:
    with pytest.raises(rmw.WireError):
        rmw.check_namespace(name)


def test_the_table_of_services_covers_every_topic_and_the_access_control() -> None:
    from shared import security
    published = {t for n in nodes.NODES for t in n.publishes} | set(nodes.TOOLS_PUBLISH)
    every = set(topics.ALL + topics.WALL + topics.ROS + topics.MOBILE)
    assert published == every, "a topic nobody publishes, or one outside the table"
    for n in nodes.NODES:
        assert security.PUBLISH[n.name] == n.publishes
        assert set(n.subscribes) <= every
    assert messages.JointState.__msgtype__ == "sensor_msgs/JointState"
    from tools import cli
    assert all(cli.COMMANDS[n.name].module == f"{n.module}.__main__" for n in nodes.NODES), "mason <service>"


@pytest.mark.parametrize("qos, chunk", [
    (rmw.Qos(depth=10), "::,10:,:,:,,"),                        # rmw_qos_profile_default
    (rmw.LATCHED_QOS, ":1:,1:,:,:,,"),                          # robot_state_publisher's /robot_description
    (rmw.STREAM_QOS, "::2,:,:,:,,"),                            # keep all: no depth
    (rmw.Qos(reliability="best_effort"), "2::,10:,:,:,,"),
    (rmw.Qos(depth=42), "::,:,:,:,,"),                          # rmw_zenoh's default depth is left out
])
def test_qos_chunks_are_rmw_zenohs(qos: rmw.Qos, chunk: str) -> None:
    assert qos.token() == chunk
    assert rmw.Qos.parse(chunk) == qos


def test_the_gid_is_xxh3_of_the_token() -> None:
    # rmw_zenoh: the 128-bit XXH3 of the entity's token, low 64 bits first
    e = rmw.Entity(0, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 3, rmw.PUBLISHER, "", "sim", name="/joint_states",
                   type_name="sensor_msgs/msg/JointState", type_hash=GOLDEN["sensor_msgs/msg/JointState"],
                   qos=rmw.STREAM_QOS)
    import xxhash
    h = xxhash.xxh3_128(e.token().encode())
    assert e.gid == h.intdigest().to_bytes(16, "little")
    assert e.gid[:8] == h.digest()[8:][::-1]   # digest() is big-endian: its low half, reversed


# control_msgs 5.x (Jazzy), from the type description rosidl generated for it (KNOWN_HASHES.md);
# control_msgs >= 6.3 (Kilted, Rolling) adds two feedback fields, so its hashes differ
JAZZY_FOLLOW_JOINT_TRAJECTORY = {
    "": "RIHS01_738ebcb7a2d7cfa42f9f1001cc99ce3a4383d1cfe508015d9be8485e4b1c66f6",
    "_Goal": "RIHS01_8a9060704b269608f5a340934cc26e66869dd14bdac29e2e7fd9ec8b9882d205",
    "_SendGoal": "RIHS01_b13789dddc325a7a962825c45e28c77d37237ec129dd0c34dc5994562938c57f",
    "_GetResult": "RIHS01_e3ceb38e3e1867c8dc0f46014df26e90eb93422f27e9e97f936e07f94be4bc8b",
    "_FeedbackMessage": "RIHS01_80398fcb9674a79081a9906e2ccf0c804dd7cb15e22e362e606ee87186beab71",
    "_GetResult_Event": "RIHS01_43161a489e52daaa5bbc2fa74f73f1804d099574fcf8f819170807d75472662a",
}


def test_follow_joint_trajectory_hashes_reproduce_jazzys(tmp_path: Path) -> None:
    import shutil
    root = tmp_path / "share"
    shutil.copytree(Path(__file__).parent / "upstream_interfaces", root)
    action = root / "control_msgs" / "action"
    (action / "FollowJointTrajectory.action").write_text((action / "FollowJointTrajectory.jazzy.action").read_text())
    jazzy = Library([root])
    for suffix, expected in JAZZY_FOLLOW_JOINT_TRAJECTORY.items():
        assert jazzy.type_hash(f"control_msgs/action/FollowJointTrajectory{suffix}") == expected, suffix
    # control_msgs >= 6.3 (Kilted, Rolling): the goal's services keep their hashes, only the feedback
    # message's changes, so such a client sends goals and gets results but hears no feedback
    for suffix in ("_SendGoal", "_GetResult"):
        assert UPSTREAM.type_hash(f"control_msgs/action/FollowJointTrajectory{suffix}") == \
            JAZZY_FOLLOW_JOINT_TRAJECTORY[suffix], suffix
    newer = UPSTREAM.type_hash("control_msgs/action/FollowJointTrajectory_FeedbackMessage")
    assert newer != JAZZY_FOLLOW_JOINT_TRAJECTORY["_FeedbackMessage"]
    # ... and the controller publishes that feedback too, from an unchanged copy of the newer file
    copy = ROOT / "shared" / "msgs_control_msgs_6" / "control_msgs" / "FollowJointTrajectory.action"
    assert copy.read_bytes() == (Path(__file__).parent / "upstream_interfaces" / "control_msgs" / "action" /
                                 "FollowJointTrajectory.action").read_bytes()
    jazzy_fb, newer_fb = nodes.FOLLOW_JOINT_TRAJECTORY.feedbacks
    assert (jazzy_fb.key, jazzy_fb.type_hash) == ("controller/follow_joint_trajectory/_action/feedback",
                                                  JAZZY_FOLLOW_JOINT_TRAJECTORY["_FeedbackMessage"])
    assert (newer_fb.key, newer_fb.type_name, newer_fb.type_hash) == (jazzy_fb.key, jazzy_fb.type_name, newer)
    fb = m.FollowJointTrajectoryFeedback6.of(m.FollowJointTrajectoryFeedback(joint_names=["a"]), 3)
    assert m.FollowJointTrajectoryFeedbackMessage6.decode(
        m.FollowJointTrajectoryFeedbackMessage6(m.UUID(), fb).encode()).feedback.index == 3


@pytest.mark.parametrize("name, expected", [
    # `ros2 action info -v` in the ROS 2 documentation's actions tutorial
    ("action_msgs/srv/CancelGoal", "RIHS01_573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a"),
    ("action_msgs/msg/GoalStatusArray", "RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e"),
    # `ros2 topic info -v` of a Jazzy install
    ("trajectory_msgs/msg/JointTrajectory", "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e"),
    ("rosgraph_msgs/msg/Clock", "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564"),
    ("tf2_msgs/msg/TFMessage", "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"),
    ("diagnostic_msgs/msg/DiagnosticArray", "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e"),
    ("builtin_interfaces/msg/Time", "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197"),
])
def test_more_published_hashes(name: str, expected: str) -> None:
    assert UPSTREAM.type_hash(name) == expected


def test_the_readme_carries_the_tables_the_table_of_services_makes() -> None:
    from tools import tables
    text = tables.README.read_text()
    for name in tables.TABLES:
        assert f"<!-- table:{name} -->" in text, name
    assert tables.fill(text) == text, "README tables are stale: run python -m tools.tables"
