"""Recording: entity paths, static model geometry, poses, camera, plots, crash safety, tee."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from scenarios import recording as R

REPO = Path(__file__).resolve().parents[1]

# Mesh vertices in the BODY frame (geom pos = 0): deliberately off-centre, so MuJoCo re-centres
# the mesh and moves the offset into geom_pos / geom_quat.
TET_VERTS = np.array([[0.3, 0.0, 0.0], [0.5, 0.0, 0.0], [0.3, 0.1, 0.0], [0.3, 0.0, 0.25]])

MODEL_XML = f"""
<mujoco model="rec_test">
  <asset>
    <mesh name="tet" vertex="{" ".join(str(x) for x in TET_VERTS.ravel())}"/>
    <material name="red" rgba="1 0 0 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.1" rgba="0.2 0.3 0.4 1"/>
    <geom name="mat" type="plane" size="0.5 0.4 0.1" pos="0 0 0.01"/>
    <body name="arm/link1" pos="0 0 1">
      <freejoint/>
      <geom name="box" type="box" size="0.1 0.2 0.3" material="red"/>
      <geom name="ball" type="sphere" size="0.1" pos="0.3 0 0"/>
      <geom name="cap" type="capsule" size="0.05 0.2" pos="0 0.3 0" euler="30 0 0"/>
      <geom name="cyl" type="cylinder" size="0.05 0.15" pos="0 -0.3 0"/>
      <geom name="ell" type="ellipsoid" size="0.05 0.1 0.2" pos="-0.3 0 0"/>
      <geom name="tet" type="mesh" mesh="tet" rgba="0 1 0 1"/>
      <geom name="collision" type="box" size="0.1 0.1 0.1" group="3"/>
      <geom name="hidden" type="sphere" size="0.05" rgba="1 1 1 0"/>
      <body name="arm link2" pos="0 0 0.5">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <geom name="link2/geom" type="box" size="0.05 0.05 0.2" material="red" rgba="0 0 1 1"/>
      </body>
    </body>
    <camera name="depth" pos="0 0 2.5"/>
  </worldbody>
