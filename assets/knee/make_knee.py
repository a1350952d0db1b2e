"""Generate the knee phantom: a right distal femur and proximal tibia as closed triangle meshes.

Run ``python assets/knee/make_knee.py`` to (re)write ``femur.stl`` and ``tibia.stl`` beside this
script (binary STL, metres). The output is deterministic: the same inputs give byte-identical files.

Frame (both meshes): knee in extension; origin at the knee joint centre, midway between the lowest
points of the femoral condyles and the tibial plateau; +z superior (along the femoral shaft), +x
anterior, +y medial. It is a RIGHT knee, so the lateral side is −y. A joint space of about 3.8 mm
(measured) separates femur and tibia, so the two meshes do not touch.

Method. Each bone is an implicit field f(p) (negative inside, roughly a signed distance in mm) built
from ellipsoids, tapered capsules and elliptic cylinders with smooth unions and subtractions. The
field is sampled on a regular grid, polygonised with surface nets (one vertex per grid cell the
surface crosses, one quad per crossing grid edge; a closed, consistently oriented surface once
every grid cube is crossed by at most one sheet, which :func:`repair_topology` enforces), then
relaxed with Laplacian smoothing while every vertex is projected back onto f = 0 with Newton steps.
Quads are split along their shorter diagonal. The result is checked: closed 2-manifold, Euler
characteristic 2, every face normal along the field's outward gradient. numpy only.

The shapes are a phantom, not a specific patient. Dimensions were chosen to match roughly the real
right knee of the Lenhart et al. (2015) model (femur 64.4 mm antero-posterior x 80.0 mm
medio-lateral, tibia 56.7 x 72.0 mm, per the PROVENANCE.md of the project's shared bone meshes).
The asymmetries registration needs are deliberate: the medial femoral condyle is larger and reaches
further distally and posteriorly than the lateral one, the lateral trochlear facet stands further
anterior, the epicondyles and the adductor tubercle differ, the shaft leans laterally going up
(femoral valgus), and the tibia has a concave medial and a convex lateral plateau, an anterior
tuberosity lateral of the midline, an anterior crest and a posterolateral fibular facet.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

_REPO_ROOT = Path(__file__).resolve().parents[2]
if str(_REPO_ROOT) not in sys.path:  # allow `python assets/knee/make_knee.py` from anywhere
    sys.path.insert(0, str(_REPO_ROOT))

from sim.meshes import TriMesh, load_mesh, write_stl  # noqa: E402

Field = Callable[[np.ndarray], np.ndarray]

#: Grid spacing [mm]. Chosen: at 1.5 mm the femur has 26k and the tibia 20k triangles (measured),
#: inside the 40k budget for meshes that are rendered and registered often (1.25 mm gives 38k for
#: the femur, too close). Vertices lie on the exact implicit surface, and with a mean edge of
#: 1.35 mm the chordal error is below 0.1 mm wherever the radius of curvature is 3 mm or more,
#: far below the depth noise at 1.1 m (about 2.1 mm from sigma_z(z) in DESIGN.md §5).
DEFAULT_RESOLUTION_MM = 1.5

#: Sampling boxes (min corner, max corner) [mm], with at least two grid cells of outside margin
#: around each bone so that the field is positive on the box boundary.
FEMUR_BOX_MM = ((-46.0, -52.0, -4.0), (44.0, 54.0, 118.0))
TIBIA_BOX_MM = ((-42.0, -46.0, -96.0), (36.0, 48.0, 12.0))

#: Height of the flat cut that closes each shaft [mm] (femur about 11 cm, tibia about 9 cm long).
FEMUR_CAP_Z_MM = 113.0
TIBIA_CAP_Z_MM = -90.0


# --------------------------------------------------------------------------------------------
# Field primitives (p is (N, 3) [mm]; results are (N,) [mm], negative inside)
# --------------------------------------------------------------------------------------------


def _norm_rows(a: np.ndarray) -> np.ndarray:
    return np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1] + a[:, 2] * a[:, 2])


def ellipsoid(p: np.ndarray, centre: Sequence[float], radii: Sequence[float]) -> np.ndarray:
    """Approximate signed distance to an axis-aligned ellipsoid (exact on the surface)."""
    r = np.asarray(radii, dtype=np.float64)
    q = p - np.asarray(centre, dtype=np.float64)
    k0 = _norm_rows(q / r)
    k1 = _norm_rows(q / (r * r))
    safe = np.where(k1 > 0, k1, 1.0)
    return np.where(k1 > 0, k0 * (k0 - 1.0) / safe, -r.min())


def capsule(
    p: np.ndarray, a: Sequence[float], b: Sequence[float], ra: float, rb: float
) -> np.ndarray:
    """Tapered capsule from a (radius ra) to b (radius rb) [mm]."""
    a_ = np.asarray(a, dtype=np.float64)
    ab = np.asarray(b, dtype=np.float64) - a_
    t = np.clip((p - a_) @ ab / (ab @ ab), 0.0, 1.0)
    closest = a_ + t[:, None] * ab
    return _norm_rows(p - closest) - (ra + t * (rb - ra))


def vertical_shaft(
    p: np.ndarray,
    z_lo: float,
    z_hi: float,
    centre_lo: Sequence[float],
    centre_hi: Sequence[float],
    semi_lo: Sequence[float],
    semi_hi: Sequence[float],
) -> np.ndarray:
    """Infinite cylinder along z with an elliptic section whose centre (x, y) and semi-axes
    (ax, ay) vary linearly from z_lo to z_hi (held constant beyond) [mm]."""
    t = np.clip((p[:, 2] - z_lo) / (z_hi - z_lo), 0.0, 1.0)
    c0, c1 = np.asarray(centre_lo, float), np.asarray(centre_hi, float)
    s0, s1 = np.asarray(semi_lo, float), np.asarray(semi_hi, float)
    cx = c0[0] + t * (c1[0] - c0[0])
    cy = c0[1] + t * (c1[1] - c0[1])
    ax = s0[0] + t * (s1[0] - s0[0])
    ay = s0[1] + t * (s1[1] - s0[1])
    rho = np.hypot((p[:, 0] - cx) / ax, (p[:, 1] - cy) / ay)
    return (rho - 1.0) * np.minimum(ax, ay)


def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Smooth union (polynomial smooth minimum); k is the blend width [mm]."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + h * (a - b) - k * h * (1.0 - h)


def smax(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Smooth intersection; ``smax(a, -b, k)`` subtracts b from a."""
    return -smin(-a, -b, k)


