"""Segment distances and the LWR4+ end-effector's clearance from a line of sight (sim.truth)."""

from __future__ import annotations

import numpy as np
import pytest

from sim.truth import segment_distance_m, segment_distances_m


def _brute(p0, p1, q0, q1, n=801):
    s = np.linspace(0.0, 1.0, n)
    P = p0 + s[:, None] * (p1 - p0)
    Q = q0 + s[:, None] * (q1 - q0)
    return float(np.min(np.linalg.norm(P[:, None, :] - Q[None, :, :], axis=2)))


def test_segment_distance_matches_brute_force_on_random_segments():
    rng = np.random.default_rng(3)
    for _ in range(200):
        p0, p1, q0, q1 = rng.normal(size=(4, 3))
        exact = segment_distance_m(p0, p1, q0, q1)
        # The sampled minimum is never below the exact one and within one sample step of it.
        brute = _brute(p0, p1, q0, q1)
        assert exact <= brute + 1e-12
        step = max(np.linalg.norm(p1 - p0), np.linalg.norm(q1 - q0)) / 800
        assert brute - exact <= step


@pytest.mark.parametrize(("p0", "p1", "q0", "q1", "expected"), [
    ((0, 0, 0), (1, 0, 0), (0.5, 1, 0), (0.5, 2, 0), 1.0),  # perpendicular, T-shape
    ((0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0), 1.0),  # parallel
    ((0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0), 1.0),  # collinear, apart
    ((0, 0, 0), (1, 0, 0), (0.5, -1, 1), (0.5, 1, 1), 1.0),  # skew, crossing above
    ((0, 0, 0), (0, 0, 0), (1, 1, 0), (1, 1, 0), 2 ** 0.5),  # two points
    ((0, 0, 0), (1, 0, 0), (0.3, 0.4, 0), (0.3, 0.4, 0), 0.4),  # point beside a segment
])
def test_segment_distance_cases(p0, p1, q0, q1, expected):
    assert segment_distance_m(*(np.array(v, float) for v in (p0, p1, q0, q1))) == \
        pytest.approx(expected, abs=1e-12)


@pytest.fixture(scope="module")
def truth():
    import sim  # noqa: F401
    from sim.scene import build_scene
    from sim.simulation import Simulation
    from sim.truth import GroundTruth

    return GroundTruth(Simulation(build_scene()))


def _tool_frame(truth):
    """The tool sphere's centre and an orthonormal (u, w, v), u from the centre to the tip."""
    sphere = next(g for g in truth.obstacle_geoms() if g.type == 2 and g.size[0] == 0.04)
    c = sphere.T_world_geom[:3, 3]
    u = truth.obstacle_tip_world_m - c
    u /= np.linalg.norm(u)
    w = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
    w /= np.linalg.norm(w)
    return c, u, w, np.cross(u, w)


def test_a_point_to_the_line_of_sight_is_to_the_segment_not_the_line():
    # The lab's tip metric: the point as a zero-length segment.
    target, cam = np.array([0.1, 0.2, 0.0]), np.array([0.1, 0.2, 1.0])
    dist = lambda p: segment_distance_m(p, p, target, cam)  # noqa: E731
    assert dist(np.array([0.4, 0.2, 0.5])) == pytest.approx(0.3)
    # beyond either end, the distance is to that end
    assert dist(np.array([0.1, 0.6, 1.3])) == pytest.approx(0.5)
    assert dist(np.array([0.1, 0.2, -0.2])) == pytest.approx(0.2)
    assert segment_distance_m((0.4, 0.2, 0.5), (0.4, 0.2, 0.5), (0.1, 0.2, 0.0),
                              (0.1, 0.2, 1.0)) == pytest.approx(0.3)  # any 3-sequence
    rng = np.random.default_rng(3)
    for p, a0, a1 in rng.normal(size=(50, 3, 3)):  # against the projection onto the segment
        d = a1 - a0
        s = min(1.0, max(0.0, float((p - a0) @ d) / float(d @ d)))
        assert segment_distance_m(p, p, a0, a1) == pytest.approx(
            float(np.linalg.norm(p - (a0 + s * d))), abs=1e-12)


