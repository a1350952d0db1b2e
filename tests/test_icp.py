"""perception.icp: the nearest-sample grid and ICP against Open3D's and exact answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from perception._open3d import o3d
from perception.icp import IcpTarget, NearestSampleGrid
from perception.registration import model_down
from perception.transforms import make_T, pose_error, rotvec_to_R
from sim.scene import PHANTOM_PARTS


@pytest.fixture(scope="module")
def samples():
    from perception.model import load_bone_model

    model = load_bone_model(PHANTOM_PARTS["femur"])
    down = model_down(model, 0.003)
    return np.asarray(down.points).copy(), np.asarray(down.normals).copy()


def _near_surface(points, normals, rng, n, spread_m):
    i = rng.integers(0, len(points), n)
    return points[i] + normals[i] * rng.normal(0.0, spread_m, (n, 1)) \
        + rng.normal(0.0, spread_m / 3, (n, 3))


def test_grid_finds_the_exact_nearest_sample_almost_always(samples):
    pts, nrm = samples
    grid = NearestSampleGrid(pts, max_distance_m=0.012)
    rng = np.random.default_rng(0)
    q = _near_surface(pts, nrm, rng, 4000, 0.004)
    d_true, j_true = cKDTree(pts).query(q)
    rows, j, d = grid.query(q)
    within = np.flatnonzero(d_true <= 0.012)
    assert len(rows) >= 0.99 * len(within)  # found where a sample is in reach
    assert np.all(d <= 0.012)
    np.testing.assert_allclose(d, np.linalg.norm(q[rows] - pts[j], axis=1), atol=1e-12)
    assert np.mean(j == j_true[rows]) > 0.99
    assert np.all(d >= d_true[rows] - 1e-12)  # never nearer than the true nearest


def test_grid_rejects_points_out_of_reach(samples):
    pts, _ = samples
    grid = NearestSampleGrid(pts, max_distance_m=0.005)
    far = pts.max(axis=0) + np.array([[0.02, 0.0, 0.0], [1.0, 2.0, 3.0], [-5.0, 0.0, 0.0]])
    rows, j, d = grid.query(np.vstack([far, pts[:3] + 0.001]))
    assert rows.tolist() == [3, 4, 5]


def test_point_to_plane_icp_agrees_with_open3d(samples):
    pts, nrm = samples
    target = IcpTarget(pts, nrm, max_distance_m=0.012)
    rng = np.random.default_rng(1)
    reg = o3d().pipelines.registration
    tgt = o3d().geometry.PointCloud(o3d().utility.Vector3dVector(pts))
    tgt.normals = o3d().utility.Vector3dVector(nrm)
    for _ in range(10):
        T_true = make_T(rotvec_to_R(rng.normal(0, math.radians(3), 3)), rng.normal(0, 0.004, 3))
        view = pts[pts[:, 2] > np.median(pts[:, 2])]  # part of the surface, like a view
        src = (view - T_true[:3, 3]) @ T_true[:3, :3]  # T_true maps src onto the target
        src = src + rng.normal(0, 0.0005, src.shape)
        ours = target.align(src, np.eye(4), "plane", 30)
        res = reg.registration_icp(
            o3d().geometry.PointCloud(o3d().utility.Vector3dVector(src)), tgt, 0.012, np.eye(4),
            reg.TransformationEstimationPointToPlane(), reg.ICPConvergenceCriteria(1e-6, 1e-6, 30))
        dm, ddeg = pose_error(ours.T_target_source, np.asarray(res.transformation))
        assert dm < 1e-4 and ddeg < 0.05
        dm, ddeg = pose_error(ours.T_target_source, T_true)
        assert dm < 1e-3 and ddeg < 0.5
        assert ours.fitness > 0.99 and 0.0 < ours.inlier_rmse_m < 0.002 and ours.iterations >= 1


def test_point_to_point_icp_recovers_a_small_motion(samples):
    pts, nrm = samples
    target = IcpTarget(pts, None, max_distance_m=0.012)
    T_true = make_T(rotvec_to_R([0.0, 0.02, 0.01]), [0.002, -0.001, 0.0])
    src = (pts - T_true[:3, 3]) @ T_true[:3, :3]
    res = target.align(src, np.eye(4), "point", 50)
    dm, ddeg = pose_error(res.T_target_source, T_true)
    assert dm < 2e-4 and ddeg < 0.1


def test_allowed_mask_drops_correspondences_to_other_samples(samples):
    pts, nrm = samples
    target = IcpTarget(pts, nrm, max_distance_m=0.012)
    allowed = pts[:, 0] > np.median(pts[:, 0])
    rows, j, _ = target.correspond(pts, allowed)
    assert np.all(allowed[j]) and len(rows) == allowed.sum()
    res = target.align(pts[~allowed], np.eye(4), "plane", 5, allowed=allowed)
    assert res.fitness < 0.6  # the other half finds only the allowed half's near rim


@pytest.mark.parametrize("kwargs, message", [
    (dict(method="gicp"), "unknown ICP variant 'gicp'; allowed: plane, point"),
    (dict(max_iterations=0), "ICP max_iterations must be >= 1, got 0"),
    (dict(allowed=np.ones(3, bool)), "ICP allowed mask must have shape ("),
])
def test_align_rejects_bad_arguments(samples, kwargs, message):
    pts, nrm = samples
    target = IcpTarget(pts[:200], nrm[:200], max_distance_m=0.01)
    with pytest.raises(ValueError, match="^" + message.replace("(", r"\(")):
        target.align(pts[:50], np.eye(4), **kwargs)


def test_bad_targets_and_grids_get_one_line_errors(samples):
    pts, nrm = samples
    with pytest.raises(ValueError, match=r"^ICP target points must be a non-empty \(N, 3\) "
                                         r"array, got shape \(0, 3\)$"):
        IcpTarget(np.zeros((0, 3)), None, 0.01)
    with pytest.raises(ValueError, match=r"^ICP target normals must match"):
        IcpTarget(pts, nrm[:5], 0.01)
    with pytest.raises(ValueError, match=r"^grid cell_m -1.0 must be a positive number$"):
        NearestSampleGrid(pts, 0.01, cell_m=-1.0)
    with pytest.raises(ValueError, match=r"^point-to-plane ICP needs target normals"):
        IcpTarget(pts, None, 0.01).align(pts[:10], np.eye(4))
