"""`mason view --foxglove`: the channels it offers, its clock, and a live system seen through a client
of Foxglove's WebSocket protocol (the v1 spec, foxglove/ws-protocol docs/spec.md) written here with
`websockets`, its payloads decoded by mcap_ros2's CDR decoder from the advertised schemas."""

from __future__ import annotations

import asyncio
import io
import json
import math
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import xml.etree.ElementTree as ET
from collections.abc import Callable

import pytest
import websockets
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from services.recorder.core import McapRecorder
from shared import config as config_mod
from shared import nodes
from shared.config import ROOT
from shared.messages import (
    Header,
    JointState,
    String,
    TFMessage,
    Time,
    TransformStamped,
)
from tests.conftest import wait_until
from tools.lib.foxglove_live import Forwarder, RunClock, channel_specs, serve

OP_MESSAGE_DATA, OP_TIME = 0x01, 0x02   # server binary opcodes of the v1 spec
# the spec's own name and the one the SDK's server answers to since 0.x (the same protocol,
# renamed; the Foxglove app offers both)
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


def test_every_recorded_topic_is_a_channel_with_the_recordings_schema():
    specs = channel_specs()
    assert [s.key for s in specs] == [t.key for t in nodes.RECORDER.subscribes]
    # the schema names and texts a recording carries, read back from a file the recorder wrote
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    for s in specs:
        rec.write(s.key, b"\x00\x01\x00\x00" + bytes(16), 1)
    rec.finish()
    buf.seek(0)
    summary = make_reader(buf).get_summary()
    recorded = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    for s in specs:
        assert s.topic == "/" + s.key
        assert (s.schema_name, s.schema.encode()) == (recorded[s.topic].name, recorded[s.topic].data)
        assert recorded[s.topic].encoding == "ros2msg"
    by_key = {s.key: s for s in specs}
    assert by_key["robot_description"].latched and by_key["tf_static"].latched
    assert not by_key["tf"].latched and not by_key["joint_states"].latched
    assert by_key["joint_states"].stamp == "first" and by_key["tf"].stamp == "first item"
    assert by_key["robot_description"].stamp == ""


def joint_state(stamp_ns: int) -> bytes:
    return JointState(Header(Time.from_ns(stamp_ns)), ["a"], [0.5], [0.0], [0.0]).encode()


def test_the_clock_follows_the_stamps_and_unstamped_messages_take_the_latest():
    by_key = {s.key: s for s in channel_specs()}
    clock = RunClock()
    description = String("<robot/>").encode()
    assert clock.log_time_ns(by_key["robot_description"], description) == 0   # before any stamp
    assert clock.log_time_ns(by_key["joint_states"], joint_state(2_500_000_000)) == 2_500_000_000
    assert clock.log_time_ns(by_key["robot_description"], description) == 2_500_000_000
    tf = TFMessage([TransformStamped(Header(Time.from_ns(3_000_000_000), "world"), "brick_0")]).encode()
    assert clock.log_time_ns(by_key["tf"], tf) == 3_000_000_000
    # a message stamped zero ("not set") and an empty TFMessage are sent at the clock
    assert clock.log_time_ns(by_key["joint_states"], joint_state(0)) == 3_000_000_000
    assert clock.log_time_ns(by_key["tf"], TFMessage([]).encode()) == 3_000_000_000
    # a late message keeps its own stamp and does not turn the clock back
    assert clock.log_time_ns(by_key["joint_states"], joint_state(1_000_000_000)) == 1_000_000_000
    assert clock.now_ns == 3_000_000_000


def test_a_latched_topic_is_sent_again_to_a_client_that_subscribes_later():
    sent: list[tuple[str, bytes, int]] = []
    specs = [s for s in channel_specs() if s.key in ("robot_description", "joint_states")]
    fwd = Forwarder(specs, lambda k, d, t: sent.append((k, d, t)))
    fwd.payload("joint_states", joint_state(7))
    fwd.payload("robot_description", b"urdf")
    fwd.subscribed("/robot_description")
    fwd.subscribed("/joint_states")   # not latched: nothing again
    fwd.subscribed("/no_such_topic")
    assert sent == [("joint_states", joint_state(7), 7), ("robot_description", b"urdf", 7),
                    ("robot_description", b"urdf", 7)]
    assert fwd.forwarded == 2