def test_clearance_is_the_tool_sphere_gap(truth):
    c, u, w, v = _tool_frame(truth)
    assert np.linalg.norm(truth.obstacle_tip_world_m - c) == pytest.approx(0.04)
    # A line 0.1 m beside the sphere's centre, across the tool: 0.06 m from its surface (the
    # tool's cylinder is on the far side of the centre, along -u).
    gap = truth.end_effector_clearance_m(c + 0.1 * w - v, c + 0.1 * w + v)
    assert gap == pytest.approx(0.06, abs=1e-9)


def test_clearance_is_zero_through_the_tool(truth):
    c, u, w, v = _tool_frame(truth)
    assert truth.end_effector_clearance_m(c + 0.02 * w - v, c + 0.02 * w + v) == 0.0


def test_clearance_past_the_tool_stem(truth):
    # 0.07 m up the tool from the sphere's centre is the middle of its 15 mm stem: a line 0.05 m
    # beside it clears the stem by 0.035 m and the sphere by hypot(0.07, 0.05) - 0.04.
    c, u, w, v = _tool_frame(truth)
    p = c - 0.07 * u + 0.05 * w
    assert truth.end_effector_clearance_m(p - v, p + v) == pytest.approx(0.035, abs=1e-9)


def test_clearance_without_an_lwr4_is_none():
    import sim  # noqa: F401
    from sim.scene import SceneConfig, build_scene
    from sim.simulation import Simulation
    from sim.truth import GroundTruth

    t = GroundTruth(Simulation(build_scene(SceneConfig(with_lwr4=False))))
    assert t.end_effector_clearance_m(np.zeros(3), np.ones(3)) is None


def _in_cone_reference(truth, target, cam, half_deg=15.0):
    """The test written out per geom and per sample point (what obstacle_in_cone vectorises)."""
    import math

    a = cam - target
    for g in truth.obstacle_geoms():
        half = g.size[1] if g.type in (3, 5) else 0.0
        for s in np.linspace(-1.0, 1.0, 5):
            p = g.T_world_geom[:3, 3] + s * half * g.T_world_geom[:3, 2] - target
            lp = np.linalg.norm(p)
            if not 1e-6 <= lp < np.linalg.norm(a):
                continue
            ang = math.degrees(math.acos(np.clip(p @ a / (lp * np.linalg.norm(a)), -1, 1)))
            if ang - math.degrees(math.asin(min(1.0, g.size[0] / lp))) < half_deg:
                return True
    return False


def test_obstacle_in_cone_matches_the_per_geom_reference():
    import mujoco

    import sim  # noqa: F401
    from sim.scene import build_scene
    from sim.simulation import Simulation
    from sim.truth import GroundTruth

    s = Simulation(build_scene())
    truth = GroundTruth(s)
    rng = np.random.default_rng(5)
    lwr = [j for j in range(s.model.njnt)
           if mujoco.mj_id2name(s.model, mujoco.mjtObj.mjOBJ_JOINT, j).startswith("lwr4/")]
    target = truth.target_world_m
    seen = set()
    for _ in range(300):
        for j in lwr:
            s.data.qpos[s.model.jnt_qposadr[j]] = rng.uniform(-1.5, 1.5)
        mujoco.mj_kinematics(s.model, s.data)
        cam = target + rng.normal(size=3) * 0.3 + [0.0, 0.0, 1.0]
        got = truth.obstacle_in_cone(target, cam)
        assert got == _in_cone_reference(truth, target, cam)
        seen.add(got)
    assert seen == {True, False}  # both answers were exercised


def test_segment_distances_rows_are_the_scalar_floats():
    rng = np.random.default_rng(11)
    P = rng.normal(size=(3000, 4, 3))
    P[::7, 1] = P[::7, 0]  # p a point
    P[::11, 3] = P[::11, 2]  # q a point
    P[::13, 3] = P[::13, 2] + 1e-10  # q nearly a point
    P[::17, 1] = P[::17, 0] + 2.0 * (P[::17, 3] - P[::17, 2])  # parallel
    got = segment_distances_m(P[:, 0], P[:, 1], P[:, 2], P[:, 3])
    np.testing.assert_array_equal(got, [segment_distance_m(*p) for p in P])
    # broadcast: one segment against many
    many = segment_distances_m(P[0, 0], P[0, 1], P[:, 2], P[:, 3])
    np.testing.assert_array_equal(many, [segment_distance_m(P[0, 0], P[0, 1], *p[2:]) for p in P])


