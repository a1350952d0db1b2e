"""Compose the two-arm lab with dm_control PyMJCF and solve the ``home`` keyframe.

World ``W`` is z-up with the iiwa base at the origin (on a 0.80 m pedestal/cart, so the floor is at
z = −0.80 m). The operating table stands in front of the iiwa (+x), the knee lies on it supine, and
the LWR4+ stands across the table facing the iiwa. ``home`` is solved here, not hand-tuned: the
iiwa joint angles that put the camera ``camera_distance_m`` from the bone centre, looking straight
at it from ``view_tilt_deg`` off vertical (tilted toward the iiwa).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from dm_control import mjcf
from scipy.spatial.transform import Rotation

from sim.meshes import TriMesh, load_mesh, write_stl
from sim.render_proxies import replace_visual_primitives
from sim.robots import ASSETS_DIR, IIWA14, LWR4, ArmSpec

IIWA_PREFIX = "iiwa14"
LWR4_PREFIX = "lwr4"
CAMERA_NAME = "iiwa14/xtion/depth"
BONE_BODY = "bone"
PHANTOM_DIR = ASSETS_DIR / "knee"
PHANTOM_PARTS = {"femur": PHANTOM_DIR / "femur.stl", "tibia": PHANTOM_DIR / "tibia.stl"}
# Seed and null-space posture of the lab ``home`` IK [deg]. Looking down at the table from 30 deg
# off vertical needs the flange pitched 150 deg from vertical, shared by joints 2, 4 and 6 (each
# limited to 120 deg): upper arm 20 deg forward, forearm 60 deg forward, wrist 90 deg. From the
# link lengths that puts the camera about 0.6 m in front of and 0.4 m above the base, so the bone
# sits ~1.1 m in front of and ~0.15 m below the iiwa base. The IK refines the rest.
LAB_SEED_DEG = (0.0, 20.0, 0.0, 40.0, 0.0, 90.0, 0.0)
# iiwa on a 0.98 m cart; the table top (0.78 m high) is then 0.20 m below the iiwa base.
FLOOR_Z_M = -0.98
FLOOR_HALF_THICKNESS_M = 0.005  # the floor box's half height; its top face is at floor_z


@dataclass(frozen=True)
class BoneConfig:
    """The target bone. ``path=None``: the generated knee phantom (``parts``: femur, tibia)."""

    path: Path | None = None
    units: str = "m"
    parts: tuple[str, ...] = ("femur", "tibia")

    def __post_init__(self) -> None:
        object.__setattr__(self, "parts", tuple(self.parts))  # hashable: scenes are kept by it
        if self.path is None:
            bad = [p for p in self.parts if p not in PHANTOM_PARTS]
            if bad or not self.parts:
                raise ValueError(
                    f"unknown phantom part '{bad[0] if bad else ''}'; allowed: femur, tibia"
                )


@dataclass(frozen=True)
class SceneConfig:
    """Placement of everything in the lab [m, deg]. Defaults reproduce DESIGN.md §4's lab."""

    camera_distance_m: float = 1.1
    view_tilt_deg: float = 30.0
    table_x_m: float | None = None  # None: 1.10 m, shifted with the camera distance (see below)
    bone_yaw_deg: float = 0.0
    bone_offset_m: tuple[float, float] = (0.0, 0.0)  # (x, y) on the table top from its centre
    bone: BoneConfig = field(default_factory=BoneConfig)
    with_lwr4: bool = True
    lwr4_render_proxies: bool = True  # draw the LWR4+'s visual primitives as meshes (see below)
    lwr4_base_xyz_m: tuple[float, float, float] = (1.75, 0.0, -0.30)
    lwr4_base_yaw_deg: float = 180.0  # facing the iiwa across the table
    obstacle_sphere_radius_m: float = 0.0  # > 0 adds a mocap sphere (paper-sim robot mode)
    offscreen_size: tuple[int, int] = (640, 480)
    timestep_s: float = 0.002

    def __post_init__(self) -> None:
        for name in ("bone_offset_m", "lwr4_base_xyz_m", "offscreen_size"):  # hashable, as a key
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if not 1.0 <= self.camera_distance_m <= 1.2:
            raise ValueError(
                f"camera distance {self.camera_distance_m} m is outside the allowed 1.0-1.2 m"
            )
        if not 0.0 <= self.view_tilt_deg <= 60.0:
            raise ValueError(f"view tilt {self.view_tilt_deg} deg is outside 0-60 deg")
        if self.table_x_m is not None and not 0.6 <= self.table_x_m <= 1.6:
            raise ValueError(f"table position {self.table_x_m} m is outside 0.6-1.6 m")
        if not (math.isfinite(self.timestep_s) and self.timestep_s > 0):
            raise ValueError(f"timestep {self.timestep_s} s must be a positive number")

    @property
    def lab_shift_m(self) -> np.ndarray:
        """How far the patient side of the lab (table, floor, LWR4+) moves from its 1.1 m layout.

        At other camera distances the table, the floor (the iiwa's cart height) and the LWR4+
        move along the view direction by (d − 1.1 m), so the camera keeps the same, comfortable
        iiwa pose and only the bone moves away from it.
        """
        t = math.radians(self.view_tilt_deg)
        return (self.camera_distance_m - 1.1) * np.array([math.sin(t), 0.0, -math.cos(t)])

    @property
    def table_x(self) -> float:
        """Table centre along world x [m]: 1.10 m, plus the lab shift, unless given."""
        if self.table_x_m is not None:
            return self.table_x_m
        return 1.10 + float(self.lab_shift_m[0])

    @property
    def floor_z(self) -> float:
        """Floor height in world [m] (the iiwa base is at z = 0 on its cart)."""
        return FLOOR_Z_M + float(self.lab_shift_m[2])

    @property
    def lwr4_base_m(self) -> np.ndarray:
        return np.asarray(self.lwr4_base_xyz_m) + self.lab_shift_m


