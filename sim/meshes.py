"""Triangle meshes: a small immutable container, readers (STL, OBJ, PLY), a binary STL writer and
the checks a bone mesh must pass before the scene or the registration uses it.

Pure numpy. MuJoCo 4.0.1 cannot decode PLY meshes (DESIGN.md §8), so the scene reads every mesh here
and hands MuJoCo a binary STL written by :func:`write_stl`.

Every reader error is a :class:`MeshError` (a ``ValueError``) with a one-line message that names the
file and what is allowed.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "ALLOWED_EXTENSIONS",
    "BONE_EXTENT_RANGE_M",
    "UNIT_SCALE_TO_M",
    "MeshError",
    "TriMesh",
    "load_mesh",
    "validate_bone_size",
    "validate_watertight",
    "write_stl",
]

#: Metres per file unit, for every unit a mesh file may be written in.
UNIT_SCALE_TO_M: dict[str, float] = {"m": 1.0, "mm": 1e-3}

#: File extensions :func:`load_mesh` reads (lower case).
ALLOWED_EXTENSIONS: tuple[str, ...] = (".stl", ".obj", ".ply")

#: Plausible largest bounding-box extent of a bone mesh [m]. Chosen: 0.02 m is smaller than a
#: patella, 0.6 m is longer than a whole adult femur (about 0.45 m); anything outside was loaded
#: with the wrong units (a factor of 1000 moves any real bone far outside this window).
BONE_EXTENT_RANGE_M: tuple[float, float] = (0.02, 0.6)


class MeshError(ValueError):
    """A mesh file that cannot be used; the message is one line naming the file."""


# --------------------------------------------------------------------------------------------
# The container
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TriMesh:
    """An indexed triangle mesh in metres.

    ``vertices_m`` is (N, 3) float64 [m]; ``faces`` is (M, 3) int32 indices into it,
    counter-clockwise seen from outside (so face normals point out of a closed surface);
    ``source`` says where the mesh came from (a path or a description). Arrays are copied and
    made read-only.
    """

    vertices_m: np.ndarray
    faces: np.ndarray
    source: str

    def __post_init__(self) -> None:
        v = np.array(self.vertices_m, dtype=np.float64, copy=True)
        f = np.array(self.faces, dtype=np.int64, copy=True)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices_m must have shape (N, 3), got {v.shape} for {self.source}")
        if f.size == 0:
            f = f.reshape(0, 3)
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces must have shape (M, 3), got {f.shape} for {self.source}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"vertices_m of {self.source} contain NaN or infinite values")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(
                f"faces of {self.source} index vertices {f.min()}..{f.max()}; "
                f"allowed: 0..{len(v) - 1}"
            )
        f = f.astype(np.int32)
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices_m", v)
        object.__setattr__(self, "faces", f)

    # ---- size and shape ------------------------------------------------------------------

    @property
    def bounds_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (min corner, max corner) [m]."""
        return self.vertices_m.min(axis=0), self.vertices_m.max(axis=0)

    @property
    def extent_m(self) -> np.ndarray:
        """Size of the axis-aligned bounding box along x, y, z [m]."""
        lo, hi = self.bounds_m
        return hi - lo

    def _corners(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v = self.vertices_m
        return v[self.faces[:, 0]], v[self.faces[:, 1]], v[self.faces[:, 2]]

    def face_normals(self) -> np.ndarray:
        """Unit normal of every face (M, 3); zero for degenerate faces."""
        a, b, c = self._corners()
        n = np.cross(b - a, c - a)
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 0)

    def face_areas_m2(self) -> np.ndarray:
        """Area of every face (M,) [m²]."""
        a, b, c = self._corners()
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)

    @property
    def area_m2(self) -> float:
        """Total surface area [m²]."""
        return float(self.face_areas_m2().sum())

    @property
    def centroid_m(self) -> np.ndarray:
        """Area-weighted centroid of the surface (not of the enclosed volume) [m]."""
        a, b, c = self._corners()
        w = self.face_areas_m2()
        total = w.sum()
        if total <= 0:
            raise ValueError(f"mesh {self.source} has zero area; its centroid is undefined")
        return ((a + b + c) / 3.0 * w[:, None]).sum(axis=0) / total

    @property
    def volume_m3(self) -> float:
        """Signed enclosed volume [m³] (divergence theorem); positive when normals point outward.

        Meaningful only for a closed surface (:meth:`is_watertight`).
        """
        a, b, c = self._corners()
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)

    def vertex_normals(self) -> np.ndarray:
        """Unit normal at every vertex (N, 3): the area-weighted mean of the adjacent face normals.

        Vertices used by no face get a zero normal.
        """
        a, b, c = self._corners()
        fn = np.cross(b - a, c - a)  # length = 2 * area, so the sum below is area weighted
        n = np.zeros_like(self.vertices_m)
        for k in range(3):
            for axis in range(3):
                n[:, axis] += np.bincount(
                    self.faces[:, k], weights=fn[:, axis], minlength=len(n)
                )
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 0)

    # ---- topology ------------------------------------------------------------------------

    def bad_edge_count(self) -> int:
        """Number of edges that are not shared by exactly two faces traversing it in opposite
        directions: open (boundary) edges, edges of three or more faces, edges whose two faces
        are wound inconsistently, and the collapsed edges of degenerate faces."""
        f = self.faces.astype(np.int64)
        if len(f) == 0:
            return 0
        a = f[:, [0, 1, 2]].ravel()
        b = f[:, [1, 2, 0]].ravel()
        n = np.int64(len(self.vertices_m))
        directed = a * n + b
        undirected = np.minimum(a, b) * n + np.maximum(a, b)
        _, dir_inverse, dir_counts = np.unique(directed, return_inverse=True, return_counts=True)
        und_keys, und_inverse, und_counts = np.unique(
            undirected, return_inverse=True, return_counts=True
        )
        bad_occurrence = (dir_counts[dir_inverse] > 1) | (a == b)
        bad = und_counts != 2
        bad |= np.bincount(und_inverse, weights=bad_occurrence, minlength=len(und_keys)) > 0
        return int(bad.sum())

    def is_watertight(self) -> bool:
        """True when the mesh has faces and every edge is shared by exactly two faces that
        traverse it in opposite directions (a closed, consistently oriented, edge-manifold
        surface)."""
        return len(self.faces) > 0 and self.bad_edge_count() == 0

    def euler_characteristic(self) -> int:
        """V − E + F over the vertices used by faces; 2 for a closed surface of genus 0."""
        f = self.faces.astype(np.int64)
        a = f.ravel()
        b = f[:, [1, 2, 0]].ravel()
        n = np.int64(len(self.vertices_m))
        edges = np.unique(np.minimum(a, b) * n + np.maximum(a, b))
        return int(len(np.unique(a)) - len(edges) + len(f))

    # ---- motion --------------------------------------------------------------------------

    def transformed(self, T_new_mesh: np.ndarray) -> TriMesh:
        """The mesh with its vertices mapped by the 4x4 homogeneous transform ``T_new_mesh``
        (mesh-frame coordinates into the new frame). A reflection (det < 0) also reverses the
        winding so that normals keep pointing outward."""
        T = np.asarray(T_new_mesh, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"T_new_mesh must be a finite 4x4 matrix, got shape {T.shape}")
        if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError(
                f"T_new_mesh must be homogeneous with last row [0, 0, 0, 1], got {T[3].tolist()}"
            )
        v = self.vertices_m @ T[:3, :3].T + T[:3, 3]
        faces = self.faces[:, ::-1] if np.linalg.det(T[:3, :3]) < 0 else self.faces
        return TriMesh(v, faces, self.source)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _check_units(units: str, path: str) -> float:
    if units not in UNIT_SCALE_TO_M:
        allowed = ", ".join(UNIT_SCALE_TO_M)
        raise MeshError(f"unknown units {units!r} for {path}; allowed: {allowed}")
    return UNIT_SCALE_TO_M[units]


