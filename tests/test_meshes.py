"""Mesh container, readers, writer and validation (sim/meshes.py), and the knee phantom
(assets/knee/make_knee.py and the committed femur.stl / tibia.stl)."""

from __future__ import annotations

import importlib.util
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from sim.meshes import MeshError, TriMesh, load_mesh, validate_bone_size, write_stl

REPO = Path(__file__).resolve().parents[1]
KNEE_DIR = REPO / "assets" / "knee"
BONES_DIR = Path("/work/shared/data/bones")


# --------------------------------------------------------------------------------------------
# Small meshes written by hand
# --------------------------------------------------------------------------------------------

# unit cube corners and its six faces as quads, counter-clockwise seen from outside
CUBE_CORNERS = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]],
    dtype=float,
)
CUBE_QUADS = np.array(
    [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 4, 7, 3]]
)
CUBE_TRIS = np.concatenate([CUBE_QUADS[:, [0, 1, 2]], CUBE_QUADS[:, [0, 2, 3]]])


def cube(size: float, offset=(0.0, 0.0, 0.0)) -> TriMesh:
    return TriMesh(CUBE_CORNERS * size + np.asarray(offset), CUBE_TRIS, "cube")


def octahedron(radius: float) -> TriMesh:
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    return TriMesh(v * radius, np.array(f), "octahedron")


def corners(mesh: TriMesh) -> np.ndarray:
    """Triangle corner coordinates (M, 3, 3), independent of vertex numbering."""
    return mesh.vertices_m[mesh.faces]


def write_obj(path: Path, vertices: np.ndarray, polygons, fmt: str = "{}") -> Path:
    lines = ["# test cube", "o cube", "mtllib none.mtl"]
    lines += [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in vertices]
    lines += ["vt 0 0", "vn 0 0 1", "s off"]
    for poly in polygons:
        lines.append("f " + " ".join(fmt.format(i + 1) for i in poly))
    path.write_text("\n".join(lines) + "\n")
    return path