def _clearance_reference(truth, p0, p1):
    """end_effector_clearance_m written out per geom with the scalar segment distance."""
    best = np.inf
    m, d = truth._sim.model, truth._sim.data
    for g in truth._ee_geom_ids:
        axial = int(m.geom_type[g]) in (3, 5)
        radius = float(m.geom_size[g, 0]) if axial else float(m.geom_rbound[g])
        half = float(m.geom_size[g, 1]) if axial else 0.0
        c, z = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)[:, 2]
        best = min(best, segment_distance_m(p0, p1, c - half * z, c + half * z) - radius)
    return max(0.0, best)


def test_tick_metrics_match_the_per_tick_truth():
    """GroundTruth.metrics over many stored states gives, row by row, what the per-instant
    calls give at each of those instants."""
    import mujoco

    import sim  # noqa: F401
    from sim.scene import build_scene
    from sim.simulation import Simulation
    from sim.truth import GroundTruth

    s = Simulation(build_scene())
    truth = GroundTruth(s)
    rng = np.random.default_rng(7)
    lwr = [j for j in range(s.model.njnt)
           if mujoco.mj_id2name(s.model, mujoco.mjtObj.mjOBJ_JOINT, j).startswith("lwr4/")]
    states, expected = [], []
    for _ in range(150):
        for j in lwr:
            s.data.qpos[s.model.jnt_qposadr[j]] = rng.uniform(-1.5, 1.5)
        mujoco.mj_kinematics(s.model, s.data)
        if rng.random() < 0.5:  # the bone moved under the tool: the line of sight touches it
            T = truth.T_world_bone
            T[:3, 3] += truth.obstacle_tip_world_m + rng.normal(0.0, 0.03, 3) \
                - truth.target_world_m
            truth.set_bone_pose(T)
        mujoco.mj_camlight(s.model, s.data)
        target, cam = truth.target_world_m, truth.T_world_cam[:3, 3]
        states.append(truth.metric_state())
        assert truth.end_effector_clearance_m(target, cam) == _clearance_reference(truth, target,
                                                                                   cam)
        expected.append((target, cam, truth.obstacle_tip_world_m,
                         _clearance_reference(truth, target, cam),
                         _in_cone_reference(truth, target, cam)))
    m = truth.metrics(np.array(states))
    tgt, cam, tip, clear, cone = (np.array(x) for x in zip(*expected, strict=True))
    np.testing.assert_allclose(m.target_m, tgt, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(m.camera_m, cam)
    np.testing.assert_array_equal(m.tip_m, tip)
    np.testing.assert_allclose(m.clearance_m, clear, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(m.in_cone, cone)
    assert 0 < cone.sum() < len(cone) and (clear == 0).any() and (clear > 0).any()
    one = truth.metrics(np.array(states[:1]))  # one row alone: the same floats
    assert one.clearance_m[0] == m.clearance_m[0] and one.in_cone[0] == m.in_cone[0]
    none = truth.metrics(np.zeros((0, len(states[0]))))  # no ticks: empty metrics
    assert none.target_m.shape == (0, 3) and none.clearance_m.shape == none.in_cone.shape == (0,)


def test_tick_metrics_refuse_states_of_another_shape(truth):
    n = 18 + 12 * len(truth._lwr_geom_ids)
    with pytest.raises(ValueError) as e:
        truth.metrics(np.zeros((4, 5)))
    assert str(e.value) == (f"metric states must be (T, {n}) rows of metric_state(), got "
                            "shape (4, 5)")


def test_metric_state_needs_the_lwr4():
    import sim  # noqa: F401
    from sim.scene import SceneConfig, build_scene
    from sim.simulation import Simulation
    from sim.truth import GroundTruth

    t = GroundTruth(Simulation(build_scene(SceneConfig(with_lwr4=False))))
    with pytest.raises(ValueError, match="the lab's metrics need the LWR4\\+; this scene has none"):
        t.metric_state()