def validate_watertight(mesh: TriMesh) -> None:
    """Raise :class:`MeshError` unless ``mesh`` is a closed, consistently oriented manifold."""
    if len(mesh.faces) == 0:
        raise MeshError(f"mesh {mesh.source} has no triangles")
    bad = mesh.bad_edge_count()
    if bad:
        raise MeshError(
            f"mesh {mesh.source} is not a closed manifold surface ({bad} open or non-manifold "
            "edges); repair it (e.g. fill holes) before use"
        )


def validate_bone_size(mesh: TriMesh, units: str) -> None:
    """Raise :class:`MeshError` when the largest bounding-box extent of ``mesh`` (already in
    metres, read with ``units``) is outside :data:`BONE_EXTENT_RANGE_M`; the message says which
    allowed units would have made it plausible."""
    scale = _check_units(units, mesh.source)
    lo, hi = BONE_EXTENT_RANGE_M
    size_m = float(mesh.extent_m.max()) if len(mesh.vertices_m) else 0.0
    if lo <= size_m <= hi:
        return
    raw = size_m / scale  # the number as written in the file
    fits = [u for u, s in UNIT_SCALE_TO_M.items() if u != units and lo <= raw * s <= hi]
    if fits:
        hint = f"did you mean --bone-units {fits[0]}?"
    else:
        hint = "no allowed units (" + ", ".join(UNIT_SCALE_TO_M) + ") make it plausible"
    raise MeshError(
        f"mesh {mesh.source} is {size_m:.4g} m across in units {units!r}; a bone must be "
        f"{lo:g}-{hi:g} m across; {hint}"
    )


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


