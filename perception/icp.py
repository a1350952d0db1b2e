"""ICP against a fixed target whose nearest-neighbour lookup is built once.

Open3D's ``registration_icp`` builds a KD-tree over its target on every call. For the tracker's
target (~3,300 camera-facing model samples at 3 mm) that build was about half of each ICP call
(1.4 of 2.9 ms at 320x240, measured on the lab run's own ICP inputs), while the ICP itself
converged in 2-3 iterations; a scipy KD-tree built once was no faster, its queries cost
0.3-0.5 ms each. :class:`IcpTarget` instead tabulates the nearest sample once on a grid
(:class:`NearestSampleGrid`: 0.15-0.56 ms, median 0.26 ms, per lookup of a lab frame's ~514
points) and runs the same algorithm:

- correspondences: each source point's nearest target sample, if within ``max_distance_m``
  (optionally only among an ``allowed`` subset: a correspondence to another sample is dropped);
- ``fitness`` = correspondences / source points, ``inlier_rmse_m`` = RMS of their distances;
- one Gauss-Newton step per iteration: point-to-plane minimises Σ ((R s + t − q)·n)² linearised
  at R = I (Jᵢ = [(sᵢ × nᵢ)ᵀ, nᵢᵀ], rotation first), point-to-point is the closed-form
  (Kabsch) fit to the correspondences;
- stop after ``max_iterations`` or when both fitness and RMSE change by less than their
  tolerances between iterations (Open3D's ``ICPConvergenceCriteria`` test, with its defaults).
  In the lab run that took 2-3 steps; a test on the step size instead (1-10 µm) never
  triggered first, the rotation still moving ~0.6 mrad a step when the scores settle. It also
  stops when the scores are back at those of two steps before: where the grid's answer is not
  the exact nearest sample, the pose can alternate between two states whose RMSE differs by
  ~2 µm (4 of 168 lab calls ran to the 20-step limit that way; Open3D's took 1-6 steps).

Pure numpy and scipy; no rendering, no Open3D.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from perception.transforms import rotvec_to_R

__all__ = ["ICP_VARIANTS", "IcpResult", "IcpTarget", "NearestSampleGrid"]

ICP_VARIANTS = ("plane", "point")


class NearestSampleGrid:
    """Nearest-sample lookup within ``max_distance_m`` [m], tabulated on a grid of ``cell_m``.

    Each cell holds the sample nearest to its centre (−1 if none is within ``max_distance_m`` +
    ``cell_m``, so no point in it has one within ``max_distance_m``). A query takes its cell's
    sample, then the nearest of that sample and its ``neighbours`` nearest samples (one descent
    step). Measured on a lab run's 168 ICP inputs at their final poses (the knee's 4,581
    samples at 3 mm, 1.5 mm cells): the cell's sample alone was the true nearest for 76.9 % of
    the points (up to 2.2 mm farther), the descent step raises that to 99.6 %
    (tests/test_icp.py checks > 99 % on a bone model).
    Points outside the grid's box are farther than ``max_distance_m`` from every sample.
    """

    def __init__(self, points_m: np.ndarray, max_distance_m: float, cell_m: float = 0.0015,
                 neighbours: int = 8) -> None:
        pts = np.ascontiguousarray(np.asarray(points_m, dtype=float))
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"grid points must be a non-empty (N, 3) array, got shape "
                             f"{pts.shape}")
        for name, v in (("max_distance_m", max_distance_m), ("cell_m", cell_m)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"grid {name} {v} must be a positive number")
        self.points_m, self.max_distance_m, self.cell_m = pts, float(max_distance_m), float(cell_m)
        reach = self.max_distance_m + self.cell_m
        self._lo = pts.min(axis=0) - reach
        self._shape = tuple(int(n) for n in np.ceil((pts.max(axis=0) + reach - self._lo) / cell_m))
        axes = [self._lo[i] + cell_m * (np.arange(self._shape[i]) + 0.5) for i in range(3)]
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        tree = cKDTree(pts)
        _, j = tree.query(centres, distance_upper_bound=reach)
        self._cell = np.where(j < len(pts), j, -1).astype(np.int32)
        k = min(neighbours + 1, len(pts))  # each sample and its nearest others
        self._near = tree.query(pts, k=k)[1].reshape(len(pts), k).astype(np.intp)

    def query(self, p_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows of ``p_m`` (M, 3) with a sample within ``max_distance_m``, those samples'
        indices, their distances [m])."""
        # A point off the grid is clipped to a border cell, whose sample is then farther than
        # max_distance_m from it (the box reaches that far past every sample): rejected below.
        c = ((p_m - self._lo) * (1.0 / self.cell_m)).astype(np.intp)
        j0 = self._cell.take(np.ravel_multi_index(c.T, self._shape, mode="clip"))
        rows = np.flatnonzero(j0 >= 0)
        cand = self._near.take(j0.take(rows), axis=0)  # (K, 1 + neighbours)
        diff = self.points_m.take(cand, axis=0)
        diff -= p_m.take(rows, axis=0)[:, None, :]
        d2 = np.einsum("ijk,ijk->ij", diff, diff)
        best = d2.argmin(axis=1)  # each row's best column, as a flat index (faster than
        best += np.arange(0, d2.size, d2.shape[1])  # take_along_axis: ~60 us of ~500 a query)
        j = cand.take(best)
        d = np.sqrt(d2.take(best))
        ok = d <= self.max_distance_m
        return rows.compress(ok), j.compress(ok), d.compress(ok)