</mujoco>
"""

W, H, FOVY_DEG = 64, 48, 45.0


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(MODEL_XML)


def _rows(path: Path, entity: str, component: str) -> list[tuple[float | None, object]]:
    """(sim_time [s] or None for static, value) of every row of one component, sorted by time."""
    out: list[tuple[float | None, object]] = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != "/" + entity:
            continue
        rb = chunk.to_record_batch()
        if component not in rb.schema.names:
            continue
        values = rb.column(component).to_pylist()
        if chunk.is_static:
            out += [(None, v) for v in values]
        else:
            ns = rb.column(R.TIMELINE).cast("int64").to_pylist()
            out += [(t * 1e-9, v) for t, v in zip(ns, values, strict=True)]
    return sorted(out, key=lambda r: -1.0 if r[0] is None else r[0])


def _camera_pose(t: float) -> np.ndarray:
    """A camera 2 m above the origin, turning about world z with time (looking down, -z)."""
    c, s = math.cos(t), math.sin(t)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [0.0, 0.0, 2.0]
    return T


def _record_run(path: Path, n_frames: int = 12) -> list[dict]:
    """Log a short run; returns what was logged per frame (for comparison after reading back)."""
    model = mujoco.MjModel.from_xml_string(MODEL_XML)
    data = mujoco.MjData(model)
    data.qvel[:3] = [0.3, -0.2, 0.5]  # the free body drifts, so poses differ frame to frame
    data.qvel[6] = 2.0  # and link2 swings about its hinge
    model.opt.gravity[:] = 0.0
    frames = []
    with R.Recorder("test_recording", save_path=path) as rec:
        rec.send_blueprint(R.default_blueprint(["angle_deg", "distance_m"]))
        rec.log_model_static(model)
        for i in range(n_frames):
            mujoco.mj_step(model, data)
            t = float(data.time)
            rec.log_body_poses(model, data, t)
            depth = np.full((H, W), 2.0, dtype=np.float32)
            depth[:, : W // 4] = 0.0  # invalid band
            pts = np.column_stack([np.linspace(-0.5, 0.5, 500), np.zeros(500), -np.full(500, 2.0)])
            rec.log_camera(t, _camera_pose(t), W, H, FOVY_DEG, depth, pts, max_points=100)
            rec.log_scalars(t, angle_deg=10.0 * i, distance_m=0.5 - 0.01 * i)
            frames.append(
                {"t": t, "xpos": data.xpos.copy(), "xquat": data.xquat.copy(), "T": _camera_pose(t)}
            )
    return frames


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory):
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    frames = _record_run(path)
    return path, frames


# --- paths ------------------------------------------------------------------------------------


def test_body_names_become_one_escaped_segment():
    assert R.body_path("iiwa14/link1") == "world/bodies/iiwa14_link1"
    assert R.body_path("iiwa14/") == "world/bodies/iiwa14_"
    assert R.body_path("arm link2") == "world/bodies/arm\\ link2"
    assert R.plot_path("angle_deg") == "plots/angle_deg"
    assert R.hand_path("left") == "world/hands/left"


def test_empty_name_is_rejected():
    with pytest.raises(ValueError, match=r"^entity name must be a non-empty string, got ''$"):
        R.body_path("")


def test_colliding_body_names_are_rejected():
    m = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body name="a/b"><geom size="0.1"/></body>'
        '<body name="a_b"><geom size="0.1"/></body></worldbody></mujoco>'
    )
    msg = "bodies 'a/b' and 'a_b' both map to entity 'world/bodies/a_b'; rename one"
    with pytest.raises(ValueError, match=f"^{msg}$"):
        R.body_paths(m)


# --- pure geometry --------------------------------------------------------------------------


def test_quaternion_order_is_converted():
    np.testing.assert_array_equal(R.quat_wxyz_to_xyzw([1.0, 2.0, 3.0, 4.0]), [2.0, 3.0, 4.0, 1.0])


def test_focal_length_from_vertical_fov():
    # 90 deg vertical FOV: the image half-height equals the focal length.
    assert R.pinhole_focal_px(480, 90.0) == pytest.approx(240.0)
    assert R.pinhole_focal_px(48, 45.0) == pytest.approx(24.0 / math.tan(math.radians(22.5)))


def test_geom_colours_match_mujoco_visualiser(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    scene = mujoco.MjvScene(model, maxgeom=100)
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = 1  # show every group, so every geom is compared
    mujoco.mjv_updateScene(
        model,
        data,
        opt,
        mujoco.MjvPerturb(),
        mujoco.MjvCamera(),
        mujoco.mjtCatBit.mjCAT_ALL,
        scene,
    )
    seen = 0
    for i in range(scene.ngeom):
        g = scene.geoms[i]
        if g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
            np.testing.assert_allclose(
                R.geom_rgba(model, g.objid), g.rgba, err_msg=f"geom {g.objid}"
            )
            seen += 1
    assert seen == model.ngeom - 1  # MuJoCo does not draw the fully transparent geom
    np.testing.assert_array_equal(R.geom_rgba(model, model.geom("box").id), [1, 0, 0, 1])
    np.testing.assert_array_equal(R.geom_rgba(model, model.geom("link2/geom").id), [0, 0, 1, 1])


def test_mesh_vertices_land_where_the_xml_put_them(model):
    """MuJoCo re-centres meshes; geom pose + compiled vertices must give back the XML vertices."""
    g = model.geom("tet").id
    vertices, faces = R.mesh_vertices_faces(model, int(model.geom_dataid[g]))
    assert faces.shape == (4, 3)
    assert not np.allclose(model.geom_pos[g], 0.0)  # the re-centring really happened
    Rm = np.zeros(9)
    mujoco.mju_quat2Mat(Rm, model.geom_quat[g])
    in_body = vertices.astype(np.float64) @ Rm.reshape(3, 3).T + model.geom_pos[g]
    np.testing.assert_allclose(np.sort(in_body, axis=0), np.sort(TET_VERTS, axis=0), atol=1e-6)


def test_vertex_normals_point_outward_on_a_cube():
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    hull = [
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
        [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
    ]  # fmt: skip
    n = R.vertex_normals(v, np.array(hull))
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    assert np.all(np.sum(n * v, axis=1) > 0.0)  # each normal points away from the centre


# --- static model -------------------------------------------------------------------------------


def test_static_model_logs_visual_geoms_in_body_frames(recorded, model):
    path, _ = recorded
    s = R.summarize_rrd(path)
    link1 = R.body_path("arm/link1")
    expected = {
        f"{R.body_path('world')}/floor": "Boxes3D",
        f"{R.body_path('world')}/mat": "Boxes3D",
        f"{link1}/box": "Boxes3D",
        f"{link1}/ball": "Ellipsoids3D",
        f"{link1}/cap": "Capsules3D",
        f"{link1}/cyl": "Cylinders3D",
        f"{link1}/ell": "Ellipsoids3D",
        f"{link1}/tet": "Mesh3D",
        f"{R.body_path('arm link2')}/link2_geom": "Boxes3D",
    }
    for entity, archetype in expected.items():
        assert {archetype, "Transform3D", "static"} <= s[entity], entity
        assert not any(n.startswith("timeline:") for n in s[entity]), entity
    assert f"{link1}/collision" not in s  # group 3
    assert f"{link1}/hidden" not in s  # alpha 0
    # Geom pose in the body frame: the capsule's rotated pose, MuJoCo wxyz -> rerun xyzw.
    g = model.geom("cap").id
    [(_, q)] = _rows(path, f"{link1}/cap", "Transform3D:quaternion")
    np.testing.assert_allclose(q[0], R.quat_wxyz_to_xyzw(model.geom_quat[g]), atol=1e-6)
    assert abs(q[0][0]) > 0.2  # a 30 deg turn about x, not the identity
    [(_, pos)] = _rows(path, f"{link1}/ball", "Transform3D:translation")
    np.testing.assert_allclose(pos[0], [0.3, 0.0, 0.0], atol=1e-7)
    # The mesh sits at MuJoCo's re-centred geom pose (see test_mesh_vertices_land_where...).
    [(_, pos)] = _rows(path, f"{link1}/tet", "Transform3D:translation")
    np.testing.assert_allclose(pos[0], model.geom_pos[model.geom("tet").id], atol=1e-6)
    # Capsule centred on the geom origin: rerun's capsule starts at its origin.
    [(_, tr)] = _rows(path, f"{link1}/cap", "Capsules3D:translations")
    np.testing.assert_allclose(tr, [[0.0, 0.0, -0.2]], atol=1e-7)
    [(_, length)] = _rows(path, f"{link1}/cap", "Capsules3D:lengths")
    assert length == [pytest.approx(0.4)]
    # Infinite plane drawn with the chosen extent, finite plane with its own half sizes.
    [(_, hs)] = _rows(path, f"{R.body_path('world')}/floor", "Boxes3D:half_sizes")
    assert hs[0][:2] == [R.INFINITE_PLANE_HALF_SIZE_M] * 2
    [(_, hs)] = _rows(path, f"{R.body_path('world')}/mat", "Boxes3D:half_sizes")
    np.testing.assert_allclose(hs[0][:2], [0.5, 0.4], atol=1e-7)


def test_unsupported_geoms_are_skipped_with_a_warning(tmp_path):
    m = mujoco.MjModel.from_xml_string(
        '<mujoco><asset><hfield name="h" nrow="3" ncol="3" size="1 1 0.1 0.1"/></asset>'
        '<worldbody><geom name="terrain" type="hfield" hfield="h"/>'
        '<geom name="ball" size="0.1"/></worldbody></mujoco>'
    )
    with R.Recorder("t", save_path=tmp_path / "h.rrd") as rec:
        with pytest.warns(RuntimeWarning, match="^geom 'terrain' has type mjGEOM_HFIELD"):
            paths = rec.log_model_static(m)
    assert paths == ("world/bodies/world/ball",)


# --- poses, camera, plots ---------------------------------------------------------------------


def test_body_poses_are_on_the_timeline_and_match_mujoco(recorded, model):
    path, frames = recorded
    s = R.summarize_rrd(path)
    times = [f["t"] for f in frames]
    for b in range(1, model.nbody):
        entity = R.body_paths(model)[b]
        assert {"Transform3D", "timeline:sim_time"} <= s[entity]
        np.testing.assert_allclose(R.rrd_times(path, entity), times, atol=1e-9)
    b = model.body("arm link2").id
    entity = R.body_path("arm link2")
    trans = _rows(path, entity, "Transform3D:translation")
    quats = _rows(path, entity, "Transform3D:quaternion")
    for f, (t, p), (_, q) in zip(frames, trans, quats, strict=True):
        assert t == pytest.approx(f["t"], abs=1e-9)
        np.testing.assert_allclose(p[0], f["xpos"][b], atol=1e-6)
        np.testing.assert_allclose(q[0], R.quat_wxyz_to_xyzw(f["xquat"][b]), atol=1e-6)
    assert not np.allclose(trans[0][1], trans[-1][1])  # the body really moved
    assert R.body_path("world") not in s or "Transform3D" not in s[R.body_path("world")]


def test_a_body_is_sent_again_only_once_its_pose_changed(tmp_path):
    model = mujoco.MjModel.from_xml_string("""<mujoco><worldbody>
      <body name="fixed" pos="1 0 0"><geom size="0.1"/></body>
      <body name="rests" pos="0 1 0"><joint name="slide" type="slide"/><geom size="0.1"/></body>
      <body name="moves" pos="0 -1 0"><freejoint/><geom size="0.1"/></body>
    </worldbody></mujoco>""")
    model.opt.gravity[:] = 0.0
    data = mujoco.MjData(model)
    data.qvel[1:4] = [0.3, -0.2, 0.5]  # "moves" drifts from the first step on
    path = tmp_path / "poses.rrd"
    times = [0.01 * i for i in range(1, 31)]
    config = R.RecorderConfig(pose_batch_frames=4, max_buffer_s=3600.0)  # batches by count
    with R.Recorder("poses", save_path=path, config=config) as rec:
        for i, t in enumerate(times):
            if i == 14:
                data.qvel[0] = 1.0  # "rests" starts to slide in frame 14 (batch 12-15)
            mujoco.mj_step(model, data)
            rec.log_body_poses(model, data, t)
    # the first batch goes out whole; after it, only what moved
    np.testing.assert_allclose(R.rrd_times(path, R.body_path("fixed")), times[:4], atol=1e-9)
    np.testing.assert_allclose(R.rrd_times(path, R.body_path("moves")), times, atol=1e-9)
    # resting: the first batch, then every batch from the one it started moving in
    np.testing.assert_allclose(R.rrd_times(path, R.body_path("rests")),
                               times[:4] + times[12:], atol=1e-9)
    trans = _rows(path, R.body_path("rests"), "Transform3D:translation")
    assert trans[4][1][0][2] == 0.0 and trans[-1][1][0][2] > 0.01  # along the slide (z)


def test_a_sink_rerun_cannot_open_is_an_oserror_naming_the_file(tmp_path, monkeypatch):
    def refuse(self, *sinks):
        raise RuntimeError("Failed to create file: Permission denied (os error 13)\nmore")

    monkeypatch.setattr(R.rr.RecordingStream, "set_sinks", refuse)
    path = tmp_path / "locked" / "run.rrd"
    with pytest.raises(OSError) as e:
        R.Recorder("t", save_path=path)
    assert str(e.value) == (f"cannot record to {path}: Failed to create file: Permission "
                            "denied (os error 13)")


def test_camera_pinhole_depth_and_points(recorded):
    path, frames = recorded
    s = R.summarize_rrd(path)
    assert {"Transform3D", "timeline:sim_time"} <= s[R.CAMERA]
    assert {"Pinhole", "Pinhole:resolution", "Pinhole:camera_xyz"} <= s[R.CAMERA_PINHOLE]
    assert {"DepthImage", "DepthImage:meter", "timeline:sim_time"} <= s[R.CAMERA_DEPTH]
    assert {"Points3D", "timeline:sim_time"} <= s[R.CAMERA_POINTS]
    # One Pinhole (intrinsics never changed), focal from fovy, centred principal point.
    [(_, K)] = _rows(path, R.CAMERA_PINHOLE, "Pinhole:image_from_camera")
    K = np.array(K).reshape(3, 3, order="F")  # rerun stores 3x3 matrices column-major
    f = R.pinhole_focal_px(H, FOVY_DEG)
    np.testing.assert_allclose(K, [[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], rtol=1e-6)
    [(_, res)] = _rows(path, R.CAMERA_PINHOLE, "Pinhole:resolution")
    assert res == [[W, H]]
    [(_, xyz)] = _rows(path, R.CAMERA_PINHOLE, "Pinhole:camera_xyz")
    assert xyz == [[d.value for d in rr.ViewCoordinates.RUB.coordinates]]  # Right, Up, Back
    meters = _rows(path, R.CAMERA_DEPTH, "DepthImage:meter")
    # Depth is stored as uint16 millimetres.
    assert len(meters) == len(frames) and all(m == [1000.0] for _, m in meters)
    # Camera pose on the timeline.
    mats = _rows(path, R.CAMERA, "Transform3D:mat3x3")
    np.testing.assert_allclose(
        np.array(mats[-1][1][0]).reshape(3, 3, order="F"), frames[-1]["T"][:3, :3], atol=1e-6
    )
    # 500 points subsampled to at most 100 (every 5th).
    pts = _rows(path, R.CAMERA_POINTS, "Points3D:positions")
    assert len(pts) == len(frames) and len(pts[0][1]) == 100
    np.testing.assert_allclose(pts[0][1][1][0], np.linspace(-0.5, 0.5, 500)[5], atol=1e-6)


def test_pinhole_is_relogged_only_when_intrinsics_change(tmp_path):
    path = tmp_path / "p.rrd"
    with R.Recorder("t", save_path=path) as rec:
        for i, size in enumerate([(64, 48), (64, 48), (32, 24), (32, 24)]):
            rec.log_camera(0.1 * i, np.eye(4), *size, FOVY_DEG)
    res = _rows(path, R.CAMERA_PINHOLE, "Pinhole:resolution")
    assert [(round(t, 6), r) for t, r in res] == [(0.0, [[64, 48]]), (0.2, [[32, 24]])]


def test_scalars_are_plotted(recorded):
    path, frames = recorded
    s = R.summarize_rrd(path)
    for name in ("angle_deg", "distance_m"):
        assert {"Scalars", "timeline:sim_time"} <= s[R.plot_path(name)]
    angles = _rows(path, R.plot_path("angle_deg"), "Scalars:scalars")
    assert [v for _, v in angles] == [[10.0 * i] for i in range(len(frames))]


def test_file_is_finalized_and_holds_the_blueprint(recorded):
    path, _ = recorded
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a missing footer would warn
        reader = RrdReader(path)
    assert len(reader.blueprints()) == 1
    assert reader.recordings()[0].application_id == "test_recording"


def test_reading_a_missing_file_fails_clearly(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"^no such \.rrd file: '.*nope\.rrd'$"):
        R.summarize_rrd(tmp_path / "nope.rrd")


def test_default_blueprint_layout():
    bp = R.default_blueprint(["angle_deg", "distance_m"])
    root = bp.root_container
    scene, right = root.contents
    assert list(root.column_shares) == [2, 1]
    assert str(scene.origin) == R.WORLD and f"- {R.CAMERA_DEPTH}" in scene.contents
    depth, plots = right.contents
    assert str(depth.origin) == R.CAMERA_PINHOLE
    assert [str(v.origin) for v in plots.contents] == ["plots/angle_deg", "plots/distance_m"]
    assert str(R.default_blueprint().root_container.contents[1].contents[1].origin) == R.PLOTS


def test_generic_helpers(tmp_path):
    path = tmp_path / "h.rrd"
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    with R.Recorder("t", save_path=path) as rec:
        rec.log_mesh(R.BONE_REGISTERED, TET_VERTS, [[0, 1, 2], [0, 1, 3]], color=[200, 200, 180])
        rec.log_transform(R.BONE_REGISTERED, T, sim_time_s=0.5)
        rec.log_points(R.OBSTACLE_POINT, [[1.0, 0.0, 0.0]], radii=0.02, sim_time_s=0.5)
        rec.log_arrows(R.OBSTACLE_VELOCITY, [[1.0, 0.0, 0.0]], [[0.0, 0.1, 0.0]], sim_time_s=0.5)
        rec.log_line_strips(R.LINE_OF_SIGHT, [[[0, 0, 0], [0, 0, 1]]], sim_time_s=0.5)
        rec.log_text("log", "obstacle in cone", "WARN", sim_time_s=0.5)
        rec.clear(R.OBSTACLE_POINT, sim_time_s=0.6)
    s = R.summarize_rrd(path)
    assert {"Mesh3D", "static", "Transform3D", "timeline:sim_time"} <= s[R.BONE_REGISTERED]
    assert "Points3D" in s[R.OBSTACLE_POINT] and "Clear" in s[R.OBSTACLE_POINT]
    assert "Arrows3D" in s[R.OBSTACLE_VELOCITY]
    assert "LineStrips3D" in s[R.LINE_OF_SIGHT]
    assert _rows(path, "log", "TextLog:level") == [(0.5, ["WARN"])]


# --- bad input --------------------------------------------------------------------------------


def test_recorder_arguments_are_checked(tmp_path):
    with pytest.raises(
        ValueError, match=r"^Recorder needs a sink: give save_path, spawn=True or connect=<url>$"
    ):
        R.Recorder("t", save_path=None)
    with pytest.raises(ValueError, match=r"^save_path must end in \.rrd, got '.*run\.txt'$"):
        R.Recorder("t", save_path=tmp_path / "run.txt")
    with pytest.raises(
        ValueError, match=r"^give spawn=True or connect='rerun\+http://x', not both$"
    ):
        R.Recorder("t", save_path=None, spawn=True, connect="rerun+http://x")
    with pytest.raises(ValueError, match=r"^pose_batch_frames must be >= 1, got 0$"):
        R.Recorder("t", save_path=tmp_path / "a.rrd", config=R.RecorderConfig(pose_batch_frames=0))


def test_the_transform_check_accepts_and_refuses_as_allclose_does(tmp_path):
    rng = np.random.default_rng(8)
    for _ in range(2000):
        b = np.eye(3) if rng.random() < 0.5 else rng.normal(size=(3, 3))
        a = b + rng.normal(size=(3, 3)) * 10 ** rng.uniform(-12, 0)
        for atol in (1e-9, 1e-6):
            assert R._allclose_finite(a, b, atol) == np.allclose(a, b, atol=atol)
    T = np.eye(4)
    T[3, 3] = 1.0 + 2e-5  # outside allclose's rtol: refused
    with pytest.raises(ValueError, match=r"^T last row must be \[0, 0, 0, 1\]"):
        R._check_transform("T", T)
    T[3, 3] = 1.0 + 5e-6  # inside it: accepted, as before
    R._check_transform("T", T)


def test_logging_arguments_are_checked(tmp_path, model):
    data = mujoco.MjData(model)
    with R.Recorder("t", save_path=tmp_path / "bad.rrd") as rec:
        with pytest.raises(
            ValueError, match=r"^T_world_cam must have shape \(4, 4\), got \(3, 3\)$"
        ):
            rec.log_camera(0.0, np.eye(3), W, H, FOVY_DEG)
        with pytest.raises(
            ValueError, match=r"^T_world_cam rotation part must be a proper rotation"
        ):
            rec.log_camera(0.0, np.diag([2.0, 1.0, 1.0, 1.0]), W, H, FOVY_DEG)
        with pytest.raises(ValueError, match=r"^fovy_deg must be in \(0, 180\), got 180\.0$"):
            rec.log_camera(0.0, np.eye(4), W, H, 180.0)
        with pytest.raises(ValueError, match=r"^width must be a positive integer \[px\], got 0$"):
            rec.log_camera(0.0, np.eye(4), 0, H, FOVY_DEG)
        with pytest.raises(
            ValueError,
            match=r"^depth_m must have shape \(height, width\) = \(48, 64\), got \(64, 48\)$",
        ):
            rec.log_camera(0.0, np.eye(4), W, H, FOVY_DEG, depth_m=np.zeros((W, H)))
        with pytest.raises(ValueError, match=r"^depth_m must be finite and >= 0 \[m\]"):
            rec.log_camera(0.0, np.eye(4), W, H, FOVY_DEG, depth_m=np.full((H, W), -1.0))
        with pytest.raises(
            ValueError, match=r"^points_cam must have shape \(N, 3\), got \(5, 2\)$"
        ):
            rec.log_camera(0.0, np.eye(4), W, H, FOVY_DEG, points_cam=np.zeros((5, 2)))
        with pytest.raises(ValueError, match=r"^sim_time_s must be finite and >= 0, got -1\.0$"):
            rec.log_scalars(-1.0, x=1.0)
        with pytest.raises(TypeError, match=r"^scalar 'x' must be a real number, got 'a'$"):
            rec.log_scalars(0.0, x="a")
        with pytest.raises(ValueError, match=r"^sim_time_s is required unless static=True$"):
            rec.log_points(R.OBSTACLE_POINT, np.zeros((1, 3)))
        with pytest.raises(ValueError, match=r"^give sim_time_s=0\.1 or static=True, not both$"):
            rec.log_points(R.OBSTACLE_POINT, np.zeros((1, 3)), static=True, sim_time_s=0.1)
        with pytest.raises(ValueError, match=r"^level must be one of TRACE, DEBUG, INFO, WARN, "):
            rec.log_text("log", "x", "LOUD", sim_time_s=0.0)
        with pytest.raises(ValueError, match=r"^strips\[0\] needs at least 2 points, got 1$"):
            rec.log_line_strips(R.CONE, [np.zeros((1, 3))], sim_time_s=0.0)
        with pytest.raises(ValueError, match=r"^triangles index vertices outside \[0, 4\)$"):
            rec.log_mesh(R.BONE_REGISTERED, TET_VERTS, [[0, 1, 4]])
        other = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        with pytest.raises(
            ValueError, match=r"^data has 3 bodies but model has 1; pass the MjData"
        ):
            rec.log_body_poses(other, data, 0.0)
    with pytest.raises(RuntimeError, match=r"^Recorder is closed$"):
        rec.log_scalars(0.0, x=1.0)
    rec.close()  # a second close is harmless


def test_buffered_transforms_read_back_as_unbuffered_ones_in_every_batch(tmp_path):
    from perception.transforms import make_T, rotvec_to_R

    path = tmp_path / "buffered.rrd"
    poses = [make_T(rotvec_to_R([0.02 * i, -0.01 * i, 0.3]), [0.01 * i, 0.0, 0.5])
             for i in range(45)]  # three batches of the default 20: 20, 20 and 5 at close()
    with R.Recorder("b", save_path=path) as rec:
        for i, T in enumerate(poses):
            rec.log_transform(R.BONE_REGISTERED, T, sim_time_s=0.01 * i, buffered=True)
            rec.log_transform("world/unbuffered", T, sim_time_s=0.01 * i)
            rec.log_scalars(0.01 * i, x=float(i))  # the same buffer, the same frames
    for component in ("Transform3D:translation", "Transform3D:mat3x3"):
        buffered = _rows(path, R.BONE_REGISTERED, component)
        unbuffered = _rows(path, "world/unbuffered", component)
        assert [t for t, _ in buffered] == pytest.approx([0.01 * i for i in range(45)],
                                                         abs=1e-9)
        for (tb, vb), (tu, vu) in zip(buffered, unbuffered, strict=True):
            assert tb == pytest.approx(tu, abs=1e-12)
            np.testing.assert_allclose(vb, vu, atol=1e-12)
    for T, (_, p) in zip(poses, _rows(path, R.BONE_REGISTERED, "Transform3D:translation"),
                         strict=True):
        np.testing.assert_allclose(p[0], T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(R.rrd_times(path, R.plot_path("x")), np.arange(45) * 0.01,
                               atol=1e-9)


def test_buffered_transform_errors(tmp_path):
    with R.Recorder("b", save_path=tmp_path / "e.rrd") as rec:
        with pytest.raises(ValueError, match=r"^a buffered transform needs sim_time_s and "
                                             r"cannot be static$"):
            rec.log_transform(R.BONE_REGISTERED, np.eye(4), static=True, buffered=True)
        with pytest.raises(ValueError, match=r"^sim_time_s must be finite and >= 0, got -1.0$"):
            rec.log_transform(R.BONE_REGISTERED, np.eye(4), sim_time_s=-1.0, buffered=True)
        rec.log_transform(R.BONE_REGISTERED, np.eye(4), sim_time_s=0.0, buffered=True)
        rec.log_scalars(0.0, bone=1.0)
        rec.flush()  # the kinds are remembered past a flush
        with pytest.raises(ValueError, match=r"^'plots/bone' already holds buffered scalar "
                                             r"rows, not transform$"):
            rec.log_transform(R.plot_path("bone"), np.eye(4), sim_time_s=0.1, buffered=True)


def test_a_failing_pose_flush_at_close_still_sends_the_scalars(tmp_path):
    path = tmp_path / "fail.rrd"
    rec = R.Recorder("f", save_path=path)
    rec.log_scalars(0.0, x=1.0)

    def broken() -> None:
        raise RuntimeError("pose sink gone")

    rec._flush_poses = broken
    with pytest.warns(RuntimeWarning, match="rerun flush failed while closing: pose sink gone"):
        rec.close()
    np.testing.assert_allclose(R.rrd_times(path, R.plot_path("x")), [0.0])


# --- several recorders, crash safety, tee ---------------------------------------------------------


def test_two_recorders_write_separate_files(tmp_path):
    with R.Recorder("a", save_path=tmp_path / "a.rrd") as a:
        with R.Recorder("b", save_path=tmp_path / "b.rrd") as b:
            a.log_scalars(0.0, only_a=1.0)
            b.log_scalars(0.0, only_b=2.0)
            assert a.recording_id != b.recording_id
    assert R.plot_path("only_a") in R.summarize_rrd(tmp_path / "a.rrd")
    assert R.plot_path("only_a") not in R.summarize_rrd(tmp_path / "b.rrd")
    assert R.plot_path("only_b") in R.summarize_rrd(tmp_path / "b.rrd")


CRASH_SCRIPT = """
import os, sys, time
import mujoco, numpy as np
sys.path.insert(0, {repo!r})
from scenarios import recording as R
model = mujoco.MjModel.from_xml_string({xml!r})
data = mujoco.MjData(model)
data.qvel[:3] = [0.3, -0.2, 0.5]
config = R.RecorderConfig(pose_batch_frames=4, column_batch_frames=4,
                          max_buffer_s=3600.0)  # batch by count only
