"""Tests for perception/handeye.py on synthetic eye-in-hand data with a known X = T_E_C.

Synthetic set-up (chosen to resemble a calibration run around the knee at the paper's working
distance, ~1 m): a static object O at (0.6, 0, 0) m in the base with a random orientation; the
camera looks at O from 1.0 m, from directions within 60 deg of vertical, with a random roll about
its optical axis (MuJoCo camera convention: the optical axis is -z); the flange pose follows from
the camera pose and a random X (random rotation, translation within +-0.1 m per axis).

Noise model for T_C_O (registration error): T_C_O <- T_C_O @ [exp(w), d] with w and d isotropic
Gaussian, expressed in the object frame (an ICP error turns the model about its own centre, not
about the camera). "0.5 mm and 0.2 deg per pose" is read as the RMS size of the perturbation:
per-axis sigma = 0.5 mm / sqrt(3) and 0.2 deg / sqrt(3).
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import scipy.linalg

from perception.handeye import (
    FILE_FORMAT,
    METHODS,
    HandEyeResult,
    load_handeye,
    residuals,
    save_handeye,
    solve_handeye,
    solve_park_martin,
    solve_tsai_lenz,
)
from perception.transforms import (
    R_to_rotvec,
    inv_T,
    make_T,
    pose_error,
    random_rotation,
    rotvec_to_R,
)

P_OBJECT_M = np.array([0.6, 0.0, 0.0])
VIEW_DISTANCE_M = 1.0
VIEW_CONE_DEG = 60.0


def _random_X(rng: np.random.Generator) -> np.ndarray:
    return make_T(random_rotation(rng), rng.uniform(-0.1, 0.1, 3))


def _look_at(cam_m: np.ndarray, target_m: np.ndarray, roll_rad: float) -> np.ndarray:
    z = (cam_m - target_m) / np.linalg.norm(cam_m - target_m)  # optical axis -z looks at target
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z]) @ rotvec_to_R([0.0, 0.0, roll_rad])


def _noise_T(rng: np.random.Generator, rms_t_m: float, rms_r_deg: float) -> np.ndarray:
    w = rng.normal(0.0, math.radians(rms_r_deg) / math.sqrt(3.0), 3)
    return make_T(rotvec_to_R(w), rng.normal(0.0, rms_t_m / math.sqrt(3.0), 3))


def synthetic_poses(
    seed: int, n: int = 12, rms_t_m: float = 0.0, rms_r_deg: float = 0.0
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """(T_B_E list, T_C_O list, true X) for n views of a static object; see module doc."""
    rng = np.random.default_rng(seed)
    X = _random_X(rng)
    T_B_O = make_T(random_rotation(rng), P_OBJECT_M)
    cos_cone = math.cos(math.radians(VIEW_CONE_DEG))
    T_B_E, T_C_O = [], []
    for _ in range(n):
        d = rng.standard_normal(3)
        d /= np.linalg.norm(d)
        while d[2] < cos_cone:  # rejection sampling: uniform directions within the cone
            d = rng.standard_normal(3)
            d /= np.linalg.norm(d)
        cam_m = P_OBJECT_M + VIEW_DISTANCE_M * d
        T_B_C = make_T(_look_at(cam_m, P_OBJECT_M, rng.uniform(-math.pi, math.pi)), cam_m)
        T_B_E.append(T_B_C @ inv_T(X))
        T_C_O.append(inv_T(T_B_C) @ T_B_O @ _noise_T(rng, rms_t_m, rms_r_deg))
    return T_B_E, T_C_O, X


SOLVERS = {"park_martin": solve_park_martin, "tsai_lenz": solve_tsai_lenz}


# ------------------------------------------------------------------ accuracy


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(5))
def test_recovers_known_X_exactly_without_noise(method, seed):
    T_B_E, T_C_O, X = synthetic_poses(seed)
    result = SOLVERS[method](T_B_E, T_C_O)
    trans_m, rot_deg = pose_error(result.T_E_C, X)
    assert trans_m <= 1e-9
    assert rot_deg <= 1e-9
    assert result.method == method
    assert result.n_poses == 12
    assert result.rotation_max_deg <= 1e-9
    assert result.translation_max_m <= 1e-9
    spread = residuals(T_B_E, T_C_O, result.T_E_C)
    assert spread.rotation_max_deg <= 1e-9
    assert spread.translation_max_m <= 1e-9


@pytest.mark.parametrize("method", METHODS)
def test_seeded_noise_meets_2mm_half_degree(method):
    T_B_E, T_C_O, X = synthetic_poses(seed=0, rms_t_m=0.5e-3, rms_r_deg=0.2)
    trans_m, rot_deg = pose_error(solve_handeye(T_B_E, T_C_O, method).T_E_C, X)
    assert trans_m <= 2e-3
    assert rot_deg <= 0.5


# Noise levels (RMS translation [m], RMS rotation [deg]) per pose, 12 poses, 20 seeds each.
# Measured (deterministic; median / max over the 20 seeds, translation [mm], rotation [deg]):
#   level              park_martin                    tsai_lenz
#   0.1 mm, 0.05 deg   0.28 / 0.59   0.019 / 0.032    0.29 / 0.53   0.018 / 0.086
#   0.25 mm, 0.1 deg   0.57 / 1.16   0.038 / 0.064    0.58 / 1.04   0.035 / 0.167
#   0.5 mm, 0.2 deg    1.13 / 2.32   0.077 / 0.128    1.17 / 2.09   0.070 / 0.329
#   1 mm, 0.5 deg      2.84 / 5.85   0.192 / 0.321    2.89 / 5.32   0.177 / 0.815
# Tsai-Lenz's worst case is seed 117, whose X turns by 180.0 deg (tan(theta_X / 2) -> inf).
# Over 300 other seeds at 0.5 mm / 0.2 deg (both methods): median 1.03 mm / 0.067 deg, 95th
# percentile 2.04 mm, 5.7 % of pose sets above 2 mm, none above 0.25 deg. The translation error is
# mostly the rotation error times the ~1 m lever arm to the object.
NOISE_LEVELS = [(0.1e-3, 0.05), (0.25e-3, 0.1), (0.5e-3, 0.2), (1.0e-3, 0.5)]
N_SEEDS = 20


def _errors_at(method: str, rms_t_m: float, rms_r_deg: float) -> tuple[np.ndarray, np.ndarray]:
    trans, rot = [], []
    for seed in range(N_SEEDS):
        T_B_E, T_C_O, X = synthetic_poses(100 + seed, rms_t_m=rms_t_m, rms_r_deg=rms_r_deg)
        t, r = pose_error(solve_handeye(T_B_E, T_C_O, method).T_E_C, X)
        trans.append(t)
        rot.append(r)
    return np.array(trans), np.array(rot)


@pytest.mark.parametrize("method", METHODS)
def test_error_scales_with_noise_level(method, capsys):
    rows = []
    for rms_t_m, rms_r_deg in NOISE_LEVELS:
        trans, rot = _errors_at(method, rms_t_m, rms_r_deg)
        rows.append((rms_t_m, rms_r_deg, trans, rot))
        # The error must scale with the noise (no floor, no blow-up): the specification's bound
        # (2 mm, 0.5 deg at 0.2 deg per pose) scaled by this level's rotation noise, which
        # dominates the translation error through the ~1 m lever arm.
        scale = rms_r_deg / 0.2
        assert np.median(trans) <= 2e-3 * scale
        assert np.max(rot) <= 0.5 * scale
    with capsys.disabled():
        print(f"\nhand-eye {method}, 12 poses, {N_SEEDS} seeds: median / max error")
        for rms_t_m, rms_r_deg, trans, rot in rows:
            print(
                f"  noise {rms_t_m * 1e3:.2f} mm {rms_r_deg:.2f} deg: "
                f"trans {np.median(trans) * 1e3:.2f} / {np.max(trans) * 1e3:.2f} mm, "
                f"rot {np.median(rot):.3f} / {np.max(rot):.3f} deg"
            )


def test_park_martin_equals_closed_form():
    # R_X = (M^T M)^(-1/2) M^T with M = sum beta alpha^T over the pairs the solver used.
    T_B_E, T_C_O, _ = synthetic_poses(seed=3, rms_t_m=0.5e-3, rms_r_deg=0.2)
    result = solve_park_martin(T_B_E, T_C_O)
    M = np.zeros((3, 3))
    for i, j in result.pairs:
        alpha = R_to_rotvec((inv_T(T_B_E[i]) @ T_B_E[j])[:3, :3])
        beta = R_to_rotvec((T_C_O[i] @ inv_T(T_C_O[j]))[:3, :3])
        M += np.outer(beta, alpha)
    R_closed = np.real(scipy.linalg.inv(scipy.linalg.sqrtm(M.T @ M))) @ M.T
    assert np.allclose(result.T_E_C[:3, :3], R_closed, atol=1e-10)


def test_residuals_detect_a_wrong_X():
    T_B_E, T_C_O, X = synthetic_poses(seed=4)
    X_wrong = X @ make_T(rotvec_to_R([0.0, 0.0, math.radians(1.0)]), [0.005, 0.0, 0.0])
    good = residuals(T_B_E, T_C_O, X)
    bad = residuals(T_B_E, T_C_O, X_wrong)
    assert good.translation_max_m <= 1e-12 and good.rotation_max_deg <= 1e-9
    # A 1 deg / 5 mm error in X displaces the object seen 1 m away by ~17 mm + 5 mm in the
    # camera frame; the views turn that displacement differently in the base, so the implied
    # object poses spread by millimetres (measured: 5.0 mm and 0.63 deg RMS for this seed).
    assert bad.translation_rms_m > 2e-3
    assert bad.rotation_rms_deg > 0.5
    T_B_O_true = T_B_E[0] @ X @ T_C_O[0]
    assert np.allclose(good.T_B_O_mean, T_B_O_true, atol=1e-12)


def test_residuals_under_noise_are_of_the_noise_size():
    T_B_E, T_C_O, _ = synthetic_poses(seed=5, rms_t_m=0.5e-3, rms_r_deg=0.2)
    result = solve_handeye(T_B_E, T_C_O)
    spread = residuals(T_B_E, T_C_O, result.T_E_C)
    # 0.2 deg RMS per pose about the object's centre rotates the object, and 0.5 mm moves it:
    # the spread about the mean pose is of that size.
    assert 0.05 < spread.rotation_rms_deg < 0.4
    assert 0.1e-3 < spread.translation_rms_m < 2e-3
    assert spread.rotation_dev_deg.shape == (12,)


# ------------------------------------------------------------------ pair selection


def test_all_pairs_used_when_views_differ():
    T_B_E, T_C_O, _ = synthetic_poses(seed=6, n=5)
    result = solve_handeye(T_B_E, T_C_O)
    assert result.pairs.tolist() == [[i, j] for i in range(5) for j in range(i + 1, 5)]
    assert result.rotation_residual_deg.shape == (10,)
    assert result.translation_residual_m.shape == (10,)
    assert result.n_pairs == 10


def test_pairs_below_2_deg_and_near_180_deg_are_dropped():
    T_B_E, T_C_O, X = synthetic_poses(seed=7, n=6)
    T_B_O = T_B_E[0] @ X @ T_C_O[0]

    def add_view(T_E_motion: np.ndarray) -> None:
        E_new = T_B_E[0] @ T_E_motion
        T_B_E.append(E_new)
        T_C_O.append(inv_T(E_new @ X) @ T_B_O)

    add_view(make_T(rotvec_to_R(math.radians(1.5) * np.array([0.6, 0.8, 0.0])), [0.01, 0, 0]))
    add_view(make_T(rotvec_to_R(math.radians(179.0) * np.array([0.0, 0.6, 0.8])), [0, 0.01, 0]))
    result = solve_handeye(T_B_E, T_C_O)
    pairs = {tuple(p) for p in result.pairs.tolist()}
    assert (0, 6) not in pairs  # 1.5 deg apart
    assert (0, 7) not in pairs  # 179 deg apart
    angles = [
        math.degrees(np.linalg.norm(R_to_rotvec((inv_T(T_B_E[i]) @ T_B_E[j])[:3, :3])))
        for i, j in result.pairs
    ]
    assert min(angles) >= 2.0 and max(angles) <= 178.0
    assert len(pairs) == 28 - sum(
        1
        for i in range(8)
        for j in range(i + 1, 8)
        if not 2.0
        <= math.degrees(np.linalg.norm(R_to_rotvec((inv_T(T_B_E[i]) @ T_B_E[j])[:3, :3])))
        <= 178.0
    )
    trans_m, rot_deg = pose_error(result.T_E_C, X)
    assert trans_m <= 1e-9 and rot_deg <= 1e-9


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(4))
def test_two_coplanar_pairs_give_a_proper_rotation(method, seed):
    # Three poses whose pair (1, 2) turns by exactly 180 deg (dropped), leaving two pairs with
    # axes x and u in one plane: M has rank two, and the solution must still be the proper
    # rotation X (the SVD's third direction fixed by det = +1, not a reflection).
    rng = np.random.default_rng(seed)
    X = _random_X(rng)
    T_B_O = make_T(random_rotation(rng), P_OBJECT_M)
    # Two turns by 100 deg compose to 180 deg when their axes are acos(-cot^2(50 deg)) apart.
    gap = math.acos(-(1.0 / math.tan(math.radians(50.0))) ** 2)
    u = np.array([math.cos(gap), math.sin(gap), 0.0])
    turns = [np.zeros(3), math.radians(100.0) * np.array([1.0, 0.0, 0.0]), math.radians(100.0) * u]
    T_B_E = [make_T(rotvec_to_R(w), [0.5, 0.1 * k, 1.0]) for k, w in enumerate(turns)]
    T_C_O = [inv_T(E @ X) @ T_B_O for E in T_B_E]
    result = solve_handeye(T_B_E, T_C_O, method)
    assert result.pairs.tolist() == [[0, 1], [0, 2]]
    trans_m, rot_deg = pose_error(result.T_E_C, X)
    assert trans_m <= 1e-9 and rot_deg <= 1e-9


# ------------------------------------------------------------------ refusals


def _single_axis_poses(n: int = 6, jitter_deg: float = 0.0, seed: int = 8):
    """Flange turns about (nearly) one fixed axis; the object stays put."""
    rng = np.random.default_rng(seed)
    X = _random_X(rng)
    T_B_O = make_T(random_rotation(rng), P_OBJECT_M)
    axis = np.array([0.0, 0.0, 1.0])
    T_B_E, T_C_O = [], []
    for k in range(n):
        tilt = rotvec_to_R(math.radians(jitter_deg) * np.array([math.cos(k), math.sin(k), 0.0]))
        R = tilt @ rotvec_to_R(math.radians(20.0 * k) * axis)
        E = make_T(R, [0.5 + 0.05 * k, 0.1 * k, 1.0])
        T_B_E.append(E)
        T_C_O.append(inv_T(E @ X) @ T_B_O)
    return T_B_E, T_C_O


SINGLE_AXIS_MESSAGE = (
    r"hand-eye rotation is not observable: the pose pairs rotate about a single axis "
    r"\(singular-value ratio s2/s1 of M is \d\.\de[-+]\d\d, need >= 1e-02\); "
    r"vary the rotation axes between poses"
)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("jitter_deg", [0.0, 1.0])
def test_rotation_about_one_axis_is_refused(method, jitter_deg):
    T_B_E, T_C_O = _single_axis_poses(jitter_deg=jitter_deg)
    with pytest.raises(ValueError) as info:
        solve_handeye(T_B_E, T_C_O, method)
    assert re.fullmatch(SINGLE_AXIS_MESSAGE, str(info.value)), str(info.value)


def test_mildly_varied_axes_are_accepted():
    T_B_E, T_C_O = _single_axis_poses(jitter_deg=20.0)
    assert solve_handeye(T_B_E, T_C_O).n_pairs == 15


def test_translation_only_motion_is_refused():
    rng = np.random.default_rng(9)
    X, R = _random_X(rng), random_rotation(rng)
    T_B_O = make_T(np.eye(3), P_OBJECT_M)
    T_B_E = [make_T(R, [0.5 + 0.1 * k, 0.0, 1.0]) for k in range(3)]
    T_C_O = [inv_T(E @ X) @ T_B_O for E in T_B_E]
    with pytest.raises(ValueError) as info:
        solve_handeye(T_B_E, T_C_O)
    assert str(info.value) == (
        "hand-eye rotation is not observable: 0 of 3 pose pairs rotate by 2 to 178 deg "
        "(need 2); rotate the flange more between poses, about different axes"
    )


def test_min_pair_rotation_is_configurable():
    T_B_E, T_C_O, _ = synthetic_poses(seed=10, n=4)
    with pytest.raises(ValueError) as info:
        solve_handeye(T_B_E, T_C_O, min_pair_rotation_deg=179.0)
    assert str(info.value) == (
        "hand-eye rotation is not observable: 0 of 6 pose pairs rotate by 179 to 178 deg "
        "(need 2); rotate the flange more between poses, about different axes"
    )


def _bad(index: int, value: np.ndarray, which: str = "T_C_O"):
    T_B_E, T_C_O, _ = synthetic_poses(seed=11, n=4)
    (T_C_O if which == "T_C_O" else T_B_E)[index] = value
    return T_B_E, T_C_O


def _nan_pose() -> np.ndarray:
    T = np.eye(4)
    T[1, 3] = np.nan
    return T


def _scaled_pose() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] *= 1.01
    return T


@pytest.mark.parametrize(
    ("make_args", "message"),
    [
        (lambda: tuple(synthetic_poses(seed=12, n=2)[:2]),
         "hand-eye needs at least 3 poses, got 2"),
        (lambda: (synthetic_poses(seed=12, n=4)[0], synthetic_poses(seed=12, n=3)[1]),
         "T_B_E and T_C_O must have the same length, got 4 and 3"),
        (lambda: _bad(2, _nan_pose()), "T_C_O[2] contains non-finite values"),
        (lambda: _bad(1, np.full((4, 4), np.inf), "T_B_E"), "T_B_E[1] contains non-finite values"),
        (lambda: _bad(3, np.eye(3)), "T_C_O[3]: expected a 4x4 transform, got shape (3, 3)"),
        (lambda: _bad(0, _scaled_pose(), "T_B_E"),
         "T_B_E[0] is not a rigid transform: deviates by 3.0e-02 (allowed 1e-06)"),
    ],
)
@pytest.mark.parametrize("method", METHODS)
def test_bad_input_messages(make_args, message, method):
    T_B_E, T_C_O = make_args()
    with pytest.raises(ValueError) as info:
        solve_handeye(T_B_E, T_C_O, method)
    assert str(info.value) == message


def test_unknown_method_message():
    T_B_E, T_C_O, _ = synthetic_poses(seed=13, n=3)
    with pytest.raises(ValueError) as info:
        solve_handeye(T_B_E, T_C_O, method="x")
    assert str(info.value) == "unknown hand-eye method 'x'; allowed: park_martin, tsai_lenz"


def test_residuals_bad_input_messages():
    T_B_E, T_C_O, X = synthetic_poses(seed=14, n=3)
    with pytest.raises(ValueError) as info:
        residuals(T_B_E[:1], T_C_O[:1], X)
    assert str(info.value) == "pose spread needs at least 2 poses, got 1"
    with pytest.raises(ValueError) as info:
        residuals(T_B_E, T_C_O, np.eye(3))
    assert str(info.value) == "X: expected a 4x4 transform, got shape (3, 3)"


# ------------------------------------------------------------------ result and JSON


def test_result_summary_properties_and_immutability():
    T_B_E, T_C_O, _ = synthetic_poses(seed=15, rms_t_m=0.5e-3, rms_r_deg=0.2)
    r = solve_handeye(T_B_E, T_C_O)
    assert r.rotation_rms_deg == pytest.approx(math.sqrt(np.mean(r.rotation_residual_deg**2)))
    assert r.rotation_max_deg == float(np.max(r.rotation_residual_deg))
    assert r.translation_rms_m == pytest.approx(math.sqrt(np.mean(r.translation_residual_m**2)))
    assert r.translation_max_m == float(np.max(r.translation_residual_m))
    assert 0.0 < r.rotation_rms_deg <= r.rotation_max_deg
    with pytest.raises(ValueError):
        r.T_E_C[0, 0] = 2.0  # read-only array
    with pytest.raises(AttributeError):
        r.method = "tsai_lenz"  # frozen dataclass


def test_json_round_trip(tmp_path):
    T_B_E, T_C_O, X = synthetic_poses(seed=16, rms_t_m=0.5e-3, rms_r_deg=0.2)
    result = solve_handeye(T_B_E, T_C_O, "tsai_lenz")
    trans_m, rot_deg = pose_error(result.T_E_C, X)
    path = tmp_path / "handeye.json"
    save_handeye(
        result,
        path,
        metadata={"timestamp": "2017-06-21T10:00:00Z", "true_error_m": np.float64(trans_m),
                  "true_error_deg": rot_deg, "seed": np.int64(16)},
    )
    loaded = load_handeye(path)
    assert isinstance(loaded, HandEyeResult)
    assert np.array_equal(loaded.T_E_C, result.T_E_C)  # JSON floats round-trip exactly
    assert np.array_equal(loaded.rotation_residual_deg, result.rotation_residual_deg)
    assert np.array_equal(loaded.translation_residual_m, result.translation_residual_m)
    assert np.array_equal(loaded.pairs, result.pairs)
    assert loaded.method == "tsai_lenz"
    assert loaded.n_poses == 12
    assert loaded.metadata == {"timestamp": "2017-06-21T10:00:00Z", "true_error_m": trans_m,
                               "true_error_deg": rot_deg, "seed": 16}
    assert loaded.rotation_rms_deg == result.rotation_rms_deg
    doc = json.loads(path.read_text())
    assert doc["format"] == FILE_FORMAT
    assert doc["summary"]["translation_max_m"] == result.translation_max_m
    assert [p.name for p in tmp_path.iterdir()] == ["handeye.json"]  # no temp file left behind


def test_save_refuses_unserialisable_metadata(tmp_path):
    T_B_E, T_C_O, _ = synthetic_poses(seed=17, n=4)
    result = solve_handeye(T_B_E, T_C_O)
    with pytest.raises(ValueError) as info:
        save_handeye(result, tmp_path / "h.json", metadata={"when": object()})
    assert str(info.value) == (
        "hand-eye metadata is not JSON-serializable: object of type object is not "
        "JSON-serializable"
    )
    with pytest.raises(ValueError) as info:
        save_handeye(result, tmp_path / "h.json", metadata={"err": float("nan")})
    assert str(info.value) == (
        "hand-eye metadata is not JSON-serializable: Out of range float values are not JSON "
        "compliant: nan"
    )
    assert list(tmp_path.iterdir()) == []


def _valid_doc(tmp_path) -> dict:
    T_B_E, T_C_O, _ = synthetic_poses(seed=18, n=4)
    path = tmp_path / "ok.json"
    save_handeye(solve_handeye(T_B_E, T_C_O), path)
    return json.loads(path.read_text())


def _set(key, value):
    def edit(doc):
        doc[key] = value
        return doc
    return edit


def _drop(key):
    def edit(doc):
        del doc[key]
        return doc
    return edit


def _non_rigid(doc):
    doc["T_E_C"][0][0] *= 1.1
    return doc


def _short_residuals(doc):
    doc["translation_residual_m"] = doc["translation_residual_m"][:-1]
    return doc


@pytest.mark.parametrize(
    ("edit", "problem"),
    [
        (_drop("T_E_C"), "missing field 'T_E_C'"),
        (_drop("pairs"), "missing field 'pairs'"),
        (_set("format", "other/2"), "field 'format' must be 'regassist.handeye/1', got 'other/2'"),
        (_set("method", "magic"),
         "field 'method' must be one of park_martin, tsai_lenz, got 'magic'"),
        (_set("n_poses", 2), "field 'n_poses' must be an integer >= 3, got 2"),
        (_set("n_poses", "12"), "field 'n_poses' must be an integer >= 3, got '12'"),
        (_set("T_E_C", [[1, 0, 0], [0, 1, 0], [0, 0, 1]]),
         "field 'T_E_C' must be a 4x4 nested list of finite numbers, got shape (3, 3)"),
        (_set("T_E_C", [[1, 0, 0, "a"], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
         "field 'T_E_C' must be a 4x4 nested list of finite numbers"),
        (_set("T_E_C", "identity"), "field 'T_E_C' must be a 4x4 nested list of finite numbers"),
        (_non_rigid, "field 'T_E_C' is not a rigid transform: deviates by "),
        (_set("pairs", [[1, 0]]),
         "field 'pairs' must be a list of [i, j] integer pairs with 0 <= i < j < n_poses"),
        (_set("pairs", [[0, 4]]),
         "field 'pairs' must be a list of [i, j] integer pairs with 0 <= i < j < n_poses"),
        (_short_residuals, "field 'translation_residual_m' has 5 entries, 'pairs' has 6"),
        (_set("rotation_residual_deg", [-1.0] * 6),
         "field 'rotation_residual_deg' must be a list of finite non-negative numbers"),
        (_set("rotation_residual_deg", [True] * 6),
         "field 'rotation_residual_deg' must be a list of finite non-negative numbers"),
        (_set("metadata", [1, 2]), "field 'metadata' must be a JSON object, got list"),
    ],
)
def test_load_malformed_file_names_file_and_field(tmp_path, edit, problem):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(edit(_valid_doc(tmp_path))))
    with pytest.raises(ValueError) as info:
        load_handeye(path)
    message = str(info.value)
    assert "\n" not in message
    if problem.endswith("deviates by "):  # the deviation is computed: check the rest exactly
        assert re.fullmatch(
            rf"hand-eye file '{path}': {problem}\d\.\de-\d\d \(allowed 1e-06\)", message
        ), message
    else:
        assert message == f"hand-eye file '{path}': {problem}"


def test_load_not_json_and_not_object(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("{not json")
    with pytest.raises(ValueError) as info:
        load_handeye(path)
    assert str(info.value) == (
        f"hand-eye file '{path}': not valid JSON (Expecting property name enclosed in double "
        "quotes at line 1 column 2)"
    )
    path.write_text("[1, 2]")
    with pytest.raises(ValueError) as info:
        load_handeye(path)
    assert str(info.value) == f"hand-eye file '{path}': expected a JSON object, got list"