@dataclass
class Scene:
    """A compiled scene plus what the simulator needs to know about it."""

    config: SceneConfig
    mjcf_root: mjcf.RootElement  # shared by every copy of a build (build_scene): read only
    model: mujoco.MjModel
    arms: dict[str, ArmSpec]
    bone_mesh: TriMesh  # in the bone body frame [m]
    bone_centre_local_m: np.ndarray  # target point in the bone frame (AABB centre)
    home_qpos: np.ndarray
    target_world_m: np.ndarray


def _merged(parts: list[tuple[str, TriMesh]]) -> TriMesh:
    if len(parts) == 1:
        return parts[0][1]
    verts, faces, n = [], [], 0
    for _, m in parts:
        verts.append(m.vertices_m)
        faces.append(m.faces + n)
        n += len(m.vertices_m)
    return TriMesh(np.vstack(verts), np.vstack(faces).astype(np.int32),
                   "+".join(name for name, _ in parts))


def _stl_asset(mesh: TriMesh) -> mjcf.Asset:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.stl"
        write_stl(mesh, path)
        return mjcf.Asset(path.read_bytes(), ".stl")


def _bone_parts(cfg: BoneConfig) -> list[tuple[str, TriMesh]]:
    if cfg.path is not None:
        return [("bone", load_mesh(Path(cfg.path), cfg.units))]
    return [(p, load_mesh(PHANTOM_PARTS[p], "m")) for p in cfg.parts]


# Triangles of the bone mesh the scene renders. At 1.0-1.2 m the bone covers ~700 pixels at
# 320x240 (~2800 at 640x480), so a 26k-triangle femur is mostly sub-pixel, and under Mesa's
# software rasterizer the knee's 47k triangles were half of every depth render (6.6 -> 3.4 ms at
# 320x240, measured). Quadric decimation to this budget moves the phantom's surface by 0.06 mm
# median, 0.19 mm at the 99th percentile, 0.27 mm at most (measured on the femur, the tibia
# less; tests/test_scene.py checks it), far below the sensor's ~3 mm noise at 1.1 m. 6000 per
# part gave 0.03 / 0.09 / 0.13 mm and cost 0.4 ms more per 320x240 frame (measured).
RENDER_TRIANGLES_PER_PART = 3000