def write_ascii_stl(path: Path, mesh: TriMesh) -> Path:
    out = ["solid test"]
    for tri in corners(mesh):
        out += ["  facet normal 0 0 0", "    outer loop"]
        out += [f"      vertex {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in tri]
        out += ["    endloop", "  endfacet"]
    out.append("endsolid test")
    path.write_text("\n".join(out) + "\n")
    return path


def write_binary_ply(path: Path, vertices: np.ndarray, polygons, vertex_type="float") -> Path:
    """Binary little-endian PLY with extra vertex properties, an extra face property, mixed
    polygon sizes allowed, and a trailing element the reader must skip."""
    header = [
        "ply", "format binary_little_endian 1.0", "comment written by test_meshes",
        f"element vertex {len(vertices)}",
        f"property {vertex_type} x", f"property {vertex_type} y", f"property {vertex_type} z",
        "property uchar red", "property double quality",
        f"element face {len(polygons)}",
        "property uchar flags", "property list uchar int vertex_indices",
        "element edge 1", "property int vertex1", "property int vertex2",
        "end_header",
    ]
    code = "f" if vertex_type == "float" else "d"
    body = b""
    for x, y, z in vertices:
        body += struct.pack("<" + code * 3, x, y, z) + struct.pack("<B", 7) + struct.pack("<d", 0.5)
    for poly in polygons:
        body += struct.pack("<BB", 1, len(poly)) + struct.pack(f"<{len(poly)}i", *poly)
    body += struct.pack("<ii", 0, 1)
    path.write_bytes(("\n".join(header) + "\n").encode() + body)
    return path


def write_ascii_ply(path: Path, vertices: np.ndarray, polygons) -> Path:
    header = [
        "ply", "format ascii 1.0", f"element vertex {len(vertices)}",
        "property float x", "property float y", "property float z",
        "property float nx", "property float ny", "property float nz",
        f"element face {len(polygons)}", "property list uchar int vertex_index",
        "end_header",
    ]
    rows = [f"{float(x)!r} {float(y)!r} {float(z)!r} 0 0 1" for x, y, z in vertices]
    rows += [" ".join(str(i) for i in [len(p), *p]) for p in polygons]
    path.write_text("\n".join(header + rows) + "\n")
    return path


def assert_cube_like(mesh: TriMesh, size_m: float) -> None:
    assert mesh.is_watertight()
    assert len(mesh.faces) == 12
    np.testing.assert_allclose(mesh.extent_m, [size_m] * 3, rtol=1e-6)
    np.testing.assert_allclose(mesh.volume_m3, size_m**3, rtol=1e-5)
    np.testing.assert_allclose(mesh.area_m2, 6 * size_m**2, rtol=1e-5)


# --------------------------------------------------------------------------------------------
# TriMesh
# --------------------------------------------------------------------------------------------


def test_trimesh_geometry():
    m = cube(0.05, offset=(0.1, -0.2, 0.3))
    np.testing.assert_allclose(m.extent_m, [0.05, 0.05, 0.05])
    np.testing.assert_allclose(m.centroid_m, [0.125, -0.175, 0.325])
    np.testing.assert_allclose(m.area_m2, 6 * 0.05**2)
    np.testing.assert_allclose(m.volume_m3, 0.05**3)
    assert m.is_watertight() and m.euler_characteristic() == 2
    assert m.vertices_m.dtype == np.float64 and m.faces.dtype == np.int32
    with pytest.raises(ValueError):
        m.vertices_m[0, 0] = 1.0  # read-only


def test_centroid_is_area_weighted():
    # a cube whose top face is subdivided into many triangles: an unweighted mean of face
    # centres would move up; the area-weighted centroid does not
    n = np.array(CUBE_CORNERS)
    top_centre = len(n)
    v2 = np.vstack([n, [0.5, 0.5, 1.0]]) * 0.04
    faces = [t for t in CUBE_TRIS.tolist() if not all(v2[i, 2] > 0.03 for i in t)]
    faces += [[4, 5, top_centre], [5, 6, top_centre], [6, 7, top_centre], [7, 4, top_centre]]
    m2 = TriMesh(v2, np.array(faces), "fan-top cube")
    assert m2.is_watertight()
    np.testing.assert_allclose(m2.centroid_m, [0.02, 0.02, 0.02], atol=1e-12)


def test_vertex_normals_point_out():
    m = octahedron(0.03)
    expected = m.vertices_m / np.linalg.norm(m.vertices_m, axis=1, keepdims=True)
    np.testing.assert_allclose(m.vertex_normals(), expected, atol=1e-12)


def test_bad_edges_detected():
    full = cube(0.05)
    open_mesh = TriMesh(full.vertices_m, full.faces[1:], "open")
    assert not open_mesh.is_watertight() and open_mesh.bad_edge_count() == 3
    flipped_faces = full.faces.copy()
    flipped_faces[0] = flipped_faces[0, ::-1]
    flipped = TriMesh(full.vertices_m, flipped_faces, "flipped")
    assert not flipped.is_watertight() and flipped.bad_edge_count() == 3
    # two cubes sharing an edge's vertices via a third face on that edge: non-manifold
    extra = TriMesh(full.vertices_m, np.vstack([full.faces, [[0, 1, 6]]]), "fin")
    assert not extra.is_watertight()
    assert not TriMesh(np.zeros((0, 3)), np.zeros((0, 3)), "empty").is_watertight()


def test_transformed_rigid_and_reflection():
    m = cube(0.05)
    c = np.cos(0.3)
    s = np.sin(0.3)
    T = np.array([[c, -s, 0, 0.1], [s, c, 0, 0.2], [0, 0, 1, -0.3], [0, 0, 0, 1]])
    moved = m.transformed(T)
    np.testing.assert_allclose(moved.centroid_m, T[:3, :3] @ m.centroid_m + T[:3, 3])
    np.testing.assert_allclose(moved.volume_m3, m.volume_m3)
    mirror = np.diag([1.0, -1.0, 1.0, 1.0])
    mirrored = m.transformed(mirror)
    assert mirrored.is_watertight()
    np.testing.assert_allclose(mirrored.volume_m3, m.volume_m3)  # winding reversed: still +
    with pytest.raises(ValueError, match=r"last row \[0, 0, 0, 1\]"):
        m.transformed(np.ones((4, 4)))


# --------------------------------------------------------------------------------------------
# Readers and writer
# --------------------------------------------------------------------------------------------


def test_binary_stl_round_trip(tmp_path):
    m = cube(0.05, offset=(0.01, 0.02, -0.03))
    path = tmp_path / "c.stl"
    write_stl(m, path)
    assert path.stat().st_size == 84 + 50 * 12
    back = load_mesh(path, "m")
    assert_cube_like(back, 0.05)
    assert len(back.vertices_m) == 8  # welded
    np.testing.assert_array_equal(corners(back), corners(m).astype(np.float32))
    # the first record's normal (at byte 84) is the unit normal of the first face
    normal = np.frombuffer(path.read_bytes(), dtype="<f4", count=3, offset=84)
    np.testing.assert_allclose(normal, m.face_normals()[0], atol=1e-7)


def test_ascii_stl(tmp_path):
    m = cube(0.05)
    back = load_mesh(write_ascii_stl(tmp_path / "a.stl", m), "m")
    assert_cube_like(back, 0.05)
    np.testing.assert_array_equal(corners(back), corners(m))


def test_obj_quads_slashes_and_negative_indices(tmp_path):
    size = 0.05
    v = CUBE_CORNERS * size
    path = write_obj(tmp_path / "c.obj", v, CUBE_QUADS, fmt="{0}/{0}/1")
    back = load_mesh(path, "m")
    assert_cube_like(back, size)
    np.testing.assert_array_equal(back.vertices_m, v)
    # negative (relative) indices and "v//vn" forms: -8 is the first of 8 vertices
    text = "\n".join([f"v {x} {y} {z}" for x, y, z in v]
                     + ["f " + " ".join(f"{i - 8}//1" for i in q) for q in CUBE_QUADS])
    (tmp_path / "neg.obj").write_text(text + "\n")
    neg = load_mesh(tmp_path / "neg.obj", "m")
    np.testing.assert_array_equal(corners(neg), corners(back))


def test_obj_in_millimetres(tmp_path):
    path = write_obj(tmp_path / "mm.obj", CUBE_CORNERS * 50.0, CUBE_QUADS)
    m = load_mesh(path, "mm")
    assert_cube_like(m, 0.05)
    np.testing.assert_allclose(m.vertices_m, CUBE_CORNERS * 0.05)


def test_binary_ply_with_extra_properties(tmp_path):
    size = 0.05
    v = (CUBE_CORNERS * size).astype(np.float32).astype(float)
    path = write_binary_ply(tmp_path / "c.ply", v, CUBE_TRIS.tolist())
    back = load_mesh(path, "m")
    assert_cube_like(back, size)
    np.testing.assert_array_equal(back.vertices_m, v)
    np.testing.assert_array_equal(back.faces, CUBE_TRIS)


def test_binary_ply_double_vertices_mixed_polygons(tmp_path):
    size = 0.04
    v = CUBE_CORNERS * size
    polygons = CUBE_TRIS[[0, 6]].tolist() + CUBE_QUADS[1:].tolist()  # 2 triangles, 5 quads
    back = load_mesh(write_binary_ply(tmp_path / "m.ply", v, polygons, "double"), "m")
    assert_cube_like(back, size)
    np.testing.assert_array_equal(back.vertices_m, v)


def test_ascii_ply_quads_in_mm(tmp_path):
    back = load_mesh(write_ascii_ply(tmp_path / "a.ply", CUBE_CORNERS * 30.0, CUBE_QUADS), "mm")
    assert_cube_like(back, 0.03)
    mixed = CUBE_TRIS[[0, 6]].tolist() + CUBE_QUADS[1:].tolist()
    back2 = load_mesh(write_ascii_ply(tmp_path / "b.ply", CUBE_CORNERS * 30.0, mixed), "mm")
    assert_cube_like(back2, 0.03)


def test_skip_checks_flags(tmp_path):
    big = tmp_path / "table.stl"
    write_stl(cube(1.2), big)
    assert load_mesh(big, "m", check_bone=False).is_watertight()
    open_path = tmp_path / "open.stl"
    m = cube(0.05)
    write_stl(TriMesh(m.vertices_m, m.faces[1:], "open"), open_path)
    assert len(load_mesh(open_path, "m", validate=False).faces) == 11


# --------------------------------------------------------------------------------------------
# Error messages (exact)
# --------------------------------------------------------------------------------------------


def test_error_missing_file(tmp_path):
    p = tmp_path / "nope.stl"
    with pytest.raises(MeshError) as e:
        load_mesh(p, "m")
    assert str(e.value) == f"mesh file not found: {p}"


def test_error_extension(tmp_path):
    p = tmp_path / "bone.xyz"
    p.write_text("1 2 3\n")
    with pytest.raises(MeshError) as e:
        load_mesh(p, "m")
    assert str(e.value) == f"unsupported mesh format '.xyz' for {p}; allowed: .stl, .obj, .ply"


def test_error_units(tmp_path):
    p = tmp_path / "c.stl"
    write_stl(cube(0.05), p)
    with pytest.raises(MeshError) as e:
        load_mesh(p, "cm")
    assert str(e.value) == f"unknown units 'cm' for {p}; allowed: m, mm"


def test_error_truncated_and_garbage_stl(tmp_path):
    p = tmp_path / "t.stl"
    write_stl(cube(0.05), p)
    p.write_bytes(p.read_bytes()[:600])
    with pytest.raises(MeshError) as e:
        load_mesh(p, "m")
    assert str(e.value) == (
        f"cannot read mesh {p}: truncated binary STL: header says 12 triangles (684 bytes) but "
        "the file has 600 bytes"
    )
    short = tmp_path / "short.stl"
    short.write_bytes(b"not a mesh")
    with pytest.raises(MeshError) as e:
        load_mesh(short, "m")
    assert str(e.value) == (
        f"cannot read mesh {short}: file too short for a binary STL (10 bytes, need at least 84)"
    )
    zeros = tmp_path / "zeros.stl"
    zeros.write_bytes(b"\x00" * 90)  # says 0 triangles, but 6 bytes too long
    with pytest.raises(MeshError) as e:
        load_mesh(zeros, "m")
    assert str(e.value) == (
        f"cannot read mesh {zeros}: binary STL size mismatch: header says 0 triangles (84 bytes) "
        "but the file has 90 bytes"
    )
    garbage = tmp_path / "garbage.stl"
    garbage.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(MeshError, match="^" + re.escape(f"cannot read mesh {garbage}: trunc")):
        load_mesh(garbage, "m")


def test_error_bad_ply(tmp_path):
    p = tmp_path / "bad.ply"
    p.write_bytes(b"PK\x03\x04 zip, not ply")
    with pytest.raises(MeshError) as e:
        load_mesh(p, "m")
    assert str(e.value) == f"cannot read mesh {p}: not a PLY file (no 'ply' magic line)"
    good = write_binary_ply(tmp_path / "t.ply", CUBE_CORNERS * 0.05, CUBE_TRIS.tolist())
    data = good.read_bytes()
    header_end = data.index(b"end_header\n") + len(b"end_header\n")
    good.write_bytes(data[: header_end + 50])
    with pytest.raises(MeshError) as e:
        load_mesh(good, "m")
    # 8 vertices x (3 float32 + uchar + double) = 8 x 21 bytes
    assert str(e.value) == (
        f"cannot read mesh {good}: truncated binary PLY: element 'vertex' needs 168 bytes, "
        "50 left"
    )
    fmt = tmp_path / "be.ply"
    fmt.write_text("ply\nformat binary_middle_endian 1.0\nend_header\n")
    with pytest.raises(MeshError) as e:
        load_mesh(fmt, "m")
    assert str(e.value) == (
        f"cannot read mesh {fmt}: unsupported PLY format 'binary_middle_endian 1.0'; allowed: "
        "ascii, binary_little_endian, binary_big_endian"
    )


def test_error_obj_index(tmp_path):
    p = tmp_path / "i.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    with pytest.raises(MeshError) as e:
        load_mesh(p, "m")
    assert str(e.value) == (
        f"cannot read mesh {p}: line 4: face index '9' out of range for 3 vertices defined so far"
    )


def test_error_no_triangles(tmp_path):
    obj = tmp_path / "points.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\n")
    stl = tmp_path / "empty.stl"
    stl.write_text("solid empty\nendsolid empty\n")
    ply = tmp_path / "cloud.ply"
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                   "property float y\nproperty float z\nend_header\n0 0 0\n")
    for p in (obj, stl, ply):
        with pytest.raises(MeshError) as e:
            load_mesh(p, "m")
        assert str(e.value) == f"mesh {p} has no triangles"


