"""The preoperative bone model: a mesh sampled once to surface points with outward normals.

Registration aligns the camera's scene cloud to this model, so the model is built once per mesh
and cached: :func:`load_bone_model` keys its cache on the files' content (SHA-256), the units and
the sampling spacing, so a second call for the same file costs one hash of the file.

Pure numpy plus :mod:`sim.meshes` (the mesh readers and checks; no simulator state). The samples
are drawn with a fixed-seed generator, so the model is bit-identical across runs.
"""

from __future__ import annotations

import functools
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim.meshes import MeshError, TriMesh, load_mesh

__all__ = [
    "DEFAULT_SPACING_M",
    "BoneModel",
    "bone_model_from_mesh",
    "load_bone_model",
]

#: Mean distance between surface samples [m]. Chosen: 1.5 mm is below the 2-5 mm voxel sizes the
#: registration downsamples the scene to, so the model is never the coarser of the two, and it
#: keeps the femur at ~9,000 samples (202 cm², assets/knee/README.md): sampled in 60 ms once,
#: 2 ms for an Open3D KD-tree over them (measured on this machine).
DEFAULT_SPACING_M = 0.0015
# Seed of the sample generator: any fixed value makes the model reproducible. Chosen.
_SAMPLE_SEED = 20170101


@dataclass(frozen=True, eq=False)
class BoneModel:
    """Surface samples of a bone mesh in the bone (mesh file) frame [m].

    Attributes:
        name: where the mesh came from (file names).
        vertices_m: (V, 3) the mesh vertices; TRE is measured over them.
        faces: (F, 3) the mesh triangles (for drawing).
        points_m: (N, 3) area-uniform surface samples.
        normals: (N, 3) outward unit normals of the samples (of the face each lies on).
        centre_m: (3,) centre of the vertices' bounding box: the registration target point.
        spacing_m: mean sample spacing [m].
    """

    name: str
    vertices_m: np.ndarray
    faces: np.ndarray
    points_m: np.ndarray
    normals: np.ndarray
    centre_m: np.ndarray
    spacing_m: float
    # Per-model memo of derived data (downsampled clouds, features), filled by registration.
    cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("vertices_m", "faces", "points_m", "normals", "centre_m"):
            arr = np.array(getattr(self, name), copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def extent_m(self) -> np.ndarray:
        """Size of the vertices' bounding box along the bone frame's axes [m]."""
        return self.vertices_m.max(axis=0) - self.vertices_m.min(axis=0)

    @property
    def radius_m(self) -> float:
        """Largest distance of a vertex from :attr:`centre_m` [m]."""
        return float(np.linalg.norm(self.vertices_m - self.centre_m, axis=1).max())

    def box_corners_m(self, margin_m: float = 0.0) -> np.ndarray:
        """(8, 3) corners of the bounding box grown by ``margin_m`` on every side, bone frame."""
        lo = self.vertices_m.min(axis=0) - margin_m
        hi = self.vertices_m.max(axis=0) + margin_m
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                         for z in (lo[2], hi[2])])


def _sample_surface(mesh: TriMesh, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform random samples (about area / spacing² of them) and their face normals."""
    areas = mesh.face_areas_m2()
    n = max(1, int(math.ceil(areas.sum() / spacing_m**2)))
    rng = np.random.default_rng(_SAMPLE_SEED)
    face = rng.choice(len(areas), size=n, p=areas / areas.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)  # uniform over a triangle: (1 - √r1) a + √r1 (1 - r2) b + √r1 r2 c
    v = mesh.vertices_m
    f = mesh.faces[face]
    pts = ((1 - s)[:, None] * v[f[:, 0]] + (s * (1 - r2))[:, None] * v[f[:, 1]]
           + (s * r2)[:, None] * v[f[:, 2]])
    return pts, mesh.face_normals()[face]


def bone_model_from_mesh(mesh: TriMesh, spacing_m: float = DEFAULT_SPACING_M) -> BoneModel:
    """Sample ``mesh`` (metres, outward winding) into a :class:`BoneModel` (not cached)."""
    if not (math.isfinite(spacing_m) and 0.0002 <= spacing_m <= 0.01):
        raise ValueError(f"model sample spacing {spacing_m} m is outside 0.0002-0.01 m")
    if len(mesh.faces) == 0 or mesh.area_m2 <= 0:
        raise MeshError(f"mesh {mesh.source} has no area to sample")
    pts, nrm = _sample_surface(mesh, spacing_m)
    lo, hi = mesh.bounds_m
    return BoneModel(mesh.source, mesh.vertices_m, mesh.faces, pts, nrm, 0.5 * (lo + hi),
                     spacing_m)


def _merge(meshes: Sequence[TriMesh]) -> TriMesh:
    verts, faces, n = [], [], 0
    for m in meshes:
        verts.append(m.vertices_m)
        faces.append(m.faces + n)
        n += len(m.vertices_m)
    return TriMesh(np.vstack(verts), np.vstack(faces), "+".join(m.source for m in meshes))


@functools.lru_cache(maxsize=16)
def _cached_model(key: tuple, paths: tuple[str, ...], units: str, spacing_m: float) -> BoneModel:
    del key  # part of the cache key only
    meshes = [load_mesh(p, units) for p in paths]
    return bone_model_from_mesh(_merge(meshes) if len(meshes) > 1 else meshes[0], spacing_m)


def _digest(path: Path) -> str:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        raise MeshError(f"mesh file not found: {path}") from None


def load_bone_model(
    paths: str | Path | Sequence[str | Path], units: str = "m",
    spacing_m: float = DEFAULT_SPACING_M,
) -> BoneModel:
    """The model of one mesh file, or of several (e.g. femur and tibia) taken as one rigid body.

    Cached on (the files' SHA-256, units, spacing): the same file content is sampled once per
    process. Bad files raise :class:`sim.meshes.MeshError` (one line naming the file).
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("load_bone_model needs at least one mesh file")
    for p in paths:
        if not p.is_file():
            raise MeshError(f"mesh file not found: {p}")
    key = tuple(_digest(p) for p in paths)
    return _cached_model(key, tuple(str(p) for p in paths), units, float(spacing_m))