@functools.lru_cache(maxsize=16)
def _decimated(vertices: bytes, faces: bytes, n_faces: int, budget: int) -> tuple[np.ndarray,
                                                                                   np.ndarray]:
    from sim._open3d import o3d

    open3d = o3d()
    v = np.frombuffer(vertices, dtype=np.float64).reshape(-1, 3).copy()
    f = np.frombuffer(faces, dtype=np.int32).reshape(-1, 3).copy()
    mesh = open3d.geometry.TriangleMesh(open3d.utility.Vector3dVector(v),
                                        open3d.utility.Vector3iVector(f))
    out = mesh.simplify_quadric_decimation(budget)
    return np.asarray(out.vertices), np.asarray(out.triangles, dtype=np.int32)


def render_mesh(mesh: TriMesh, budget: int = RENDER_TRIANGLES_PER_PART) -> TriMesh:
    """The mesh the scene draws and collides: ``mesh`` decimated to ``budget`` triangles if it
    has more (the perception side keeps the full-resolution model)."""
    if len(mesh.faces) <= budget:
        return mesh
    v, f = _decimated(mesh.vertices_m.tobytes(), np.ascontiguousarray(mesh.faces, np.int32)
                      .tobytes(), len(mesh.faces), budget)
    return TriMesh(v, f, f"{mesh.source} (decimated to {len(f)} triangles)")


def _quat_z(yaw_deg: float) -> list[float]:
    h = math.radians(yaw_deg) / 2
    return [math.cos(h), 0.0, 0.0, math.sin(h)]


def _bone_rotation(yaw_deg: float) -> np.ndarray:
    """R_world_bone for a supine right knee: anterior (+x_bone) up, superior (+z_bone) toward +y
    of the table, then ``yaw_deg`` about the world vertical."""
    R0 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # columns: x_b, y_b, z_b
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return Rz @ R0


def _R_to_quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, R.reshape(-1))
    return q


