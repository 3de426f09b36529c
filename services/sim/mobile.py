"""The arm on its mobile base, stepped: what the sim runs when a launch file has a `[base]`.

`MobileSim` is the Simulator (services/sim/core.py) on the mobile scene (shared/mobile_scene.py):
the arm's commands, servo model, torque limits and safe stop are the Simulator's own, bound to the
arm's joints in the mobile scene. On top of them it plays the Waffle's two XM430s in velocity mode:
`command_wheels` sets their speed targets, each motor's firmware velocity loop (`WheelVelocityLoop`)
turns the target into a torque every step, limited by the motor's torque-speed line (the same
`servo_torque` the arm's servos get), and a watchdog stops the wheels when the targets stop coming.
It reports the base's ground truth and the wheels' encoder angles. Pure core: no bus, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from services.sim.bricks import BrickWorld
from services.sim.core import Simulator, servo_torque
from services.sim.lidar import Lidar
from shared.config import Config
from shared.mobile_scene import (
    ARM_PREFIX,
    BASE_BODY,
    BASE_PREFIX,
    FOOTPRINT_BODY,
    MOUNT_FRAME,
    SCAN_FRAME,
    WAFFLE_URDF,
    WHEEL_FRICTION,
    WHEEL_JOINTS,
    XM430_NO_LOAD_SPEED_RAD_S,
    XM430_STALL_TORQUE_NM,
    build_mobile_model,
)
from shared.site import Scan
from shared.wall import WallSpec

# XM430 Present Velocity: units of 0.229 rev/min (ROBOTIS e-Manual, XM430 control table)
VELOCITY_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0
WHEEL_COMMAND_TIMEOUT_S = 0.2   # no wheel target for this long: the wheels' targets become zero


@dataclass(frozen=True)
class WheelVelocityLoop:
    """Each XM430's velocity loop in velocity mode (its firmware's PI on Present Velocity, quantised
    to 0.229 rev/min), its output within the stall torque (the integral stops growing there). Gains
    tuned in the mobile scene: a 3 ms time constant on the loaded wheel (about 1.5e-3 kg m^2 of base
    reflected to each wheel)."""
    kp_nm_s_per_rad: float = 0.5
    ki_nm_per_rad: float = 20.0
    torque_max_nm: float = XM430_STALL_TORQUE_NM

    def torque_nm(self, target_rad_s: np.ndarray, velocity_rad_s: np.ndarray, integral_nm: np.ndarray,
                  dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The two wheel torques of one step and the loops' new integrals."""
        measured = np.round(velocity_rad_s / VELOCITY_UNIT_RAD_S) * VELOCITY_UNIT_RAD_S
        error = target_rad_s - measured
        tau_max = self.torque_max_nm
        integral = np.clip(integral_nm + self.ki_nm_per_rad * error * dt_s, -tau_max, tau_max)
        torque: np.ndarray = np.clip(self.kp_nm_s_per_rad * error + integral, -tau_max, tau_max)
        return torque, integral


