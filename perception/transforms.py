"""Rigid-transform helpers shared across the project (pure numpy, no state).

Conventions (docs: /work/shared/DESIGN.md §2):
- ``T_a_b`` is a 4x4 homogeneous transform mapping frame-b coordinates into frame a, so
  ``T_a_c = T_a_b @ T_b_c`` and ``p_a = T_a_b @ p_b``.
- Rotation vectors are axis * angle [rad] with the angle in [0, pi] (the log map of SO(3)).
- Quaternions are scalar-first ``(w, x, y, z)`` (MuJoCo's order), unit norm, returned with
  ``w >= 0``; when ``w == 0`` (a 180 deg turn) the first non-zero of ``x, y, z`` is made positive,
  so every rotation has exactly one quaternion.

Every function validates the shape of its inputs and raises a one-line ``ValueError`` naming the
bad shape, e.g. ``expected a 4x4 transform, got shape (3, 3)``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "R_to_quat_wxyz",
    "R_to_rotvec",
    "inv_T",
    "make_T",
    "pose_error",
    "quat_wxyz_to_R",
    "random_rotation",
    "rotation_angle_deg",
    "rotvec_to_R",
    "skew",
    "transform_points",
]

# Below this angle [rad] the Rodrigues coefficients sin(t)/t and (1 - cos(t))/t^2 are evaluated
# by their Taylor series: the truncation error of the 3-term series is O(t^6) ~ 1e-24 at 1e-4,
# far below float64 epsilon, while the closed forms lose digits to cancellation there.
_SMALL_ANGLE_RAD = 1e-4

# Above this angle [rad] R_to_rotvec reads the axis from the symmetric part of R instead of the
# antisymmetric part: the antisymmetric part is sin(theta) * [n]x, whose relative error grows like
# eps / sin(theta) near pi, while the symmetric part is (1 - cos(theta)) n n^T, well conditioned
# for theta > pi / 2. The switch point only has to lie in the range where both are accurate;
# 2.5 rad (143 deg) was chosen as such a point.
_NEAR_PI_RAD = 2.5


def _as_array(value, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"expected {what}, got shape {arr.shape}")
    return arr


def _as_T(T) -> np.ndarray:
    return _as_array(T, (4, 4), "a 4x4 transform")


def _as_R(R) -> np.ndarray:
    return _as_array(R, (3, 3), "a 3x3 rotation matrix")


def _as_vec3(v, what: str = "a 3-vector") -> np.ndarray:
    return _as_array(v, (3,), what)


def make_T(R, t) -> np.ndarray:
    """Homogeneous 4x4 transform from a 3x3 rotation ``R`` and a translation ``t`` [m]."""
    R = _as_R(R)
    t = _as_vec3(t, "a 3-vector translation")
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def inv_T(T) -> np.ndarray:
    """Inverse of a rigid transform, using R^T (exact for rigid T, no general matrix inverse)."""
    T = _as_T(T)
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def skew(v) -> np.ndarray:
    """The 3x3 cross-product matrix [v]x, so that ``skew(v) @ w == np.cross(v, w)``."""
    x, y, z = _as_vec3(v)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _vee_antisym(R: np.ndarray) -> np.ndarray:
    """vee((R - R^T) / 2) = sin(theta) * n for a rotation R."""
    return 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def _angle_rad(R: np.ndarray) -> float:
    """Rotation angle in [0, pi], accurate over the whole range.

    ``arccos((tr R - 1) / 2)`` loses half the digits near 0 and pi; atan2 of the sine (from the
    antisymmetric part) and the cosine (from the trace) does not.
    """
    s = float(np.linalg.norm(_vee_antisym(R)))
    c = 0.5 * (float(np.trace(R)) - 1.0)
    return math.atan2(s, c)


def rotation_angle_deg(R) -> float:
    """Angle [deg] in [0, 180] of the rotation ``R`` about its axis."""
    return math.degrees(_angle_rad(_as_R(R)))


def rotvec_to_R(rotvec) -> np.ndarray:
    """Exponential map: rotation vector (axis * angle [rad]) to a 3x3 rotation (Rodrigues)."""
    w = _as_vec3(rotvec, "a 3-vector rotation vector")
    theta = float(np.linalg.norm(w))
    if theta < _SMALL_ANGLE_RAD:
        t2 = theta * theta
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0  # sin(t) / t
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0  # (1 - cos(t)) / t^2
    else:
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / (theta * theta)
    K = skew(w)
    return np.eye(3) + a * K + b * (K @ K)


def R_to_rotvec(R) -> np.ndarray:
    """Log map: 3x3 rotation to a rotation vector (axis * angle [rad]), angle in [0, pi].

    Accurate near 0 (series for theta / sin(theta)) and near pi (axis from the symmetric part of
    R, sign from the antisymmetric part). At exactly pi both ``+n pi`` and ``-n pi`` are valid; the
    sign is then whichever the symmetric part yields first (no canonical choice is made).
    """
    R = _as_R(R)
    theta = _angle_rad(R)
    v = _vee_antisym(R)  # sin(theta) * n
    if theta < _SMALL_ANGLE_RAD:
        t2 = theta * theta
        return v * (1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0)  # theta / sin(theta) series
    if theta < _NEAR_PI_RAD:
        return v * (theta / math.sin(theta))
    # Near pi: (R + R^T) / 2 - cos(theta) I = (1 - cos(theta)) n n^T.
    c = math.cos(theta)
    S = 0.5 * (R + R.T) - c * np.eye(3)
    k = int(np.argmax(np.diag(S)))
    n = S[:, k] / math.sqrt(S[k, k] * (1.0 - c))
    n /= np.linalg.norm(n)
    if float(n @ v) < 0.0:
        n = -n
    return n * theta


def quat_wxyz_to_R(q) -> np.ndarray:
    """Quaternion ``(w, x, y, z)`` to a 3x3 rotation. The quaternion is normalised first."""
    q = _as_array(q, (4,), "a quaternion (w, x, y, z) of shape (4,)")
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"quaternion must be finite and non-zero, got {q.tolist()}")
    w, x, y, z = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def R_to_quat_wxyz(R) -> np.ndarray:
    """3x3 rotation to the unit quaternion ``(w, x, y, z)`` with ``w >= 0`` (see module doc).

    Shepperd's method: build the quaternion from the largest of w^2, x^2, y^2, z^2 so that no
    small number is divided by.
    """
    R = _as_R(R)
    tr = float(np.trace(R))
    diag = np.diag(R)
    k = int(np.argmax([tr, *diag]))
    if k == 0:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s])
    else:
        i = k - 1
        j, m = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[m, m], 0.0))
        q = np.empty(4)
        q[0] = (R[m, j] - R[j, m]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + m] = (R[m, i] + R[i, m]) / s
    q /= np.linalg.norm(q)
    if q[0] < 0.0:
        q = -q
    elif q[0] == 0.0:
        first = q[1:][np.flatnonzero(q[1:])[0]]
        if first < 0.0:
            q = -q
    return q


def transform_points(T, P) -> np.ndarray:
    """Apply ``T`` to points ``P`` [m] of shape (N, 3) or (3,); the result has P's shape."""
    T = _as_T(T)
    P = np.asarray(P, dtype=float)
    if P.shape == (3,):
        return T[:3, :3] @ P + T[:3, 3]
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"expected points of shape (N, 3) or (3,), got shape {P.shape}")
    return P @ T[:3, :3].T + T[:3, 3]


def pose_error(T_est, T_true) -> tuple[float, float]:
    """``(translation error [m], rotation error [deg])`` between two transforms.

    Translation error is ``|t_est - t_true|``; rotation error is the angle of
    ``R_est^T R_true``.
    """
    T_est = _as_T(T_est)
    T_true = _as_T(T_true)
    trans_m = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    rot_deg = math.degrees(_angle_rad(T_est[:3, :3].T @ T_true[:3, :3]))
    return trans_m, rot_deg


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly from SO(3) (normalised 4-D Gaussian -> unit quaternion)."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"expected a numpy.random.Generator, got {type(rng).__name__}")
    while True:
        q = rng.standard_normal(4)
        if np.linalg.norm(q) > 1e-6:  # the zero vector has no direction; redraw (p ~ 1e-24)
            return quat_wxyz_to_R(q)
