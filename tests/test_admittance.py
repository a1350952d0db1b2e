"""Torque-sensing admittance (issue 5, eq. 6-8): estimator, projection, composition, limits.

Unit tests run on the robot's own model (sim.kinematics.ArmModel) or plain numpy; the torque
test runs the simulator and compares the estimate, made from the sensors alone, with J^T f
computed here from the hands' forces (ground truth, in the TEST only).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from controllers.admittance import (
    DEFAULT_ADMITTANCE,
    AdmittanceConfig,
    AdmittanceController,
    EscapeInput,
    ServoModel,
    admittance_velocity,
    compose_with_escape,
    cone_closing_row,
    friction_feedforward,
    limit_locks,
    lock_correction,
    speed_cap_scale,
    target_projector,
    validate_admittance,
)
from controllers.frame_f import frame_f_jacobian
from controllers.torque_estimate import (
    ExternalTorqueEstimator,
    TorqueEstimatorConfig,
    lowpass_coefficient,
    soft_deadband,
)
from sim.hands import Push, PushProfile, SurgeonHands
from sim.kinematics import ArmModel
from sim.scene import SceneConfig, build_scene
from sim.simulation import SimConfig, Simulation, TorqueSensorConfig

HOME_LAB = np.radians([0.0, 24.13, 0.0, 31.09, 0.0, 94.78, 0.0])  # the lab's solved home
TARGET = np.array([1.1, 0.0, -0.167])  # the lab's bone centre, base frame [m]
POSES = [HOME_LAB, HOME_LAB + np.radians([20, -10, 15, 10, -20, -15, 30]),
         np.radians([-30, 40, 10, 60, 20, 50, -40])]


@pytest.fixture(scope="module")
def arm():
    return ArmModel()


def _J_m(arm, q, target=TARGET):
    fs = arm.flange(q)
    return frame_f_jacobian(fs.J_flange, target - fs.T_base_flange[:3, 3])


def _flange_fn(arm):
    def f(q):
        fs = arm.flange(q)
        return fs.T_base_flange, fs.J_flange
    return f


def _controller(arm, *, model=None, config=None, estimator_config=None, servo=None,
                q_min=None, q_max=None):
    est = ExternalTorqueEstimator(model or (lambda q, qd, qdd: np.zeros(7)),
                                  config=estimator_config
                                  or TorqueEstimatorConfig(calibration_s=0.01))
    return AdmittanceController(config or AdmittanceConfig(), _flange_fn(arm), est,
                                q_min=arm.q_min if q_min is None else q_min,
                                q_max=arm.q_max if q_max is None else q_max,
                                qdot_max=arm.qdot_max, p_flange_cam_m=np.array([0.05, 0, 0.06]),
                                servo=servo)


# ----------------------------------------------------------------------------- eq. 8
@pytest.mark.parametrize("q", POSES)
def test_projector_keeps_f_still_and_is_idempotent(arm, q):
    J_m = _J_m(arm, q)
    P = target_projector(J_m)
    assert np.abs(J_m[:3] @ P).max() < 1e-9
    assert np.abs(P @ P - P).max() < 1e-9
    assert np.abs(P - P.T).max() < 1e-9
    # what is left is a pure rotation about F: the camera keeps turning
    assert np.linalg.matrix_rank(J_m[3:] @ P, tol=1e-6) == 3


def test_projector_rejects_a_non_frame_jacobian():
    with pytest.raises(ValueError, match=r"J_m must have shape \(6, n\), got \(3, 7\)"):
        target_projector(np.zeros((3, 7)))


# ----------------------------------------------------------------------------- eq. 6
def test_admittance_velocity_is_linear_in_y_and_tau():
    Y = np.asarray(DEFAULT_ADMITTANCE)
    tau = np.array([1.0, -2.0, 0.5, 0.0, 3.0, -1.0, 0.25])
    assert np.allclose(admittance_velocity(2 * Y, tau), 2 * admittance_velocity(Y, tau))
    assert np.allclose(admittance_velocity(Y, 3 * tau), 3 * admittance_velocity(Y, tau))
    assert np.allclose(admittance_velocity(Y, tau), Y * tau)


def test_controller_velocity_scales_linearly_with_y(arm):
    tau_push = np.array([2.0, 1.0, -1.5, 0.8, 1.2, -0.9, 1.1])
    outs = []
    for k in (1.0, 2.0, 4.0):
        cfg = AdmittanceConfig(admittance=tuple(k * np.asarray(DEFAULT_ADMITTANCE)))
        ctrl = _controller(arm, config=cfg)
        ctrl.step(HOME_LAB, np.zeros(7), np.zeros(7), TARGET)  # the calibration tick
        cmd = ctrl.step(HOME_LAB, np.zeros(7), -tau_push, TARGET)  # tau_ext = 0 - measured
        assert cmd.joint_speed_scale == 1.0 and cmd.camera_speed_scale == 1.0
        outs.append(cmd.qdot_motion)
    assert np.linalg.norm(outs[0]) > 1e-3
    assert np.allclose(outs[1], 2 * outs[0], atol=1e-12)
    assert np.allclose(outs[2], 4 * outs[0], atol=1e-12)


def test_modes_projected_holds_f_free_does_not(arm):
    tau_push = np.array([3.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    speeds = {}
    for mode in ("projected", "free"):
        ctrl = _controller(arm, config=AdmittanceConfig(mode=mode))
        ctrl.step(HOME_LAB, np.zeros(7), np.zeros(7), TARGET)
        cmd = ctrl.step(HOME_LAB, np.zeros(7), -tau_push, TARGET)
        speeds[mode] = float(np.linalg.norm(_J_m(arm, HOME_LAB)[:3] @ cmd.qdot_motion))
    assert speeds["projected"] < 1e-9
    assert speeds["free"] > 0.01  # F would move at > 10 mm/s


# ----------------------------------------------------------------------------- estimator
def test_soft_deadband_and_lowpass():
    assert np.array_equal(soft_deadband(np.array([0.3, -0.4, 1.5, -2.0]), 0.5),
                          np.array([0.0, 0.0, 1.0, -1.5]))
    assert lowpass_coefficient(0.01, 0.0) == 1.0
    assert lowpass_coefficient(0.01, 0.02) == pytest.approx(1.0 - math.exp(-0.5))


def test_calibration_removes_the_bias_and_outputs_zero_meanwhile():
    bias = np.array([0.4, -0.3, 0.2, -0.5, 0.1, 0.0, 0.45])
    est = ExternalTorqueEstimator(lambda q, qd, qdd: np.zeros(7),
                                  config=TorqueEstimatorConfig(calibration_s=0.5))
    rng = np.random.default_rng(3)
    for _ in range(49):
        r = est.update(np.zeros(7), np.zeros(7), -bias + rng.normal(0, 0.1, 7))
        assert not r.calibrated and not np.any(r.value)
    r = est.update(np.zeros(7), np.zeros(7), -bias)
    assert est.calibrated
    assert np.abs(est.bias_nm - bias).max() < 0.05  # 50 samples of 0.1 N*m noise: 0.014 rms


def test_no_force_and_noise_under_the_deadband_give_zero_command(arm):
    servo = ServoModel(tuple(arm.model.actuator_gainprm[:7, 0]),
                       tuple(arm.model.dof_frictionloss[:7]))
    ctrl = _controller(arm, servo=servo, estimator_config=TorqueEstimatorConfig(
        calibration_s=0.1, filter_time_constant_s=0.0, deadband_nm=0.5))
    bias = np.array([0.5, -0.5, 0.3, -0.2, 0.1, 0.4, -0.4])
    rng = np.random.default_rng(0)
    for _ in range(10):
        ctrl.step(HOME_LAB, np.zeros(7), bias, TARGET)
    for _ in range(300):  # unfiltered, so every sample must stay inside the band itself
        cmd = ctrl.step(HOME_LAB, np.zeros(7), bias + rng.uniform(-0.49, 0.49, 7), TARGET)
        assert not np.any(cmd.tau_ext.value)
        assert not np.any(cmd.qdot) and not np.any(cmd.qdot_motion)


def test_estimator_validation_messages():
    with pytest.raises(ValueError, match=r"^deadband_nm\[1\] = -0.1 N\*m must be a finite number "
                                         r">= 0$"):
        TorqueEstimatorConfig(deadband_nm=(0.5, -0.1, 0.5, 0.5, 0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match=r"^calibration_s 0 s must be a positive number$"):
        TorqueEstimatorConfig(calibration_s=0)
    est = ExternalTorqueEstimator(lambda q, qd, qdd: np.zeros(7))
    with pytest.raises(ValueError, match=r"^tau_measured must be 7 finite values, got \(6,\)$"):
        est.update(np.zeros(7), np.zeros(7), np.zeros(6))


@pytest.fixture(scope="module")
def lab():
    return build_scene(SceneConfig(with_lwr4=False))


def _jtf(sim, hands):
    dofs = sim.arms["iiwa"].dof_adr
    out = np.zeros(7)
    jacp = np.zeros((3, sim.model.nv))
    for bid, point, f in hands.current_wrenches:
        mujoco.mj_jac(sim.model, sim.data, jacp, None, point, bid)
        out += jacp[:, dofs].T @ f
    return out


@pytest.mark.parametrize("link, force, point", [
    ("link4", (0.0, 20.0, 0.0), (0.0, 0.0, 0.1)),
    ("link6", (10.0, -15.0, 5.0), (0.0, 0.05, 0.0)),
])
def test_a_known_force_gives_tau_ext_equal_to_jt_f_from_the_sensors_alone(lab, link, force,
                                                                          point):
    """Quasi-static arm (the servo holds it: Y = 0) under a constant push, default sensor noise
    and bias: the filtered estimate matches J^T f within 5 %."""
    sim = Simulation(lab, SimConfig(render=False, interpolate_commands=True, seed=5))
    hands = SurgeonHands(sim, PushProfile("t", (Push(link, 1.0, 5.0, force, point, 0.2),)))
    sim.add_agent(hands)
    arm = ArmModel()
    est = ExternalTorqueEstimator(
        lambda q, qd, qdd: arm.inverse_dynamics(q, qd, qdd) - arm.passive_torques(qd),
        config=TorqueEstimatorConfig(calibration_s=1.0))
    errs = []
    while sim.time_s < 3.0 - 1e-9:
        r = est.update(sim.joint_positions("iiwa"), sim.joint_velocities("iiwa"),
                       sim.measured_joint_torques("iiwa"))
        if sim.time_s > 2.0:  # settled: 0.8 s after the ramp
            truth = _jtf(sim, hands)
            errs.append(np.linalg.norm(r.filtered - truth) / np.linalg.norm(truth))
        sim.command_velocities("iiwa", np.zeros(7))
        sim.step()
    assert np.mean(errs) < 0.05 and np.percentile(errs, 95) < 0.08


def test_tau_ext_matches_jt_f_while_the_admittance_moves_the_arm(lab):
    """The feedback loop: servo reaction, inertia and damping are in the sensor reading; the
    model removes them, so the estimate stays J^T f while the push moves the arm."""
    from scenarios import handguide as hg

    sim = Simulation(lab, SimConfig(render=False, interpolate_commands=True, seed=1))
    prof = PushProfile("t", (Push("link4", 0.0, 2.0, (0.0, 20.0, 0.0), (0.0, 0.0, 0.1), 0.4),))
    tr = hg.simulate(sim, hg.Run(prof, AdmittanceConfig(), hold_s=0.1)).arrays()
    moving = (tr["t"] > 1.6) & (tr["t"] < 2.6)  # full force, arm moving
    assert np.linalg.norm(tr["qdot_motion"][moving], axis=1).min() > 0.01
    err = np.linalg.norm(tr["tau_filtered"][moving] - tr["tau_true"][moving], axis=1)
    assert np.mean(err / np.linalg.norm(tr["tau_true"][moving], axis=1)) < 0.05


# ----------------------------------------------------------------------------- composition
def test_cone_closing_row_is_the_rate_of_a_hat_dot_b_hat(arm):
    q = POSES[1]
    fs = arm.flange(q)
    p_cam = np.array([0.05, 0.0, 0.06])
    J_cam = frame_f_jacobian(fs.J_flange, fs.T_base_flange[:3, :3] @ p_cam)[:3]
    obstacle = TARGET + np.array([-0.1, 0.15, 0.2])

    def cos_ab(qq):
        T = arm.flange(qq).T_base_flange
        a = T[:3, :3] @ p_cam + T[:3, 3] - TARGET
        b = obstacle - TARGET
        return float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))

    T = fs.T_base_flange
    c = cone_closing_row(J_cam, T[:3, :3] @ p_cam + T[:3, 3] - TARGET, obstacle - TARGET)
    qdot = np.array([0.1, -0.2, 0.05, 0.1, -0.1, 0.2, 0.3])
    h = 1e-6
    fd = (cos_ab(q + h * qdot) - cos_ab(q - h * qdot)) / (2 * h)
    assert c @ qdot == pytest.approx(fd, rel=1e-6, abs=1e-10)


def test_compose_with_escape_rule():
    c = np.array([1.0, 0.0, 0.0, 0.0])
    escape = np.array([-0.5, 0.1, 0.0, 0.0])  # opens the angle (c . escape < 0)
    toward = np.array([0.8, 0.0, 0.3, 0.0])  # hands close it
    away = np.array([-0.2, 0.0, 0.3, 0.0])  # hands agree
    # escape idle: the hands alone, unchanged
    assert np.array_equal(compose_with_escape(toward, np.zeros(4), c), toward)
    # agreement: plain sum
    assert np.allclose(compose_with_escape(away, escape, c), away + escape)
    # disagreement: escape wins; the hands keep only what does not close the angle
    out = compose_with_escape(toward, escape, c)
    assert c @ out == pytest.approx(c @ escape)
    assert np.allclose(out, escape + np.array([0.0, 0.0, 0.3, 0.0]))
    # with a projector the removal stays inside the projected space
    P = np.diag([1.0, 1.0, 1.0, 0.0])
    c2 = np.array([1.0, 0.0, 0.0, 1.0])
    out = compose_with_escape(P @ np.array([0.5, 0.2, 0.0, 0.0]), escape, c2, P)
    assert c2 @ out == pytest.approx(c2 @ escape)
    assert out[3] == pytest.approx(escape[3])
    # the hands cannot act on the cone at all inside P: escape only
    P0 = np.diag([0.0, 1.0, 1.0, 0.0])
    assert np.allclose(compose_with_escape(np.array([0.3, 0, 0, 0.0]), escape, c, P0), escape)


def test_controller_composes_escape_and_keeps_f(arm):
    """Hands pushing the camera toward an obstacle while the escape runs: the result does not
    close the angle faster than the escape alone, and F's origin still holds."""
    ctrl = _controller(arm, config=AdmittanceConfig(target_gain_per_s=0.0))
    ctrl.step(HOME_LAB, np.zeros(7), np.zeros(7), TARGET)
    J_m = _J_m(arm, HOME_LAB)
    P = target_projector(J_m)
    fs = arm.flange(HOME_LAB)
    R, p_E = fs.T_base_flange[:3, :3], fs.T_base_flange[:3, 3]
    J_cam = frame_f_jacobian(fs.J_flange, R @ ctrl.p_flange_cam_m)[:3]
    cam = p_E + R @ ctrl.p_flange_cam_m
    obstacle = TARGET + 0.3 * (cam - TARGET) / np.linalg.norm(cam - TARGET) + [0, 0.05, 0]
    c = cone_closing_row(J_cam, cam - TARGET, obstacle - TARGET)
    escape = -0.05 * (P @ c) / np.linalg.norm(P @ c)  # leaves the cone, F still
    tau_push = 20.0 * (P @ c) / np.linalg.norm(P @ c) / np.asarray(DEFAULT_ADMITTANCE)
    cmd = ctrl.step(HOME_LAB, np.zeros(7), -tau_push, TARGET, EscapeInput(escape, obstacle))
    assert c @ (P @ (np.asarray(DEFAULT_ADMITTANCE) * tau_push)) > 0  # hands alone would close
    assert c @ cmd.qdot_motion <= c @ escape + 1e-12
    assert np.linalg.norm(J_m[:3] @ cmd.qdot_motion) < 1e-9


