"""Eye-in-hand calibration: estimate X = T_E_C (camera -> flange) from AX = XB.

Setup. A camera C is rigidly mounted on the iiwa flange E. For poses i = 0..N-1 we know the
flange pose ``T_B_E[i]`` (base <- flange, forward kinematics) and the pose ``T_C_O[i]`` of an
object O that does not move in the base (camera <- object, from registration). The object's pose
in the base is therefore the same at every pose::

    T_B_O = T_B_E[i] @ X @ T_C_O[i] = T_B_E[j] @ X @ T_C_O[j]       for all i, j.

Left-multiplying by inv(T_B_E[i]) and right-multiplying by inv(T_C_O[j]) gives, for each pair,

    A_ij @ X = X @ B_ij,    A_ij = inv(T_B_E[i]) @ T_B_E[j],    B_ij = T_C_O[i] @ inv(T_C_O[j]).

A_ij is the flange motion from pose i to pose j expressed in the flange frame at i; B_ij is the
same motion seen by the camera. Splitting rotation and translation::

    R_A R_X = R_X R_B                    (rotation; so log(R_A) = R_X log(R_B))
    (R_A - I) t_X = R_X t_B - t_A        (translation, linear in t_X once R_X is known)

(The paper adopts "a calibration method (Sciavicco & Siciliano, 2012)" for this step, i.e.
L. Sciavicco and B. Siciliano, "Modelling and Control of Robot Manipulators", Springer 2012;
the two solvers below are the standard closed-form solutions of AX = XB.)

Pairs. Every pair i < j is used (N(N-1)/2 pairs), not only consecutive ones: the result then does
not depend on the order the poses were taken in and each pose's noise is averaged over N-1
equations. Measured on 300 synthetic 12-pose sets (0.5 mm / 0.2 deg RMS registration noise per
pose, views as in tests/test_handeye.py): all pairs gave mean errors of 1.09 mm / 0.068 deg,
consecutive pairs 1.38 mm / 0.083 deg. A pair whose flange rotation is below
``min_pair_rotation_deg`` (default 2 deg, as specified for this module) is dropped: its rotation
axis is dominated by noise and it carries no rotation information, and its (R_A - I) is nearly
zero so it barely constrains t_X either. A pair whose rotation is above ``MAX_PAIR_ROTATION_DEG``
is dropped too: at 180 deg the log map's axis sign is ambiguous, so noise can flip log(R_B)
against log(R_A) and the pair would pull the estimate the wrong way.

Observability. The rotation is determined only if the rotation axes of the kept pairs span at
least two directions. This is checked on M = sum_k beta_k alpha_k^T (alpha = log R_A,
beta = log R_B): all axes parallel makes M rank one, so the ratio of its second to its largest
singular value goes to 0. Rank two suffices (the SVD solution below fixes the third direction by
det R = +1), so the ratio s2/s1 is tested rather than the full condition number s1/s3. Once two
axes are present, the stacked (R_A - I) has full rank too, so the translation is observable.

Methods.
- ``park_martin``: F. C. Park and B. J. Martin, "Robot sensor calibration: solving AX = XB on
  the Euclidean group", IEEE Trans. Robotics and Automation 10(5), 1994. R_X = (M^T M)^(-1/2) M^T
  (the rotation nearest to M^T). Computed as U diag(1, 1, d) V^T from the SVD M^T = U S V^T,
  d = sign det(U V^T): identical to the closed form when M is invertible with det M > 0, and
  still a proper rotation when M has rank two or when noise makes det M < 0.
- ``tsai_lenz``: R. Y. Tsai and R. K. Lenz, "A new technique for fully autonomous and efficient
  3D robotics hand/eye calibration", IEEE Trans. Robotics and Automation 5(3), 1989. With
  P = 2 sin(theta / 2) n for each rotation, skew(P_A + P_B) p' = P_B - P_A is solved by least
  squares for p' = tan(theta_X / 2) n_X. It degrades as theta_X approaches 180 deg (tan -> inf):
  measured 0.33 deg error against Park-Martin's 0.13 deg on a noisy pose set whose X turns by
  180.0 deg (tests/test_handeye.py, seed 117); elsewhere the two agree closely.
Both share the pair selection, the observability check and the translation step.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from perception.transforms import R_to_rotvec, inv_T, rotvec_to_R, skew

__all__ = [
    "FILE_FORMAT",
    "METHODS",
    "HandEyeResult",
    "ObjectPoseSpread",
    "load_handeye",
    "residuals",
    "save_handeye",
    "solve_handeye",
    "solve_park_martin",
    "solve_tsai_lenz",
]

METHODS: tuple[str, ...] = ("park_martin", "tsai_lenz")
FILE_FORMAT = "regassist.handeye/1"
MIN_POSES = 3

# Pairs whose flange rotation is below this [deg] are dropped (value set by this module's spec:
# such pairs carry no rotation information).
DEFAULT_MIN_PAIR_ROTATION_DEG = 2.0
# Pairs whose flange rotation is above this [deg] are dropped (log-map sign ambiguity near 180
# deg, see module doc). 2 deg below 180 is 10x the 0.2 deg per-pose registration noise the tests
# use, so a noisy B cannot cross 180 deg while A stays below this bound. Chosen, not measured.
MAX_PAIR_ROTATION_DEG = 178.0
# Minimum s2 / s1 of M (see module doc). Chosen from a measured sweep: 12 poses, registration
# noise of RMS 0.5 mm / 0.2 deg per pose, flange rotations up to +-90 deg about axes within a cone
# of half-angle phi, 100 seeds per phi. Median s2/s1 and median rotation error of X:
#   phi  0.5 deg: 1.5e-5, 5.1 deg    phi  5 deg: 1.5e-3, 0.59 deg    phi 20 deg: 2.4e-2, 0.16 deg
#   phi  2   deg: 2.4e-4, 1.4 deg    phi 10 deg: 6.0e-3, 0.30 deg    phi 45 deg: 1.3e-1, 0.10 deg
# i.e. error ~ 0.12 * (per-pose rotation noise) / sqrt(s2/s1). Below 1e-2 the calibrated rotation
# is worse than a single pose's registration noise, which is refused as "not observable". The
# varied views used in tests/test_handeye.py give s2/s1 >= 0.09 (min over 300 seeds).
DEFAULT_MIN_SINGULAR_RATIO = 1e-2
# Input transforms must be rigid to this tolerance: max |R^T R - I| and |det R - 1|, and the
# bottom row must be (0, 0, 0, 1) to it. float64 kinematics and registration results are rigid
# to ~1e-12; anything off by 1e-6 was scaled or corrupted upstream. Chosen, not measured.
RIGID_TOL = 1e-6


# --------------------------------------------------------------------------------------------
# Results


def _frozen_array(value, dtype=float) -> np.ndarray:
    arr = np.array(value, dtype=dtype)  # a copy: the caller's array stays theirs
    arr.setflags(write=False)
    return arr


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values.size else 0.0


def _max(values: np.ndarray) -> float:
    return float(np.max(values)) if values.size else 0.0


@dataclass(frozen=True, eq=False)
class HandEyeResult:
    """An estimated hand-eye transform and its per-pair AX = XB residuals.

    Attributes:
        T_E_C: (4, 4) estimated X, mapping camera coordinates into flange coordinates [m].
        rotation_residual_deg: (K,) angle of (A X)^-1 (X B) for each used pair [deg].
        translation_residual_m: (K,) |translation of A X - translation of X B| per pair [m].
        method: solver name, one of ``METHODS``.
        n_poses: number of input poses N.
        pairs: (K, 2) indices (i, j), i < j, of the pose pairs used, row k <-> residual k.
        metadata: free-form JSON-serialisable information (e.g. a timestamp, a known true error).
    """

    T_E_C: np.ndarray
    rotation_residual_deg: np.ndarray
    translation_residual_m: np.ndarray
    method: str
    n_poses: int
    pairs: np.ndarray
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_E_C", _frozen_array(self.T_E_C))
        object.__setattr__(self, "rotation_residual_deg", _frozen_array(self.rotation_residual_deg))
        object.__setattr__(
            self, "translation_residual_m", _frozen_array(self.translation_residual_m)
        )
        object.__setattr__(self, "pairs", _frozen_array(self.pairs, dtype=int).reshape(-1, 2))
        object.__setattr__(self, "metadata", dict(self.metadata))

    @property
    def n_pairs(self) -> int:
        """Number of pose pairs used in the solve."""
        return int(self.pairs.shape[0])

    @property
    def rotation_rms_deg(self) -> float:
        """RMS of the per-pair rotation residuals [deg]."""
        return _rms(self.rotation_residual_deg)

    @property
    def rotation_max_deg(self) -> float:
        """Largest per-pair rotation residual [deg]."""
        return _max(self.rotation_residual_deg)

    @property
    def translation_rms_m(self) -> float:
        """RMS of the per-pair translation residuals [m]."""
        return _rms(self.translation_residual_m)

    @property
    def translation_max_m(self) -> float:
        """Largest per-pair translation residual [m]."""
        return _max(self.translation_residual_m)


@dataclass(frozen=True, eq=False)
class ObjectPoseSpread:
    """Spread of the implied object pose T_B_O[i] = T_B_E[i] @ X @ T_C_O[i] about its mean.

    With the true X and noise-free inputs every T_B_O[i] is the same, so the spread is a
    self-check that needs no ground truth.

    Attributes:
        T_B_O_mean: (4, 4) mean object pose in the base: the mean translation and the chordal
            L2 mean rotation (the rotation nearest to the sum of the rotation matrices).
        rotation_dev_deg: (N,) angle between each R_B_O[i] and the mean rotation [deg].
        translation_dev_m: (N,) distance of each t_B_O[i] from the mean translation [m].
    """

    T_B_O_mean: np.ndarray
    rotation_dev_deg: np.ndarray
    translation_dev_m: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_B_O_mean", _frozen_array(self.T_B_O_mean))
        object.__setattr__(self, "rotation_dev_deg", _frozen_array(self.rotation_dev_deg))
        object.__setattr__(self, "translation_dev_m", _frozen_array(self.translation_dev_m))

    @property
    def rotation_rms_deg(self) -> float:
        """RMS rotation deviation from the mean [deg]."""
        return _rms(self.rotation_dev_deg)

    @property
    def rotation_max_deg(self) -> float:
        """Largest rotation deviation from the mean [deg]."""
        return _max(self.rotation_dev_deg)

    @property
    def translation_rms_m(self) -> float:
        """RMS translation deviation from the mean [m]."""
        return _rms(self.translation_dev_m)

    @property
    def translation_max_m(self) -> float:
        """Largest translation deviation from the mean [m]."""
        return _max(self.translation_dev_m)


# --------------------------------------------------------------------------------------------
# Input validation


def _rigidity_error(T: np.ndarray) -> float:
    """Largest deviation of T from a rigid transform (orthonormality, det, bottom row)."""
    R = T[:3, :3]
    ortho = float(np.max(np.abs(R.T @ R - np.eye(3))))
    det = abs(float(np.linalg.det(R)) - 1.0)
    bottom = float(np.max(np.abs(T[3] - np.array([0.0, 0.0, 0.0, 1.0]))))
    return max(ortho, det, bottom)


def _check_transform(value, name: str) -> np.ndarray:
    T = np.asarray(value, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"{name}: expected a 4x4 transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} contains non-finite values")
    err = _rigidity_error(T)
    if err > RIGID_TOL:
        raise ValueError(
            f"{name} is not a rigid transform: deviates by {err:.1e} (allowed {RIGID_TOL:.0e})"
        )
    return T


def _check_pose_lists(T_B_E, T_C_O, min_poses: int, purpose: str):
    n_e, n_c = len(T_B_E), len(T_C_O)
    if n_e != n_c:
        raise ValueError(f"T_B_E and T_C_O must have the same length, got {n_e} and {n_c}")
    if n_e < min_poses:
        raise ValueError(f"{purpose} needs at least {min_poses} poses, got {n_e}")
    E = np.stack([_check_transform(T, f"T_B_E[{i}]") for i, T in enumerate(T_B_E)])
    C = np.stack([_check_transform(T, f"T_C_O[{i}]") for i, T in enumerate(T_C_O)])
    return E, C


# --------------------------------------------------------------------------------------------
# Relative motions


@dataclass(frozen=True, eq=False)
class _Motions:
    pairs: np.ndarray  # (K, 2) int
    A: np.ndarray  # (K, 4, 4) flange motions
    B: np.ndarray  # (K, 4, 4) camera-seen motions
    alpha: np.ndarray  # (K, 3) log R_A [rad]
    beta: np.ndarray  # (K, 3) log R_B [rad]


def _relative_motions(
    E: np.ndarray, C: np.ndarray, min_pair_rotation_deg: float, min_singular_ratio: float
) -> _Motions:
    n = E.shape[0]
    lo, hi = math.radians(min_pair_rotation_deg), math.radians(MAX_PAIR_ROTATION_DEG)
    pairs, A, B, alpha, beta = [], [], [], [], []
    for i in range(n):
        E_i_inv = inv_T(E[i])
        for j in range(i + 1, n):
            A_ij = E_i_inv @ E[j]
            a = R_to_rotvec(A_ij[:3, :3])
            if not lo <= np.linalg.norm(a) <= hi:
                continue
            B_ij = C[i] @ inv_T(C[j])
            pairs.append((i, j))
            A.append(A_ij)
            B.append(B_ij)
            alpha.append(a)
            beta.append(R_to_rotvec(B_ij[:3, :3]))
    n_all = n * (n - 1) // 2
    if len(pairs) < 2:
        raise ValueError(
            f"hand-eye rotation is not observable: {len(pairs)} of {n_all} pose pairs rotate by "
            f"{min_pair_rotation_deg:g} to {MAX_PAIR_ROTATION_DEG:g} deg (need 2); "
            "rotate the flange more between poses, about different axes"
        )
    alpha_arr, beta_arr = np.array(alpha), np.array(beta)
    s = np.linalg.svd(beta_arr.T @ alpha_arr, compute_uv=False)  # M = sum beta alpha^T
    ratio = float(s[1] / s[0])
    if ratio < min_singular_ratio:
        raise ValueError(
            "hand-eye rotation is not observable: the pose pairs rotate about a single axis "
            f"(singular-value ratio s2/s1 of M is {ratio:.1e}, need >= {min_singular_ratio:.0e}); "
            "vary the rotation axes between poses"
        )
    return _Motions(np.array(pairs, dtype=int), np.array(A), np.array(B), alpha_arr, beta_arr)


# --------------------------------------------------------------------------------------------
# Solvers


def _rotation_park_martin(m: _Motions) -> np.ndarray:
    M = m.beta.T @ m.alpha  # sum_k beta_k alpha_k^T
    U, _, Vt = np.linalg.svd(M.T)
    d = np.sign(np.linalg.det(U @ Vt))
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def _modified_rodrigues(rotvecs: np.ndarray) -> np.ndarray:
    """P = 2 sin(theta / 2) n for each rotation vector theta * n (rows)."""
    theta = np.linalg.norm(rotvecs, axis=1, keepdims=True)
    # sin(theta / 2) / theta, with its limit 1/2 at theta = 0 (a B that does not turn at all).
    ratio = np.divide(np.sin(theta / 2.0), theta, out=np.full_like(theta, 0.5), where=theta > 0)
    return 2.0 * ratio * rotvecs


def _rotation_tsai_lenz(m: _Motions) -> np.ndarray:
    Pa, Pb = _modified_rodrigues(m.alpha), _modified_rodrigues(m.beta)
    lhs = np.concatenate([skew(a + b) for a, b in zip(Pa, Pb, strict=True)])
    rhs = (Pb - Pa).reshape(-1)
    p_prime = np.linalg.lstsq(lhs, rhs, rcond=None)[0]  # tan(theta_X / 2) n_X
    norm = float(np.linalg.norm(p_prime))
    if norm == 0.0:
        return np.eye(3)
    return rotvec_to_R(p_prime / norm * (2.0 * math.atan(norm)))


def _translation(m: _Motions, R_X: np.ndarray) -> np.ndarray:
    """Least squares over all pairs of (R_A - I) t_X = R_X t_B - t_A."""
    lhs = (m.A[:, :3, :3] - np.eye(3)).reshape(-1, 3)
    rhs = (m.B[:, :3, 3] @ R_X.T - m.A[:, :3, 3]).reshape(-1)
    return np.linalg.lstsq(lhs, rhs, rcond=None)[0]


def _pair_residuals(m: _Motions, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    AX = m.A @ X
    XB = X @ m.B
    # Rotation angle of (R_AX)^T R_XB per pair, via atan2 for accuracy near 0.
    D = np.transpose(AX[:, :3, :3], (0, 2, 1)) @ XB[:, :3, :3]
    sin_part = 0.5 * np.stack(
        [D[:, 2, 1] - D[:, 1, 2], D[:, 0, 2] - D[:, 2, 0], D[:, 1, 0] - D[:, 0, 1]], axis=1
    )
    cos_part = 0.5 * (np.trace(D, axis1=1, axis2=2) - 1.0)
    rot_deg = np.degrees(np.arctan2(np.linalg.norm(sin_part, axis=1), cos_part))
    trans_m = np.linalg.norm(AX[:, :3, 3] - XB[:, :3, 3], axis=1)
    return rot_deg, trans_m


def _solve(
    T_B_E,
    T_C_O,
    method: str,
    rotation_solver: Callable[[_Motions], np.ndarray],
    min_pair_rotation_deg: float,
    min_singular_ratio: float,
) -> HandEyeResult:
    E, C = _check_pose_lists(T_B_E, T_C_O, MIN_POSES, "hand-eye")
    motions = _relative_motions(E, C, min_pair_rotation_deg, min_singular_ratio)
    R_X = rotation_solver(motions)
    X = np.eye(4)
    X[:3, :3] = R_X
    X[:3, 3] = _translation(motions, R_X)
    rot_deg, trans_m = _pair_residuals(motions, X)
    return HandEyeResult(
        T_E_C=X,
        rotation_residual_deg=rot_deg,
        translation_residual_m=trans_m,
        method=method,
        n_poses=E.shape[0],
        pairs=motions.pairs,
    )


def solve_park_martin(
    T_B_E: Sequence[np.ndarray],
    T_C_O: Sequence[np.ndarray],
    *,
    min_pair_rotation_deg: float = DEFAULT_MIN_PAIR_ROTATION_DEG,
    min_singular_ratio: float = DEFAULT_MIN_SINGULAR_RATIO,
) -> HandEyeResult:
    """Estimate X = T_E_C by Park & Martin (1994) over all pose pairs (see module doc).

    Args:
        T_B_E: N >= 3 flange poses in the base (4x4, from forward kinematics).
        T_C_O: the N matching poses of the static object in the camera (4x4, registration).
        min_pair_rotation_deg: pairs whose flange rotation is smaller are dropped [deg].
        min_singular_ratio: refuse when s2/s1 of M is smaller (rotation not observable).
    """
    return _solve(
        T_B_E, T_C_O, "park_martin", _rotation_park_martin,
        min_pair_rotation_deg, min_singular_ratio,
    )


def solve_tsai_lenz(
    T_B_E: Sequence[np.ndarray],
    T_C_O: Sequence[np.ndarray],
    *,
    min_pair_rotation_deg: float = DEFAULT_MIN_PAIR_ROTATION_DEG,
    min_singular_ratio: float = DEFAULT_MIN_SINGULAR_RATIO,
) -> HandEyeResult:
    """Estimate X = T_E_C by Tsai & Lenz (1989) over all pose pairs (see module doc).

    Arguments as for ``solve_park_martin``.
    """
    return _solve(
        T_B_E, T_C_O, "tsai_lenz", _rotation_tsai_lenz,
        min_pair_rotation_deg, min_singular_ratio,
    )


_SOLVERS = {"park_martin": solve_park_martin, "tsai_lenz": solve_tsai_lenz}


def solve_handeye(
    T_B_E: Sequence[np.ndarray],
    T_C_O: Sequence[np.ndarray],
    method: str = "park_martin",
    **kwargs: float,
) -> HandEyeResult:
    """Estimate X = T_E_C with the named method (``park_martin`` or ``tsai_lenz``).

    Keyword arguments (``min_pair_rotation_deg``, ``min_singular_ratio``) go to the solver.
    """
    solver = _SOLVERS.get(method)
    if solver is None:
        raise ValueError(f"unknown hand-eye method {method!r}; allowed: {', '.join(METHODS)}")
    return solver(T_B_E, T_C_O, **kwargs)


# --------------------------------------------------------------------------------------------
# Self-check without ground truth


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def residuals(T_B_E: Sequence[np.ndarray], T_C_O: Sequence[np.ndarray], X) -> ObjectPoseSpread:
    """Spread of the implied object pose T_B_E[i] @ X @ T_C_O[i] about its mean.

    The object is static, so with a correct X the implied poses coincide up to the noise of
    the kinematics and the registration. Needs no ground truth.
    """
    E, C = _check_pose_lists(T_B_E, T_C_O, 2, "pose spread")
    X = _check_transform(X, "X")
    T_B_O = E @ X @ C
    R_mean = _nearest_rotation(T_B_O[:, :3, :3].sum(axis=0))
    t_mean = T_B_O[:, :3, 3].mean(axis=0)
    D = np.transpose(T_B_O[:, :3, :3], (0, 2, 1)) @ R_mean
    cos_part = np.clip(0.5 * (np.trace(D, axis1=1, axis2=2) - 1.0), -1.0, 1.0)
    sin_part = 0.5 * np.linalg.norm(
        np.stack([D[:, 2, 1] - D[:, 1, 2], D[:, 0, 2] - D[:, 2, 0], D[:, 1, 0] - D[:, 0, 1]],
                 axis=1),
        axis=1,
    )
    T_mean = np.eye(4)
    T_mean[:3, :3] = R_mean
    T_mean[:3, 3] = t_mean
    return ObjectPoseSpread(
        T_B_O_mean=T_mean,
        rotation_dev_deg=np.degrees(np.arctan2(sin_part, cos_part)),
        translation_dev_m=np.linalg.norm(T_B_O[:, :3, 3] - t_mean, axis=1),
    )


# --------------------------------------------------------------------------------------------
# JSON persistence


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"object of type {type(value).__name__} is not JSON-serializable")


def save_handeye(
    result: HandEyeResult, path: str | os.PathLike, metadata: Mapping[str, Any] | None = None
) -> None:
    """Write ``result`` to ``path`` as JSON (atomically: a temporary file, then a rename).

    ``metadata`` is merged over ``result.metadata`` (keys in ``metadata`` win). numpy scalars and
    arrays in it are converted to plain JSON numbers and lists.
    """
    merged = {**result.metadata, **(metadata or {})}
    doc = {
        "format": FILE_FORMAT,
        "method": result.method,
        "n_poses": int(result.n_poses),
        "T_E_C": result.T_E_C.tolist(),
        "pairs": result.pairs.tolist(),
        "rotation_residual_deg": result.rotation_residual_deg.tolist(),
        "translation_residual_m": result.translation_residual_m.tolist(),
        "summary": {  # for people reading the file; recomputed from the arrays on load
            "n_pairs": result.n_pairs,
            "rotation_rms_deg": result.rotation_rms_deg,
            "rotation_max_deg": result.rotation_max_deg,
            "translation_rms_m": result.translation_rms_m,
            "translation_max_m": result.translation_max_m,
        },
        "metadata": merged,
    }
    try:
        text = json.dumps(doc, indent=2, allow_nan=False, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"hand-eye metadata is not JSON-serializable: {exc}") from None
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class _Loader:
    """Field-by-field checks of a loaded JSON document; errors name the file and the field."""

    def __init__(self, path: Path, doc: dict) -> None:
        self.path, self.doc = path, doc

    def fail(self, problem: str) -> ValueError:
        return ValueError(f"hand-eye file '{self.path}': {problem}")

    def get(self, key: str) -> Any:
        if key not in self.doc:
            raise self.fail(f"missing field '{key}'")
        return self.doc[key]

    def number_array(self, key: str, shape_desc: str, ndim: int) -> np.ndarray:
        value = self.get(key)
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            arr = None
        if (
            arr is None
            or arr.ndim != ndim
            or not _only_numbers(value)
            or not np.all(np.isfinite(arr))
        ):
            raise self.fail(f"field '{key}' must be {shape_desc}")
        return arr


def _only_numbers(value: Any) -> bool:
    if isinstance(value, list):
        return all(_only_numbers(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def load_handeye(path: str | os.PathLike) -> HandEyeResult:
    """Read a file written by ``save_handeye``; a malformed file raises a one-line ValueError."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"hand-eye file '{path}': not valid JSON ({exc.msg} at line {exc.lineno} column "
            f"{exc.colno})"
        ) from None
    if not isinstance(doc, dict):
        raise ValueError(
            f"hand-eye file '{path}': expected a JSON object, got {type(doc).__name__}"
        )
    ld = _Loader(path, doc)

    fmt = ld.get("format")
    if fmt != FILE_FORMAT:
        raise ld.fail(f"field 'format' must be '{FILE_FORMAT}', got {fmt!r}")
    method = ld.get("method")
    if method not in METHODS:
        raise ld.fail(f"field 'method' must be one of {', '.join(METHODS)}, got {method!r}")
    n_poses = ld.get("n_poses")
    if not isinstance(n_poses, int) or isinstance(n_poses, bool) or n_poses < MIN_POSES:
        raise ld.fail(f"field 'n_poses' must be an integer >= {MIN_POSES}, got {n_poses!r}")

    T = ld.number_array("T_E_C", "a 4x4 nested list of finite numbers", 2)
    if T.shape != (4, 4):
        raise ld.fail(f"field 'T_E_C' must be a 4x4 nested list of finite numbers, got shape "
                      f"{T.shape}")
    err = _rigidity_error(T)
    if err > RIGID_TOL:
        raise ld.fail(
            f"field 'T_E_C' is not a rigid transform: deviates by {err:.1e} "
            f"(allowed {RIGID_TOL:.0e})"
        )

    pairs_value = ld.get("pairs")
    pairs_ok = isinstance(pairs_value, list) and all(
        isinstance(p, list)
        and len(p) == 2
        and all(isinstance(k, int) and not isinstance(k, bool) for k in p)
        and 0 <= p[0] < p[1] < n_poses
        for p in pairs_value
    )
    if not pairs_ok:
        raise ld.fail(
            "field 'pairs' must be a list of [i, j] integer pairs with 0 <= i < j < n_poses"
        )
    n_pairs = len(pairs_value)

    arrays = {}
    for key in ("rotation_residual_deg", "translation_residual_m"):
        arr = ld.number_array(key, "a list of finite non-negative numbers", 1)
        if np.any(arr < 0.0):
            raise ld.fail(f"field '{key}' must be a list of finite non-negative numbers")
        if arr.shape[0] != n_pairs:
            raise ld.fail(f"field '{key}' has {arr.shape[0]} entries, 'pairs' has {n_pairs}")
        arrays[key] = arr

    metadata = doc.get("metadata", {})
    if not isinstance(metadata, dict):
        raise ld.fail(f"field 'metadata' must be a JSON object, got {type(metadata).__name__}")

    return HandEyeResult(
        T_E_C=T,
        rotation_residual_deg=arrays["rotation_residual_deg"],
        translation_residual_m=arrays["translation_residual_m"],
        method=method,
        n_poses=n_poses,
        pairs=np.array(pairs_value, dtype=int).reshape(-1, 2),
        metadata=metadata,
    )