# --------------------------------------------------------------------------------------------
# The bones. Every centre, radius and blend width below is a modelling choice [mm], picked to give
# adult-sized, anatomically arranged parts (see the module docstring), not a measurement.
# --------------------------------------------------------------------------------------------


def femur_field(p: np.ndarray) -> np.ndarray:
    """Right distal femur [mm]; lowest points of the condyles near z = +1.5 (medial), +2.5."""
    # condyles: the medial (+y) one larger, lower and reaching further posterior (−x)
    medial = ellipsoid(p, (-1.5, 21.0, 23.5), (31.0, 14.0, 22.0))
    lateral = ellipsoid(p, (1.0, -21.0, 23.5), (28.0, 13.0, 21.0))
    f = smin(medial, lateral, 4.0)
    # metaphyseal flare joining the condyles to the shaft
    f = smin(f, ellipsoid(p, (2.0, -1.0, 40.0), (21.0, 31.0, 30.0)), 10.0)
    # shaft: leans laterally going up (femoral valgus, about 6 deg) and narrows
    shaft = vertical_shaft(p, 45.0, 120.0, (3.0, -2.0), (5.0, -9.0), (17.0, 19.0), (13.0, 13.5))
    shaft = smax(shaft, 40.0 - p[:, 2], 2.0)
    f = smin(f, shaft, 14.0)
    # trochlea: anterior block between the condyles, its lateral facet more prominent
    f = smin(f, ellipsoid(p, (11.5, -1.0, 30.0), (17.0, 28.0, 24.0)), 5.0)
    f = smin(f, ellipsoid(p, (20.0, -15.0, 34.0), (11.0, 10.0, 17.0)), 5.0)
    # epicondyles (medial larger) and the adductor tubercle above the medial one: low, broad
    f = smin(f, ellipsoid(p, (-3.0, 35.0, 30.0), (13.0, 6.0, 13.0)), 8.0)
    f = smin(f, ellipsoid(p, (-2.0, -33.5, 28.0), (10.0, 5.0, 10.0)), 7.0)
    f = smin(f, ellipsoid(p, (-7.0, 28.0, 48.0), (6.0, 5.0, 9.0)), 6.0)
    # patellar groove: carved down the anterior face, slightly lateral of the midline
    groove = capsule(p, (33.0, -2.0, 14.0), (31.0, -4.0, 58.0), 10.0, 9.0)
    f = smax(f, -groove, 3.0)
    # intercondylar notch: open posteriorly and distally between the condyles
    notch = ellipsoid(p, (-18.0, 0.0, 6.0), (30.0, 10.0, 18.0))
    f = smax(f, -notch, 3.0)
    # flat cut closing the shaft
    return smax(f, p[:, 2] - FEMUR_CAP_Z_MM, 3.0)