def compose(cfg: SceneConfig) -> tuple[mjcf.RootElement, TriMesh, np.ndarray, np.ndarray]:
    """Build the PyMJCF tree. Returns (root, bone mesh, bone centre in bone frame, bone pose)."""
    floor_z, lwr4_base = cfg.floor_z, cfg.lwr4_base_m.tolist()
    root = mjcf.RootElement(model="regassist_lab")
    root.compiler.angle = "radian"
    root.option.timestep = cfg.timestep_s
    root.option.integrator = "implicitfast"
    root.option.cone = "elliptic"
    w, h = cfg.offscreen_size
    getattr(root.visual, "global").offwidth = max(w, 640)
    getattr(root.visual, "global").offheight = max(h, 480)
    # Depth precision: near = znear*extent = 0.05 m, far = zfar*extent = 8 m (extent fixed to 2 m)
    root.statistic.extent = 2.0
    root.statistic.center = [0.5, 0.0, 0.2]
    root.visual.map.znear = 0.025
    root.visual.map.zfar = 4.0
    # Spheres/capsules are drawn tessellated: facets sit up to r (1 - cos(pi/slices)) inside the
    # true surface around the axis and r (1 - cos(pi/(2 stacks))) along it. 32 slices / 12
    # stacks put them <= 0.34 / 0.6 mm inside the arms' 70 mm capsules and <= 0.2 / 0.35 mm
    # inside the LWR4+ tool ball, below the sensor's 1.6-3 mm noise at 0.85-1.1 m; the default
    # 28 gives 3 mm on a 0.15 m sphere. Measured at 320x240 (llvmpipe, one core, LWR4+ in view):
    # 48/24 cost 2-3 ms more per depth frame than 32/16, 32/12 0.35-0.5 ms less; 128/64 cost
    # 38 ms at 640x480.
    root.visual.quality.numslices = 32
    root.visual.quality.numstacks = 12
    # No multisampling: a depth sensor does not blend foreground and background at edges, and
    # resolving 4x MSAA depth cost ~35 ms per 640x480 frame with Mesa's software renderer.
    root.visual.quality.offsamples = 0
    root.visual.quality.shadowsize = 0  # colour renders stay cheap; depth does not need shadows
    root.asset.add("texture", name="grid", type="2d", builtin="checker", width=256, height=256,
                   rgb1=[0.32, 0.34, 0.36], rgb2=[0.28, 0.30, 0.32])
    root.asset.add("material", name="floor", texture="grid", texrepeat=[6, 6],
                   rgba=[0.45, 0.47, 0.5, 1.0])  # also the colour Rerun shows (no textures)
    root.asset.add("material", name="bone", rgba=[0.89, 0.85, 0.74, 1.0], specular=0.2)
    wb = root.worldbody
    wb.add("light", name="top", pos=[0.6, 0, 2.5], dir=[0, 0, -1], directional=True,
           castshadow=False)
    # The floor is a thin box, not a plane: half of a depth frame's pixels are floor, and under
    # Mesa's software rasterizer a plane there cost 0.61 ms of a 3.1-3.4 ms 320x240 render with
    # a 0.1 m grid (0.28-0.32 ms with 0.5-1 m), a box 0.09 ms (hidden against shown). The two
    # scenes rendered in turn: 3.77 -> 3.44 ms at 320x240, 6.65 -> 6.09 ms at 640x480.
    # Nothing rests on it (both arms stand on carts), so its collision shape does not matter.
    wb.add("geom", name="floor", type="box", size=[3, 3, FLOOR_HALF_THICKNESS_M],
           pos=[0, 0, floor_z - FLOOR_HALF_THICKNESS_M], material="floor", contype=1,
           conaffinity=1)
    # Cart the iiwa stands on (its top is the iiwa base, z = 0).
    wb.add("geom", name="iiwa_cart", type="box", size=[0.2, 0.2, -floor_z / 2],
           pos=[-0.05, 0, floor_z / 2], rgba=[0.55, 0.57, 0.6, 1], contype=1, conaffinity=1)

    iiwa = mjcf.from_path(str(IIWA14.asset_path))
    xtion = mjcf.from_path(str(ASSETS_DIR / "xtion" / "xtion.xml"))
    iiwa.find("site", "flange").attach(xtion)
    wb.attach(iiwa)

    table = mjcf.from_path(str(ASSETS_DIR / "table" / "table.xml"))
    table_frame = wb.attach(table)
    table_frame.pos = [cfg.table_x, 0.0, floor_z]
    top_z = floor_z + _table_top_height(table)

    parts = _bone_parts(cfg.bone)  # each file read once
    bone_mesh = _merged(parts)
    lo, hi = bone_mesh.vertices_m.min(axis=0), bone_mesh.vertices_m.max(axis=0)
    centre_local = 0.5 * (lo + hi)
    R_wb = _bone_rotation(cfg.bone_yaw_deg)
    # Rest the bone on the table: lowest rotated vertex 1 mm above the top.
    rotated = (bone_mesh.vertices_m - centre_local) @ R_wb.T
    centre_world = np.array([cfg.table_x + cfg.bone_offset_m[0], cfg.bone_offset_m[1],
                             top_z + 0.001 - rotated[:, 2].min()])
    p_wb = centre_world - R_wb @ centre_local
    bone = wb.add("body", name=BONE_BODY, mocap=True, pos=p_wb.tolist(),
                  quat=_R_to_quat(R_wb).tolist())
    for name, part in parts:
        root.asset.add("mesh", name=f"{name}_mesh", file=_stl_asset(render_mesh(part)))
        bone.add("geom", name=name, type="mesh", mesh=f"{name}_mesh", material="bone",
                 contype=1, conaffinity=1, group=1)

    if cfg.with_lwr4:
        lwr = mjcf.from_path(str(LWR4.asset_path))
        if cfg.lwr4_render_proxies:
            # The obstacle arm is what the camera sees: its capsules and cylinders as meshes of
            # the same shape with ~half the triangles (sim/render_proxies.py; depth within
            # 0.5 mm of the primitives', tested).
            replace_visual_primitives(lwr)
        wb.add("geom", name="lwr4_cart", type="box", size=[0.15, 0.15, (lwr4_base[2]
               - floor_z) / 2], pos=[lwr4_base[0], lwr4_base[1],
               (lwr4_base[2] + floor_z) / 2], rgba=[0.55, 0.57, 0.6, 1])
        frame = wb.attach(lwr)
        frame.pos = list(lwr4_base)
        frame.quat = _quat_z(cfg.lwr4_base_yaw_deg)
    if cfg.obstacle_sphere_radius_m > 0:
        obs = wb.add("body", name="obstacle", mocap=True, pos=[0, 0, -0.5])
        obs.add("geom", name="obstacle", type="sphere", size=[cfg.obstacle_sphere_radius_m],
                rgba=[0.9, 0.2, 0.2, 1], contype=0, conaffinity=0)
    return root, bone_mesh, centre_local, centre_world


