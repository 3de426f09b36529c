"""The bus's loop publishers: a real-time loop's put never waits, even when the bus does not move."""

from __future__ import annotations

import os
import threading
from typing import Any

import pytest

from shared import rmw, topics
from shared.bus import Bus
from shared.config import BusConfig
from shared.messages import Clock, Time
from tests.waits import wait_until


@pytest.fixture
def bus() -> Any:
    cfg = BusConfig(connect=[], listen=["tcp/127.0.0.1:0"], namespace=f"/loopbus{os.getpid()}", loop_queue_messages=10)
    with Bus(cfg, "sim") as b:
        yield b


@pytest.mark.timeout(60)
def test_a_stalled_bus_never_blocks_the_loop_and_drops_only_the_oldest(bus: Bus) -> None:
    got: list[tuple[int, int]] = []   # (stamp in s, sequence number) as received
    arrived = threading.Event()

    def on_sample(sample: Any) -> None:
        got.append((Clock.decode(sample.payload.to_bytes()).clock.sec,
                    rmw.parse_attachment(sample.attachment.to_bytes()).sequence_number))
        if len(got) == 11:
            arrived.set()

    bus.subscribe_raw(topics.CLOCK.key, on_sample)
    pub = bus.loop_publisher(topics.CLOCK)
    gate, stuck = threading.Event(), threading.Event()
    send = pub._send

    def stalled_send(data: bytes, sn: int, stamp_ns: int) -> None:   # the bus takes nothing until the gate opens
        stuck.set()
        gate.wait()
        send(data, sn, stamp_ns)

    pub._send = stalled_send   # type: ignore[method-assign]
    pub.put(Clock(Time(0, 0)))
    assert stuck.wait(10), "the sender thread never took the first message"
    for i in range(1, 100):    # the loop goes on while the bus is stuck: none of these may wait
        pub.put(Clock(Time(i, 0)))
    assert bus._sender is not None and bus._sender.queued() == 10
    assert bus.unsent() == {topics.CLOCK.key: 89}, "the oldest 89 behind the stuck one go, counted"
    gate.set()
    assert arrived.wait(10), f"only {len(got)} of 11 arrived: {got}"
    # a last one, sent after the queue ran dry: once it is in, anything the loop still had queued is too
    pub.put(Clock(Time(1000, 0)))
    wait_until(lambda: got and got[-1][0] == 1000, 10, "the message sent after the queue ran dry",
               lambda: f"; got {got}")
    # in order, the stuck one first, then the newest ten; their sequence numbers show the 89 missing
    assert got == [(0, 1)] + [(i, i + 1) for i in range(90, 100)] + [(1000, 101)]


def test_close_sends_what_the_loop_queued(bus: Bus) -> None:
    got: list[int] = []
    bus.subscribe_raw(topics.CLOCK.key, lambda s: got.append(Clock.decode(s.payload.to_bytes()).clock.sec))
    pub = bus.loop_publisher(topics.CLOCK)
    for i in range(8):
        pub.put(Clock(Time(i, 0)))
    assert bus._sender is not None
    bus._sender.close(timeout_s=5.0)
    wait_until(lambda: len(got) >= 8, 10, "the 8 queued messages", lambda: f"; got {got}")
    assert got == list(range(8)) and bus.unsent() == {}


def test_a_failed_put_is_counted_and_the_rest_still_go(bus: Bus) -> None:
    import zenoh
    got: list[int] = []
    bus.subscribe_raw(topics.CLOCK.key, lambda s: got.append(Clock.decode(s.payload.to_bytes()).clock.sec))
    pub = bus.loop_publisher(topics.CLOCK)
    send = pub._send

    def refuse_the_third(data: bytes, sn: int, stamp_ns: int) -> None:
        if sn == 3:   # rmw_zenoh numbers a publisher's samples from 1
            raise zenoh.ZError("refused")
        send(data, sn, stamp_ns)

    pub._send = refuse_the_third   # type: ignore[method-assign]
    for i in range(6):
        pub.put(Clock(Time(i, 0)))
    assert bus._sender is not None
    bus._sender.close(timeout_s=5.0)
    wait_until(lambda: len(got) >= 5, 10, "the 5 messages not refused", lambda: f"; got {got}")
    assert got == [0, 1, 3, 4, 5] and bus.unsent() == {topics.CLOCK.key: 1}


def test_newest_reads_the_last_message_and_waits_for_a_newer_one(bus: Bus) -> None:
    """The planner's and the state publisher's view of /joint_states: no callback per message, the
    newest when read, a timed wait for news, and garbage dropped and counted."""
    newest = bus.newest(topics.CLOCK)
    pub = bus.publisher(topics.CLOCK)
    assert newest.value is None and newest.count == 0
    assert newest.wait_newer(0, 0.05) == (None, 0)          # nothing came: no value is news
    for i in range(50):
        pub.put(Clock(Time(i, 0)))
    wait_until(lambda: newest.value is not None and newest.value.clock.sec == 49, 10, "the 50th clock")
    seen = newest.count
    assert seen >= 1 and newest.count == seen                # taken once; reading again is no news
    assert newest.wait_newer(seen, 0.05) == (None, seen)
    threading.Timer(0.1, lambda: pub.put(Clock(Time(50, 0)))).start()
    value, count = newest.wait_newer(seen, 5.0)
    assert value is not None and value.clock.sec == 50 and count == seen + 1
    bus.session.put(bus.key(topics.CLOCK), b"\x00\x01")      # not CDR: dropped, the last value stands
    # counted when read: the ring held the garbage, the reader took it and dropped it
    wait_until(lambda: newest.count >= 0 and sum(bus.dropped.values()) == 1, 10, "the malformed clock counted",
               lambda: f"; {bus.dropped}")
    assert newest.value is not None and newest.value.clock.sec == 50 and newest.count == seen + 1