class MobileSim(Simulator):
    """The arm (by its URDF joint names, as the Simulator) on the Waffle; `command_wheels` sets the
    wheels' speed targets, held until the next call or until `wheel_timeout_s` passes without one."""

    def __init__(self, arm_urdf: str | Path, base_urdf: str | Path = WAFFLE_URDF, *, physics_dt_s: float = 0.001,
                 servo_compliance_rad: float = 0.164, servo_compliance_m: float = 0.002, servo_damping: float = 0.1,
                 initial_position: dict[str, float] | None = None, armature: dict[str, float] | None = None,
                 wheel_friction: float = WHEEL_FRICTION, start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 mount_frame: str = MOUNT_FRAME, wheel_timeout_s: float = WHEEL_COMMAND_TIMEOUT_S,
                 wheel_loop: WheelVelocityLoop | None = None, seed: int = 0, wall: WallSpec | None = None):
        # the Simulator sets up the arm's servo model and command state; its fixed-base model is then
        # replaced by the mobile scene and every address re-bound to the arm's joints there
        super().__init__(arm_urdf, physics_dt_s=physics_dt_s, table=False, servo_compliance_rad=servo_compliance_rad,
                         servo_compliance_m=servo_compliance_m, servo_damping=servo_damping, armature=armature)
        self.model = build_mobile_model(arm_urdf, base_urdf, timestep_s=physics_dt_s, armature=armature,
                                        wheel_friction=wheel_friction, start_pose=start_pose, mount_frame=mount_frame,
                                        wall=wall)
        self.data = mujoco.MjData(self.model)
        jids = [self.model.joint(ARM_PREFIX + n).id for n in self.joint_names]
        self._qadr = self.model.jnt_qposadr[jids].copy()
        self._vadr = self.model.jnt_dofadr[jids].copy()
        self._act = np.array([self.model.actuator(ARM_PREFIX + n).id for n in self.joint_names])
        self.lower = self.model.jnt_range[jids, 0].copy()
        self.upper = self.model.jnt_range[jids, 1].copy()
        wheels = [self.model.joint(BASE_PREFIX + n).id for n in WHEEL_JOINTS]
        self._wheel_qadr = self.model.jnt_qposadr[wheels].copy()
        self._wheel_vadr = self.model.jnt_dofadr[wheels].copy()
        self._wheel_act = np.array([self.model.actuator(BASE_PREFIX + n).id for n in WHEEL_JOINTS])
        if not wheel_timeout_s > 0:
            raise ValueError(f"wheel_timeout_s must be > 0 s, not {wheel_timeout_s}")
        self.wheel_loop = wheel_loop or WheelVelocityLoop()
        self.wheel_timeout_s = wheel_timeout_s
        self.wheel_target_rad_s = np.zeros(2)   # the motors' Goal Velocity; zero until commanded
        self.wheel_watchdog_trips = 0           # turning targets dropped to zero for want of a fresh command
        self._wheel_cmd_ns: int | None = None
        self._wheel_integral_nm = np.zeros(2)
        self.seed = seed
        self._lidar: Lidar | None = None
        self.wheel_effort_nm = np.zeros(2)     # what the motors really gave, after the torque-speed line
        self._footprint = self.model.body(FOOTPRINT_BODY).id
        self._base = self.model.body(BASE_BODY).id
        self._tool = self.model.body(ARM_PREFIX + "tool_link").id
        # the XM430s' torque-speed line, and no angle limits: the wheels turn freely
        self._wheel_stall_nm = np.full(2, XM430_STALL_TORQUE_NM)
        self._wheel_no_load_rad_s = np.full(2, XM430_NO_LOAD_SPEED_RAD_S)
        self._wheel_free = (np.full(2, -np.inf), np.full(2, np.inf))
        self._arm_base = self.model.body(ARM_PREFIX + "base_link").id
        self._start_at(initial_position)
        self._effort_step = -1
        if wall is not None:   # the feeder rides on the mount: its slots are where the arm's base is now
            mujoco.mj_kinematics(self.model, self.data)
            self.bricks = BrickWorld(self.model, self.data, wall, arm_prefix=ARM_PREFIX, arm_frame=self.mount_pose)

    @classmethod
    def from_config(cls, cfg: Config, wall: WallSpec | None = None,
                    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> MobileSim:
        """The sim of a launch file whose `[base]` names a platform: the arm of `[robot]` on it, at
        `start_pose` on the floor (x m, y m, yaw rad), on the site of `wall` when there is one."""
        if not cfg.base.enabled:
            raise ValueError(f"{cfg.path or 'the configuration'} has no [base] platform (base.urdf is empty)")
        return cls(cfg.robot.urdf_path, cfg.base.urdf_path, physics_dt_s=cfg.sim.physics_dt_s, wall=wall,
                   start_pose=start_pose,
                   servo_compliance_rad=cfg.sim.servo_compliance_rad, servo_compliance_m=cfg.sim.servo_compliance_m,
                   servo_damping=cfg.sim.servo_damping, initial_position=cfg.robot.initial_position,
                   armature=cfg.robot.armature, wheel_friction=cfg.base.wheel_friction,
                   mount_frame=cfg.base.mount_frame, seed=cfg.run.seed)

    # --- the wheels ---------------------------------------------------------------------------------

    def command_wheels(self, velocity_rad_s: np.ndarray) -> None:
        """The wheels' speed targets (rad/s, left and right), as Goal Velocity in velocity mode;
        stamped with the sim's time for the watchdog."""
        v = np.asarray(velocity_rad_s, dtype=float)
        if v.shape != (2,) or not np.isfinite(v).all():
            raise ValueError(f"wheel speed targets must be 2 finite values (left, right) in rad/s, not "
                             f"{velocity_rad_s!r}")
        self.wheel_target_rad_s = v.copy()
        self._wheel_cmd_ns = self.time_ns

    def stop_wheels(self) -> None:
        """Targets to zero now (the motors brake under their own loops)."""
        self.wheel_target_rad_s = np.zeros(2)
        self._wheel_cmd_ns = None

    @property
    def wheel_position_rad(self) -> np.ndarray:
        """The wheels' angles (left, right), what the XM430s' encoders measure (before quantising)."""
        angle_rad: np.ndarray = self.data.qpos[self._wheel_qadr]
        return angle_rad

    @property
    def wheel_velocity_rad_s(self) -> np.ndarray:
        velocity_rad_s: np.ndarray = self.data.qvel[self._wheel_vadr]
        return velocity_rad_s

    def step(self) -> None:
        if self._wheel_cmd_ns is not None and self.time_ns - self._wheel_cmd_ns > self.wheel_timeout_s * 1e9:
            if self.wheel_target_rad_s.any():   # a trip only when it stops wheels still asked to turn
                self.wheel_watchdog_trips += 1
            self.stop_wheels()
        v_rad_s = self.wheel_velocity_rad_s
        torque_nm, self._wheel_integral_nm = self.wheel_loop.torque_nm(
            self.wheel_target_rad_s, v_rad_s, self._wheel_integral_nm, self.dt_ns * 1e-9)
        self.wheel_effort_nm = servo_torque(torque_nm, v_rad_s, self.wheel_position_rad, self._wheel_stall_nm,
                                            self._wheel_no_load_rad_s, *self._wheel_free)
        self.data.ctrl[self._wheel_act] = self.wheel_effort_nm
        super().step()

    # --- ground truth -------------------------------------------------------------------------------

    def base_pose(self) -> tuple[float, float, float]:
        """Where base_footprint is on the floor: x m, y m, yaw rad (ground truth)."""
        x, y = self.data.xpos[self._footprint, :2]
        r = self.data.xmat[self._footprint].reshape(3, 3)
        return float(x), float(y), math.atan2(r[1, 0], r[0, 0])

    def base_twist(self) -> tuple[float, float]:
        """The base's forward speed (m/s, along its heading) and yaw rate (rad/s), ground truth."""
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, self._footprint, vel, 1)
        return float(vel[3]), float(vel[2])

    def base_tilt_rad(self) -> float:
        """The angle between the platform's up axis and the vertical."""
        return math.acos(min(1.0, float(self.data.xmat[self._base][8])))

    def tool_position_m(self) -> np.ndarray:
        """The arm's tool frame in the world (m)."""
        tool_m: np.ndarray = self.data.xpos[self._tool].copy()
        return tool_m

    def scan(self) -> Scan:
        """The LDS-01's scan now, from its frame, blind to the robot itself (base and arm)."""
        if self._lidar is None:
            self._lidar = Lidar(self.model, BASE_PREFIX + SCAN_FRAME, exclude_root=FOOTPRINT_BODY, seed=self.seed)
        return self._lidar.scan(self.data)

    def mount_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The arm's base frame in the world: position (m) and rotation matrix."""
        b = self._arm_base
        return self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy()