# ----------------------------------------------------------------------------- limits and caps
def test_limit_locks_and_lock_correction(arm):
    q_min, q_max = -np.ones(3), np.ones(3)
    q = np.array([0.97, 0.0, -0.97])
    locks = limit_locks(q, np.array([2.0, 5.0, 2.0]), q_min, q_max, 0.02, 0.01)
    assert locks.tolist() == [True, False, False]  # joint 3 moves back inside
    J_m = _J_m(arm, HOME_LAB)
    qdot = target_projector(J_m) @ np.array([0.2, 0.1, -0.3, 0.2, 0.1, 0.4, -0.2])
    locked = np.array([False, False, False, False, False, True, False])
    out = lock_correction(qdot, locked, J_m[:3])
    assert out[5] == 0.0
    assert np.linalg.norm(J_m[:3] @ out) < 1e-9
    assert np.linalg.norm(out) > 0.05  # the rest of the motion survives


def test_a_push_past_a_joint_limit_stops_at_the_limit(arm):
    """Joint 1's upper limit moved to 2 deg beyond home: a steady push on joint 1 stops it 2 deg
    (the margin) inside that limit, i.e. at home, in both modes; F holds in projected mode."""
    q_max = arm.q_max.copy()
    q_max[0] = HOME_LAB[0] + math.radians(2.0)
    for mode in ("projected", "free"):
        ctrl = _controller(arm, config=AdmittanceConfig(mode=mode), q_max=q_max)
        ctrl.step(HOME_LAB, np.zeros(7), np.zeros(7), TARGET)
        cmd = ctrl.step(HOME_LAB, np.zeros(7), -np.array([5.0, 0, 1, 0, 0, 0, 0]), TARGET)
        assert cmd.locked[0] and cmd.qdot_motion[0] == 0.0
        if mode == "projected":
            assert np.linalg.norm(_J_m(arm, HOME_LAB)[:3] @ cmd.qdot_motion) < 1e-9


