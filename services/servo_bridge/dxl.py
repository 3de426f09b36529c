"""The Dynamixel bus master: one request, one reply, over any pyserial-like port.

A transaction writes an instruction packet and, unless it is broadcast, reads until the parser
finds the reply from the addressed servo or the reply timeout passes. Everything that goes wrong
on the wire (garbage, checksum, truncation, a reply from the wrong ID, no reply) is counted by
reason and kept with its message, and surfaces to the caller as NoReply -- the bus is half duplex,
so a bad reply is as good as none and the caller decides what a missing reading means.

The port is passed in (a serial.Serial in the bridge, anything with read/write/in_waiting in a
test), so this module does no opening, no threads and no sleeping: pyserial's read timeout bounds
each wait. Each read asks for the whole reply it expects (status frame + data), so a reply is one
read call; the transaction gives up at reply_timeout_s, however many reads it took (open the port
with its read timeout at most that, or a read may overrun it).
"""

from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Protocol

from services.servo_bridge import protocol1
from services.servo_bridge.packets import BadBytes, Frame, Reason, Status
from services.servo_bridge.tables import ControlTable, Register


class Port(Protocol):
    """What the bus needs of a serial port (pyserial's Serial has all of it)."""

    timeout: float | None

    def write(self, data: bytes) -> int | None: ...
    def read(self, size: int = 1) -> bytes: ...
    @property
    def in_waiting(self) -> int: ...


class NoReply(Exception):
    """No usable reply from a servo; `reason` says why (the details are in the bus's error log)."""

    def __init__(self, ident: int, reason: Reason, detail: str):
        super().__init__(f"ID {ident}: {reason}: {detail}")
        self.id, self.reason, self.detail = ident, reason, detail


@dataclass(frozen=True)
class BusEvent:
    reason: Reason
    detail: str


