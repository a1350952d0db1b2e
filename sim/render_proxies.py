"""Low-triangle meshes that the composed scene draws in place of visual capsules, cylinders and
spheres.

MuJoCo draws its built-in primitives with ``quality.numstacks`` bands along the axis even
where the surface is straight (a cylinder's side), and under Mesa's software rasterizer the
depth render is bound by triangles: with the LWR4+ crossing the view, its twelve primitive
visuals were half of every 320x240 frame (measured, docs/performance.md). These meshes put
their vertices on the true surface with the same angular steps as the built-ins at 32 slices
and 12 stacks (facets at most r (1 - cos(pi/32)) = 0.5 % of r inside around the axis and
r (1 - cos(pi/24)) = 0.9 % along it), but a straight side is one band: a capsule has 768
triangles and a cylinder 128. With the LWR4+ crossing the view its share of a 320x240 depth
render fell from 1.45 to 0.75 ms (measured), and the depth agrees with the primitives' within
0.5 mm (tests/test_scene.py).

Only visual geoms (default classes named ``visual*``) are replaced, and only in the composed
scene: the MJCF assets keep their primitives, and collision geometry is never touched.
"""

from __future__ import annotations

import math

import numpy as np
from dm_control import mjcf

SLICES = 32  # around the axis, as quality.numslices
RINGS = 6  # latitude bands per hemisphere, as quality.numstacks = 12 for a sphere
PRIMITIVES = ("capsule", "cylinder", "sphere")


def _ring(radius_m: float, z_m: float, slices: int) -> np.ndarray:
    t = 2.0 * math.pi * np.arange(slices) / slices
    return np.column_stack([radius_m * np.cos(t), radius_m * np.sin(t), np.full(slices, z_m)])


def _lathe(profile: list[tuple[float, float]], slices: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed surface of revolution about z from a profile of (radius, z) from top to
    bottom; a zero radius at either end is a pole. Faces are wound counter-clockwise seen
    from outside (MuJoCo culls back faces)."""
    verts: list[np.ndarray] = []
    rings: list[np.ndarray | int] = []  # vertex indices of each ring, or a pole's index
    n = 0
    for r, z in profile:
        if r == 0.0:
            verts.append(np.array([[0.0, 0.0, z]]))
            rings.append(n)
            n += 1
        else:
            verts.append(_ring(r, z, slices))
            rings.append(np.arange(n, n + slices))
            n += slices
    faces = []
    j = np.arange(slices)
    k = (j + 1) % slices
    for upper, lower in zip(rings[:-1], rings[1:], strict=True):
        if isinstance(upper, int):  # top pole fan
            faces.append(np.column_stack([np.full(slices, upper), lower[j], lower[k]]))
        elif isinstance(lower, int):  # bottom pole fan
            faces.append(np.column_stack([upper[j], np.full(slices, lower), upper[k]]))
        else:  # a band of quads, two triangles each
            faces.append(np.column_stack([upper[j], lower[j], lower[k]]))
            faces.append(np.column_stack([upper[j], lower[k], upper[k]]))
    return np.concatenate(verts), np.concatenate(faces).astype(np.int32)


def _cap_profile(radius_m: float, z0_m: float, sign: float, rings: int) -> list:
    """Hemisphere from the pole (sign +1: top, -1: bottom) to the equator at z0, equator
    excluded."""
    out = []
    for i in range(rings):
        phi = math.pi / 2 * (1 - i / rings)  # latitude: 90 deg at the pole
        out.append((radius_m * math.cos(phi) if i else 0.0, z0_m + sign * radius_m * math.sin(phi)))
    return out


def capsule_mesh(radius_m: float, half_length_m: float, slices: int = SLICES,
                 rings: int = RINGS) -> tuple[np.ndarray, np.ndarray]:
    """(vertices [m], faces) of a capsule along z: cylinder of ``half_length_m`` each side of
    the origin plus two hemispheres."""
    top = _cap_profile(radius_m, half_length_m, 1.0, rings)
    bottom = _cap_profile(radius_m, -half_length_m, -1.0, rings)[::-1]
    profile = top + [(radius_m, half_length_m), (radius_m, -half_length_m)] + bottom
    return _lathe(profile, slices)


def sphere_mesh(radius_m: float, slices: int = SLICES, rings: int = RINGS
                ) -> tuple[np.ndarray, np.ndarray]:
    top = _cap_profile(radius_m, 0.0, 1.0, rings)
    bottom = _cap_profile(radius_m, 0.0, -1.0, rings)[::-1]
    return _lathe(top + [(radius_m, 0.0)] + bottom, slices)


def cylinder_mesh(radius_m: float, half_length_m: float, slices: int = SLICES
                  ) -> tuple[np.ndarray, np.ndarray]:
    profile = [(0.0, half_length_m), (radius_m, half_length_m), (radius_m, -half_length_m),
               (0.0, -half_length_m)]
    return _lathe(profile, slices)


def _quat_z_to(axis: np.ndarray) -> list[float]:
    """Unit quaternion (w, x, y, z) rotating +z onto ``axis``."""
    a = axis / np.linalg.norm(axis)
    c = float(a[2])
    if c < -1.0 + 1e-12:
        return [0.0, 1.0, 0.0, 0.0]
    v = np.cross([0.0, 0.0, 1.0], a)
    q = np.array([1.0 + c, *v])
    return (q / np.linalg.norm(q)).tolist()


def _is_visual(geom) -> bool:
    return geom.dclass is not None and str(geom.dclass.dclass).startswith("visual")


def replace_visual_primitives(model: mjcf.RootElement, prefix: str = "proxy") -> int:
    """Swap every visual capsule, cylinder and sphere of ``model`` (a PyMJCF tree, before or
    after it is attached) for a mesh geom of the same shape. Returns how many were swapped."""
    n = 0
    for geom in model.find_all("geom"):
        if geom.type not in PRIMITIVES or not _is_visual(geom):
            continue
        size = np.atleast_1d(np.asarray(geom.size, dtype=float))
        radius = float(size[0])
        if geom.fromto is not None:
            p0, p1 = np.asarray(geom.fromto[:3], float), np.asarray(geom.fromto[3:], float)
            half = 0.5 * float(np.linalg.norm(p1 - p0))
            geom.fromto = None
            geom.pos = (0.5 * (p0 + p1)).tolist()
            geom.quat = _quat_z_to(p1 - p0)
        else:
            half = float(size[1]) if len(size) > 1 else 0.0
        if geom.type == "capsule":
            v, f = capsule_mesh(radius, half)
        elif geom.type == "cylinder":
            v, f = cylinder_mesh(radius, half)
        else:
            v, f = sphere_mesh(radius)
        mesh = model.asset.add("mesh", name=f"{prefix}_{n}", vertex=v.ravel().tolist(),
                               face=f.ravel().tolist())
        geom.type = "mesh"
        geom.mesh = mesh
        geom.size = None
        n += 1
    return n