def load_mesh(
    path: str | Path, units: str, *, validate: bool = True, check_bone: bool = True
) -> TriMesh:
    """Read an STL (binary or ASCII), OBJ or PLY (ASCII or binary) mesh and convert it to metres.

    ``units`` is the length unit the file is written in: ``"m"`` or ``"mm"``. With ``validate``
    (the default) the mesh must be a closed manifold and, with ``check_bone``, its largest extent
    must be that of a bone (:data:`BONE_EXTENT_RANGE_M`); pass ``check_bone=False`` for meshes
    that are not bones (a camera housing, a table).

    Exactly-equal STL vertices are welded into one (STL stores every triangle's corners
    separately). OBJ and PLY polygons are fan-triangulated.
    """
    p = Path(path)
    name = str(path)
    if not p.is_file():
        raise MeshError(f"mesh file not found: {name}")
    ext = p.suffix.lower()
    if ext not in ALLOWED_EXTENSIONS:
        raise MeshError(
            f"unsupported mesh format {p.suffix!r} for {name}; allowed: "
            + ", ".join(ALLOWED_EXTENSIONS)
        )
    scale = _check_units(units, name)
    data = p.read_bytes()
    try:
        if ext == ".stl":
            vertices, faces = _parse_stl(data)
        elif ext == ".obj":
            vertices, faces = _parse_obj(data)
        else:
            vertices, faces = _parse_ply(data)
    except _ParseError as err:
        raise MeshError(f"cannot read mesh {name}: {err}") from None
    except (ValueError, IndexError, struct.error) as err:  # malformed beyond the checks above
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise MeshError(f"cannot read mesh {name}: {reason}") from None
    if len(faces) == 0:
        raise MeshError(f"mesh {name} has no triangles")
    if not np.all(np.isfinite(vertices)):
        raise MeshError(f"cannot read mesh {name}: vertex coordinates contain NaN or infinity")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(
            f"cannot read mesh {name}: face index {int(faces.max())} or {int(faces.min())} out of "
            f"range for {len(vertices)} vertices"
        )
    mesh = TriMesh(np.asarray(vertices, dtype=np.float64) * scale, faces, name)
    if validate:
        validate_watertight(mesh)
        if check_bone:
            validate_bone_size(mesh, units)
    return mesh


