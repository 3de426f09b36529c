"""servo_bridge: the real arm's Dynamixel servo chain, speaking exactly what the sim speaks.

Reads controller/command (positions for AX-12A in position mode, efforts for MX-64 in current mode);
writes joint_states once per bus cycle and diagnostics at 1 Hz. Swap the sim for it in the launch
file and the controller cannot tell the difference. It pings and configures every servo of the servo
map at start, reconnects when the port comes back, never waits on the bus in its loop, and switches
the torque off on any exit. Wiring, modes, calibration and faults: docs/hardware.md.
"""

from __future__ import annotations

import logging
import threading
import time

import serial

from services.servo_bridge import servo_map as servo_map_mod
from services.servo_bridge.core import BridgeCore, CommandError, MissingServos, ServoBridge
from services.servo_bridge.dxl import DynamixelBus
from shared import nodes, service, topics
from shared.bus import Bus
from shared.config import Config, ServoBridgeConfig
from shared.messages import DiagnosticArray, DiagnosticStatus, Header, JointCommand, Time

log = logging.getLogger("mason.servo_bridge")
READS = nodes.SERVO_BRIDGE.subscribes
WRITES = nodes.SERVO_BRIDGE.publishes
DIAG_PERIOD_S = 1.0
NOTE_PERIOD_S = 5.0          # repeated refusals are summarised, not logged one by one


# ports already reported as lacking a low-latency mode: said once, not at every reconnect
_said_no_low_latency: set[str] = set()


def open_port(cfg: ServoBridgeConfig) -> serial.Serial:
    """The serial port as the bridge uses it: raw 8N1 at the configured baud, reads bounded by the
    reply timeout, the driver's low-latency mode where it has one. SerialException if absent."""
    port = serial.Serial(cfg.port, cfg.baud, timeout=cfg.reply_timeout_s, write_timeout=1.0)
    if cfg.low_latency:
        try:
            port.set_low_latency_mode(True)
        except (ValueError, OSError, NotImplementedError, AttributeError) as exc:
            if cfg.port in _said_no_low_latency:
                return port
            _said_no_low_latency.add(cfg.port)
            log.info("%s has no low-latency mode (%s); fine for a virtual chain, but on an FTDI adapter set "
                     "/sys/bus/usb-serial/devices/ttyUSB*/latency_timer to 1", cfg.port, exc)
    return port