rec = R.Recorder("crash", save_path={path!r}, config=config)
rec.log_model_static(model)
for i in range(40):
    mujoco.mj_step(model, data)
    rec.log_body_poses(model, data, i * 0.01)
    rec.log_camera(i * 0.01, np.eye(4), 16, 12, 45.0, np.ones((12, 16), np.float32),
                   np.zeros((10, 3)))
    rec.log_scalars(i * 0.01, frame=float(i))
    if i == 29:
        rec.flush()  # frames 0..29 are on disk from here on, whatever happens next
time.sleep(1.0)  # five ticks of rerun's 0.2 s batcher for the unflushed frames 30..39
os._exit(3)  # die without close(): no flush, no footer
"""


def test_killed_run_keeps_what_it_recorded(tmp_path):
    path = tmp_path / "crash.rrd"
    script = CRASH_SCRIPT.format(repo=str(REPO), xml=MODEL_XML, path=str(path))
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 3, proc.stderr
    with pytest.warns(Warning, match="RRD file has no footer"):  # not finalized: it was killed
        RrdReader(path)
    s = R.summarize_rrd(path)
    assert "Pinhole" in s[R.CAMERA_PINHOLE] and "DepthImage" in s[R.CAMERA_DEPTH]
    assert "Points3D" in s[R.CAMERA_POINTS] and "Boxes3D" in s[f"{R.body_path('arm/link1')}/box"]
    # Poses and scalars go out in batches of 4: frames 30..37 were sent, 38 and 39 were still
    # buffered.
    for entity in (R.plot_path("frame"), R.body_path("arm/link1")):
        np.testing.assert_allclose(R.rrd_times(path, entity), np.arange(38) * 0.01, atol=1e-9)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_save_and_stream_to_a_viewer_at_once(tmp_path):
    """Tee: file + gRPC, to an in-process gRPC server on loopback standing in for a viewer."""
    port = _free_port()
    server = rr.RecordingStream("fake_viewer")
    server.set_sinks(rr.GrpcServerSink(bind_ip="127.0.0.1", port=port))
    try:
        path = tmp_path / "tee.rrd"
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # close() warns if gRPC failed
            with R.Recorder(
                "tee", save_path=path, connect=f"rerun+http://127.0.0.1:{port}/proxy"
            ) as rec:
                for i in range(5):
                    rec.log_scalars(0.1 * i, x=float(i))
                rec.flush()  # raises if the gRPC sink cannot deliver
        np.testing.assert_allclose(R.rrd_times(path, R.plot_path("x")), [0.0, 0.1, 0.2, 0.3, 0.4])
    finally:
        server.disconnect()


def test_depth_downsample_shrinks_image_and_pinhole(tmp_path):
    path = tmp_path / "ds.rrd"
    with R.Recorder("ds", save_path=path) as rec:
        depth = np.full((12, 16), 1.234, dtype=np.float32)
        rec.log_camera(0.0, np.eye(4), 16, 12, 45.0, depth, None, depth_downsample=2)
        with pytest.raises(ValueError, match="depth_downsample must be an integer >= 1, got 0"):
            rec.log_camera(0.0, np.eye(4), 16, 12, 45.0, depth, None, depth_downsample=0)
    [(_, res)] = _rows(path, R.CAMERA_PINHOLE, "Pinhole:resolution")
    assert res == [[8, 6]]


def test_camera_stream_reads_and_logs_every_other_pixel_above_320_wide():
    from sim.camera import DepthFrame
    from sim.depth import Intrinsics, NoiseModel, XtionNoise, backproject

    class Capture:
        def log_camera(self, *args, **kwargs):
            self.args, self.kwargs = args, kwargs

    k = Intrinsics.from_fovy(45.0, 640, 480)
    v, u = np.mgrid[0:480, 0:640]
    clean = (1.2 + 0.001 * u + 0.0005 * v).astype(np.float32)
    whole = NoiseModel(XtionNoise(), seed=2).apply(clean, k)
    frame = DepthFrame(0.5, NoiseModel(XtionNoise(), seed=2).frame(clean, k), k, k.pixel_rays())
    rec = Capture()
    stream = R.CameraStream(rec, rate_hz=10.0, max_points=50_000)
    assert stream.maybe_log(0.5, np.eye(4), frame)
    _, _, width, height, fovy, depth, points = rec.args
    assert (width, height, fovy) == (320, 240, pytest.approx(45.0))
    np.testing.assert_array_equal(depth, whole[::2, ::2])
    every = backproject(whole[::2, ::2], frame.rays[::2, ::2])  # 76,800 valid: every other
    np.testing.assert_array_equal(points, every[::2])
    assert frame.depth.computed_fraction == 0.25  # only the pixels logged were noised
    assert not stream.maybe_log(0.55, np.eye(4), frame)  # 10 Hz: the next is due at 0.6 s

