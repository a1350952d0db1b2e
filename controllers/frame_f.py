"""Frame F at the target: the flange Jacobian moved to F's origin (paper eq. 3-4).

F is fixed in the flange frame E with its origin on the registered target; ``p`` is the vector
from E's origin to F's origin in world coordinates [m] (DESIGN.md §2).  A rigid offset gives
``v_f = v_e + omega_e x p`` and ``omega_f = omega_e`` (eq. 3).  Since ``[p]x^T = -[p]x``,
``[p]x^T omega = -p x omega = omega x p``, hence ``J_m = [[I, [p]x^T], [0, I]] J_e`` (eq. 4).
"""

from __future__ import annotations

import numpy as np


def skew(p: np.ndarray) -> np.ndarray:
    """The cross-product matrix ``[p]x`` with ``[p]x @ v == p x v``; ``p`` shape (3,)."""
    p = np.asarray(p, dtype=float)
    if p.shape != (3,):
        raise ValueError(f"skew needs a vector of shape (3,), got {p.shape}")
    return np.array(
        [
            [0.0, -p[2], p[1]],
            [p[2], 0.0, -p[0]],
            [-p[1], p[0], 0.0],
        ]
    )


def twist_transfer(p: np.ndarray) -> np.ndarray:
    """The 6x6 map ``[[I, [p]x^T], [0, I]]`` taking E's twist [v; omega] to F's (eq. 3)."""
    out = np.eye(6)
    out[:3, 3:] = skew(p).T
    return out


def frame_f_jacobian(J_e: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``J_m`` (6, n) of frame F from the flange Jacobian ``J_e`` (6, n), rows [linear; angular].

    ``J_e`` is expressed in world coordinates (linear rows: velocity of E's origin [m/s per
    joint unit]; angular rows [rad/s per joint unit]); ``p`` [m] is E's origin -> F's origin, world.
    """
    J_e = np.asarray(J_e, dtype=float)
    if J_e.ndim != 2 or J_e.shape[0] != 6:
        raise ValueError(f"J_e must have shape (6, n), got {J_e.shape}")
    p = np.asarray(p, dtype=float)
    if p.shape != (3,):
        raise ValueError(f"p must have shape (3,), got {p.shape}")
    J_m = J_e.copy()
    # v_f = v_e + omega_e x p = v_e - p x omega_e
    J_m[:3] = J_e[:3] - skew(p) @ J_e[3:]
    return J_m