def _table_top_height(table: mjcf.RootElement) -> float:
    site = table.find("site", "bone_mount")
    return float(site.pos[2])


def _camera_target_pose(target: np.ndarray, distance_m: float, tilt_deg: float) -> np.ndarray:
    """T_world_cam for a camera looking at ``target``. Image up (+y_c) is world −y, which is how
    the Xtion sits on the flange when the iiwa reaches forward without rolling its wrist."""
    t = math.radians(tilt_deg)
    u = np.array([-math.sin(t), 0.0, math.cos(t)])  # target → camera
    z_c = u
    x_c = np.cross([0.0, -1.0, 0.0], z_c)
    x_c /= np.linalg.norm(x_c)
    y_c = np.cross(z_c, x_c)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_c, y_c, z_c])
    T[:3, 3] = target + distance_m * u
    return T


def solve_home(model: mujoco.MjModel, target_world: np.ndarray, cfg: SceneConfig) -> np.ndarray:
    """Damped least-squares IK for the iiwa so the camera sits at the desired pose.

    Starts from :data:`LAB_SEED_DEG` and pulls the redundant DOF toward it in the null space.
    Raises if the pose is not reached within 0.1 mm / 0.01°.
    """
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
    body = int(model.cam_bodyid[cam])
    jids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{IIWA_PREFIX}/{j}")
            for j in IIWA14.joint_names]
    qadr = np.array([model.jnt_qposadr[j] for j in jids])
    dadr = np.array([model.jnt_dofadr[j] for j in jids])
    lim = np.array(IIWA14.joint_limits_rad)
    q_nom = np.radians(LAB_SEED_DEG)
    data.qpos[qadr] = q_nom
    T_des = _camera_target_pose(target_world, cfg.camera_distance_m, cfg.view_tilt_deg)
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    err = np.inf
    for _ in range(500):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)  # mj_jac reads cdof, computed here
        mujoco.mj_camlight(model, data)  # camera frames are not part of mj_kinematics
        p = data.cam_xpos[cam]
        R = data.cam_xmat[cam].reshape(3, 3)
        e_p = T_des[:3, 3] - p
        e_r = Rotation.from_matrix(T_des[:3, :3] @ R.T).as_rotvec()
        err = max(np.linalg.norm(e_p) / 1e-4, np.linalg.norm(e_r) / math.radians(0.01))
        if err < 1.0:
            break
        mujoco.mj_jac(model, data, jacp, jacr, p, body)
        J = np.vstack([jacp[:, dadr], jacr[:, dadr]])
        e = np.concatenate([e_p, e_r])
        JJt = J @ J.T + 1e-4 * np.eye(6)
        J_pinv = J.T @ np.linalg.solve(JJt, np.eye(6))
        dq = J_pinv @ e + (np.eye(7) - J_pinv @ J) @ (0.1 * (q_nom - data.qpos[qadr]))
        data.qpos[qadr] = np.clip(data.qpos[qadr] + dq, lim[:, 0] + 0.05, lim[:, 1] - 0.05)
    if err >= 1.0:
        raise ValueError(
            f"camera cannot reach {cfg.camera_distance_m} m from the bone at tilt "
            f"{cfg.view_tilt_deg} deg (IK residual {err:.1f}x tolerance); move the table"
        )
    return data.qpos[qadr].copy()