class DynamixelBus:
    """Transactions on one bus. Counters: `errors` by reason, bytes each way, transactions."""

    def __init__(self, port: Port, protocol: ModuleType = protocol1, *, reply_timeout_s: float = 0.02,
                 keep_events: int = 50):
        self.port = port
        self.proto = protocol
        self.parser = protocol.Parser()
        self.reply_timeout_s = reply_timeout_s
        self.errors: Counter[str] = Counter()
        self.events: deque[BusEvent] = deque(maxlen=keep_events)   # the latest problems, newest last
        self.bytes_out = 0
        self.bytes_in = 0
        self.transactions = 0

    def _note(self, reason: Reason, detail: str) -> None:
        self.errors[reason] += 1
        self.events.append(BusEvent(reason, detail))

    def _note_bad(self, events: list[Frame | BadBytes], late: bool = False) -> None:
        for ev in events:
            if isinstance(ev, BadBytes):
                self._note(ev.reason, ev.detail)
            elif late:
                self._note(Reason.LATE, f"reply from ID {ev.id} arrived after its transaction ended")

    def _drain(self) -> None:
        """Bytes waiting before a request are not an answer to it: count them and drop them."""
        waiting = self.port.in_waiting
        if waiting:
            data = self.port.read(waiting)
            self.bytes_in += len(data)
            self._note_bad(self.parser.feed(data), late=True)
            self._note_bad(list(self.parser.flush()))

    def send(self, packet: bytes) -> None:
        """Write a packet that expects no reply (broadcast, SYNC_WRITE)."""
        self._drain()
        self.port.write(packet)
        self.bytes_out += len(packet)
        self.transactions += 1

    def request(self, ident: int, packet: bytes, reply_params: int | None = None, *, quiet: bool = False) -> Status:
        """Write `packet` to servo `ident` and return its status packet; NoReply if none usable came.
        quiet: silence alone is not counted as a bus error (a PING asking whether a servo is there)."""
        self.send(packet)
        deadline = time.monotonic() + self.reply_timeout_s
        # ask for the whole reply in one read: the port returns it as soon as it is there
        want = self.proto.STATUS_FRAME + (reply_params or 0)
        last: tuple[Reason, str] | None = None
        while True:
            data = self.port.read(want)
            self.bytes_in += len(data)
            if reply_params is not None and not self.parser.pending:
                quick: Status | None = self.proto.quick_status(data, ident, reply_params)
                if quick is not None:
                    return quick
            for ev in self.parser.feed(data):
                got = self._check(ev, reply_params, (ident,))
                if isinstance(got, Status):
                    return got
                last = got
            if time.monotonic() >= deadline:
                for bad in self.parser.flush():
                    self._note(bad.reason, bad.detail)
                    last = (bad.reason, bad.detail)
                if last is None:
                    last = (Reason.NO_REPLY, f"no reply within {self.reply_timeout_s * 1e3:.0f} ms")
                    if not quiet:
                        self._note(*last)
                raise NoReply(ident, *last)
            # an empty read before the deadline (a port timeout shorter than the reply timeout) reads again
            want = self.parser.needed() if self.parser.pending else want

    def _check(self, ev: Frame | BadBytes, reply_params: int | None, expected: tuple[int, ...] | set[int]
               ) -> Status | tuple[Reason, str]:
        """A frame from the stream as the status of one of the `expected` servos, or why it is not
        one (counted)."""
        if isinstance(ev, BadBytes):
            self._note(ev.reason, ev.detail)
            return ev.reason, ev.detail
        if ev.id not in expected:
            detail = f"reply from ID {ev.id} to a request for ID {'/'.join(map(str, sorted(expected)))}"
            self._note(Reason.MISADDRESSED, detail)
            return Reason.MISADDRESSED, detail
        try:
            st: Status = self.proto.status(ev)
        except ValueError as exc:
            self._note(Reason.MALFORMED, str(exc))
            return Reason.MALFORMED, str(exc)
        if reply_params is not None and len(st.params) != reply_params and not st.error:
            detail = f"ID {ev.id} answered {len(st.params)} data byte(s), {reply_params} were asked for"
            self._note(Reason.MALFORMED, detail)
            return Reason.MALFORMED, detail
        return st

    def sync_read_packet(self, packet: bytes, ids: Sequence[int], length: int
                         ) -> tuple[dict[int, Status], dict[int, str]]:
        """Send a prepared SYNC_READ (Protocol 2.0) for `ids` and collect their replies, which come one
        after another in list order: (status by ID, why each missing ID is missing)."""
        self.send(packet)
        deadline = time.monotonic() + self.reply_timeout_s
        want = self.proto.STATUS_FRAME + length
        pending = set(ids)
        replies: dict[int, Status] = {}
        last: tuple[Reason, str] | None = None
        quick = self.proto.quick_status
        order = list(ids)
        while pending:
            data = self.port.read(want)
            self.bytes_in += len(data)
            # the fast path: the next servo in the list, one clean reply
            st = (quick(data, order[len(replies)], length)
                  if not self.parser.pending and len(replies) < len(order) else None)
            if st is not None and st.id in pending:
                replies[st.id] = st
                pending.discard(st.id)
                continue
            for ev in self.parser.feed(data):
                got = self._check(ev, length, pending)
                if isinstance(got, Status):
                    replies[got.id] = got
                    pending.discard(got.id)
                else:
                    last = got
            if not pending:
                break
            if time.monotonic() >= deadline:
                for bad in self.parser.flush():
                    self._note(bad.reason, bad.detail)
                    last = (bad.reason, bad.detail)
                missing: dict[int, str] = {}
                for i in ids:
                    if i in pending:
                        reason, detail = last if last is not None else (
                            Reason.NO_REPLY, f"no reply to SYNC_READ within {self.reply_timeout_s * 1e3:.0f} ms")
                        if last is None:
                            self._note(reason, f"ID {i}: {detail}")
                        missing[i] = f"{reason}: {detail}"
                        last = None      # a bad packet explains one missing reply, not all of them
                return replies, missing
            want = self.parser.needed() if self.parser.pending else self.proto.STATUS_FRAME + length
        return replies, {}

    def sync_read(self, address: int, length: int, ids: Sequence[int]) -> tuple[dict[int, Status], dict[int, str]]:
        return self.sync_read_packet(self.proto.sync_read(address, length, ids), ids, length)

    # --- instructions ----------------------------------------------------------------------------
    def ping(self, ident: int) -> Status | None:
        """The servo's status, or None if it did not answer (not counted as a bus error: pinging is
        how one asks whether a servo is there)."""
        try:
            return self.request(ident, self.proto.ping(ident), self.proto.PING_PARAMS, quiet=True)
        except NoReply:
            return None

    def read(self, ident: int, address: int, length: int) -> Status:
        return self.request(ident, self.proto.read(ident, address, length), length)

    def write(self, ident: int, address: int, data: bytes) -> Status:
        return self.request(ident, self.proto.write(ident, address, data), 0)

    def sync_write(self, address: int, length: int, data_by_id: Mapping[int, bytes]) -> None:
        self.send(self.proto.sync_write(address, length, data_by_id))

    def read_register(self, ident: int, reg: Register) -> tuple[int, int]:
        """(value, error byte) of one register."""
        st = self.read(ident, reg.address, reg.size)
        return (reg.decode(st.params) if len(st.params) == reg.size else 0), st.error

    def write_register(self, ident: int, reg: Register, value: int) -> int:
        """Write one register; returns the status error byte."""
        return self.write(ident, reg.address, reg.encode(value)).error

    def broadcast_register(self, table: ControlTable, name: str, value: int) -> None:
        """Write one register of every servo at once; nobody answers a broadcast."""
        reg = table[name]
        self.send(self.proto.write(self.proto.BROADCAST_ID, reg.address, reg.encode(value)))