def test_error_not_watertight(tmp_path):
    p = tmp_path / "open.stl"
    m = cube(0.05)
    write_stl(TriMesh(m.vertices_m, m.faces[1:], "open"), p)
    with pytest.raises(MeshError) as e:
        load_mesh(p, "m")
    assert str(e.value) == (
        f"mesh {p} is not a closed manifold surface (3 open or non-manifold edges); repair it "
        "(e.g. fill holes) before use"
    )


def test_error_implausible_size(tmp_path):
    p = tmp_path / "mm_as_m.stl"
    write_stl(cube(75.0), p)  # a 75 mm bone written in millimetres, read as metres
    with pytest.raises(MeshError) as e:
        load_mesh(p, "m")
    assert str(e.value) == (
        f"mesh {p} is 75 m across in units 'm'; a bone must be 0.02-0.6 m across; "
        "did you mean --bone-units mm?"
    )
    q = tmp_path / "m_as_mm.stl"
    write_stl(cube(0.08), q)  # written in metres, read as millimetres
    with pytest.raises(MeshError) as e:
        load_mesh(q, "mm")
    assert str(e.value) == (
        f"mesh {q} is 8e-05 m across in units 'mm'; a bone must be 0.02-0.6 m across; "
        "did you mean --bone-units m?"
    )
    r = tmp_path / "house.stl"
    write_stl(cube(5.0), r)  # 5 m or 5 mm: neither is a bone
    with pytest.raises(MeshError) as e:
        load_mesh(r, "m")
    assert str(e.value) == (
        f"mesh {r} is 5 m across in units 'm'; a bone must be 0.02-0.6 m across; "
        "no allowed units (m, mm) make it plausible"
    )
    validate_bone_size(cube(0.08), "m")  # plausible: no error