def test_camera_speed_cap(arm):
    cfg = AdmittanceConfig(admittance=tuple(50 * np.asarray(DEFAULT_ADMITTANCE)), mode="free")
    ctrl = _controller(arm, config=cfg)
    ctrl.step(HOME_LAB, np.zeros(7), np.zeros(7), TARGET)
    cmd = ctrl.step(HOME_LAB, np.zeros(7), -np.array([20.0, 10, 5, 5, 2, 2, 2]), TARGET)
    assert cmd.camera_speed_scale < 1.0
    assert cmd.camera_speed_mps == pytest.approx(0.25)
    assert np.all(np.abs(cmd.qdot_motion) <= arm.qdot_max + 1e-12)
    assert speed_cap_scale(np.ones(3), np.eye(3), 10.0) == 1.0


def test_friction_feedforward_is_zero_at_rest_and_bounded():
    servo = ServoModel((16000.0, 300.0), (0.3, 0.1))
    assert not np.any(friction_feedforward(np.zeros(2), servo))
    ff = friction_feedforward(np.array([1.0, -1.0]), servo)
    assert ff == pytest.approx([0.3 / 16000.0, -0.1 / 300.0])


def test_admittance_validation_messages():
    with pytest.raises(ValueError, match=r"^admittance\[2\] = -0.1 rad/\(N\*m\*s\) must be a "
                                         r"finite number >= 0$"):
        validate_admittance([0.1, 0.1, -0.1, 0.1, 0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match=r"^admittance\[0\] = nan rad/\(N\*m\*s\) must be"):
        AdmittanceConfig(admittance=(float("nan"),) + DEFAULT_ADMITTANCE[1:])
    with pytest.raises(ValueError, match=r"^admittance needs 7 values \(one per joint\), got 3$"):
        validate_admittance([0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match=r"^unknown admittance mode 'fast'; allowed: projected, "
                                         r"free$"):
        AdmittanceConfig(mode="fast")
    with pytest.raises(ValueError, match=r"^stiffness_nm_per_rad\[0\] = 0.0 must be a positive"):
        ServoModel((0.0,), (0.1,))


def test_sensor_config_reaches_the_estimate(lab):
    """With zero noise and bias, the hands-off estimate of the real sensors is exactly zero."""
    sim = Simulation(lab, SimConfig(render=False, interpolate_commands=True,
                                    torque_sensor=TorqueSensorConfig(0.0, 0.0)))
    arm = ArmModel()
    est = ExternalTorqueEstimator(
        lambda q, qd, qdd: arm.inverse_dynamics(q, qd, qdd) - arm.passive_torques(qd),
        config=TorqueEstimatorConfig(calibration_s=0.1))
    for _ in range(30):
        r = est.update(sim.joint_positions("iiwa"), sim.joint_velocities("iiwa"),
                       sim.measured_joint_torques("iiwa"))
        sim.step()
    assert np.abs(r.filtered).max() < 1e-6


def test_fast_wide_pinv_equals_the_damped_svd_pinv(arm):
    from controllers.admittance import _dls_pinv_wide
    from controllers.ik import Damping, dls_pinv

    for q in POSES:
        J1 = _J_m(arm, q)[:3]
        assert np.abs(_dls_pinv_wide(J1, Damping()) - dls_pinv(J1, Damping())).max() < 1e-10
    J = np.array([[1.0, 0.0, 0.0], [0.0, 0.01, 0.0]])  # sigma_min 0.01 < 0.05: damped
    assert np.abs(_dls_pinv_wide(J, Damping()) - dls_pinv(J, Damping())).max() < 1e-10