def test_the_bus_is_listened_to_for_watched_channels_the_latched_ones_and_the_clock():
    fwd = Forwarder(channel_specs(), lambda k, d, t: None)
    always = {k for k in fwd.specs if fwd.always(k)}
    assert always == {"clock", "robot_description", "tf_static"}
    # the first client of a channel starts the bus subscription, the last one leaving ends it
    assert fwd.subscribed("/joint_states") == "joint_states"
    assert fwd.subscribed("/joint_states") is None
    assert fwd.unsubscribed("/joint_states") is None
    assert fwd.unsubscribed("/joint_states") == "joint_states"
    assert fwd.unsubscribed("/joint_states") is None   # an extra one (a client leaving twice) is ignored
    assert fwd.subscribed("/joint_states") == "joint_states"
    # the always-listened ones are never started or ended by clients
    for topic in ("/clock", "/robot_description", "/tf_static"):
        assert fwd.subscribed(topic) is None and fwd.unsubscribed(topic) is None
    assert fwd.subscribed("/no_such_topic") is None and fwd.unsubscribed("/no_such_topic") is None


def test_a_port_it_cannot_serve_on_is_refused_with_the_reason(capsys):
    cfg = config_mod.load(config_mod.DEFAULT_CONFIG)
    assert serve(cfg, "127.0.0.1", 70000, threading.Event()) == 2
    assert "--port 70000 is not a TCP port" in capsys.readouterr().err
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert serve(cfg, "127.0.0.1", port, threading.Event()) == 2
    err = capsys.readouterr().err
    assert f"cannot serve Foxglove on 127.0.0.1:{port}" in err and "Address already in use" in err


async def watch(port: int, wanted: set[str], enough: Callable[[dict[str, list[tuple[int, bytes]]]], bool],
                timeout_s: float) -> tuple[str, dict, dict[str, dict], dict]:
    """Connect, take serverInfo and the advertised channels, subscribe to `wanted`, and gather
    binary frames (per topic: timestamp, payload) until `enough` of them and the server's clock arrived."""
    # close_timeout: the server answers our close frame by dropping the connection, with no close frame
    # of its own (code 1006); with data in flight websockets waited its default 10 s for one
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, proxy=None,
                                  max_size=None, close_timeout=0.5) as ws:
        info = json.loads(await asyncio.wait_for(ws.recv(), timeout_s))
        channels: dict[str, dict] = {}
        while len(channels) < len(nodes.RECORDER.subscribes):
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout_s))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        sub_topic = {i: t for i, t in enumerate(sorted(wanted), start=1)}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": channels[t]["id"]} for i, t in sub_topic.items()]}))
        got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in wanted}
        times: list[int] = []
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not (times and enough(got)):
            left_s = deadline - loop.time()
            assert left_s > 0, f"not enough within {timeout_s} s: {({t: len(v) for t, v in got.items()})}, {len(times)} times"
            frame = await asyncio.wait_for(ws.recv(), left_s)
            if isinstance(frame, str):
                continue
            if frame[0] == OP_MESSAGE_DATA:
                sub_id, t_ns = struct.unpack_from("<IQ", frame, 1)
                got[sub_topic[sub_id]].append((t_ns, frame[13:]))
            elif frame[0] == OP_TIME:
                times.append(struct.unpack_from("<Q", frame, 1)[0])
        return ws.subprotocol, info, channels, {"messages": got, "times": times}


def enough(got: dict[str, list[tuple[int, bytes]]]) -> bool:
    # the bricks' transforms on /tf are the only ones whose parent is `world` (the URDF's root is on
    # /tf_static), and the arm's come in messages of their own: a byte test to stop on, the
    # assertions decode
    on_tf = {b"world\x00" in data for _, data in got["/tf"]}
    return all(got.values()) and len(got["/joint_states"]) >= 5 and on_tf == {True, False}