def build_scene(cfg: SceneConfig | None = None) -> Scene:
    """Compose, compile, and add a scene-level ``home`` keyframe.

    Built once per configuration in a process, then handed out again: a lab run builds the
    same scene for each planner, and a sweep's lane for each of its runs (a build took 1.06 s
    the first time, 0.27-0.29 s after, mostly PyMJCF's parse and write; measured). Every call
    gets its own copy of the compiled model and of the arrays, since the simulator sets the
    model's timestep and the camera hides geom groups; the MJCF tree and the bone mesh are
    shared, to be read only. A user's bone file is keyed by a digest of its bytes too, so a
    file changed on disk is read again."""
    cfg = cfg or SceneConfig()
    built = _built_scene(cfg, _file_digest(cfg.bone.path))
    return dataclasses.replace(built, model=copy.copy(built.model),
                               bone_centre_local_m=built.bone_centre_local_m.copy(),
                               arms=dict(built.arms), home_qpos=built.home_qpos.copy(),
                               target_world_m=built.target_world_m.copy())


def _file_digest(path: Path | None) -> str | None:
    """A digest of the file's bytes (~2 ms for the 1.3 MB femur); None if there is no file to
    read (the build then fails with the mesh loader's own message). Size and modification time
    would not do: a rewrite with as many triangles keeps the size, and ``cp -p`` or a coarse
    clock keeps the time."""
    if path is None:
        return None
    try:
        return hashlib.blake2b(Path(path).read_bytes(), digest_size=16).hexdigest()
    except OSError:
        return None


@functools.lru_cache(maxsize=4)
def _built_scene(cfg: SceneConfig, bone_file_digest: str | None) -> Scene:
    """The scene :func:`build_scene` hands out copies of (``bone_file_digest`` is only a key)."""
    root, bone_mesh, centre_local, centre_world = compose(cfg)
    # Written to MJCF and parsed once, with a placeholder ``home`` key (first, where the tree
    # keeps it); once home is solved, the key is filled in in the parsed spec and in ``root``
    # (which export-scene writes) alike. A second to_xml_string and parse cost 0.08 s a build,
    # two builds a lab run (measured).
    home = root.keyframe.add("key", name="home")
    spec = mujoco.MjSpec.from_string(root.to_xml_string(), assets=root.get_assets())
    physics_model = spec.compile()
    q_iiwa = solve_home(physics_model, centre_world, cfg)
    qpos = np.zeros(physics_model.nq)
    ctrl = np.zeros(physics_model.nu)
    for arm, q in ((IIWA14, q_iiwa), (LWR4, np.array(LWR4.home_qpos_rad))):
        prefix = IIWA_PREFIX if arm is IIWA14 else LWR4_PREFIX
        if arm is LWR4 and not cfg.with_lwr4:
            continue
        for j, name in enumerate(arm.joint_names):
            jid = mujoco.mj_name2id(physics_model, mujoco.mjtObj.mjOBJ_JOINT, f"{prefix}/{name}")
            qpos[physics_model.jnt_qposadr[jid]] = q[j]
            act = mujoco.mj_name2id(physics_model, mujoco.mjtObj.mjOBJ_ACTUATOR,
                                    f"{prefix}/actuator{j + 1}")
            ctrl[act] = q[j]
    home.qpos, home.ctrl = qpos.tolist(), ctrl.tolist()
    key = spec.key("home")
    key.qpos, key.ctrl = qpos, ctrl
    model = spec.compile()
    arms = {"iiwa": IIWA14}
    if cfg.with_lwr4:
        arms["lwr4"] = LWR4
    return Scene(cfg, root, model, arms, bone_mesh, centre_local, q_iiwa, centre_world)

