"""The servo bridge over a real pseudo-terminal, for the AX-12A and MX-64 tests alike: a virtual chain
served on a pty, the serial port the bridge opens on it, the bridge core and the bus master.

`RigSpec` says which chain and how the bridge drives it; `open_rig` builds the rig and takes it down
(the `rig` fixture of tests/conftest.py, whose `rig_spec` a module overrides for another chain).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Generic, TypeVar

import serial

from services.servo_bridge import protocol1, protocol2
from services.servo_bridge import servo_map as sm
from services.servo_bridge.core import BridgeCore, ServoBridge
from services.servo_bridge.dxl import DynamixelBus
from shared.config import ROOT
from tests.waits import wait_until
from tools.virtual_servos import PtyServoChain, VirtualChain, VirtualMX64, VirtualServo, chain_from_servo_map

URDF = ROOT / "shared" / "robots" / "phantomx_reactor.urdf"
AX_MAP = ROOT / "shared" / "config" / "reactor_servos.toml"
MX_MAP = ROOT / "shared" / "config" / "reactor_mx64_servos.toml"
REPLY_TIMEOUT_S = 0.5      # generous: the virtual chain shares two busy cores with the test

S = TypeVar("S", VirtualServo, VirtualMX64)


@dataclass(frozen=True)
class RigSpec(Generic[S]):
    """Which chain the rig serves and how the bridge drives it."""

    servo_map: Path
    protocol: ModuleType            # protocol1 (AX-12A) or protocol2 (MX-64): the bus master's
    servo_type: type[S]             # what every servo of the chain is
    link: str                       # the pty's name in the test's tmp_path
    mode: str | None = None         # the bridge's operating mode; None: the servo model's first
    command_timeout_s: float = 1.0  # the bridge's watchdog on commands
    max_missed_replies: int = 3


AX_RIG = RigSpec(AX_MAP, protocol1, VirtualServo, "reactor-servos")
MX_RIG = RigSpec(MX_MAP, protocol2, VirtualMX64, "mx-servos", mode="current", command_timeout_s=0.1)


@cache
def servo_map(path: Path) -> sm.ServoMap:
    """The servo map checked against the Reactor's URDF (read once per file)."""
    return sm.load(path, URDF)


@dataclass
class Rig(Generic[S]):
    chain: VirtualChain
    pty: PtyServoChain
    port: serial.Serial
    core: BridgeCore
    bridge: ServoBridge
    spec: RigSpec[S]

    def cycle(self, n: int = 1, now_s: float = 0.0) -> None:
        """n bridge cycles; the command clock stands at now_s (0 by default: commands stay fresh)."""
        for _ in range(n):
            self.bridge.cycle(now_s)

    def servo(self, ident: int) -> S:
        s = self.chain.servos[ident]
        assert isinstance(s, self.spec.servo_type), f"servo {ident} is a {type(s).__name__}"
        return s

    def run_until(self, pred: Callable[[], object], what: str, timeout_s: float = 10.0) -> None:
        """Cycle until pred() holds; on timeout an AssertionError with the faults and bus errors."""
        deadline = time.monotonic() + timeout_s
        while not pred():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; faults {self.core.faults}, "
                                     f"bus errors {dict(self.bridge.dxl.errors)}")
            self.cycle()

    def sync_writes(self) -> list[tuple[int, dict[int, bytes]]]:
        """(address, data by ID) of every SYNC_WRITE the chain received, in order."""
        proto = self.spec.protocol
        got = self.pty.call(lambda c: list(c.received))
        assert isinstance(got, list)
        out = []
        for r in got:
            if r.instruction == proto.Instruction.SYNC_WRITE:
                address, _, by_id = proto.parse_sync_write(r.params)
                out.append((address, by_id))
        return out

    def cycle_and_catch_write(self, now_s: float = 0.0) -> tuple[int, dict[int, bytes]]:
        """One cycle, and the SYNC_WRITE it sent as the chain received it (the chain is another thread)."""
        n = len(self.sync_writes())
        self.cycle(now_s=now_s)
        new: list[tuple[int, dict[int, bytes]]] = wait_until(lambda: self.sync_writes()[n:], 5,
                                                             "the cycle's SYNC_WRITE to reach the chain")
        return new[0]


@contextmanager
def open_rig(spec: RigSpec[S], tmp_path: Path) -> Iterator[Rig[S]]:
    """The chain of `spec.servo_map` on a pty in tmp_path, the bridge on it (not started); closed after."""
    smap = servo_map(spec.servo_map)
    chain = chain_from_servo_map(spec.servo_map)
    pty = PtyServoChain(chain, tmp_path / spec.link).start()
    try:
        port = serial.Serial(pty.path, 1_000_000, timeout=REPLY_TIMEOUT_S)
        try:
            core = BridgeCore(smap, mode=spec.mode, command_timeout_s=spec.command_timeout_s,
                              max_missed_replies=spec.max_missed_replies)
            bridge = ServoBridge(DynamixelBus(port, spec.protocol, reply_timeout_s=REPLY_TIMEOUT_S), core)
            yield Rig(chain, pty, port, core, bridge, spec)
        finally:
            port.close()
    finally:
        pty.stop()