def render_png(sim: MobileSim, path: str | Path, width: int = 640, height: int = 480) -> None:
    """A picture of the scene from the front left (needs an OpenGL context: MUJOCO_GL=egl)."""
    from PIL import Image

    camera = mujoco.MjvCamera()
    x, y, _ = sim.base_pose()
    camera.lookat[:] = [x - 0.02, y, 0.18]
    camera.distance, camera.azimuth, camera.elevation = 1.0, 215.0, -20.0
    with mujoco.Renderer(sim.model, height, width) as renderer:
        renderer.update_scene(sim.data, camera)
        Image.fromarray(renderer.render()).save(str(path))


if __name__ == "__main__":
    # MUJOCO_GL=egl python -m services.sim.mobile docs/images/mobile_scene.png: the arm reaching forward
    import sys

    from shared.messages import JointCommand

    arm_urdf = Path(__file__).resolve().parents[2] / "shared" / "robots" / "phantomx_reactor.urdf"
    demo = MobileSim(arm_urdf, initial_position={"gripper": 0.02},
                     armature={n: 1e-3 for n in ("shoulder_yaw", "wrist_pitch", "wrist_roll")}
                     | {"shoulder_pitch": 2e-3, "elbow_pitch": 2e-3, "gripper": 0.05})
    reach = np.array([0.3, 0.6, 0.5, 0.4, 0.0, 0.02])
    demo.apply(JointCommand(name=list(demo.joint_names), mode=JointCommand.MODE_POSITION, position=reach,
                            velocity=np.zeros(len(reach))))
    for _ in range(1500):
        demo.step()
    render_png(demo, sys.argv[1] if len(sys.argv) > 1 else "mobile_scene.png")