@dataclass(frozen=True, eq=False)
class IcpResult:
    """The outcome of :meth:`IcpTarget.align`."""

    T_target_source: np.ndarray  # maps source coordinates into the target's frame
    fitness: float  # fraction of source points with a correspondence at the final pose
    inlier_rmse_m: float  # RMS distance of those correspondences [m] (0 with none)
    iterations: int  # Gauss-Newton / Kabsch steps taken


class IcpTarget:
    """A target point set [m] (with unit normals for point-to-plane) and its nearest-sample
    grid for correspondences up to ``max_distance_m`` [m].

    ``points_m`` (N, 3) and ``normals`` (N, 3), both in the target's frame.
    """

    def __init__(self, points_m: np.ndarray, normals: np.ndarray | None,
                 max_distance_m: float, cell_m: float = 0.0015) -> None:
        pts = np.asarray(points_m, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"ICP target points must be a non-empty (N, 3) array, got shape "
                             f"{pts.shape}")
        self.normals: np.ndarray | None = None
        if normals is not None:
            nrm = np.asarray(normals, dtype=float)
            if nrm.shape != pts.shape:
                raise ValueError(f"ICP target normals must match the points' shape {pts.shape}, "
                                 f"got {nrm.shape}")
            self.normals = np.ascontiguousarray(nrm)
        self.grid = NearestSampleGrid(pts, max_distance_m, cell_m)
        self.points_m = self.grid.points_m  # the grid's contiguous copy

    def __len__(self) -> int:
        return len(self.points_m)

    def correspond(self, source_m: np.ndarray, allowed: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(source rows with a correspondence, their target indices, distances [m]) for source
        points already in the target's frame; with ``allowed`` (N,) bool, a source point whose
        nearest sample is not allowed has none."""
        rows, j, d = self.grid.query(source_m)
        if allowed is not None:
            keep = allowed.take(j)
            rows, j, d = rows.compress(keep), j.compress(keep), d.compress(keep)
        return rows, j, d

    def align(self, source_m: np.ndarray, T_init: np.ndarray, method: str = "plane",
              max_iterations: int = 30, allowed: np.ndarray | None = None,
              fitness_tol: float = 1e-6, rmse_tol_m: float = 1e-6) -> IcpResult:
        """ICP of ``source_m`` (M, 3) [m] onto this target from ``T_init`` (target ← source),
        matching only ``allowed`` samples if given; stops after ``max_iterations`` steps or
        when fitness and RMSE [m] change by less than ``fitness_tol`` and ``rmse_tol_m``."""
        if method not in ICP_VARIANTS:
            raise ValueError(f"unknown ICP variant '{method}'; allowed: {', '.join(ICP_VARIANTS)}")
        if method == "plane" and self.normals is None:
            raise ValueError("point-to-plane ICP needs target normals; this target has none")
        if int(max_iterations) < 1:
            raise ValueError(f"ICP max_iterations must be >= 1, got {max_iterations}")
        src = np.asarray(source_m, dtype=float)
        if src.ndim != 2 or src.shape[1] != 3:
            raise ValueError(f"ICP source must be an (M, 3) array, got shape {src.shape}")
        T = np.array(T_init, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"expected a 4x4 transform, got shape {T.shape}")
        if allowed is not None:
            allowed = np.asarray(allowed, dtype=bool)
            if allowed.shape != (len(self),):
                raise ValueError(f"ICP allowed mask must have shape ({len(self)},), got "
                                 f"{allowed.shape}")
        if len(src) == 0:
            return IcpResult(T, 0.0, 0.0, 0)
        src = src @ T[:3, :3].T + T[:3, 3]
        ok, j, d = self.correspond(src, allowed)
        fitness, rmse = _score(ok, d, len(src))
        step_fn = self._plane_step if method == "plane" else self._point_step
        it, prev = 0, None
        while it < max_iterations and len(ok) >= 3:
            step = step_fn(src, ok, j)
            if step is None:  # degenerate correspondences: no unique update
                break
            it += 1
            T = step @ T
            src = src @ step[:3, :3].T + step[:3, 3]
            ok, j, d = self.correspond(src, allowed)
            before, prev = prev, (fitness, rmse)
            fitness, rmse = _score(ok, d, len(src))
            if abs(prev[0] - fitness) < fitness_tol and abs(prev[1] - rmse) < rmse_tol_m:
                break
            if (before is not None and abs(before[0] - fitness) < fitness_tol
                    and abs(before[1] - rmse) < rmse_tol_m):
                break  # back where it was two steps ago: a 2-cycle (see the module note)
        return IcpResult(T, fitness, rmse, it)

    def _plane_step(self, src: np.ndarray, ok: np.ndarray, j: np.ndarray) -> np.ndarray | None:
        s = src.take(ok, axis=0).T  # (3, K): a row per axis
        q = self.points_m.take(j, axis=0).T
        n = self.normals.take(j, axis=0).T
        r = ((s - q) * n).sum(axis=0)
        J = np.empty((6, s.shape[1]))
        J[0] = s[1] * n[2] - s[2] * n[1]  # s × n
        J[1] = s[2] * n[0] - s[0] * n[2]
        J[2] = s[0] * n[1] - s[1] * n[0]
        J[3:] = n
        try:
            x = np.linalg.solve(J @ J.T, -(J @ r))
        except np.linalg.LinAlgError:
            return None
        step = np.eye(4)
        step[:3, :3] = rotvec_to_R(x[:3])
        step[:3, 3] = x[3:]
        return step

    def _point_step(self, src: np.ndarray, ok: np.ndarray, j: np.ndarray) -> np.ndarray | None:
        s = src.take(ok, axis=0)
        q = self.points_m.take(j, axis=0)
        cs, cq = s.mean(axis=0), q.mean(axis=0)
        U, _, Vt = np.linalg.svd((s - cs).T @ (q - cq))
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        R = Vt.T @ D @ U.T
        step = np.eye(4)
        step[:3, :3] = R
        step[:3, 3] = cq - R @ cs
        return step


def _score(ok: np.ndarray, d: np.ndarray, n_source: int) -> tuple[float, float]:
    if len(ok) == 0:
        return 0.0, 0.0
    return len(ok) / n_source, float(np.sqrt(np.mean(d * d)))
