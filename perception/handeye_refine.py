"""Refine a hand-eye estimate X = T_E_C with the object's own points (nonlinear least squares).

Why. AX = XB (perception/handeye.py) uses relative camera motions B_ij = T_C_O[i] T_C_O[j]⁻¹.
Their translation carries the object's *rotation* error times its distance from the camera: a
0.3° registration rotation error at 1.1 m moves t_B by 6 mm, and the translation of X inherits
it (measured in this set-up with Xtion noise: 1.7-6.9 mm over three 12-pose runs). Registration
fixes the *points* of a bone far better than its rotation (TRE 0.2-0.3 mm against 0.3°).

What. With the object static in the base, every view must put each object point v at the same
base position: T_B_E[i] X T_C_O[i] v = T_B_O v. Minimise, over X and T_B_O (12 parameters),
the sum of squared differences for the points ``points_obj_m`` (e.g. the bone model's vertices or
bounding-box corners) over all views, starting from the closed-form X. scipy's
``least_squares`` (trust-region reflective) with rotation-vector increments.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares

from perception.transforms import R_to_rotvec, rotvec_to_R

__all__ = ["refine_handeye"]


def _compose(T: np.ndarray, x: np.ndarray) -> np.ndarray:
    """T with a small increment x = (rotvec, translation) applied on the right."""
    D = np.eye(4)
    D[:3, :3] = rotvec_to_R(x[:3])
    D[:3, 3] = x[3:]
    return T @ D


def refine_handeye(T_B_E: Sequence[np.ndarray], T_C_O: Sequence[np.ndarray], X0: np.ndarray,
                   points_obj_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Returns (X, T_B_O, per-view RMS point residual [m]).

    Args:
        T_B_E: N flange poses in the base (forward kinematics).
        T_C_O: the N object poses in the camera (registration).
        X0: initial T_E_C (e.g. from ``solve_handeye``).
        points_obj_m: (K, 3) object points [m], K >= 3 not collinear, spread over the object.
    """
    E = np.asarray(T_B_E, dtype=float)
    C = np.asarray(T_C_O, dtype=float)
    P = np.asarray(points_obj_m, dtype=float)
    if E.shape != C.shape or E.ndim != 3 or E.shape[1:] != (4, 4) or len(E) < 3:
        raise ValueError(f"need N >= 3 matching 4x4 poses, got {E.shape} and {C.shape}")
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 3:
        raise ValueError(f"points_obj_m must have shape (K >= 3, 3), got {P.shape}")
    X0 = np.asarray(X0, dtype=float)
    O0 = np.mean(E @ X0 @ C, axis=0)
    U, _, Vt = np.linalg.svd(O0[:3, :3])
    O0[:3, :3] = U @ Vt
    O0[3] = [0.0, 0.0, 0.0, 1.0]
    Ph = np.c_[P, np.ones(len(P))]

    def residual(x: np.ndarray) -> np.ndarray:
        X = _compose(X0, x[:6])
        T_BO = _compose(O0, x[6:])
        seen = (E @ X @ C) @ Ph.T  # (N, 4, K)
        want = T_BO @ Ph.T  # (4, K)
        return (seen[:, :3, :] - want[None, :3, :]).ravel()

    sol = least_squares(residual, np.zeros(12), method="trf", x_scale=0.01)
    X = _compose(X0, sol.x[:6])
    T_BO = _compose(O0, sol.x[6:])
    r = sol.fun.reshape(len(E), 3, len(P))
    per_view = np.sqrt(np.mean(np.sum(r**2, axis=1), axis=1))
    # re-orthonormalise (increments are exact rotations; this only removes round-off)
    X[:3, :3] = rotvec_to_R(R_to_rotvec(X[:3, :3]))
    return X, T_BO, per_view