# --------------------------------------------------------------------------------------------
# The real bone meshes in the shared folder (never copied into the repo)
# --------------------------------------------------------------------------------------------

# counts and bounding boxes [m] from /work/shared/data/bones/PROVENANCE.md
REAL_BONES = {
    "lenhart2015_R_distal_femur.ply": (
        32015, 64026, (-0.02113, -0.02057, -0.04060), (0.04324, 0.08689, 0.03935)),
    "lenhart2015_R_proximal_tibia.ply": (
        18447, 36890, (-0.02022, -0.10385, -0.03106), (0.03647, -0.01676, 0.04094)),
}


@pytest.mark.parametrize("name", sorted(REAL_BONES))
def test_real_bone_meshes(name):
    path = BONES_DIR / name
    if not path.is_file():
        pytest.skip(f"{path} is not available on this machine")
    n_vertices, n_faces, lo, hi = REAL_BONES[name]
    m = load_mesh(path, "m")  # includes the watertight and bone-size checks
    assert (len(m.vertices_m), len(m.faces)) == (n_vertices, n_faces)
    assert m.is_watertight() and m.euler_characteristic() == 2
    assert m.volume_m3 > 0  # outward normals
    np.testing.assert_allclose(m.bounds_m[0], lo, atol=1e-5)
    np.testing.assert_allclose(m.bounds_m[1], hi, atol=1e-5)


