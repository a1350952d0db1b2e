"""The simulator: physics, the control and camera clocks, actuation and sensors.

Clocks (DESIGN.md §1): physics at ``physics_hz`` (≥ 500 Hz), control at ``control_hz`` (100 Hz),
depth at ``depth_hz`` (30 Hz, the Xtion's 640×480 rate). One :meth:`Simulation.step` advances one
control period; :meth:`Simulation.poll_depth` returns a frame whenever the camera clock is due.
Everything random (depth noise, torque-sensor noise and bias) draws from generators seeded by
``SimConfig.seed``, so a run is deterministic for a given seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from sim.camera import DepthCamera, DepthFrame
from sim.depth import XtionNoise
from sim.robots import ArmSpec
from sim.scene import CAMERA_NAME, IIWA_PREFIX, LWR4_PREFIX, Scene


class SimulationError(RuntimeError):
    """The physics diverged (NaN, or MuJoCo reported instability)."""


def _positive(name: str, value: float, unit: str) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} {value} {unit} must be a positive number")


@dataclass(frozen=True)
class TorqueSensorConfig:
    """Joint torque sensor model: additive white noise and a constant per-joint bias [N·m].

    Defaults are our estimate for the iiwa's strain-gauge JTS (KUKA does not publish a noise
    figure; ~0.1 N·m rms is what users report for the idle robot): noise σ = 0.1 N·m, bias drawn
    once per joint, uniform in ±0.5 N·m.
    """

    noise_std_nm: float = 0.1
    bias_max_nm: float = 0.5

    def __post_init__(self) -> None:
        for name, v in (("torque sensor noise", self.noise_std_nm),
                        ("torque sensor bias", self.bias_max_nm)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} {v} N*m must be a finite number >= 0")


@dataclass(frozen=True)
class SimConfig:
    physics_hz: float = 500.0
    control_hz: float = 100.0
    depth_hz: float = 30.0
    resolution: tuple[int, int] = (640, 480)
    seed: int = 0
    depth_noise: XtionNoise = field(default_factory=XtionNoise)
    torque_sensor: TorqueSensorConfig = field(default_factory=TorqueSensorConfig)
    render: bool = True
    interpolate_commands: bool = False
    """Ramp the servo targets linearly across the physics substeps of a control period (as a
    real robot's joint interpolator does with 100 Hz set-points) instead of holding each new
    target from the period's first substep. Off by default (the original behaviour). With a
    held target the stiff servos see a staircase, and the drive torque sampled at the end of a
    period is low by about kp * qdot * dt / 2 (measured: 0.73-0.80 of that, e.g. 5.9 N*m on
    joint 1 at 0.1 rad/s), which torque-sensing admittance would read as an external push; with
    interpolation the error is < 0.02 N*m (docs/admittance.md)."""

    def __post_init__(self) -> None:
        _positive("physics rate", self.physics_hz, "Hz")
        _positive("control rate", self.control_hz, "Hz")
        _positive("depth rate", self.depth_hz, "Hz")
        if self.physics_hz < 500:
            raise ValueError(f"physics rate {self.physics_hz} Hz is below the allowed 500 Hz")
        ratio = self.physics_hz / self.control_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"control rate {self.control_hz} Hz must divide the physics rate "
                f"{self.physics_hz} Hz into a whole number of steps"
            )
        if self.depth_hz > self.control_hz:
            raise ValueError(
                f"depth rate {self.depth_hz} Hz must not exceed the control rate "
                f"{self.control_hz} Hz"
            )

    @property
    def substeps(self) -> int:
        return int(round(self.physics_hz / self.control_hz))

    @property
    def control_dt_s(self) -> float:
        return 1.0 / self.control_hz


@dataclass
class ArmHandle:
    """Indices of one arm inside the composed model."""

    key: str
    spec: ArmSpec
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuator_ids: np.ndarray
    torque_sensor_adr: np.ndarray
    flange_site: int
    body_ids: np.ndarray
    target_q: np.ndarray = field(default_factory=lambda: np.zeros(7))

    def __post_init__(self) -> None:
        # the spec is fixed: its limits as arrays once, not on every command
        self.limits = np.asarray(self.spec.joint_limits_rad)  # (7, 2) [rad]
        self.max_speed = np.asarray(self.spec.max_speed_rad_s)  # (7,) [rad/s]
        self.command_lo_rad = self.limits[:, 0] + Simulation.LIMIT_MARGIN_RAD
        self.command_hi_rad = self.limits[:, 1] - Simulation.LIMIT_MARGIN_RAD


def _arm_handle(model: mujoco.MjModel, key: str, prefix: str, spec: ArmSpec) -> ArmHandle:
    def nid(kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(model, kind, f"{prefix}/{name}")
        if i < 0:
            raise ValueError(f"scene has no {kind.name[6:].lower()} '{prefix}/{name}'")
        return i

    J = mujoco.mjtObj
    jids = [nid(J.mjOBJ_JOINT, n) for n in spec.joint_names]
    acts = [nid(J.mjOBJ_ACTUATOR, f"actuator{i + 1}") for i in range(len(jids))]
    sens = [nid(J.mjOBJ_SENSOR, f"torque{i + 1}") for i in range(len(jids))] \
        if key == "iiwa" else []
    bodies = [int(model.jnt_bodyid[j]) for j in jids]
    return ArmHandle(
        key=key,
        spec=spec,
        qpos_adr=np.array([model.jnt_qposadr[j] for j in jids]),
        dof_adr=np.array([model.jnt_dofadr[j] for j in jids]),
        actuator_ids=np.array(acts),
        torque_sensor_adr=np.array([model.sensor_adr[s] for s in sens], dtype=int),
        flange_site=nid(J.mjOBJ_SITE, "flange"),
        body_ids=np.array(bodies),
    )


class Simulation:
    """Steps a :class:`~sim.scene.Scene` on the paper's clocks.

    Commands are joint-position or joint-velocity targets per arm, clipped to the joint limits and
    the arm's speed limits; the servos in the MJCF track them. External agents that act on the
    world (the scripted obstacle, the surgeon's hands) plug in through :meth:`add_agent`.
    """

    LIMIT_MARGIN_RAD = math.radians(1.0)  # commands stay this far inside the joint limits

    def __init__(self, scene: Scene, config: SimConfig | None = None) -> None:
        self.scene = scene
        self.config = config or SimConfig()
        self.model = scene.model
        self.model.opt.timestep = 1.0 / self.config.physics_hz
        self.data = mujoco.MjData(self.model)
        self.arms: dict[str, ArmHandle] = {"iiwa": _arm_handle(self.model, "iiwa", IIWA_PREFIX,
                                                               scene.arms["iiwa"])}
        if "lwr4" in scene.arms:
            self.arms["lwr4"] = _arm_handle(self.model, "lwr4", LWR4_PREFIX, scene.arms["lwr4"])
        self._agents: list = []
        self._camera: DepthCamera | None = None
        self._fault_at_s: float | None = None
        self.reset()

    # ----------------------------------------------------------------- lifecycle
    def reset(self) -> None:
        """Back to ``home`` at t = 0, with fresh seeded noise generators."""
        key = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, "home")
        mujoco.mj_resetDataKeyframe(self.model, self.data, key)
        mujoco.mj_forward(self.model, self.data)
        rng = np.random.default_rng(self.config.seed)
        self._torque_rng = np.random.default_rng(rng.integers(2**63))
        tcfg = self.config.torque_sensor
        self.torque_bias_nm = self._torque_rng.uniform(-tcfg.bias_max_nm, tcfg.bias_max_nm, 7)
        self._depth_seed = int(rng.integers(2**31))
        for arm in self.arms.values():
            arm.target_q = self.data.qpos[arm.qpos_adr].copy()
        self._ctrl_prev = self.data.ctrl.copy()
        self._next_depth_s = 0.0
        self._frames = 0
        self._steps = 0
        if self._camera is not None:
            self._camera.noise.reseed(self._depth_seed)

    @property
    def camera(self) -> DepthCamera:
        """The iiwa's depth camera (created on first use: it needs an OpenGL context)."""
        if self._camera is None:
            w, h = self.config.resolution
            self._camera = DepthCamera(self.model, CAMERA_NAME, w, h, self.config.depth_noise,
                                       seed=self._depth_seed)
        return self._camera

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None

    def add_agent(self, agent) -> None:
        """An agent has ``apply(sim)`` called before every control period."""
        self._agents.append(agent)

    def inject_fault(self, at_time_s: float) -> None:
        """Testing aid: make the physics state NaN at ``at_time_s`` to exercise the failure path."""
        self._fault_at_s = at_time_s

    # ----------------------------------------------------------------- time
    @property
    def time_s(self) -> float:
        return float(self.data.time)

    @property
    def frames_rendered(self) -> int:
        return self._frames

    # ----------------------------------------------------------------- commands
    def command_positions(self, arm: str, q_rad: np.ndarray) -> np.ndarray:
        """Joint-position targets [rad], clipped to limits and to what the speed limits allow in
        one control period from the previous target. Returns the target actually applied."""
        h = self._arm(arm)
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (len(h.qpos_adr),) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint position command for '{arm}' must be 7 finite values")
        step = h.max_speed * self.config.control_dt_s
        self._set_target(h, np.clip(q, h.target_q - step, h.target_q + step))
        return h.target_q.copy()

    def command_velocities(self, arm: str, qdot_rad_s: np.ndarray) -> np.ndarray:
        """Joint-velocity command [rad/s] for the next control period, integrated into the
        position target. The whole vector is scaled (not clipped per joint) to the speed limits,
        so the direction of motion is kept. Returns the velocity actually applied."""
        h = self._arm(arm)
        qd = np.asarray(qdot_rad_s, dtype=float)
        if qd.shape != (len(h.qpos_adr),) or not np.all(np.isfinite(qd)):
            raise ValueError(f"joint velocity command for '{arm}' must be 7 finite values")
        before = h.target_q
        if not qd.any():  # hold (every tick of a still camera): the speed clip is the identity
            self._set_target(h, before)
        else:
            scale = np.max(np.abs(qd) / h.max_speed)
            if scale > 1.0:
                qd = qd / scale
            dt = self.config.control_dt_s
            step = h.max_speed * dt  # the scaled step is within it up to rounding: clip as ever
            self._set_target(h, np.clip(before + qd * dt, before - step, before + step))
        return (h.target_q - before) / self.config.control_dt_s

    def _set_target(self, h: ArmHandle, q: np.ndarray) -> None:
        """The new target [rad], kept LIMIT_MARGIN_RAD inside the joint limits."""
        h.target_q = np.clip(q, h.command_lo_rad, h.command_hi_rad)
        self.data.ctrl[h.actuator_ids] = h.target_q

    def _arm(self, arm: str) -> ArmHandle:
        if arm not in self.arms:
            raise ValueError(f"unknown arm '{arm}'; allowed: {', '.join(self.arms)}")
        return self.arms[arm]

    # ----------------------------------------------------------------- stepping
    def step(self) -> None:
        """Advance one control period (``substeps`` physics steps)."""
        for agent in self._agents:
            agent.apply(self)
        n = self.config.substeps
        if self.config.interpolate_commands:
            start, end = self._ctrl_prev, self.data.ctrl.copy()
            for i in range(n):
                self.data.ctrl[:] = start + (end - start) * ((i + 1) / n)
                mujoco.mj_step(self.model, self.data)
            self._ctrl_prev = end
        else:
            for _ in range(n):
                mujoco.mj_step(self.model, self.data)
            self._ctrl_prev = self.data.ctrl.copy()
        self._steps += 1
        if self._fault_at_s is not None and self.data.time >= self._fault_at_s:
            self.data.qacc[:] = np.nan
            self.data.qpos[:] = np.nan
        self._check_stable()

    def _check_stable(self) -> None:
        bad = self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number
        if bad or not (np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel))):
            raise SimulationError(
                f"physics diverged at t={self.data.time:.3f} s (non-finite state or MuJoCo "
                f"bad-acceleration warning); try a higher --physics-hz"
            )

    def depth_due(self) -> bool:
        return self.config.render and self.data.time + 1e-9 >= self._next_depth_s

    def tick_depth_clock(self) -> bool:
        """Advance the camera clock if a frame is due; True when it was (the caller renders)."""
        if not self.depth_due():
            return False
        self._next_depth_s += 1.0 / self.config.depth_hz
        self._frames += 1
        return True

    def poll_depth(self) -> DepthFrame | None:
        """A new depth frame if the 30 Hz camera clock is due, else None."""
        return self.camera.render(self.data) if self.tick_depth_clock() else None

    # ----------------------------------------------------------------- sensors (what a robot has)
    def joint_positions(self, arm: str) -> np.ndarray:
        """Encoder readings [rad]."""
        return self.data.qpos[self._arm(arm).qpos_adr].copy()

    def joint_velocities(self, arm: str) -> np.ndarray:
        """Joint velocities [rad/s]."""
        return self.data.qvel[self._arm(arm).dof_adr].copy()

    def measured_joint_torques(self, arm: str = "iiwa") -> np.ndarray:
        """Joint torque sensor readings [N·m]: the drive torque delivered at each joint (servo plus
        the controller's gravity compensation), plus the sensor's bias and noise."""
        h = self._arm(arm)
        if h.torque_sensor_adr.size == 0:
            raise ValueError(f"arm '{arm}' has no joint torque sensors")
        clean = self.data.sensordata[h.torque_sensor_adr]
        noise = self._torque_rng.normal(0.0, self.config.torque_sensor.noise_std_nm, clean.shape)
        return clean + self.torque_bias_nm + noise