def tibia_field(p: np.ndarray) -> np.ndarray:
    """Right proximal tibia [mm]; plateau near z = −2.5 (medial, concave), −1.5 (lateral)."""
    # tibial condyles: the medial (+y) one larger, a flat-topped slab (narrowing downward) with
    # a shallow concave dish carved into its top; the lateral one smaller and convex
    medial = vertical_shaft(p, -16.0, 0.0, (-2.0, 16.0), (-2.0, 18.0), (21.0, 16.0), (25.0, 20.0))
    medial = smax(smax(medial, p[:, 2] + 1.5, 4.0), -15.0 - p[:, 2], 8.0)
    dish = ellipsoid(p, (-2.0, 19.5, 4.0), (18.0, 13.0, 8.0))
    medial = smax(medial, -dish, 2.0)
    lateral = ellipsoid(p, (-3.0, -19.0, -12.2), (21.0, 18.0, 9.5))
    f = smin(medial, lateral, 6.0)
    # metaphysis under the plateau, and the anterior intercondylar area filling the front
    f = smin(f, ellipsoid(p, (-3.0, 0.0, -25.0), (25.0, 36.0, 20.0)), 14.0)
    f = smin(f, ellipsoid(p, (10.0, 0.0, -9.0), (13.0, 20.0, 7.0)), 6.0)
    # posterior intercondylar area: a notch between the condyles at the back
    f = smax(f, -ellipsoid(p, (-31.0, 0.0, -6.0), (9.0, 8.0, 9.0)), 3.0)
    # intercondylar eminence: medial spine taller than the lateral one
    f = smin(f, ellipsoid(p, (-1.0, 5.0, -2.0), (9.0, 3.5, 7.0)), 4.0)
    f = smin(f, ellipsoid(p, (-3.0, -5.0, -2.5), (8.0, 3.5, 6.5)), 4.0)
    # tibial tuberosity (anterior, lateral of the midline) and the anterior crest below it
    f = smin(f, ellipsoid(p, (16.0, -4.0, -28.0), (9.0, 10.0, 14.0)), 7.0)
    f = smin(f, capsule(p, (13.0, -3.0, -38.0), (11.0, -1.0, -88.0), 4.5, 3.5), 7.0)
    # posterolateral facet where the fibular head articulates
    f = smin(f, ellipsoid(p, (-14.0, -30.0, -17.0), (8.0, 4.5, 7.0)), 5.0)
    # shaft, narrowing downward
    shaft = vertical_shaft(p, -95.0, -30.0, (0.0, -1.0), (-1.0, -1.0), (12.5, 12.0), (17.0, 19.0))
    shaft = smax(shaft, p[:, 2] + 25.0, 2.0)
    f = smin(f, shaft, 12.0)
    return smax(f, TIBIA_CAP_Z_MM - p[:, 2], 3.0)


# --------------------------------------------------------------------------------------------
# Polygonisation
# --------------------------------------------------------------------------------------------


def _grid(box_mm: tuple[Sequence[float], Sequence[float]], h_mm: float):
    lo = np.asarray(box_mm[0], dtype=np.float64)
    hi = np.asarray(box_mm[1], dtype=np.float64)
    shape = tuple(int(n) for n in np.ceil((hi - lo) / h_mm).astype(int) + 1)
    axes = [lo[k] + h_mm * np.arange(shape[k]) for k in range(3)]
    return lo, shape, axes