@pytest.mark.processes
@pytest.mark.timeout(90)
def test_a_live_system_in_a_foxglove_client(make_config, services):
    # real time (the clock runs without a controller), a wall scene (the sim reports its bricks)
    cfg_path = make_config({"run": {"time_mode": "realtime"}, "bus": {"await_services": []},
                            "recorder": {"required": False}, "sim": {"wall": "shared/config/wall.toml"}})
    cfg = config_mod.load(cfg_path)
    services("router", cfg_path).wait_output("router listening")
    started = [services("sim", cfg_path), services("state_publisher", cfg_path)]
    for s in started:
        s.wait_output("ready:", 30)
    # started last: /robot_description and /tf_static come from the state publisher's cache
    view = subprocess.Popen([sys.executable, "-m", "tools.view", "--foxglove", "--config", str(cfg_path), "--port", "0"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lines.extend, args=(view.stdout,), daemon=True)   # appends line by line
    reader.start()
    try:
        def port() -> int | None:
            assert view.poll() is None, "".join(lines)
            m = re.search(r"ready: Foxglove WebSocket server on ws://127\.0\.0\.1:(\d+), \d+ channels", "".join(lines))
            return int(m[1]) if m else None

        ws_port = wait_until(port, 30, "the view's ready line", lambda: "".join(lines))
        wanted = {"/joint_states", "/tf", "/tf_static", "/robot_description", "/sim/bricks"}
        subprotocol, info, channels, seen = asyncio.run(watch(ws_port, wanted, enough, 20))
    finally:
        view.send_signal(signal.SIGINT)
        try:
            code = view.wait(10)
        except subprocess.TimeoutExpired:
            view.kill()
            raise
    reader.join(5)
    assert code == 0, "".join(lines)

    assert subprotocol in SUBPROTOCOLS
    assert info["op"] == "serverInfo" and "time" in info["capabilities"]
    assert set(channels) == {"/" + t.key for t in nodes.RECORDER.subscribes}
    for t in nodes.RECORDER.subscribes:
        c = channels["/" + t.key]
        assert (c["encoding"], c["schemaEncoding"], c["schemaName"]) == ("cdr", "ros2msg", t.type_name)
    factory = DecoderFactory()

    def decode(topic: str, data: bytes):
        c = channels[topic]
        return factory.decoder_for("cdr", Schema(id=c["id"], name=c["schemaName"], encoding=c["schemaEncoding"],
                                                  data=c["schema"].encode()))(data)

    urdf = cfg.robot.urdf_path.read_text()
    robot = ET.fromstring(urdf)
    links = {e.get("name") for e in robot.iter("link")}
    # the actuated joints: movable and not mimicking another (the gripper's second finger)
    movable = [j.get("name") for j in robot.iter("joint") if j.get("type") != "fixed" and j.find("mimic") is None]
    msgs = seen["messages"]
    for t_ns, data in msgs["/joint_states"]:
        js = decode("/joint_states", data)
        assert list(js.name) == movable
        assert len(js.position) == len(movable) and all(math.isfinite(q) for q in js.position)
        assert t_ns == js.header.stamp.sec * 10**9 + js.header.stamp.nanosec   # the run's clock
    stamps = [t for t, _ in msgs["/joint_states"]]
    assert stamps[-1] > stamps[0] > 0   # real time: the clock runs
    brick_frames = {x.child_frame_id for _, data in msgs["/sim/bricks"] for x in decode("/sim/bricks", data).transforms}
    assert brick_frames and not brick_frames & links
    arm_frames, brick_frames_on_tf = set(), set()
    for _, data in msgs["/tf"]:
        for x in decode("/tf", data).transforms:
            if x.header.frame_id == "world":
                brick_frames_on_tf.add(x.child_frame_id)
                assert all(math.isfinite(v) for v in (x.transform.translation.x, x.transform.translation.y,
                                                      x.transform.translation.z))
            else:
                assert x.header.frame_id in links and x.child_frame_id in links
                arm_frames.add(x.child_frame_id)
    assert arm_frames and brick_frames_on_tf and brick_frames_on_tf <= brick_frames
    static = decode("/tf_static", msgs["/tf_static"][0][1])
    assert {x.child_frame_id for x in static.transforms} <= links
    assert decode("/robot_description", msgs["/robot_description"][0][1]).data == urdf
    assert max(seen["times"]) > 0