# --------------------------------------------------------------------------------------------
# The knee phantom
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def make_knee():
    spec = importlib.util.spec_from_file_location("make_knee", KNEE_DIR / "make_knee.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def phantom():
    return {n: load_mesh(KNEE_DIR / f"{n}.stl", "m") for n in ("femur", "tibia")}


def test_phantom_closed_and_small(phantom):
    for m in phantom.values():
        assert m.is_watertight() and m.euler_characteristic() == 2
        assert m.volume_m3 > 0
        assert len(m.faces) < 40_000


def test_phantom_sizes(phantom):
    ap, ml, si = phantom["femur"].extent_m * 1e3
    assert 75 <= ml <= 90 and 60 <= ap <= 70 and 100 <= si <= 120, (ap, ml, si)
    ap, ml, si = phantom["tibia"].extent_m * 1e3
    assert 65 <= ml <= 85 and 45 <= ap <= 65 and 80 <= si <= 100, (ap, ml, si)
    # femur above the joint, tibia below (spines aside)
    assert phantom["femur"].bounds_m[0][2] > 0
    assert phantom["tibia"].bounds_m[1][2] < 0.008


def test_phantom_joint_space_and_frame(phantom, make_knee):
    femur, tibia = phantom["femur"], phantom["tibia"]
    gap_mm = make_knee.min_distance_m(femur, tibia) * 1e3
    assert 3.0 <= gap_mm <= 5.0, gap_mm
    # no vertex of one bone lies inside the other
    assert make_knee.femur_field(tibia.vertices_m * 1e3).min() > 0
    assert make_knee.tibia_field(femur.vertices_m * 1e3).min() > 0
    # origin midway between the condyles' lowest points and the plateau below them
    f_med = make_knee.lowest_point_m(femur, medial=True)
    f_lat = make_knee.lowest_point_m(femur, medial=False)
    t_med = make_knee.plateau_point_below_m(tibia, f_med)
    t_lat = make_knee.plateau_point_below_m(tibia, f_lat)
    centre_mm = (f_med + f_lat + t_med + t_lat) / 4 * 1e3
    assert np.all(np.abs(centre_mm) < 1.5), centre_mm
    assert f_med[1] > 0.015 and f_lat[1] < -0.015  # condyles on either side of the midline
    # tibial tuberosity: the most anterior tibia point is well below the plateau
    anterior = tibia.vertices_m[np.argmax(tibia.vertices_m[:, 0])]
    assert -0.045 < anterior[2] < -0.015 and anterior[0] > 0.02


def test_phantom_asymmetric(phantom):
    femur = phantom["femur"]
    v = femur.vertices_m
    medial, lateral = v[v[:, 1] > 0], v[v[:, 1] < 0]
    # the medial condyle reaches further distally and posteriorly
    assert medial[:, 2].min() < lateral[:, 2].min() - 0.0005
    assert medial[:, 0].min() < lateral[:, 0].min() - 0.003
    # the lateral trochlear facet stands further anterior than the medial side of the trochlea
    distal = v[:, 2] < 0.06
    assert v[distal & (v[:, 1] < 0), 0].max() > v[distal & (v[:, 1] > 0), 0].max() + 0.001
    # mirrored about the sagittal plane through its centroid, the femur does not match itself
    c = femur.centroid_m
    mirrored = v * [1, -1, 1] + [0, 2 * c[1], 0]
    mean_mm = cKDTree(v).query(mirrored)[0].mean() * 1e3
    assert mean_mm > 2.0, mean_mm
    # tibia: the medial plateau (upward-facing surface near the top) is the larger one
    tibia = phantom["tibia"]
    centres = tibia.vertices_m[tibia.faces].mean(axis=1)
    up = (tibia.face_normals()[:, 2] > 0.8) & (centres[:, 2] > -0.006)
    up &= np.abs(centres[:, 1]) > 0.012  # outside the eminence
    areas = tibia.face_areas_m2()
    med_area = areas[up & (centres[:, 1] > 0)].sum()
    lat_area = areas[up & (centres[:, 1] < 0)].sum()
    assert med_area > 1.1 * lat_area, (med_area, lat_area)


def test_phantom_is_regenerated_identically(tmp_path, make_knee, capsys):
    assert make_knee.main(["--out", str(tmp_path)]) == 0
    for name in ("femur.stl", "tibia.stl"):
        assert (tmp_path / name).read_bytes() == (KNEE_DIR / name).read_bytes(), (
            f"{name} differs from the committed file: run python assets/knee/make_knee.py"
        )
    out = capsys.readouterr().out
    assert "triangles" in out and "smallest femur-tibia vertex distance" in out


def test_generator_rejects_bad_resolution(make_knee, tmp_path, capsys):
    with pytest.raises(SystemExit):
        make_knee.main(["--out", str(tmp_path), "--resolution-mm", "0.1"])
    assert "--resolution-mm 0.1 is outside the allowed 0.5-4.0 mm" in capsys.readouterr().err


def test_surface_nets_topology_repair(make_knee, monkeypatch):
    """A plate thinner than the grid, diagonal to it, puts diagonally alternating signs on cube
    faces; without the repair surface nets makes non-manifold edges there."""

    def thin_plate(p):
        plate = np.abs(p[:, 0] + p[:, 1]) / np.sqrt(2.0) - 0.4
        return np.maximum(plate, make_knee.ellipsoid(p, (0.0, 0.0, 0.0), (10.0, 10.0, 10.0)))

    box = ((-14.0, -14.0, -14.0), (14.0, 14.0, 14.0))
    v, q, changed = make_knee.surface_nets(thin_plate, box, 1.5)
    assert changed > 0
    assert TriMesh(v, make_knee.quads_to_triangles(v, q), "plate").is_watertight()
    monkeypatch.setattr(make_knee, "repair_topology", lambda f: 0)
    v, q, _ = make_knee.surface_nets(thin_plate, box, 1.5)
    assert not TriMesh(v, make_knee.quads_to_triangles(v, q), "plate").is_watertight()