_CORNERS = np.array([(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # bit 4i+2j+k


def _simple_cube_table() -> np.ndarray:
    """For each of the 256 inside/outside patterns of a cube's corners: True when the inside
    corners are connected through cube edges and so are the outside ones. Exactly then the
    surface crosses the cube as a single disk, no face has diagonally alternating signs (the
    ambiguous case that makes surface nets non-manifold), and one vertex per cube is right."""
    adjacent = [[b for b in range(8) if np.abs(_CORNERS[a] - _CORNERS[b]).sum() == 1]
                for a in range(8)]

    def connected(members: list[int]) -> bool:
        if not members:
            return True
        seen, todo = {members[0]}, [members[0]]
        while todo:
            for b in adjacent[todo.pop()]:
                if b in members and b not in seen:
                    seen.add(b)
                    todo.append(b)
        return len(seen) == len(members)

    table = np.zeros(256, dtype=bool)
    for code in range(256):
        inside = [b for b in range(8) if code >> b & 1]
        outside = [b for b in range(8) if not code >> b & 1]
        table[code] = connected(inside) and connected(outside)
    return table


_SIMPLE_CUBE = _simple_cube_table()


def repair_topology(f: np.ndarray) -> int:
    """Make every grid cube "simple" (see :func:`_simple_cube_table`) by eroding: in each
    offending cube, the inside corner nearest the surface (the largest negative f) is set to
    +1e-6, so the surface moves inward by less than a grid step there. Each round removes at
    least one inside grid point and a cube with no inside corner is simple, so this terminates.
    Modifies ``f`` in place and returns the number of grid values changed. Needed only where the
    shape has a feature thinner than the grid (e.g. a knife-edge rim at a coarse resolution)."""
    changed = 0
    n = tuple(s - 1 for s in f.shape)
    while True:
        inside = f < 0
        code = np.zeros(n, dtype=np.int64)
        for bit, (i, j, k) in enumerate(_CORNERS):
            code |= inside[i:i + n[0], j:j + n[1], k:k + n[2]].astype(np.int64) << bit
        bad = np.argwhere(~_SIMPLE_CUBE[code])
        if len(bad) == 0:
            return changed
        corners = bad[:, None, :] + _CORNERS[None, :, :]  # (B, 8, 3)
        values = f[corners[..., 0], corners[..., 1], corners[..., 2]]
        values = np.where(values < 0, values, -np.inf)  # only inside corners are candidates
        pick = corners[np.arange(len(bad)), np.argmax(values, axis=1)]
        i, j, k = np.unique(pick, axis=0).T
        f[i, j, k] = 1e-6
        changed += len(i)


def surface_nets(
    field: Field, box_mm: tuple[Sequence[float], Sequence[float]], h_mm: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Polygonise {field < 0} in ``box_mm`` at spacing ``h_mm``.

    Returns vertices (V, 3) [mm] (the mean of the cell's edge crossings), quads (Q, 4),
    counter-clockwise seen from outside, and the number of grid values
    :func:`repair_topology` had to change.
    """
    lo, shape, axes = _grid(box_mm, h_mm)
    gx, gy, gz = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    f = field(pts).reshape(shape)
    f = np.where(f == 0.0, 1e-9, f)  # no grid value on the surface: every crossing is strict
    repaired = repair_topology(f)
    inside = f < 0
    if inside[0].any() or inside[-1].any() or inside[:, 0].any() or inside[:, -1].any() or \
            inside[:, :, 0].any() or inside[:, :, -1].any():
        raise RuntimeError(f"the shape touches its sampling box {box_mm}; enlarge the box")
    cell_shape = tuple(n - 1 for n in shape)
    n_cells = int(np.prod(cell_shape))
    acc = np.zeros((n_cells, 3))
    count = np.zeros(n_cells)
    crossings = []
    for axis in range(3):
        sl0 = [slice(None)] * 3
        sl1 = [slice(None)] * 3
        sl0[axis] = slice(0, -1)
        sl1[axis] = slice(1, None)
        f0, f1 = f[tuple(sl0)], f[tuple(sl1)]
        cross = inside[tuple(sl0)] != inside[tuple(sl1)]
        idx = np.argwhere(cross)  # grid index of each crossing edge's lower end, C order
        a, b = f0[cross], f1[cross]
        t = np.clip(a / (a - b), 0.01, 0.99)  # keep crossings off grid points
        point = lo + h_mm * idx.astype(np.float64)
        point[:, axis] += h_mm * t
        u, v = (axis + 1) % 3, (axis + 2) % 3
        ring = []  # the four cells around the edge, counter-clockwise about +axis
        for du, dv in ((1, 1), (0, 1), (0, 0), (1, 0)):
            c = idx.copy()
            c[:, u] -= du
            c[:, v] -= dv
            ring.append(np.ravel_multi_index(c.T, cell_shape))
        for cell in ring:
            for k in range(3):
                acc[:, k] += np.bincount(cell, weights=point[:, k], minlength=n_cells)
            count += np.bincount(cell, minlength=n_cells)
        ring = np.stack(ring, axis=1)
        outward_plus = a < 0  # inside at the lower end: the outward normal is +axis
        crossings.append(np.where(outward_plus[:, None], ring, ring[:, ::-1]))
    active = np.flatnonzero(count)
    vertex_id = np.full(n_cells, -1, dtype=np.int64)
    vertex_id[active] = np.arange(len(active))
    vertices = acc[active] / count[active, None]
    quads = vertex_id[np.concatenate(crossings, axis=0)]
    return vertices, quads, repaired


def _gradient(field: Field, p: np.ndarray, eps_mm: float = 1e-3) -> np.ndarray:
    """Central-difference gradient of the field at p (one batched evaluation)."""
    offsets = np.concatenate([np.eye(3), -np.eye(3)]) * eps_mm
    values = field((p[None, :, :] + offsets[:, None, :]).reshape(-1, 3)).reshape(6, len(p))
    return (values[:3] - values[3:]).T / (2.0 * eps_mm)


def project(field: Field, p: np.ndarray, max_step_mm: float, iterations: int = 4) -> np.ndarray:
    """Newton steps p <- p - f grad f / |grad f|^2 towards f = 0, each at most ``max_step_mm``."""
    for _ in range(iterations):
        g = _gradient(field, p)
        step = (field(p) / np.maximum((g * g).sum(axis=1), 1e-12))[:, None] * g
        length = np.linalg.norm(step, axis=1, keepdims=True)
        step *= np.minimum(1.0, max_step_mm / np.maximum(length, 1e-12))
        p = p - step
    return p


def relax(
    field: Field, vertices: np.ndarray, quads: np.ndarray, h_mm: float, rounds: int = 6
) -> np.ndarray:
    """Laplacian smoothing (factor 0.5 toward the mean of the edge neighbours), each round
    followed by projection onto f = 0, so vertices spread evenly but stay on the surface."""
    n = len(vertices)
    a = quads.ravel()
    b = np.roll(quads, -1, axis=1).ravel()
    src = np.concatenate([a, b])
    dst = np.concatenate([b, a])
    degree = np.bincount(src, minlength=n).astype(np.float64)
    p = project(field, vertices, h_mm)
    for _ in range(rounds):
        mean = np.stack(
            [np.bincount(src, weights=p[dst, k], minlength=n) for k in range(3)], axis=1
        ) / degree[:, None]
        p = project(field, p + 0.5 * (mean - p), h_mm)
    return p


def quads_to_triangles(vertices: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Split each quad along its shorter diagonal, keeping the winding."""
    a, b, c, d = quads.T
    ac = np.linalg.norm(vertices[a] - vertices[c], axis=1)
    bd = np.linalg.norm(vertices[b] - vertices[d], axis=1)
    use_ac = (ac <= bd)[:, None]
    t1 = np.where(use_ac, np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(use_ac, np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    return np.stack([t1, t2], axis=1).reshape(-1, 3)


def build_bone(
    field: Field, box_mm: tuple[Sequence[float], Sequence[float]], h_mm: float, name: str
) -> tuple[TriMesh, int]:
    """Polygonise, relax and check one bone; returns it in metres and the number of grid values
    the topology repair changed."""
    vertices, quads, repaired = surface_nets(field, box_mm, h_mm)
    vertices = relax(field, vertices, quads, h_mm)
    faces = quads_to_triangles(vertices, quads)
    mesh = TriMesh(vertices * 1e-3, faces, name)
    # checks: closed, genus 0, every face normal along the field's outward gradient
    if not mesh.is_watertight() or mesh.euler_characteristic() != 2:
        raise RuntimeError(
            f"{name}: polygonisation is not a closed genus-0 surface ({mesh.bad_edge_count()} "
            f"bad edges, Euler characteristic {mesh.euler_characteristic()}); "
            "try another --resolution-mm"
        )
    centres = vertices[faces].mean(axis=1)
    g = _gradient(field, centres)
    flipped = int(((mesh.face_normals() * g).sum(axis=1) <= 0).sum())
    if flipped:
        raise RuntimeError(f"{name}: {flipped} faces point into the bone; try another "
                           "--resolution-mm")
    return mesh, repaired


# --------------------------------------------------------------------------------------------
# Reporting and command line
# --------------------------------------------------------------------------------------------


def min_distance_m(a: TriMesh, b: TriMesh, band_m: float = 0.02) -> float:
    """Smallest vertex-to-vertex distance between two meshes [m] (an upper bound on the surface
    gap, tight to within about half an edge), over vertices within ``band_m`` of z = 0."""
    pa = a.vertices_m[np.abs(a.vertices_m[:, 2]) < band_m]
    pb = b.vertices_m[np.abs(b.vertices_m[:, 2]) < band_m]
    best = np.inf
    for start in range(0, len(pa), 512):
        d2 = ((pa[start:start + 512, None, :] - pb[None, :, :]) ** 2).sum(axis=2)
        best = min(best, float(d2.min()))
    return float(np.sqrt(best))


def lowest_point_m(mesh: TriMesh, medial: bool) -> np.ndarray:
    """Lowest vertex of the medial (y > 0) or lateral (y < 0) half [m]."""
    v = mesh.vertices_m[(mesh.vertices_m[:, 1] > 0) == medial]
    return v[np.argmin(v[:, 2])]


def plateau_point_below_m(tibia: TriMesh, point_m: np.ndarray, radius_m: float = 0.0015):
    """Highest tibia vertex within ``radius_m`` (horizontally) of ``point_m``: the plateau point
    under a femoral condyle [m]."""
    v = tibia.vertices_m
    near = v[np.hypot(v[:, 0] - point_m[0], v[:, 1] - point_m[1]) < radius_m]
    return near[np.argmax(near[:, 2])]


def _describe(mesh: TriMesh) -> str:
    e = mesh.extent_m * 1e3
    lo, hi = mesh.bounds_m
    return (
        f"{Path(mesh.source).name}: {len(mesh.vertices_m)} vertices, {len(mesh.faces)} triangles, "
        f"extent {e[0]:.1f} x {e[1]:.1f} x {e[2]:.1f} mm (x AP, y ML, z SI), "
        f"bounds {np.round(lo * 1e3, 1).tolist()} .. {np.round(hi * 1e3, 1).tolist()} mm, "
        f"area {mesh.area_m2 * 1e4:.1f} cm^2, volume {mesh.volume_m3 * 1e6:.1f} cm^3"
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent,
                        help="output folder (default: beside this script)")
    parser.add_argument("--resolution-mm", type=float, default=DEFAULT_RESOLUTION_MM,
                        help=f"grid spacing [mm] (default {DEFAULT_RESOLUTION_MM})")
    args = parser.parse_args(argv)
    if not 0.5 <= args.resolution_mm <= 4.0:
        parser.error(f"--resolution-mm {args.resolution_mm} is outside the allowed 0.5-4.0 mm")
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    meshes = {}
    for name, field, box in (("femur", femur_field, FEMUR_BOX_MM),
                             ("tibia", tibia_field, TIBIA_BOX_MM)):
        path = args.out / f"{name}.stl"
        mesh, repaired = build_bone(field, box, args.resolution_mm, str(path))
        write_stl(mesh, path)
        meshes[name] = load_mesh(path, "m")  # the written file must pass the reader's checks
        print(_describe(meshes[name]) + f", {repaired} grid values changed by topology repair")
    femur, tibia = meshes["femur"], meshes["tibia"]
    f_med, f_lat = lowest_point_m(femur, True), lowest_point_m(femur, False)
    t_med, t_lat = plateau_point_below_m(tibia, f_med), plateau_point_below_m(tibia, f_lat)
    centre = (f_med + f_lat + t_med + t_lat) / 4.0
    print(f"femoral condyles' lowest points (mm): medial {np.round(f_med * 1e3, 1).tolist()}, "
          f"lateral {np.round(f_lat * 1e3, 1).tolist()}")
    print(f"tibial plateau points below them (mm): medial {np.round(t_med * 1e3, 1).tolist()}, "
          f"lateral {np.round(t_lat * 1e3, 1).tolist()}")
    print(f"their mean (the joint centre, ideally the origin): "
          f"{np.round(centre * 1e3, 1).tolist()} mm")
    print(f"smallest femur-tibia vertex distance: {min_distance_m(femur, tibia) * 1e3:.2f} mm")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