class BridgeShell:
    def __init__(self, cfg: Config, bus: Bus, stop: threading.Event):
        self.cfg, self.sb, self.bus, self.stop = cfg, cfg.servo_bridge, bus, stop
        self.smap = servo_map_mod.load(self.sb.servo_map_path, cfg.robot.urdf_path)
        self.core = BridgeCore(self.smap, command_timeout_s=self.sb.command_timeout_s,
                               max_missed_replies=self.sb.max_missed_replies, mode=self.sb.operating_mode,
                               hold_stiffness_nm_per_rad=self.sb.hold_stiffness_nm_per_rad,
                               hold_damping_nm_s_per_rad=self.sb.hold_damping_nm_s_per_rad,
                               hold_decel_rad_s2=self.sb.hold_decel_rad_s2)
        # the loop never waits on the bus: a stalled link must not stop the reads and the watchdog
        self.pub_state = bus.loop_publisher(topics.JOINT_STATES)
        self.pub_diag = bus.loop_publisher(topics.DIAGNOSTICS)
        self._inbox: tuple[JointCommand, float] | None = None    # latest command wins
        self._taken: tuple[JointCommand, float] | None = None
        self.commands_received = 0
        bus.subscribe(topics.COMMAND, self.on_command)
        self.t0_ns = time.monotonic_ns()
        self.bridge: ServoBridge | None = None
        self.port: serial.Serial | None = None
        self.connected = False
        self.reconnects = 0
        self.port_error = ""
        self.loop_rate_hz = 0.0
        self._last_diag = 0.0
        self._last_note = 0.0
        self._noted_rejection = ""
        self._noted_clamps = 0
        self._last_clamp_note = 0.0
        self.cycles = 0
        self._diag_cycles = 0
        self._dxl_totals: dict[str, int] = {}

    # --- bus side --------------------------------------------------------------------------------
    def on_command(self, cmd: JointCommand) -> None:
        # bus thread: only store; the loop checks and applies it, so the core stays single-threaded
        self._inbox = (cmd, time.monotonic())
        self.commands_received += 1

    def _take_command(self) -> None:
        item = self._inbox
        if item is None or item is self._taken:
            return
        self._taken = item
        try:
            self.core.accept(*item)
        except CommandError as exc:
            now = time.monotonic()
            if str(exc) != self._noted_rejection or now - self._last_note > NOTE_PERIOD_S:
                log.warning("command refused (%d so far): %s", sum(self.core.commands_rejected.values()), exc)
                self._noted_rejection, self._last_note = str(exc), now

    def _note_clamps(self) -> None:
        now = time.monotonic()
        clamps = sum(self.core.clamped.values())
        if clamps != self._noted_clamps and now - self._last_clamp_note > NOTE_PERIOD_S:
            log.warning("goal clamped to the limits (%d so far): %s", clamps, self.core.last_clamp)
            self._noted_clamps, self._last_clamp_note = clamps, now

    def stamp_ns(self) -> int:
        return time.monotonic_ns() - self.t0_ns

    def diagnostics(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_diag < DIAG_PERIOD_S:
            return
        if self._last_diag > 0:
            self.loop_rate_hz = self._diag_cycles / (now - self._last_diag)
        self._last_diag, self._diag_cycles = now, 0
        dxl = self.bridge.dxl if self.bridge is not None else None
        errors = dict(self._dxl_totals)
        if dxl is not None:
            for k, v in dxl.errors.items():
                errors[k] = errors.get(k, 0) + v
        extra = {"port": self.sb.port, "baud": str(self.sb.baud), "connected": str(self.connected),
                 "port_error": self.port_error, "reconnects": str(self.reconnects),
                 "loop_rate_hz": f"{self.loop_rate_hz:.1f}", "commands_received": str(self.commands_received),
                 "bus_errors": str(sum(errors.values())), "messages_unsent": str(sum(self.bus.unsent().values())),
                 **{f"bus_{k}": str(v) for k, v in sorted(errors.items())},
                 "last_bus_error": f"{dxl.events[-1].reason}: {dxl.events[-1].detail}" if dxl and dxl.events else ""}
        status = self.core.diagnostics(extra)
        if not self.connected:
            status[0] = DiagnosticStatus(DiagnosticStatus.ERROR, status[0].name,
                                         f"port {self.sb.port} not connected: {self.port_error}",
                                         status[0].hardware_id, status[0].values)
        self.pub_diag.put(DiagnosticArray(Header(Time.from_ns(self.stamp_ns())), status))

    # --- serial side -----------------------------------------------------------------------------
    def _open(self) -> serial.Serial | None:
        """The port, waiting for it to appear; None if asked to stop first."""
        noted = False
        while not self.stop.is_set():
            try:
                return open_port(self.sb)
            except serial.SerialException as exc:
                self.port_error = str(exc)
                if not noted:
                    log.error("cannot open %s (%s); looking again every %.1f s", self.sb.port, exc,
                              self.sb.reconnect_period_s)
                    noted = True
            self.diagnostics()
            self.stop.wait(self.sb.reconnect_period_s)
        return None

    def _start(self, bridge: ServoBridge) -> bool:
        """Ping and configure, retrying while servos are missing (power may come later), bounded by
        bus.wait_timeout_s. False if asked to stop."""
        deadline = time.monotonic() + self.cfg.bus.wait_timeout_s
        next_note = 0.0
        while not self.stop.is_set():
            try:
                bridge.start()
                return True
            except MissingServos as exc:
                now = time.monotonic()
                if now > deadline:
                    raise TimeoutError(f"servo_bridge: {exc} (gave up after {self.cfg.bus.wait_timeout_s:.0f} s)") from None
                if now > next_note:
                    log.error("%s; trying again", exc)
                    next_note = now + NOTE_PERIOD_S
                self.port_error = str(exc)
                self.diagnostics()
                self.stop.wait(self.sb.reconnect_period_s)
        return False

    def _loop(self, bridge: ServoBridge) -> None:
        while not self.stop.is_set():
            _, _, new_faults = bridge.cycle_read()
            stamp_ns = self.stamp_ns()  # the state is as of the reads
            self._take_command()        # the newest command, as late as possible before the write
            bridge.cycle_write(time.monotonic())
            # published while the SYNC_WRITE is still on the wire: the encoding and the put cost the
            # bus nothing then, and the command answering this state comes next cycle either way
            self.pub_state.put(self.core.joint_state(stamp_ns))
            self._diag_cycles += 1
            self.cycles += 1
            self._note_clamps()
            for f in new_faults:
                log.error("SAFE STOP: %s; holding the other servos, torque off on %s", f.message,
                          self.smap.label(f.servo_id) if f.kind != "silent" else "none (it does not answer)")
            self.diagnostics()

    def run(self) -> None:
        try:
            while not self.stop.is_set():
                port = self._open()
                if port is None:
                    return
                self.port = port
                self.bridge = ServoBridge(DynamixelBus(port, self.smap.servo_model.protocol,
                                                       reply_timeout_s=self.sb.reply_timeout_s), self.core)
                try:
                    if not self._start(self.bridge):
                        return
                    self.connected, self.port_error = True, ""
                    service.ready(self.bus, log, "%d %s servos %s on %s at %d baud, operating mode %s, joints %s",
                                  len(self.smap.servo_ids), self.smap.model, self.smap.servo_ids, self.sb.port,
                                  self.sb.baud, self.core.mode, self.smap.joint_names)
                    self._loop(self.bridge)
                except TimeoutError:
                    raise          # an OSError too, but it means servos are missing, not the port
                except (serial.SerialException, OSError) as exc:
                    # the cable was pulled or the adapter reset: its fd is dead, find the device again
                    self.connected, self.port_error = False, str(exc)
                    self.reconnects += 1
                    log.error("port %s lost (%s); the servos keep their last goal; reconnecting", self.sb.port, exc)
                    for k, v in self.bridge.dxl.errors.items():
                        self._dxl_totals[k] = self._dxl_totals.get(k, 0) + v
                    self.bridge.dxl.errors.clear()      # now in the totals: count them once
                    self._close_port()
                    self.diagnostics(force=True)
        finally:
            self._torque_off()
            self._close_port()

    def _torque_off(self) -> None:
        if self.bridge is None or self.port is None or not self.port.is_open:
            return
        try:
            self.bridge.torque_off()
            log.info("torque off on every servo")
        except (serial.SerialException, OSError) as exc:
            log.error("could not switch the torque off (%s): the servos hold their last goal", exc)

    def _close_port(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except (serial.SerialException, OSError):
                pass
        self.port = None


def run(cfg: Config, bus: Bus, stop: threading.Event) -> None:
    shell = BridgeShell(cfg, bus, stop)
    shell.run()
    log.info("stopping after %d cycles, %d reconnects", shell.cycles, shell.reconnects)


def main(argv: list[str] | None = None) -> int:
    # on the control loop's path: SCHED_FIFO at run.realtime_priority in realtime mode, so other
    # processes cannot hold a bus cycle up
    return service.main("servo_bridge", __doc__ or "", READS, WRITES, run, argv, on_loop=True)


if __name__ == "__main__":
    raise SystemExit(main())
