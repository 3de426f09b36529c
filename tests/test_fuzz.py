"""Fuzzing a live, recorded, real-time run: ≥ 10,000 seeded hostile payloads on every topic the
services subscribe to, and as many hostile goals sent to the planner's Move action, while the arm
follows a goal. No service may crash, the arm must stay within its limits, the recording must hold
every payload sent, and no hostile goal may be accepted."""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from shared import config as config_mod
from shared import messages as m
from shared import nodes, rmw, topics
from shared.bus import Bus
from shared.goal_client import send_goal
from shared.recording.reader import iter_messages
from shared.robot import RobotModel
from tests.conftest import wait_until
from tools.lib.launcher import Launcher

pytestmark = pytest.mark.processes   # services, the router or tools as processes

PER_TOPIC = 10_000
# every topic some service subscribes to, except the e-stop (a valid engaged e-stop is obeyed,
# which is correct but would end the run being measured; it has its own fault tests)
FUZZED = (topics.COMMAND, topics.JOINT_STATES, topics.TRAJECTORY, topics.CONTROLLER_STATUS)
NAMES = ["shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll", "gripper"]
NASTY = np.array([np.nan, np.inf, -np.inf, 1e308, -1e308, 0.0, 7.0, -7.0])


def arr(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.uniform(-4, 4, n)
    if n and rng.random() < 0.5:
        a[rng.integers(0, n)] = rng.choice(NASTY)
    return a


def valid_like(rng: np.random.Generator, topic: topics.Topic) -> m.Message:
    """A well-formed message of the topic's type with hostile contents."""
    n = int(rng.choice([0, 1, 5, 6, 7, 300]))
    names = list(NAMES) if rng.random() < 0.6 else [f"j{i}" for i in range(n)]
    stamp = m.Time(int(rng.integers(-5, 2**31 - 1)), int(rng.integers(0, 10**9)))
    if topic is topics.COMMAND:
        return m.JointCommand(m.Header(stamp), int(rng.integers(0, 4)), names, arr(rng, len(names)),
                              arr(rng, len(names)), arr(rng, len(names)))
    if topic is topics.JOINT_STATES:
        k = len(names) if rng.random() < 0.7 else n
        return m.JointState(m.Header(stamp), names, arr(rng, k), arr(rng, k), arr(rng, k))
    if topic is topics.TRAJECTORY:
        pts = [m.JointTrajectoryPoint(arr(rng, len(names)), arr(rng, len(names)), arr(rng, len(names)),
                                      np.zeros(0), m.Duration(int(rng.integers(-2, 5)), 0)) for _ in range(int(rng.integers(0, 4)))]
        return m.JointTrajectory(m.Header(stamp), names, pts)
    if topic == nodes.MOVE.send_goal:
        return nodes.MOVE.type.send_goal_request(m.UUID(rng.integers(0, 256, 16).astype(np.uint8)), hostile_goal(rng))
    return m.TrajectoryStatus(m.Header(stamp), stamp, int(rng.integers(0, 8)), float(rng.choice(NASTY)), "fuzz")


def hostile_goal(rng: np.random.Generator) -> m.MoveGoal:
    """A well-formed Move goal the planner must refuse, whether or not another goal runs."""
    q = rng.uniform(-1, 1, len(NAMES) - 1)
    kind = int(rng.integers(0, 5))
    if kind == 0:
        q[int(rng.integers(0, len(q)))] = rng.choice(NASTY[:5])      # NaN, +-inf, +-1e308
    elif kind == 1:
        q[int(rng.integers(0, len(q)))] = rng.choice([-7.0, 7.0])    # beyond every limit
    goal = m.MoveGoal("bogus" if kind == 2 else "time", NAMES[:-1], [m.JointTrajectoryPoint(q)])
    if kind == 3:
        goal.named_sequence, goal.joint_names, goal.waypoints = "nope", [], []
    elif kind == 4:
        goal.joint_names = [f"j{i}" for i in range(len(q))]
    return goal


def payloads(rng: np.random.Generator, topic: topics.Topic, count: int) -> list[bytes]:
    return [data for data, _ in mutated(rng, topic, count)]


def mutated(rng: np.random.Generator, topic: topics.Topic, count: int) -> list[tuple[bytes, int]]:
    """(payload, kind): kind 0 is a well-formed message with hostile contents, the rest its mutations."""
    other = [t for t in topics.ALL if t is not topic]
    out = []
    kinds = []
    for _ in range(count):
        kind = int(rng.integers(0, 6))
        kinds.append(kind)
        good = valid_like(rng, topic).encode()
        if kind == 0:
            out.append(good)
        elif kind == 1:        # truncated
            out.append(good[: int(rng.integers(0, len(good)))])
        elif kind == 2:        # bit flips
            b = bytearray(good)
            for _ in range(int(rng.integers(1, 8))):
                b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
            out.append(bytes(b))
        elif kind == 3:        # random bytes
            out.append(rng.bytes(int(rng.integers(0, 200))))
        elif kind == 4:        # another type's message
            out.append(valid_like(rng, other[int(rng.integers(0, len(other)))]).encode()
                       if rng.random() < 0.5 else m.DiagnosticArray().encode())
        else:                  # a length prefix made huge
            b = bytearray(good)
            if len(b) > 24:
                at = 4 + 4 * int(rng.integers(0, (len(b) - 8) // 4))
                b[at:at + 4] = int(rng.integers(1 << 20, 1 << 32)).to_bytes(4, "little")
            out.append(bytes(b))
    return list(zip(out, kinds))


@pytest.mark.timeout(600)
def test_fuzz_every_subscribed_topic_during_a_live_run(make_config):
    cfg_path = make_config({"run": {"time_mode": "realtime"},
                            "planner": {"sequences": {"loop": ["above_pick", "pick", "above_place", "place", "home"]}}})
    cfg = config_mod.load(cfg_path)
    launcher = Launcher(cfg_path, echo=False)
    sent: dict[str, Counter[bytes]] = {}
    try:
        launcher.start()
        rng = np.random.default_rng(20261213)
        with Bus(cfg.bus, "fuzzer") as bus:
            diags: list[tuple[float, str]] = []
            bus.subscribe(topics.DIAGNOSTICS, lambda d: diags.extend(
                (time.monotonic(), str(sorted((kv.key, kv.value) for kv in s.values if kv.key.startswith("dropped"))))
                for s in d.status if s.name == "controller"))
            under = threading.Thread(target=send_goal, args=(bus, m.MoveGoal(named_sequence="loop"), 180), daemon=True)
            under.start()
            for topic in FUZZED:
                pub = bus.publisher(topic)
                data = payloads(rng, topic, PER_TOPIC)
                for d in data:
                    pub.put_bytes(d)
                sent[topic.key] = Counter(data)
            # the services chew through the flood (it is queued, not dropped): wait until the
            # controller's counters stop moving, then check that the planner still answers goals.
            # (Well-formed but false states from a rogue publisher can mislead the controller and the
            # planner — keeping such publishers out is access control's job — so the goal's outcome
            # is not asserted, only that it gets one.)
            answers = fuzz_goals(bus, rng, PER_TOPIC)
            wait_until(lambda: quiet(diags), 120, "the flood to be worked off")
            wait_until(lambda: answers["replies"] >= answers["decodable"], 60, "an answer to every hostile goal")
            assert answers["accepted"] == 0, answers
            print(f"hostile Move goals: {answers}")
            under.join(180)
            st, _ = send_goal(bus, m.MoveGoal(named_sequence="loop"), 180)
            assert st is not None, "the planner no longer answers goals"
            states = bus.latest(topics.JOINT_STATES)
            wait_until(lambda: states.count > 100, 10, "the sim to keep publishing")
        for name, proc in launcher.procs.items():
            assert proc.popen.poll() is None, f"{name} died during the fuzzing:\n" + "\n".join(proc.lines[-20:])
    finally:
        codes = launcher.stop()
    assert all(c == 0 for c in codes.values()), codes
    path = launcher.recording_path
    recorded: dict[str, Counter[bytes]] = {}
    for _, channel, msg in _raw(path):
        recorded.setdefault(channel, Counter())[bytes(msg.data)] += 1
    # what the services said about the bus (zenoh's errors, the recorder's gaps): the evidence if one is lost
    said = "\n".join(ln for proc in launcher.procs.values() for ln in proc.lines
                     if "zenoh" in ln.lower() or " gap" in ln or "WARN" in ln or "ERROR" in ln)
    for key, payloads_sent in sent.items():
        missing = payloads_sent - recorded.get("/" + key, Counter())
        assert not missing, (f"{key}: {sum(missing.values())} of {sum(payloads_sent.values())} fuzz payloads "
                             f"not recorded; the services said:\n{said}")
    model = RobotModel(cfg.robot.urdf_path)
    worst = 0.0
    real = 0
    for _, js, _, _ in iter_messages_valid(path):
        t = js.header.stamp.ns
        # the sim's own states: whole milliseconds of a short run (the fuzzer's stamps are random)
        if 0 <= t < 600 * 10**9 and t % 1_000_000 == 0 and js.name == model.joint_names:
            real += 1
            worst = max(worst, float(np.max(np.maximum(model.lower - js.position, js.position - model.upper))))
    assert real > 1000
    assert worst < 0.02, f"a joint went {worst:.3f} beyond its limit"
    drops = {}
    for _, diag, _, _ in iter_messages(path, {topics.DIAGNOSTICS.key}):
        for s in diag.status:
            drops[s.name] = {kv.key: kv.value for kv in s.values if kv.key.startswith("dropped ")}
    assert drops.get("sim") and drops.get("controller"), f"drops not reported on diagnostics: {drops}"
    print(f"fuzzed {sum(sum(c.values()) for c in sent.values())} payloads on {len(sent)} topics; every one recorded; "
          f"worst limit excursion {worst * 1e3:.1f} mrad; drops reported: {drops}")


def fuzz_goals(bus: Bus, rng: np.random.Generator, count: int) -> dict[str, int]:
    """Send `count` hostile payloads to the Move action's send_goal service as raw queries, most with
    rmw_zenoh's attachment (a request without one is dropped unanswered, as rmw_zenoh's servers do);
    counts the replies, and the goals accepted: of the hostile goals themselves ("accepted"), which
    must be none, and of their mutations ("mutants accepted"; a flipped bit can make a goal valid,
    an out-of-limit 7.0 rad a tiny 7e-308)."""
    service = nodes.MOVE.send_goal
    key, gid = bus.key(service), bytes(rng.integers(0, 256, 16).astype(np.uint8))
    out = {"sent": 0, "decodable": 0, "replies": 0, "accepted": 0, "mutants accepted": 0}
    lock = threading.Lock()

    def on_reply(kind: int) -> Callable[[Any], None]:
        def count(reply: Any) -> None:
            if reply.ok is None:
                return
            accepted = nodes.MOVE.type.send_goal_response.decode(reply.ok.payload.to_bytes()).accepted
            with lock:
                out["replies"] += 1
                out["accepted" if kind == 0 else "mutants accepted"] += int(accepted)
        return count

    for k, (data, kind) in enumerate(mutated(rng, service, count)):
        with_attachment = rng.random() < 0.9
        try:
            service.type.decode(data)
            out["decodable"] += int(with_attachment)
        except m.DecodeError:
            pass
        bus.session.get(key, on_reply(kind), payload=data, timeout=30.0,
                        attachment=rmw.attachment(k + 1, time.time_ns(), gid) if with_attachment else None)
        out["sent"] += 1
    return out


def quiet(diags: list[tuple[float, str]]) -> bool:
    """The controller's drop counters were the same in its last three reports."""
    last = diags[-3:]
    return len(last) == 3 and len({d for _, d in last}) == 1 and time.monotonic() - last[0][0] < 5


def _raw(path):
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages():
            yield schema, channel.topic, msg


def iter_messages_valid(path):
    """The sim's own joint states: what decodes on joint_states and came from the sim (its
    effort column is what it applied; the fuzzer's states are mostly malformed or out of limits)."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages(topics=["/" + topics.JOINT_STATES.key]):
            try:
                js = m.JointState.decode(msg.data)
            except m.DecodeError:
                continue
            yield channel.topic, js, msg.log_time, msg.publish_time