class _ParseError(Exception):
    """Internal: why a file's bytes are not a mesh (becomes a MeshError naming the file)."""


def _weld(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge exactly-equal rows of (3M, 3) triangle corners; vertices keep first-seen order."""
    c = np.ascontiguousarray(corners) + corners.dtype.type(0.0)  # -0.0 -> +0.0
    rows = c.view(np.dtype((np.void, c.dtype.itemsize * 3))).ravel()
    _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    vertices = c[first[order]]
    faces = rank[inverse.ravel()].reshape(-1, 3)
    return vertices, faces


# ---- STL -----------------------------------------------------------------------------------

_STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attr", "<u2")])
_STL_VERTEX_RE = re.compile(r"vertex\s+(\S+)\s+(\S+)\s+(\S+)")


def _parse_stl(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    # A binary STL is recognised by its exact size (84 + 50 n bytes), because binary headers may
    # also begin with "solid"; any other size is ASCII if it starts with "solid", else corrupt.
    count = needed = 0
    if len(data) >= 84:
        count = struct.unpack_from("<I", data, 80)[0]
        needed = 84 + _STL_RECORD.itemsize * count
        if len(data) == needed:
            records = np.frombuffer(data, dtype=_STL_RECORD, count=count, offset=84)
            return _weld(records["corners"].reshape(-1, 3))
    if data.lstrip()[:5].lower() == b"solid":
        return _parse_ascii_stl(data)
    if len(data) < 84:
        raise _ParseError(f"file too short for a binary STL ({len(data)} bytes, need at least 84)")
    kind = "truncated binary STL" if len(data) < needed else "binary STL size mismatch"
    raise _ParseError(
        f"{kind}: header says {count} triangles ({needed} bytes) but the file has "
        f"{len(data)} bytes"
    )


def _parse_ascii_stl(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    text = data.decode("latin-1")
    found = _STL_VERTEX_RE.findall(text)
    if len(found) % 3:
        raise _ParseError(f"ASCII STL has {len(found)} vertices, not a multiple of 3")
    if not found:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    try:
        corners = np.array(found, dtype=np.float64)
    except ValueError as err:
        raise _ParseError(f"bad number in ASCII STL ({err})") from None
    return _weld(corners)


# ---- OBJ -----------------------------------------------------------------------------------


def _parse_obj(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    text = text.replace("\\\r\n", " ").replace("\\\n", " ")  # line continuations
    vertices: list[list[float]] = []
    tri: list[tuple[int, int, int]] = []
    for line_no, raw in enumerate(text.splitlines(), start=1):
        parts = raw.split()
        if not parts:
            continue
        key = parts[0]
        if key == "v":
            if len(parts) < 4:
                raise _ParseError(f"line {line_no}: vertex needs 3 coordinates: {raw.strip()!r}")
            try:
                vertices.append([float(parts[1]), float(parts[2]), float(parts[3])])
            except ValueError:
                raise _ParseError(f"line {line_no}: bad vertex {raw.strip()!r}") from None
        elif key == "f":
            if len(parts) < 4:
                raise _ParseError(f"line {line_no}: face needs at least 3 vertices: "
                                  f"{raw.strip()!r}")
            idx = []
            n = len(vertices)
            for token in parts[1:]:
                head = token.split("/", 1)[0]
                try:
                    i = int(head)
                except ValueError:
                    raise _ParseError(f"line {line_no}: bad face index {token!r}") from None
                if i > 0:
                    i -= 1
                elif i < 0:
                    i += n
                else:
                    raise _ParseError(f"line {line_no}: face index 0 (OBJ indices start at 1)")
                if not 0 <= i < n:
                    raise _ParseError(
                        f"line {line_no}: face index {token!r} out of range for {n} vertices "
                        "defined so far"
                    )
                idx.append(i)
            for k in range(1, len(idx) - 1):
                tri.append((idx[0], idx[k], idx[k + 1]))
        # vt, vn, vp, g, o, s, l, usemtl, mtllib, comments: not geometry we need
    v = np.array(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.array(tri, dtype=np.int64).reshape(-1, 3)
    return v, f


# ---- PLY -----------------------------------------------------------------------------------

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass(frozen=True)
class _PlyProperty:
    name: str
    dtype: str  # numpy type code without byte order, e.g. "f4"
    count_dtype: str | None = None  # set for list properties


@dataclass(frozen=True)
class _PlyElement:
    name: str
    count: int
    properties: tuple[_PlyProperty, ...]


def _parse_ply_header(data: bytes) -> tuple[str, list[_PlyElement], int]:
    if not data.startswith(b"ply"):
        raise _ParseError("not a PLY file (no 'ply' magic line)")
    end = data.find(b"end_header")
    if end < 0:
        raise _ParseError("PLY header has no end_header line")
    body = data.find(b"\n", end)
    if body < 0:
        raise _ParseError("PLY header has no end_header line")
    header = data[:end].decode("latin-1").splitlines()
    if header[0].strip() != "ply":
        raise _ParseError("not a PLY file (no 'ply' magic line)")
    fmt: str | None = None
    elements: list[_PlyElement] = []
    props: list[_PlyProperty] = []
    current: tuple[str, int] | None = None

    def close() -> None:
        if current is not None:
            elements.append(_PlyElement(current[0], current[1], tuple(props)))

    for line in header[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            if len(parts) < 2 or parts[1] not in _PLY_FORMATS:
                raise _ParseError(
                    f"unsupported PLY format {' '.join(parts[1:])!r}; allowed: "
                    + ", ".join(_PLY_FORMATS)
                )
            fmt = parts[1]
        elif parts[0] == "element":
            close()
            props = []
            try:
                current = (parts[1], int(parts[2]))
            except (IndexError, ValueError):
                raise _ParseError(f"bad PLY element line {line.strip()!r}") from None
            if current[1] < 0:
                raise _ParseError(f"bad PLY element line {line.strip()!r}")
        elif parts[0] == "property":
            if current is None:
                raise _ParseError(f"PLY property before any element: {line.strip()!r}")
            try:
                if parts[1] == "list":
                    props.append(_PlyProperty(parts[4], _PLY_TYPES[parts[3]],
                                              _PLY_TYPES[parts[2]]))
                else:
                    props.append(_PlyProperty(parts[2], _PLY_TYPES[parts[1]]))
            except (IndexError, KeyError):
                raise _ParseError(f"bad PLY property line {line.strip()!r}") from None
        else:
            raise _ParseError(f"unknown PLY header line {line.strip()!r}")
    close()
    if fmt is None:
        raise _ParseError("PLY header has no format line")
    return fmt, elements, body + 1


def _parse_ply(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    fmt, elements, offset = _parse_ply_header(data)
    if fmt == "ascii":
        tables = _read_ply_ascii(data[offset:], elements)
    else:
        tables = _read_ply_binary(data, offset, elements, _PLY_FORMATS[fmt])
    if "vertex" not in tables:
        raise _ParseError("PLY file has no vertex element")
    vert = tables["vertex"]
    missing = [a for a in "xyz" if a not in vert]
    if missing:
        raise _ParseError(f"PLY vertex element lacks properties {', '.join(missing)}")
    vertices = np.stack([np.asarray(vert[a], dtype=np.float64) for a in "xyz"], axis=1)
    face_tables = tables.get("face", {})
    lists = [v for v in face_tables.values() if isinstance(v, list)]
    face_list = face_tables.get("vertex_indices", face_tables.get("vertex_index"))
    if face_list is None and len(lists) == 1:
        face_list = lists[0]
    if face_list is None:
        return vertices, np.zeros((0, 3), dtype=np.int64)
    return vertices, _fan_triangulate(face_list)


def _fan_triangulate(groups: list[np.ndarray]) -> np.ndarray:
    """Polygons given as 2-D arrays of equal-length index rows, one array per polygon size."""
    tris = []
    for g in groups:
        g = np.asarray(g, dtype=np.int64)
        if g.shape[1] < 3:
            raise _ParseError(f"PLY face with {g.shape[1]} vertices (need at least 3)")
        for k in range(1, g.shape[1] - 1):
            tris.append(np.stack([g[:, 0], g[:, k], g[:, k + 1]], axis=1))
    if not tris:
        return np.zeros((0, 3), dtype=np.int64)
    # keep the file's face order for triangles (the overwhelmingly common case)
    return np.concatenate(tris, axis=0)


def _group_by_length(lengths: np.ndarray, rows: list[np.ndarray]) -> list[np.ndarray]:
    out = []
    for n in np.unique(lengths):
        out.append(np.array([r for r, m in zip(rows, lengths, strict=True) if m == n],
                            dtype=np.int64).reshape(-1, int(n)))
    return out


def _read_ply_binary(
    data: bytes, offset: int, elements: list[_PlyElement], order: str
) -> dict[str, dict[str, object]]:
    tables: dict[str, dict[str, object]] = {}
    for el in elements:
        if el.count == 0:
            tables[el.name] = {}
            continue
        if all(p.count_dtype is None for p in el.properties):
            dt = np.dtype([(p.name, order + p.dtype) for p in el.properties])
            need = dt.itemsize * el.count
            if len(data) - offset < need:
                raise _ParseError(
                    f"truncated binary PLY: element '{el.name}' needs {need} bytes, "
                    f"{len(data) - offset} left"
                )
            rec = np.frombuffer(data, dtype=dt, count=el.count, offset=offset)
            tables[el.name] = {p.name: rec[p.name] for p in el.properties}
            offset += need
            continue
        table, offset = _read_ply_binary_lists(data, offset, el, order)
        tables[el.name] = table
    return tables


def _read_ply_binary_lists(
    data: bytes, offset: int, el: _PlyElement, order: str
) -> tuple[dict[str, object], int]:
    """An element with list properties. Fast path: assume every list is as long as in the first
    record and read all records with one structured dtype; this is exact, because the first
    record whose length differs is still read at its true offset and so is detected."""
    fields = []
    pos = offset
    first_lengths = []
    for p in el.properties:
        if p.count_dtype is None:
            fields.append((p.name, order + p.dtype))
            pos += np.dtype(p.dtype).itemsize
            continue
        cdt = np.dtype(order + p.count_dtype)
        if len(data) - pos < cdt.itemsize:
            raise _ParseError(f"truncated binary PLY in element '{el.name}'")
        n = int(np.frombuffer(data, dtype=cdt, count=1, offset=pos)[0])
        first_lengths.append(n)
        fields.append((p.name + "/count", cdt))
        fields.append((p.name, order + p.dtype, (n,)))
        pos += cdt.itemsize + n * np.dtype(p.dtype).itemsize
    dt = np.dtype(fields)
    need = dt.itemsize * el.count
    if len(data) - offset >= need:
        rec = np.frombuffer(data, dtype=dt, count=el.count, offset=offset)
        list_props = [p for p in el.properties if p.count_dtype is not None]
        if all(
            np.all(rec[p.name + "/count"] == n)
            for p, n in zip(list_props, first_lengths, strict=True)
        ):
            table: dict[str, object] = {}
            for p in el.properties:
                if p.count_dtype is None:
                    table[p.name] = rec[p.name]
                else:
                    table[p.name] = [rec[p.name].reshape(el.count, -1)]
            return table, offset + need
    # Slow path: lists of different lengths (polygons of mixed sizes); walk record by record.
    scalars: dict[str, list] = {p.name: [] for p in el.properties if p.count_dtype is None}
    lists: dict[str, list] = {p.name: [] for p in el.properties if p.count_dtype is not None}
    pos = offset
    try:
        for _ in range(el.count):
            for p in el.properties:
                if p.count_dtype is None:
                    dtp = np.dtype(order + p.dtype)
                    scalars[p.name].append(np.frombuffer(data, dtp, 1, pos)[0])
                    pos += dtp.itemsize
                else:
                    cdt = np.dtype(order + p.count_dtype)
                    n = int(np.frombuffer(data, cdt, 1, pos)[0])
                    pos += cdt.itemsize
                    idt = np.dtype(order + p.dtype)
                    lists[p.name].append(np.frombuffer(data, idt, n, pos))
                    pos += n * idt.itemsize
    except ValueError:
        raise _ParseError(f"truncated binary PLY in element '{el.name}'") from None
    table = {k: np.array(v) for k, v in scalars.items()}
    for k, rows in lists.items():
        lengths = np.array([len(r) for r in rows])
        table[k] = _group_by_length(lengths, rows)
    return table, pos


def _read_ply_ascii(body: bytes, elements: list[_PlyElement]) -> dict[str, dict[str, object]]:
    lines = body.decode("latin-1").splitlines()
    row = 0
    tables: dict[str, dict[str, object]] = {}
    for el in elements:
        chunk = lines[row:row + el.count]
        if len(chunk) < el.count:
            raise _ParseError(
                f"ASCII PLY ends early: element '{el.name}' needs {el.count} lines, "
                f"{len(chunk)} left"
            )
        row += el.count
        table: dict[str, object] = {}
        if el.count == 0:
            tables[el.name] = table
            continue
        try:
            if all(p.count_dtype is None for p in el.properties):
                values = np.array([ln.split()[: len(el.properties)] for ln in chunk],
                                  dtype=np.float64)
                if values.shape != (el.count, len(el.properties)):
                    raise ValueError("short line")
                for k, p in enumerate(el.properties):
                    table[p.name] = values[:, k]
            else:
                table = _ascii_list_element(chunk, el)
        except ValueError:
            raise _ParseError(f"bad values in ASCII PLY element '{el.name}'") from None
        tables[el.name] = table
    return tables


def _ascii_list_element(chunk: list[str], el: _PlyElement) -> dict[str, object]:
    if len(el.properties) == 1:  # fast path: a face element holding only its index list
        p = el.properties[0]
        rows = [ln.split() for ln in chunk]
        width = len(rows[0])
        if all(len(r) == width for r in rows):
            arr = np.array(rows, dtype=np.int64)
            if np.all(arr[:, 0] == width - 1):
                return {p.name: [arr[:, 1:]]}
    scalars: dict[str, list[float]] = {p.name: [] for p in el.properties if p.count_dtype is None}
    lists: dict[str, list[np.ndarray]] = {
        p.name: [] for p in el.properties if p.count_dtype is not None
    }
    for ln in chunk:
        tokens = ln.split()
        k = 0
        for p in el.properties:
            if p.count_dtype is None:
                scalars[p.name].append(float(tokens[k]))
                k += 1
            else:
                n = int(tokens[k])
                vals = tokens[k + 1:k + 1 + n]
                if len(vals) != n:
                    raise ValueError("short list")
                lists[p.name].append(np.array(vals, dtype=np.int64))
                k += 1 + n
    table: dict[str, object] = {k: np.array(v) for k, v in scalars.items()}
    for k, rows in lists.items():
        lengths = np.array([len(r) for r in rows])
        table[k] = _group_by_length(lengths, rows)
    return table


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def write_stl(mesh: TriMesh, path: str | Path) -> None:
    """Write ``mesh`` as a binary STL in metres (float32 coordinates, unit face normals)."""
    records = np.zeros(len(mesh.faces), dtype=_STL_RECORD)
    records["normal"] = mesh.face_normals().astype(np.float32)
    records["corners"] = mesh.vertices_m[mesh.faces].astype(np.float32)
    header = b"regassist binary STL, units: m".ljust(80, b" ")
    with open(path, "wb") as fh:
        fh.write(header)
        fh.write(struct.pack("<I", len(records)))
        fh.write(records.tobytes())
