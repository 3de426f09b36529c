"""Launch configuration: one TOML file per launch, loaded into typed, validated dataclasses.

Every service reads the same file and takes its own section; unknown keys, wrong types and bad
values are refused on load with the file, the key and what was expected.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from shared import rmw, toml_config
from shared.laws import LAWS, law_of

# ConfigError is raised by every check here; it is defined with the loader, and imported from here
from shared.toml_config import NOT_IN_FILE, keyed
from shared.toml_config import ConfigError as ConfigError

ROOT = Path(__file__).resolve().parent.parent
# rmw_zenoh takes any uint; ROS 2 documents 0-232 (rmw's RMW_DEFAULT_DOMAIN_ID aside)
MAX_DOMAIN_ID = 232
DEFAULT_CONFIG = ROOT / "shared" / "config" / "demo.toml"
S = TypeVar("S")


@dataclass
class RunConfig:
    name: str = "run"                 # recording file stem
    seed: int = 0                     # every random choice in a run derives from it
    time_mode: str = "lockstep"       # lockstep: sim waits for each command; realtime: wall-clock paced
    # realtime: SCHED_FIFO priority (1-99) of the services on the loop (sim, controller, servo
    # bridge), so other processes on the machine cannot delay a tick; 0 keeps normal scheduling
    realtime_priority: int = 50

    def check(self) -> None:
        if self.time_mode not in ("lockstep", "realtime"):
            raise ConfigError(f"run.time_mode must be 'lockstep' or 'realtime', not {self.time_mode!r}")
        if not 0 <= self.realtime_priority <= 99:
            raise ConfigError(f"run.realtime_priority must be 0 (off) or a SCHED_FIFO priority 1-99, "
                              f"not {self.realtime_priority}")


@dataclass
class TlsConfig:
    """`[bus.tls]`: the secure mode (README: Secure mode; shared/security.py). Off by default, so the
    local loopback setup needs no certificates."""
    enabled: bool = False        # TLS links with mutual authentication, services as clients of the router
    ca: str = "certs/ca.pem"     # the CA every certificate is checked against; relative to the root
    # directory of <identity>.pem / <identity>.key (tools/certs.py writes them); relative to the root.
    # A host needs only the files of the identities it runs, and never the CA's key.
    certs: str = "certs"
    acl: bool = True             # the router lets each identity put only on its own topics

    @staticmethod
    def _path(p: str) -> Path:
        return Path(p) if Path(p).is_absolute() else ROOT / p

    @property
    def ca_path(self) -> Path:
        return self._path(self.ca)

    @property
    def certs_path(self) -> Path:
        return self._path(self.certs)

    def check(self) -> None:
        if not self.enabled:
            return
        if not self.ca_path.is_file():
            raise ConfigError(f"bus.tls.ca {self.ca_path} does not exist; generate test certificates with `just certs`")
        if not self.certs_path.is_dir():
            raise ConfigError(f"bus.tls.certs {self.certs_path} is not a directory; generate test certificates "
                              f"with `just certs`")


@dataclass
class BusConfig:
    mode: str = "peer"                                         # zenoh mode of the services: peer or client
    connect: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])  # the router
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])      # loopback only by default
    router_listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    # the ROS 2 domain and namespace of every node and topic (shared/rmw.py); two systems on one
    # network are kept apart by either. ROS_DOMAIN_ID, when set, takes the domain's place, as in ROS 2
    domain_id: int = 0
    namespace: str = ""                                        # "" (the root) or "/a/b"
    multicast_scouting: bool = False                           # off: loopback-only default needs no multicast
    wait_timeout_s: float = 30.0                               # how long a service waits for its peers
    connect_timeout_s: float = 3.0                             # how long a tool tries to reach the router
    # a put blocks while a peer's queue is full (nothing is dropped); a peer that reads nothing for
    # this long loses its link, and everyone notices its liveliness token go. zenoh's own 5 s cut
    # links when a flood kept a normally scheduled peer off the CPU behind the real-time services.
    block_timeout_s: float = 30.0
    # a real-time loop (the sim's, the servo bridge's) never waits on a put: its states go through
    # a queue of this many messages (5 s at 1 kHz) to a sender thread; past that the oldest go,
    # counted and marked as gaps in the recording, and the loop keeps its period and its watchdog
    loop_queue_messages: int = 5000
    # services every session waits for before it publishes anything (the recorder: nothing
    # goes unrecorded); after wait_timeout_s it goes on without them and says so
    await_services: list[str] = field(default_factory=list)
    tls: TlsConfig = field(default_factory=TlsConfig)          # secure mode; off: plain TCP on loopback

    def check(self) -> None:
        if not self.connect_timeout_s > 0:
            raise ConfigError(f"bus.connect_timeout_s must be > 0 s, not {self.connect_timeout_s}")
        if not self.block_timeout_s > 0:
            raise ConfigError(f"bus.block_timeout_s must be > 0 s, not {self.block_timeout_s}")
        if not self.loop_queue_messages >= 1:
            raise ConfigError(f"bus.loop_queue_messages must be at least 1, not {self.loop_queue_messages}")
        if self.mode not in ("peer", "client"):
            raise ConfigError(f"bus.mode must be 'peer' or 'client', not {self.mode!r}")
        if not 0 <= self.domain_id <= MAX_DOMAIN_ID:
            raise ConfigError(f"bus.domain_id must be 0-{MAX_DOMAIN_ID}, not {self.domain_id}")
        try:
            self.namespace = rmw.check_namespace(self.namespace)
        except rmw.WireError as exc:
            raise ConfigError(f"bus.namespace: {exc}") from None
        endpoints = [("bus.connect", e) for e in self.connect] + [("bus.router_listen", e) for e in self.router_listen]
        if self.tls.enabled:
            if self.mode != "client":
                raise ConfigError(f"bus.tls.enabled needs bus.mode = 'client', not {self.mode!r}: peers link to "
                                  f"each other directly, past the router's access control")
            for name, e in endpoints:
                if not e.startswith("tls/"):
                    raise ConfigError(f"{name} endpoint {e!r} must be tls/HOST:PORT when bus.tls.enabled")
        else:
            for name, e in endpoints:
                if e.startswith("tls/"):
                    raise ConfigError(f"{name} endpoint {e!r} is TLS but bus.tls.enabled is false")


@dataclass
class RobotConfig:
    urdf: str = "shared/robots/phantomx_reactor.urdf"  # relative to the project root, or absolute
    tool_frame: str = "tool_link"                       # frame whose path the replay draws
    initial_position: dict[str, float] = field(default_factory=dict)  # rad or m; missing joints start at 0
    # kg m^2 (kg for prismatic): rotor inertia reflected through the gearbox, in sim and model alike
    armature: dict[str, float] = field(default_factory=dict)

    @property
    def urdf_path(self) -> Path:
        p = Path(self.urdf)
        return p if p.is_absolute() else ROOT / p

    def check(self) -> None:
        if not self.urdf_path.is_file():
            raise ConfigError(f"robot.urdf {self.urdf_path} does not exist")


@dataclass
class SimConfig:
    physics_dt_s: float = 0.001          # 1 kHz physics, one step per command
    clock_period_s: float = 0.01         # how often /clock is published
    # Position mode models the servo's own loop: the torque ramps from 0 to the effort limit over
    # the compliance band (AX-12A default slope 32 counts = 0.164 rad), plus viscous damping.
    servo_compliance_rad: float = 0.164
    servo_compliance_m: float = 0.002    # the same band for prismatic joints (the gripper)
    servo_damping: float = 0.1           # N m s/rad (N s/m)
    command_timeout_s: float = 0.05      # realtime: older commands are stale and the arm holds
    lockstep_warn_s: float = 2.0         # lockstep: say so when no command came for this long
    table: bool = True                   # a table top under the arm
    # a wall specification (shared/wall.py): the scene then holds its bricks and feeder, and the sim
    # publishes sim/bricks and sim/arm_contacts; empty: no bricks. Relative to the project root.
    wall: str = ""
    bricks_period_s: float = 0.02        # simulated time between sim/bricks messages (ground truth)
    # kg: a payload held at robot.tool_frame that only the sim knows (a brick of unknown weight, for
    # just compare-controllers); inertia of a 40 x 20 x 15 mm brick of that mass. 0: none
    payload_kg: float = 0.0
    payload_com_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # its centre of mass in that frame

    def check(self) -> None:
        if not 1e-4 <= self.physics_dt_s <= 0.01:
            raise ConfigError(f"sim.physics_dt_s {self.physics_dt_s} must be within [1e-4, 0.01] s")
        if not self.payload_kg >= 0:
            raise ConfigError(f"sim.payload_kg must be >= 0, not {self.payload_kg}")
        if len(self.payload_com_m) != 3:
            raise ConfigError(f"sim.payload_com_m must be [x, y, z] in m, not {self.payload_com_m}")
        if self.wall and not (Path(self.wall) if Path(self.wall).is_absolute() else ROOT / self.wall).is_file():
            raise ConfigError(f"sim.wall {self.wall} does not exist")
        if not 0 < self.bricks_period_s <= 1.0:
            raise ConfigError(f"sim.bricks_period_s {self.bricks_period_s} must be within (0, 1] s")


@dataclass
class ControllerConfig:
    # a built-in law (shared/laws.py: ctc, pd, pd_gravity, adaptive), or a user's class:
    # "package.module:Class" or "path/to/file.py:Class" (relative to the project root; docs/control.md)
    law: str = "ctc"
    gains: str = "kp2"                   # preset name from shared.gains, or "custom"
    kp: list[float] = field(default_factory=list)   # 1/s^2, per joint, when gains = "custom"
    kd: list[float] = field(default_factory=list)   # 1/s, per joint, when gains = "custom"
    # effort: send the law's torques (MODE_EFFORT: the sim, MX-64s in current mode); position: send
    # the reference position and velocity (MODE_POSITION: AX-12A servos, which close their own loop)
    output: str = "effort"
    state_every: int = 10                # publish controller/state every N control steps
    settle_tolerance_rad: float = 0.02   # a trajectory succeeds when every error is below this ...
    settle_velocity_rad_s: float = 0.03  # ... and every velocity error below this (rad/s; m/s for a slide) ...
    settle_dwell_s: float = 0.03         # ... both for this long without a break (0: at one instant) ...
    settle_timeout_s: float = 1.0        # ... within this long after its last point
    # states that stop for longer than this (a cut link) pause the trajectory instead of letting
    # its time run on without the arm
    resume_gap_s: float = 0.05
    # realtime: states that stop arriving for this long (wall clock) abort the trajectory, since the
    # arm has been holding and what arrives next may be old; the planner re-plans from the arm
    abort_after_silence_s: float = 0.25
    # [controller.law_settings.<law>]: each built-in law's own settings (shared/laws.py), for any
    # law, not only the one selected (a study switches laws on one configuration); missing: defaults
    law_settings: dict[str, object] = field(default_factory=dict,
                                            metadata=keyed({n: w.settings for n, w in LAWS.items()}))
    # free numbers for a user's law (law = "module:Class"), handed to it untouched
    params: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        unknown = sorted(set(self.law_settings) - set(LAWS))
        if unknown:
            raise ConfigError(f"controller.law_settings: unknown law(s) {unknown}; known: {sorted(LAWS)}")
        for name, law in LAWS.items():
            given = self.law_settings.setdefault(name, law.settings())
            if type(given) is not law.settings:
                raise ConfigError(f"controller.law_settings.{name} must be a {law.settings.__name__}, "
                                  f"not a {type(given).__name__}")

    def settings(self, kind: type[S]) -> S:
        """The settings of the law whose settings type is `kind`: `settings(AdaptiveSettings).gamma_mass`."""
        found = self.law_settings[law_of(kind).name]
        assert isinstance(found, kind)   # __post_init__ keeps every entry of its law's type
        return found

    def check(self) -> None:
        if self.output not in ("effort", "position"):
            raise ConfigError(f"controller.output must be 'effort' or 'position', not {self.output!r}")
        if self.law not in LAWS and ":" not in self.law:
            raise ConfigError(f"controller.law must be one of {', '.join(LAWS)} or a user's class as "
                              f"'package.module:Class' or 'path/to/file.py:Class', not {self.law!r}")
        target = self.law.rpartition(":")[0]
        if ":" in self.law and target.endswith(".py"):
            path = Path(target) if Path(target).is_absolute() else ROOT / target
            if not path.is_file():
                raise ConfigError(f"controller.law {self.law!r}: file {path} does not exist")
        for name in ("settle_tolerance_rad", "settle_velocity_rad_s", "settle_timeout_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"controller.{name} must be > 0, not {getattr(self, name)}")
        if not 0 <= self.settle_dwell_s < self.settle_timeout_s:
            raise ConfigError(f"controller.settle_dwell_s must be >= 0 and below settle_timeout_s "
                              f"({self.settle_timeout_s} s), not {self.settle_dwell_s}")
        if self.state_every < 1:
            raise ConfigError("controller.state_every must be >= 1")


@dataclass
class PlannerConfig:
    max_velocity: float = 2.26           # rad/s, the thesis's chapter 4 bound
    max_acceleration: float = 8.0        # rad/s^2
    max_jerk: float = 80.0               # rad/s^3
    sample_period_s: float = 0.01        # spacing of trajectory points
    segment_retries: int = 2             # an aborted segment is re-planned from the measured position this often
    peer_wait_s: float = 30.0            # a goal whose controller or arm left waits this long for it to return
    poses: dict[str, dict[str, float]] = field(default_factory=dict)   # name -> joint -> rad or m
    sequences: dict[str, list[str]] = field(default_factory=dict)     # name -> pose names in order

    def check(self) -> None:
        for name, seq in self.sequences.items():
            missing = [p for p in seq if p not in self.poses]
            if missing:
                raise ConfigError(f"planner.sequences.{name} names unknown poses {missing}; "
                                  f"known: {sorted(self.poses)}")
        for v, n in ((self.max_velocity, "max_velocity"), (self.max_acceleration, "max_acceleration"),
                     (self.max_jerk, "max_jerk"), (self.sample_period_s, "sample_period_s")):
            if not v > 0:
                raise ConfigError(f"planner.{n} must be > 0, not {v}")


RECORDER_MIN_SPLIT_SIZE_BYTES = 64 * 1024   # a split part holds at least this much (see RecorderConfig)
RECORDER_MIN_SPLIT_DURATION_S = 1.0        # rosbag2's unit for --max-bag-duration


@dataclass
class RecorderConfig:
    # recording as an interlock: the planner moves the arm only while the recorder records (it
    # pauses a running goal at rest while the recorder is gone or cannot write, and refuses new
    # ones); every shipped launch file sets it
    required: bool = False
    directory: str = "recordings"        # relative to the project root, or absolute
    key_filter: str = "**"               # relative key expression of what is recorded
    # more interface definitions for topics of other ROS 2 nodes, e.g. a workspace's install/share
    # or /opt/ros/jazzy/share (laid out <pkg>/msg/<Type>.msg); shared/msgs is always searched first
    msg_paths: list[str] = field(default_factory=list)
    chunk_size_bytes: int = 1 << 20
    compression: str = "zstd"            # zstd | lz4 | none
    # s; the open chunk is closed, written and fsync'ed at least this often, so a kill -9 or a
    # power cut loses at most this much of the recording (smaller: more, smaller chunks)
    flush_interval_s: float = 0.5
    # split the recording into parts (a directory of <stem>_000.mcap, <stem>_001.mcap, ...) so no
    # file grows past what a disk, an upload or a viewer handles: a part is finished before the
    # message that would take it past this many bytes (its summary comes on top). 0: never
    split_size_bytes: int = 0
    # the same by receipt time: a part holds less than this many seconds of messages. 0: never
    split_duration_s: float = 0.0
    # payload bytes received but not yet written that the recorder holds at most; when a slow disk
    # lets it fill, the recorder stops reading the bus and the publishers wait (they block, nothing
    # is dropped; bus.block_timeout_s bounds the wait) rather than the recorder running out of memory
    max_queue_bytes: int = 256 << 20
    # free space the recorder keeps on its disk: below 4x this it warns on diagnostics; below it it
    # stops cleanly while it still can (the file finished whole) and leaves the ROS graph, which
    # with `required` brings the arm to rest
    min_free_bytes: int = 64 << 20

    @property
    def msg_roots(self) -> list[Path]:
        return [Path(p) if Path(p).is_absolute() else ROOT / p for p in self.msg_paths]

    @property
    def path(self) -> Path:
        p = Path(self.directory)
        return p if p.is_absolute() else ROOT / p

    def check(self) -> None:
        for p in self.msg_roots:
            if not p.is_dir():
                raise ConfigError(f"recorder.msg_paths: {p} is not a directory of interface definitions")
        if not 0 < self.flush_interval_s <= 60:
            raise ConfigError(f"recorder.flush_interval_s {self.flush_interval_s} must be within (0, 60] s")
        if self.chunk_size_bytes < 1:
            raise ConfigError(f"recorder.chunk_size_bytes must be >= 1, not {self.chunk_size_bytes}")
        # each part repeats the URDF and launch file attachments (about 11 KB for the Reactor), so
        # a part much smaller than this would hold them and hardly any data
        if self.split_size_bytes and not self.split_size_bytes >= RECORDER_MIN_SPLIT_SIZE_BYTES:
            raise ConfigError(f"recorder.split_size_bytes must be 0 (never split) or at least "
                              f"{RECORDER_MIN_SPLIT_SIZE_BYTES} bytes, not {self.split_size_bytes}")
        if self.split_size_bytes and self.split_size_bytes < self.chunk_size_bytes:
            raise ConfigError(f"recorder.split_size_bytes {self.split_size_bytes} is smaller than "
                              f"recorder.chunk_size_bytes {self.chunk_size_bytes}: a part must hold a whole chunk; "
                              f"lower chunk_size_bytes or raise split_size_bytes")
        if self.max_queue_bytes < 1 << 20:
            raise ConfigError(f"recorder.max_queue_bytes must be at least 1 MiB ({1 << 20}), "
                              f"not {self.max_queue_bytes}")
        if self.split_duration_s and not RECORDER_MIN_SPLIT_DURATION_S <= self.split_duration_s < float("inf"):
            raise ConfigError(f"recorder.split_duration_s must be 0 (never split) or at least "
                              f"{RECORDER_MIN_SPLIT_DURATION_S:g} s, not {self.split_duration_s}")


@dataclass
class ServoBridgeConfig:
    # serial device of the USB2Dynamixel/U2D2; a /dev/serial/by-id/... link keeps its name when replugged
    port: str = "/dev/ttyUSB0"
    baud: int = 1_000_000                # must match the servos' Baud Rate register (1 = 1 Mbps)
    # ask the USB-serial driver for its low-latency mode (FTDI: 1 ms latency timer instead of 16 ms,
    # which would otherwise dominate every transaction)
    low_latency: bool = True
    servo_map: str = "shared/config/reactor_servos.toml"   # servo IDs, offsets, limits; relative to the root
    command_timeout_s: float = 0.1       # an older position command is stale and the arm holds where it is
    reply_timeout_s: float = 0.02        # a servo that has not answered by then has missed its turn
    max_missed_replies: int = 3          # that many misses in a row from one servo stop the arm
    reconnect_period_s: float = 0.5      # how often a vanished port is looked for again
    # position: MODE_POSITION commands become goal positions (AX-12A). current: the servos run in
    # operating mode 0 and MODE_EFFORT commands become goal currents, so computed torque reaches the
    # motors (MX-64(2.0) servo maps only; the thesis's future work 3)
    operating_mode: str = "position"
    # current mode: stale commands (or a safe stop) hold the arm where it was with this PD in current,
    # per joint, N m/rad and N m s/rad (the gripper: the same at its servo's horn); a goal current of 0
    # would drop the arm (docs/hardware.md)
    hold_stiffness_nm_per_rad: float = 8.0
    hold_damping_nm_s_per_rad: float = 0.25
    # a hold (stale commands, a safe stop) first brakes each joint to rest at this deceleration
    # (rad/s^2 of the servo's horn), then holds it there, rather than pulling it back to where it was
    hold_decel_rad_s2: float = 10.0

    @property
    def servo_map_path(self) -> Path:
        p = Path(self.servo_map)
        return p if p.is_absolute() else ROOT / p

    def check(self) -> None:
        if self.baud <= 0:
            raise ConfigError(f"servo_bridge.baud must be > 0, not {self.baud}")
        for n in ("command_timeout_s", "reply_timeout_s", "reconnect_period_s"):
            if not getattr(self, n) > 0:
                raise ConfigError(f"servo_bridge.{n} must be > 0, not {getattr(self, n)}")
        if self.max_missed_replies < 1:
            raise ConfigError(f"servo_bridge.max_missed_replies must be >= 1, not {self.max_missed_replies}")
        if self.operating_mode not in ("position", "current"):
            raise ConfigError(f"servo_bridge.operating_mode must be 'position' or 'current', "
                              f"not {self.operating_mode!r}")
        if not self.hold_decel_rad_s2 > 0:
            raise ConfigError(f"servo_bridge.hold_decel_rad_s2 must be > 0, not {self.hold_decel_rad_s2}")
        for n in ("hold_stiffness_nm_per_rad", "hold_damping_nm_s_per_rad"):
            if not getattr(self, n) >= 0:
                raise ConfigError(f"servo_bridge.{n} must be >= 0, not {getattr(self, n)}")


@dataclass
class StatePublisherConfig:
    # /tf of the arm's links at most this often (robot_state_publisher's publish_frequency): the
    # joint states come at 1 kHz, which a viewer needs no more than a screen refreshes
    rate_hz: float = 50.0

    def check(self) -> None:
        if not 0 < self.rate_hz <= 1000:
            raise ConfigError(f"state_publisher.rate_hz must be in (0, 1000], not {self.rate_hz}")


@dataclass
class BaseConfig:
    """`[base]`: the mobile platform the arm stands on (docs/mobile.md). No urdf (the default): no
    base, the arm on its fixed table as before. The controller's model stays the arm alone, fixed at
    the mount: robot.urdf is still the one it reads."""
    urdf: str = ""                      # the platform (shared/robots/turtlebot3_waffle.urdf); relative to the root
    mount_frame: str = "arm_mount"      # the platform's link the arm's root link stands on
    # tyre on floor sliding friction: 0.8 for rubber on dry concrete; lower for a dusty or wet floor
    wheel_friction: float = 0.8
    cmd_timeout_s: float = 0.5          # no velocity command for this long: the base ramps to rest

    @property
    def enabled(self) -> bool:
        return bool(self.urdf)

    @property
    def urdf_path(self) -> Path:
        p = Path(self.urdf)
        return p if p.is_absolute() else ROOT / p

    def check(self) -> None:
        if self.enabled and not self.urdf_path.is_file():
            raise ConfigError(f"base.urdf {self.urdf_path} does not exist")
        if not self.mount_frame:
            raise ConfigError("base.mount_frame must name the platform's link the arm stands on")
        if not 0 < self.wheel_friction <= 2.0:
            raise ConfigError(f"base.wheel_friction must be within (0, 2], not {self.wheel_friction}")
        if not self.cmd_timeout_s > 0:
            raise ConfigError(f"base.cmd_timeout_s must be > 0 s, not {self.cmd_timeout_s}")


@dataclass
class LaunchConfig:
    services: list[str] = field(default_factory=lambda: ["router", "recorder", "sim", "controller", "planner",
                                                         "state_publisher"])
    restart: str = "never"               # never | on-failure
    ready_timeout_s: float = 60.0

    def check(self) -> None:
        # servo_bridge: the arm instead of the sim; virtual_servos: tools/virtual_servos.py serving the
        # servo chain on a pty at servo_bridge.port (left out by the launcher when that port is a /dev device)
        from shared import nodes  # the table of services (it needs no configuration: no cycle)
        known = {"router", "virtual_servos"} | set(nodes.BY_NAME)
        bad = [s for s in self.services if s not in known]
        if bad:
            raise ConfigError(f"launch.services names unknown services {bad}; known: {sorted(known)}")


@dataclass
class Config:
    run: RunConfig = field(default_factory=RunConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    launch: LaunchConfig = field(default_factory=LaunchConfig)
    servo_bridge: ServoBridgeConfig = field(default_factory=ServoBridgeConfig)
    state_publisher: StatePublisherConfig = field(default_factory=StatePublisherConfig)
    base: BaseConfig = field(default_factory=BaseConfig)   # the mobile platform; none by default
    source: str = field(default="", metadata=NOT_IN_FILE)   # the TOML text loaded (recorded as attachment)
    path: str = field(default="", metadata=NOT_IN_FILE)


def load(path: str | Path | None = None) -> Config:
    """Read and validate a launch file; ConfigError says what is wrong and where."""
    p = Path(path) if path else DEFAULT_CONFIG
    cfg, text = toml_config.load(Config, p, "config")
    env = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if env:
        if not env.isdigit() or int(env) > MAX_DOMAIN_ID:
            raise ConfigError(f"{p}: ROS_DOMAIN_ID={env!r} in the environment must be an integer 0-{MAX_DOMAIN_ID}")
        cfg.bus.domain_id = int(env)
    cfg.source, cfg.path = text, str(p)
    return cfg


def load_for_tool(prog: str, path: str | Path | None) -> Config | None:
    """`load(path)` for a command-line tool: None, once the error is said on stderr as `prog: ...`
    (the tool then exits 2), when the launch file is not valid."""
    try:
        return load(path)
    except ConfigError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None
