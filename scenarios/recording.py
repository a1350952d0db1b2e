"""Rerun recording: the one place that knows entity paths, the timeline and the viewer layout.

Scenarios log through `Recorder` and never call `rerun` directly. Entity tree (see
docs/recording.md):

    world                       ViewCoordinates RIGHT_HAND_Z_UP (static); world frame W, z up
    world/bodies/<body>         Transform3D T_W_body on `sim_time`, one entity per MuJoCo body
    world/bodies/<body>/<geom>  static Transform3D (geom pose in its body) + static shape
    world/camera                Transform3D T_W_C on `sim_time`
    world/camera/image          Pinhole (camera_xyz = RUB, MuJoCo's camera convention)
    world/camera/image/depth    DepthImage, uint16 millimetres (meter = 1000), 0 = invalid
    world/camera/points         Points3D in camera frame C
    plots/<name>                Scalars on `sim_time`
    world/bone/registered, world/cone, world/line_of_sight, world/obstacle/point,
    world/obstacle/velocity, world/escape/command, world/hands/<name>   reserved, logged with
                                the generic helpers (`log_points`, `log_arrows`, ...)

Body and geom names become ONE path segment each: `/` (dm_control's namespace separator) is
replaced by `_` and any other character that rerun treats specially is escaped, so
`iiwa/link1` -> `world/bodies/iiwa_link1`. Nesting bodies as path segments would be wrong here:
every body transform is in the world frame, and rerun composes an entity's transform with its
parent entity's, so `world/bodies/iiwa/link1` would be moved twice.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

# --- Entity paths ---------------------------------------------------------------------------

WORLD = "world"
BODIES = "world/bodies"
CAMERA = "world/camera"
CAMERA_PINHOLE = "world/camera/image"
CAMERA_DEPTH = "world/camera/image/depth"
CAMERA_POINTS = "world/camera/points"
PLOTS = "plots"
BONE_REGISTERED = "world/bone/registered"
CONE = "world/cone"
LINE_OF_SIGHT = "world/line_of_sight"
OBSTACLE_POINT = "world/obstacle/point"
OBSTACLE_VELOCITY = "world/obstacle/velocity"
ESCAPE_COMMAND = "world/escape/command"
HANDS = "world/hands"
TARGET = "world/target"
"""The registered target (the cone's apex), a point; used by paper-sim."""
OBSTACLE_DETECTED = "world/obstacle/detected"
"""The cone watch's obstacle points of the latest depth frame (world frame); used by paper-sim."""

TIMELINE = "sim_time"
"""Timeline of every temporal log: simulated time [s], stored as a rerun duration."""

TEXT_LEVELS = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")
"""Levels accepted by `Recorder.log_text` (the levels rerun's TextLog view colours)."""

_MJ_DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)
"""MuJoCo's default geom rgba. Measured with `mjv_updateScene` (tests/test_recording.py): a geom
with a material and this rgba is drawn in the material's colour, any other rgba wins."""

INFINITE_PLANE_HALF_SIZE_M = 5.0
"""Half-size drawn for a MuJoCo plane whose size is 0 (infinite). Chosen: covers the workcell
(robots within ~1.5 m of the origin) with margin; it is only drawn, never simulated here."""

PLANE_THICKNESS_M = 0.001
"""Planes are drawn as boxes this thick (chosen: invisible at workcell scale, visible from both
sides, unlike a one-sided quad), with the top face on the plane."""


def path_segment(name: str) -> str:
    """One entity-path segment for a MuJoCo name: `/` -> `_`, rerun's special characters escaped."""
    if not isinstance(name, str) or name == "":
        raise ValueError(f"entity name must be a non-empty string, got {name!r}")
    return rr.escape_entity_path_part(name.replace("/", "_"))


def body_path(body_name: str) -> str:
    """Entity path of a MuJoCo body (its world-frame Transform3D lives here)."""
    return f"{BODIES}/{path_segment(body_name)}"


def plot_path(name: str) -> str:
    """Entity path of the scalar plot `name`."""
    return f"{PLOTS}/{path_segment(name)}"


def hand_path(name: str) -> str:
    """Entity path of one of the simulated surgeon's hands."""
    return f"{HANDS}/{path_segment(name)}"


def _body_name(model: mujoco.MjModel, body_id: int) -> str:
    return model.body(body_id).name or f"body_{body_id}"


def _geom_name(model: mujoco.MjModel, geom_id: int) -> str:
    return model.geom(geom_id).name or f"geom_{geom_id}"


def body_paths(model: mujoco.MjModel) -> tuple[str, ...]:
    """Entity path of every body, indexed by body id; unnamed bodies are `body_<id>`.

    Raises if two bodies map to the same path (e.g. `a/b` and `a_b`).
    """
    paths = tuple(body_path(_body_name(model, b)) for b in range(model.nbody))
    seen: dict[str, int] = {}
    for b, p in enumerate(paths):
        if p in seen:
            raise ValueError(
                f"bodies {_body_name(model, seen[p])!r} and {_body_name(model, b)!r} "
                f"both map to entity {p!r}; rename one"
            )
        seen[p] = b
    return paths


# --- Pure geometry helpers --------------------------------------------------------------------


def quat_wxyz_to_xyzw(quat_wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion(s) (w, x, y, z) -> rerun order (x, y, z, w); works on (..., 4)."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    return q[..., [1, 2, 3, 0]]


def geom_rgba(model: mujoco.MjModel, geom_id: int) -> np.ndarray:
    """Display colour of a geom, RGBA in [0, 1], as MuJoCo's visualiser picks it.

    A geom with a material whose rgba is MuJoCo's default (0.5, 0.5, 0.5, 1) takes the material's
    rgba; otherwise the geom's own rgba wins. Textures are not reproduced.
    """
    rgba = np.asarray(model.geom_rgba[geom_id], dtype=np.float32)
    mat_id = int(model.geom_matid[geom_id])
    if mat_id >= 0 and np.array_equal(rgba, _MJ_DEFAULT_GEOM_RGBA):
        return np.asarray(model.mat_rgba[mat_id], dtype=np.float32).copy()
    return rgba.copy()


def mesh_vertices_faces(model: mujoco.MjModel, mesh_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) [m] and triangles (F, 3) of a compiled mesh, in the mesh's own frame.

    MuJoCo re-centres and re-orients each mesh on its inertial frame when compiling, and moves
    that offset into `geom_pos` / `geom_quat`; so these vertices belong in the GEOM frame.
    """
    if not 0 <= mesh_id < model.nmesh:
        raise ValueError(f"mesh id {mesh_id} out of range [0, {model.nmesh})")
    v0, nv = int(model.mesh_vertadr[mesh_id]), int(model.mesh_vertnum[mesh_id])
    f0, nf = int(model.mesh_faceadr[mesh_id]), int(model.mesh_facenum[mesh_id])
    vertices = np.array(model.mesh_vert[v0 : v0 + nv], dtype=np.float32)
    faces = np.array(model.mesh_face[f0 : f0 + nf], dtype=np.uint32)
    return vertices, faces


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3); vertices in no face get (0, 0, 1)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # |n| = 2 * area
    corners = f.ravel()
    weights = np.repeat(face_n, 3, axis=0)
    n = np.stack(
        [np.bincount(corners, weights=weights[:, c], minlength=len(v)) for c in range(3)], axis=1
    )
    norm = np.linalg.norm(n, axis=1)
    n[norm == 0.0] = (0.0, 0.0, 1.0)
    norm[norm == 0.0] = 1.0
    return (n / norm[:, None]).astype(np.float32)


def pinhole_focal_px(height_px: int, fovy_deg: float) -> float:
    """Focal length [px] of a camera with vertical field of view `fovy_deg`: (H/2) / tan(fovy/2).

    MuJoCo's `fovy` is vertical and its pixels are square, so fx = fy.
    """
    return (height_px / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)


_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_EYE3 = np.eye(3)


def _allclose_finite(a: np.ndarray, b: np.ndarray, atol: float, rtol: float = 1e-5) -> bool:
    """``np.allclose(a, b, rtol, atol)`` for finite arrays, without its generality: a
    transform is checked every frame, and the rotation test took 21 against 83 us (a slow
    spell, R^T R included; the same answers on 4,000 random cases: tests/test_recording.py)."""
    return bool((np.abs(a - b) <= atol + rtol * np.abs(b)).all())


def _check_transform(name: str, T: object) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be finite, got {T.tolist()}")
    if not _allclose_finite(T[3], _LAST_ROW, 1e-9):
        raise ValueError(f"{name} last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if not _allclose_finite(R.T @ R, _EYE3, 1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"{name} rotation part must be a proper rotation matrix, got {R.tolist()}")
    return T


def _check_time(sim_time_s: object) -> float:
    t = float(sim_time_s)
    if not math.isfinite(t) or t < 0.0:
        raise ValueError(f"sim_time_s must be finite and >= 0, got {sim_time_s!r}")
    return t


def _check_points(name: str, points: object) -> np.ndarray:
    p = np.asarray(points, dtype=np.float32)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {p.shape}")
    return p


# --- Reading recordings back -----------------------------------------------------------------


def _rrd_chunks(path: Path | str):
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such .rrd file: {str(path)!r}")
    with warnings.catch_warnings():
        # A run that crashed leaves no footer; reading it by a full scan is what we want.
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        reader = RrdReader(path)
    return reader.stream()


def summarize_rrd(path: Path | str) -> dict[str, set[str]]:
    """Entity path -> names found in the first recording of an `.rrd` file.

    Entity paths are written without the leading `/` (as the constants here). Each set holds:
    archetype short names (`"Pinhole"`), component identifiers (`"Pinhole:resolution"`),
    `"timeline:<name>"` for every timeline the entity has rows on, and `"static"` if it has
    static data. Works on files of runs that were killed before `close()`.
    """
    out: dict[str, set[str]] = {}
    for chunk in _rrd_chunks(path):
        names = out.setdefault(chunk.entity_path.lstrip("/"), set())
        if chunk.is_static:
            names.add("static")
        names.update(f"timeline:{t}" for t in chunk.timeline_names)
        for field in chunk.to_record_batch().schema:
            md = field.metadata or {}
            if md.get(b"rerun:kind") != b"data":
                continue
            if b"rerun:archetype" in md:
                names.add(md[b"rerun:archetype"].decode().rsplit(".", 1)[-1])
            if b"rerun:component" in md:
                names.add(md[b"rerun:component"].decode())
    return out


def rrd_times(path: Path | str, entity_path: str, timeline: str = TIMELINE) -> np.ndarray:
    """Sorted times [s] of the rows an entity has on a (duration) timeline of an `.rrd` file."""
    entity = "/" + entity_path.lstrip("/")
    times: list[np.ndarray] = []
    for chunk in _rrd_chunks(path):
        if chunk.entity_path != entity or timeline not in chunk.timeline_names:
            continue
        col = chunk.to_record_batch().column(timeline)
        times.append(np.asarray(col.cast("int64").to_numpy(zero_copy_only=False)) * 1e-9)
    return np.sort(np.concatenate(times)) if times else np.zeros(0)


# --- Blueprint -----------------------------------------------------------------------------------


def _lab_layout(
    series: list[rrb.View],
    *,
    eye_position_m: Sequence[float] | None,
    look_target_m: Sequence[float] | None,
    row_shares: Sequence[float],
    column_shares: Sequence[float],
) -> rrb.Blueprint:
    """3D view of `world` on the left, the depth image over `series` on the right."""
    right = rrb.Vertical(
        rrb.Spatial2DView(origin=CAMERA_PINHOLE, name="depth"),
        rrb.Vertical(*series) if len(series) > 1 else series[0],
        row_shares=list(row_shares),
    )
    eye = None
    if eye_position_m is not None and look_target_m is not None:
        eye = rrb.EyeControls3D(position=list(eye_position_m), look_target=list(look_target_m),
                                eye_up=[0.0, 0.0, 1.0])
    scene = rrb.Spatial3DView(
        origin=WORLD, contents=["+ $origin/**", f"- {CAMERA_DEPTH}"], name="scene",
        eye_controls=eye,
    )
    return rrb.Blueprint(
        rrb.Horizontal(scene, right, column_shares=list(column_shares)),
        # Collapsed: the play bar stays, the streams tree gives its height to the plots.
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        collapse_panels=True,
    )


def default_blueprint(
    plots: Sequence[str] = (),
    *,
    eye_position_m: Sequence[float] | None = None,
    look_target_m: Sequence[float] | None = None,
) -> rrb.Blueprint:
    """3D view of `world` (left, 2/3 wide), depth image (top right), time series (bottom right).

    `plots`: plot names (as given to `log_scalars`), one time-series view each, stacked, so that
    quantities with different units do not share an axis; empty -> one view of all `plots/**`.
    The 3D view leaves out the depth image: rerun would back-project all of its pixels, which
    `world/camera/points` already shows (subsampled). ``eye_position_m``/``look_target_m`` (world
    [m]) set the 3D view's initial eye; the side panels start collapsed so the views get the room.
    """
    if isinstance(plots, str):
        raise ValueError(f"plots must be a sequence of plot names, got the string {plots!r}")
    if plots:
        series: list[rrb.View] = [rrb.TimeSeriesView(origin=plot_path(n), name=n) for n in plots]
    else:
        series = [rrb.TimeSeriesView(origin=PLOTS, name="plots")]
    return _lab_layout(series, eye_position_m=eye_position_m, look_target_m=look_target_m,
                       row_shares=(1, 1), column_shares=(2, 1))


def grouped_plots_blueprint(
    groups: Mapping[str, Sequence[str]],
    *,
    eye_position_m: Sequence[float] | None = None,
    look_target_m: Sequence[float] | None = None,
) -> rrb.Blueprint:
    """Like `default_blueprint`, but each time-series view shows a GROUP of plots.

    `groups`: view name -> plot names (as given to `log_scalars`), e.g. the seven joints' external
    torques in one view. Used by `regassist handguide`, whose per-joint plots would otherwise get
    one view each.
    """
    if not groups:
        raise ValueError("groups must name at least one view of plots")
    series: list[rrb.View] = []
    for view_name, names in groups.items():
        if isinstance(names, str) or not names:
            raise ValueError(f"group {view_name!r} must be a non-empty sequence of plot names")
        series.append(rrb.TimeSeriesView(
            origin=PLOTS, contents=[f"+ {plot_path(n)}" for n in names], name=view_name))
    return _lab_layout(series, eye_position_m=eye_position_m, look_target_m=look_target_m,
                       row_shares=(1, 2), column_shares=(3, 2))


def paper_sim_blueprint(
    angle_views: Sequence[tuple[str, Sequence[str]]],
    extra_plots: Sequence[str] = (),
    with_depth: bool = False,
) -> rrb.Blueprint:
    """Layout of `regassist paper-sim`: the 3D view of `world` (left, 3/5 wide); on the right the
    depth image (robot mode only), one time-series view per entry of `angle_views`
    (`(view name, plot names)`, e.g. one per speed ratio holding every case's angle(a, b)) and
    one view per name in `extra_plots`.  Plot names are those given to `log_scalars`.
    """
    if isinstance(extra_plots, str):
        raise ValueError(f"extra_plots must be a sequence of plot names, got {extra_plots!r}")
    views: list[rrb.View] = [
        rrb.TimeSeriesView(origin=PLOTS, contents=[plot_path(n) for n in names], name=title)
        for title, names in angle_views
    ]
    views += [rrb.TimeSeriesView(origin=plot_path(n), name=n) for n in extra_plots]
    if not views:
        views = [rrb.TimeSeriesView(origin=PLOTS, name="plots")]
    right_parts: list = []
    if with_depth:
        right_parts.append(rrb.Spatial2DView(origin=CAMERA_PINHOLE, name="depth"))
    right_parts.append(rrb.Vertical(*views) if len(views) > 1 else views[0])
    right = rrb.Vertical(*right_parts) if len(right_parts) > 1 else right_parts[0]
    scene = rrb.Spatial3DView(
        origin=WORLD, contents=["+ $origin/**", f"- {CAMERA_DEPTH}"], name="scene"
    )
    return rrb.Blueprint(
        rrb.Horizontal(scene, right, column_shares=[3, 2]),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=False,
    )


# --- Recorder ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RecorderConfig:
    """Tuning of `Recorder`; the defaults are chosen from measurements in docs/recording.md."""

    pose_batch_frames: int = 20
    """Body poses are buffered and sent with `send_columns` every this many frames. Measured
    (docs/recording.md): 40 bodies cost 3.2 ms/frame logged one by one, 0.38 ms/frame in
    batches of 20."""
    column_batch_frames: int = 20
    """Plot scalars and buffered transforms (`log_transform(..., buffered=True)`) are kept and
    sent with `send_columns` once they span this many distinct times. Measured
    (docs/recording.md): 5 scalars cost 0.57 ms per call sent at once, 0.053 ms batched."""
    max_buffer_s: float = 0.5
    """...or once the oldest buffered frame (poses, scalars, transforms) is this old [s, wall
    clock], whichever comes first, so a run that is killed loses at most this much (checked on
    each `log_body_poses`, `log_scalars` and buffered `log_transform`)."""
    close_timeout_s: float = 10.0
    """How long `close()` waits for the sinks to take the last data [s]."""


_SPAWN_URL = "rerun+http://127.0.0.1:{port}/proxy"


class Recorder:
    """Logs one run to Rerun: an `.rrd` file, a viewer, or both.

    Uses its own `rr.RecordingStream` (never the global one), so several can be open at once.
    With `save_path` the file is written as data arrives: rerun's batcher writes every 0.2 s
    (its default `RERUN_FLUSH_TICK_SECS`), so a run that dies keeps all but its last moments
    (see docs/recording.md for what is lost). `close()` (or leaving a `with` block) flushes and
    writes the file's footer.
    """

    def __init__(
        self,
        app_id: str,
        *,
        save_path: Path | None,
        spawn: bool = False,
        connect: str | None = None,
        recording_id: str | None = None,
        config: RecorderConfig = RecorderConfig(),  # noqa: B008 - frozen, so shared safely
        spawn_port: int = 9876,
    ) -> None:
        if not isinstance(app_id, str) or app_id == "":
            raise ValueError(f"app_id must be a non-empty string, got {app_id!r}")
        if spawn and connect is not None:
            raise ValueError(f"give spawn=True or connect={connect!r}, not both")
        if save_path is None and not spawn and connect is None:
            raise ValueError("Recorder needs a sink: give save_path, spawn=True or connect=<url>")
        for field_name in ("pose_batch_frames", "column_batch_frames"):
            if getattr(config, field_name) < 1:
                raise ValueError(f"{field_name} must be >= 1, got {getattr(config, field_name)}")
        sinks: list[object] = []
        self.save_path: Path | None = None
        if save_path is not None:
            save_path = Path(save_path)
            if save_path.suffix != ".rrd":
                raise ValueError(f"save_path must end in .rrd, got {str(save_path)!r}")
            save_path.parent.mkdir(parents=True, exist_ok=True)
            self.save_path = save_path
            sinks.append(rr.FileSink(save_path))
        if spawn:
            # Start the viewer process only; our own stream attaches to it as a gRPC sink below.
            rr.spawn(port=spawn_port, connect=False)
            connect = _SPAWN_URL.format(port=spawn_port)
        if connect is not None:
            sinks.append(rr.GrpcSink(connect))
        self.config = config
        self._rec = rr.RecordingStream(app_id, recording_id=recording_id)
        # Everything is on `sim_time`; a wall-clock timeline would only make recordings differ.
        self._rec.set_log_time_enabled(False)
        try:
            self._rec.set_sinks(*sinks)
        except RuntimeError as err:  # rerun's, e.g. "Failed to create file ..."
            first = str(err).strip().splitlines()[0] if str(err).strip() else repr(err)
            raise OSError(f"cannot record to {save_path or connect}: {first}") from None
        self._closed = False
        self._pinhole_key: tuple[int, int, float] | None = None
        self._pose_model: mujoco.MjModel | None = None
        self._pose_paths: tuple[str, ...] = ()
        self._pose_t: list[float] = []
        self._pose_pos: list[np.ndarray] = []
        self._pose_quat: list[np.ndarray] = []
        self._pose_first_wall = 0.0
        self._pose_sent: np.ndarray | None = None  # (bodies, 7): each body's last row sent
        # Buffered rows per entity: path -> (times, values).
        self._columns: dict[str, tuple[list[float], list]] = {}
        # Every path ever buffered, and its kind: "scalar" or "transform".
        self._column_kinds: dict[str, str] = {}
        self._column_frames = 0  # distinct times buffered
        self._column_last_t: float | None = None
        self._column_first_wall = 0.0
        self._log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # -- lifecycle --

    @property
    def recording_id(self) -> str:
        return self._rec.get_recording_id()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def flush(self) -> None:
        """Send the buffered poses, scalars and transforms, and wait until the sinks have
        everything logged so far."""
        self._check_open()
        self._flush_poses()
        self._flush_columns()
        self._rec.flush(timeout_sec=self.config.close_timeout_s)

    def close(self) -> None:
        """Flush, finalize the file (footer) and disconnect. Safe to call twice.

        If a viewer given by `connect` / `spawn` is unreachable, the file is still completed; the
        gRPC error is reported as a warning (rerun waits ~5 s for it, measured).
        """
        if self._closed:
            return
        self._closed = True
        try:
            try:
                self._flush_poses()
            finally:  # one buffer's failure must not lose the other's
                self._flush_columns()
            self._rec.flush(timeout_sec=self.config.close_timeout_s)
        except RuntimeError as e:  # rerun raises RuntimeError when a gRPC sink cannot connect
            warnings.warn(f"rerun flush failed while closing: {e}", RuntimeWarning, stacklevel=2)
        finally:
            self._rec.disconnect()

    def send_blueprint(self, blueprint: rrb.Blueprint) -> None:
        """Send a viewer layout (also stored in the `.rrd`) and make it active and default."""
        self._check_open()
        self._rec.send_blueprint(blueprint, make_active=True, make_default=True)

    # -- internals --

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("Recorder is closed")

    def _log(self, path: str, *archetypes: object, static: bool = False) -> None:
        self._rec.log(path, *archetypes, static=static, strict=True)

    def _set_time(self, sim_time_s: float) -> None:
        self._rec.set_time(TIMELINE, duration=_check_time(sim_time_s))

    def _time_or_static(self, sim_time_s: float | None, static: bool) -> None:
        self._check_open()
        if static:
            if sim_time_s is not None:
                raise ValueError(f"give sim_time_s={sim_time_s!r} or static=True, not both")
            return
        if sim_time_s is None:
            raise ValueError("sim_time_s is required unless static=True")
        self._set_time(sim_time_s)

    # -- model --

    def log_model_static(
        self, model: mujoco.MjModel, groups: Sequence[int] = (0, 1, 2)
    ) -> tuple[str, ...]:
        """Log every visual geom of a compiled model once, statically, in its body's frame.

        Geoms whose group is not in `groups` (by default collision group 3 and the hidden
        groups >= 3) or whose colour is fully transparent are skipped, as are heightfield and
        SDF geoms (with a warning). Returns the entity paths of the geoms logged.
        """
        self._check_open()
        paths = body_paths(model)
        allowed = {int(g) for g in groups}
        logged: list[str] = []
        used: dict[str, int] = {}
        for g in range(model.ngeom):
            if int(model.geom_group[g]) not in allowed:
                continue
            rgba = geom_rgba(model, g)
            if rgba[3] <= 0.0:
                continue
            shape = self._geom_archetype(model, g, rgba)
            if shape is None:
                continue
            path = f"{paths[int(model.geom_bodyid[g])]}/{path_segment(_geom_name(model, g))}"
            if path in used:
                raise ValueError(
                    f"geoms {_geom_name(model, used[path])!r} and {_geom_name(model, g)!r} "
                    f"both map to entity {path!r}; rename one"
                )
            used[path] = g
            pose = rr.Transform3D(
                translation=model.geom_pos[g], quaternion=quat_wxyz_to_xyzw(model.geom_quat[g])
            )
            self._log(path, pose, shape, static=True)
            logged.append(path)
        return tuple(logged)

    @staticmethod
    def _geom_archetype(model: mujoco.MjModel, g: int, rgba: np.ndarray) -> object | None:
        t = int(model.geom_type[g])
        size = np.asarray(model.geom_size[g], dtype=np.float64)
        color = np.round(np.clip(rgba, 0.0, 1.0) * 255.0).astype(np.uint8)
        solid = rr.components.FillMode.Solid
        G = mujoco.mjtGeom
        if t == G.mjGEOM_BOX:
            return rr.Boxes3D(half_sizes=[size], colors=[color], fill_mode=solid)
        if t == G.mjGEOM_SPHERE:
            return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[color], fill_mode=solid)
        if t == G.mjGEOM_ELLIPSOID:
            return rr.Ellipsoids3D(half_sizes=[size], colors=[color], fill_mode=solid)
        if t == G.mjGEOM_CAPSULE:
            # MuJoCo: along local z, radius size[0], half-length size[1], centred on the origin.
            # rerun: from (0, 0, 0) to (0, 0, length); shift by -half-length to centre it.
            return rr.Capsules3D(
                lengths=[2.0 * size[1]],
                radii=[size[0]],
                translations=[[0.0, 0.0, -size[1]]],
                colors=[color],
                fill_mode=solid,
            )
        if t == G.mjGEOM_CYLINDER:
            return rr.Cylinders3D(
                lengths=[2.0 * size[1]], radii=[size[0]], colors=[color], fill_mode=solid
            )
        if t == G.mjGEOM_PLANE:
            hx = size[0] if size[0] > 0 else INFINITE_PLANE_HALF_SIZE_M
            hy = size[1] if size[1] > 0 else INFINITE_PLANE_HALF_SIZE_M
            return rr.Boxes3D(
                half_sizes=[[hx, hy, PLANE_THICKNESS_M / 2]],
                centers=[[0.0, 0.0, -PLANE_THICKNESS_M / 2]],
                colors=[color],
                fill_mode=solid,
            )
        if t == G.mjGEOM_MESH:
            vertices, faces = mesh_vertices_faces(model, int(model.geom_dataid[g]))
            return rr.Mesh3D(
                vertex_positions=vertices,
                triangle_indices=faces,
                vertex_normals=vertex_normals(vertices, faces),
                albedo_factor=color,
            )
        warnings.warn(
            f"geom {_geom_name(model, g)!r} has type {G(t).name}, which is not drawn",
            RuntimeWarning,
            stacklevel=3,
        )
        return None

    # -- body poses --

    def log_body_poses(self, model: mujoco.MjModel, data: mujoco.MjData, sim_time_s: float) -> None:
        """Log T_W_body of every body (except the world body) from `data.xpos` / `data.xquat`.

        Buffered: sent with rerun's columnar API every `config.pose_batch_frames` frames or
        `config.max_buffer_s` of wall time, and by `flush()` / `close()`. A batch is sent only
        for the bodies whose pose changed since their last row sent (exactly, float for
        float): rerun shows an entity's latest transform, so a body that stays put (the table,
        the arms' bases, a resting arm) keeps its first row and costs no more sends; in the
        lab a send was ~0.8 ms a body.
        """
        self._check_open()
        t = _check_time(sim_time_s)
        if data.xpos.shape[0] != model.nbody:
            raise ValueError(
                f"data has {data.xpos.shape[0]} bodies but model has {model.nbody}; "
                "pass the MjData of this model"
            )
        if model is not self._pose_model:
            self._flush_poses()
            self._pose_model = model
            self._pose_paths = body_paths(model)[1:]
            self._pose_sent = None
        if not self._pose_t:
            self._pose_first_wall = time.monotonic()
        self._pose_t.append(t)
        self._pose_pos.append(np.array(data.xpos[1:], dtype=np.float32))
        self._pose_quat.append(quat_wxyz_to_xyzw(data.xquat[1:]).astype(np.float32))
        if self._batch_due(len(self._pose_t), self.config.pose_batch_frames,
                           self._pose_first_wall):
            self._flush_poses()

    def _flush_poses(self) -> None:
        if not self._pose_t:
            return
        times = [rr.TimeColumn(TIMELINE, duration=np.asarray(self._pose_t))]
        pos = np.stack(self._pose_pos)  # (frames, bodies, 3)
        quat = np.stack(self._pose_quat)  # (frames, bodies, 4) xyzw
        self._pose_t, self._pose_pos, self._pose_quat = [], [], []
        rows = np.concatenate([pos, quat], axis=2)  # (frames, bodies, 7)
        if self._pose_sent is None:
            changed = np.ones(rows.shape[1], dtype=bool)
        else:
            changed = (rows != self._pose_sent[None]).any(axis=(0, 2))
        self._pose_sent = rows[-1].copy()  # the latest row of each body, sent or kept
        for j in np.flatnonzero(changed):
            path = self._pose_paths[j]
            self._rec.send_columns(
                path,
                indexes=times,
                columns=rr.Transform3D.columns(translation=pos[:, j], quaternion=quat[:, j]),
                strict=True,
            )

    # -- camera --

    def log_camera(
        self,
        sim_time_s: float,
        T_world_cam: np.ndarray,
        width: int,
        height: int,
        fovy_deg: float,
        depth_m: np.ndarray | None = None,
        points_cam: np.ndarray | None = None,
        *,
        max_points: int = 50_000,
        depth_downsample: int = 1,
    ) -> None:
        """Log the camera pose, its intrinsics, a depth image and a camera-frame point cloud.

        The depth image is stored as uint16 millimetres (``meter=1000``): half the size of float32
        metres and 1 mm resolution, finer than the sensor noise at 0.8 m. ``depth_downsample`` k
        keeps every k-th pixel in both directions (the logged Pinhole then describes the smaller
        image), which is what keeps a 640x480 recording small; the full-resolution data is what
        perception used, the recording is for looking at.

        `T_world_cam` (4, 4) maps camera-frame C coordinates (MuJoCo convention: x right, y up,
        looking along -z) to world. `depth_m` (height, width) [m], 0 = invalid, row 0 at the TOP
        of the image (flip MuJoCo's OpenGL buffer first). `points_cam` (N, 3) [m] in C; non-finite
        rows are dropped and at most `max_points` are kept (every k-th point, deterministic).
        The Pinhole is logged at the first frame and again only when width, height or fovy change.
        """
        self._check_open()
        T = _check_transform("T_world_cam", T_world_cam)
        if not (isinstance(width, (int, np.integer)) and width > 0):
            raise ValueError(f"width must be a positive integer [px], got {width!r}")
        if not (isinstance(height, (int, np.integer)) and height > 0):
            raise ValueError(f"height must be a positive integer [px], got {height!r}")
        if not (0.0 < float(fovy_deg) < 180.0):
            raise ValueError(f"fovy_deg must be in (0, 180), got {fovy_deg!r}")
        if max_points < 1:
            raise ValueError(f"max_points must be >= 1, got {max_points!r}")
        if not (isinstance(depth_downsample, (int, np.integer)) and depth_downsample >= 1):
            raise ValueError(f"depth_downsample must be an integer >= 1, got {depth_downsample!r}")
        depth = None
        if depth_m is not None:
            depth = np.asarray(depth_m, dtype=np.float32)
            if depth.shape != (height, width):
                raise ValueError(
                    f"depth_m must have shape (height, width) = ({height}, {width}), "
                    f"got {depth.shape}"
                )
            if not np.all(np.isfinite(depth)) or np.any(depth < 0.0):
                raise ValueError("depth_m must be finite and >= 0 [m] (0 = invalid pixel)")
        points = None
        if points_cam is not None:
            points = _check_points("points_cam", points_cam)
            if not np.isfinite(points).all():  # the flat check is ~100x faster than per row
                points = points[np.isfinite(points).all(axis=1)]
            if len(points) > max_points:
                points = np.ascontiguousarray(points[:: math.ceil(len(points) / max_points)])
        k = int(depth_downsample)
        if depth is not None and k > 1:
            depth = depth[::k, ::k]
            width, height = depth.shape[1], depth.shape[0]
        self._set_time(sim_time_s)
        self._log(CAMERA, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        key = (int(width), int(height), float(fovy_deg))
        if key != self._pinhole_key:
            # On the timeline, not static: static data would hide a later change of intrinsics.
            self._log(
                CAMERA_PINHOLE,
                rr.Pinhole(
                    focal_length=pinhole_focal_px(height, fovy_deg),
                    width=width,
                    height=height,
                    principal_point=[width / 2.0, height / 2.0],
                    camera_xyz=rr.ViewCoordinates.RUB,
                ),
            )
            self._pinhole_key = key
        if depth is not None:
            depth_mm = np.minimum(np.rint(depth * 1000.0), 65535).astype(np.uint16)
            self._log(CAMERA_DEPTH, rr.DepthImage(depth_mm, meter=1000.0))
        if points is not None:
            self._log(CAMERA_POINTS, rr.Points3D(points))

    # -- plots --

    def log_scalars(self, sim_time_s: float, **values: float) -> None:
        """Log each keyword as the scalar `plots/<name>` (NaN allowed: a gap in the plot).

        Buffered (see `RecorderConfig.column_batch_frames`): sent with rerun's columnar API, and
        by `flush()` / `close()`.
        """
        self._check_open()
        t = _check_time(sim_time_s)
        for name, v in values.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise TypeError(f"scalar {name!r} must be a real number, got {v!r}")
        rows = [(plot_path(name), float(v)) for name, v in values.items()]  # bad names raise
        self._buffer("scalar", t, rows)

    def _buffer(self, kind: str, t: float, rows: list[tuple[str, object]]) -> None:
        """Keep ``rows`` ((path, value) at time ``t``) for the next `_flush_columns`."""
        for path, _ in rows:
            held = self._column_kinds.setdefault(path, kind)
            if held != kind:
                raise ValueError(f"{path!r} already holds buffered {held} rows, not {kind}")
        if not self._column_frames:
            self._column_first_wall = time.monotonic()
        if t != self._column_last_t:
            self._column_frames += 1
            self._column_last_t = t
        for path, value in rows:
            times, vals = self._columns.setdefault(path, ([], []))
            times.append(t)
            vals.append(value)
        if self._batch_due(self._column_frames, self.config.column_batch_frames,
                           self._column_first_wall):
            self._flush_columns()

    def _batch_due(self, frames: int, batch_frames: int, first_wall_s: float) -> bool:
        """Send a buffer once it holds ``batch_frames`` frames or its oldest is
        ``config.max_buffer_s`` old (wall clock, ``time.monotonic``)."""
        return (frames >= batch_frames
                or time.monotonic() - first_wall_s >= self.config.max_buffer_s)

    def _flush_columns(self) -> None:
        self._column_frames, self._column_last_t = 0, None
        while self._columns:  # entity by entity: a failing send keeps the others buffered
            path = next(iter(self._columns))
            times, vals = self._columns.pop(path)
            if self._column_kinds[path] == "scalar":
                columns = rr.Scalars.columns(scalars=np.asarray(vals))
            else:  # the components an unbuffered log_transform writes, so both agree
                translation, mat3x3 = (np.stack(c) for c in zip(*vals, strict=True))
                columns = rr.Transform3D.columns(translation=translation, mat3x3=mat3x3)
            self._rec.send_columns(
                path,
                indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(times))],
                columns=columns,
                strict=True,
            )

    # -- generic helpers (so scenarios never call rerun directly) --

    def log_points(
        self,
        path: str,
        points_world: np.ndarray,
        colors: np.ndarray | Sequence[int] | None = None,
        radii: float | np.ndarray | None = None,
        static: bool = False,
        sim_time_s: float | None = None,
    ) -> None:
        """Points3D at `path`; coordinates in the frame of `path`'s parent (world for world/*)."""
        p = _check_points("points_world", points_world)
        self._time_or_static(sim_time_s, static)
        self._log(_check_path(path), rr.Points3D(p, colors=colors, radii=radii), static=static)

    def log_arrows(
        self,
        path: str,
        origins: np.ndarray,
        vectors: np.ndarray,
        colors: np.ndarray | Sequence[int] | None = None,
        radii: float | np.ndarray | None = None,
        static: bool = False,
        sim_time_s: float | None = None,
    ) -> None:
        """Arrows3D from `origins` (N, 3) along `vectors` (N, 3) [units of the quantity drawn]."""
        o = _check_points("origins", origins)
        v = _check_points("vectors", vectors)
        if o.shape != v.shape:
            raise ValueError(f"origins {o.shape} and vectors {v.shape} must have the same shape")
        self._time_or_static(sim_time_s, static)
        self._log(
            _check_path(path),
            rr.Arrows3D(origins=o, vectors=v, colors=colors, radii=radii),
            static=static,
        )

    def log_line_strips(
        self,
        path: str,
        strips: Sequence[np.ndarray],
        colors: np.ndarray | Sequence[int] | None = None,
        radii: float | np.ndarray | None = None,
        static: bool = False,
        sim_time_s: float | None = None,
    ) -> None:
        """LineStrips3D: each strip a (K, 3) polyline with K >= 2."""
        checked = []
        for i, s in enumerate(strips):
            s = _check_points(f"strips[{i}]", s)
            if len(s) < 2:
                raise ValueError(f"strips[{i}] needs at least 2 points, got {len(s)}")
            checked.append(s)
        self._time_or_static(sim_time_s, static)
        self._log(
            _check_path(path),
            rr.LineStrips3D(checked, colors=colors, radii=radii),
            static=static,
        )

    def log_mesh(
        self,
        path: str,
        vertices: np.ndarray,
        triangles: np.ndarray,
        color: Sequence[int] | None = None,
        static: bool = True,
        sim_time_s: float | None = None,
    ) -> None:
        """Mesh3D (e.g. the registered bone model, logged once, posed with `log_transform`)."""
        v = _check_points("vertices", vertices)
        f = np.asarray(triangles)
        if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
            raise ValueError(f"triangles must be an integer array of shape (F, 3), got {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"triangles index vertices outside [0, {len(v)})")
        self._time_or_static(sim_time_s, static)
        self._log(
            _check_path(path),
            rr.Mesh3D(
                vertex_positions=v,
                triangle_indices=f.astype(np.uint32),
                vertex_normals=vertex_normals(v, f),
                albedo_factor=color,
            ),
            static=static,
        )

    def log_transform(
        self,
        path: str,
        T_parent_child: np.ndarray,
        static: bool = False,
        sim_time_s: float | None = None,
        buffered: bool = False,
    ) -> None:
        """Transform3D at `path`: maps `path`'s frame into its parent entity's frame.

        `buffered`: keep it with the plot scalars and send them together
        (`RecorderConfig.column_batch_frames`), for an entity logged every frame. Both ways
        write the same components (translation, mat3x3), so the entity reads the same.
        """
        T = _check_transform("T_parent_child", T_parent_child)
        if buffered:
            if static or sim_time_s is None:
                raise ValueError("a buffered transform needs sim_time_s and cannot be static")
            self._check_open()
            self._buffer("transform", _check_time(sim_time_s),
                         [(_check_path(path), (T[:3, 3].copy(), T[:3, :3].copy()))])
            return
        self._time_or_static(sim_time_s, static)
        self._log(
            _check_path(path), rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=static
        )

    def log_text(
        self,
        path: str,
        text: str,
        level: str = "INFO",
        static: bool = False,
        sim_time_s: float | None = None,
    ) -> None:
        """TextLog entry; `level` one of TEXT_LEVELS."""
        if level not in TEXT_LEVELS:
            raise ValueError(f"level must be one of {', '.join(TEXT_LEVELS)}, got {level!r}")
        self._time_or_static(sim_time_s, static)
        self._log(_check_path(path), rr.TextLog(str(text), level=level), static=static)

    def clear(self, path: str, sim_time_s: float, recursive: bool = True) -> None:
        """From `sim_time_s` on, show nothing at `path` (and below if recursive) until re-logged."""
        self._time_or_static(sim_time_s, False)
        self._log(_check_path(path), rr.Clear(recursive=recursive))


def _check_path(path: str) -> str:
    if not isinstance(path, str) or path.strip("/") == "":
        raise ValueError(f"entity path must be a non-empty string, got {path!r}")
    return path


__all__ = [
    "BODIES",
    "BONE_REGISTERED",
    "CAMERA",
    "CAMERA_DEPTH",
    "CAMERA_PINHOLE",
    "CAMERA_POINTS",
    "CONE",
    "ESCAPE_COMMAND",
    "HANDS",
    "INFINITE_PLANE_HALF_SIZE_M",
    "LINE_OF_SIGHT",
    "OBSTACLE_DETECTED",
    "OBSTACLE_POINT",
    "OBSTACLE_VELOCITY",
    "PLANE_THICKNESS_M",
    "PLOTS",
    "TARGET",
    "TEXT_LEVELS",
    "TIMELINE",
    "WORLD",
    "Recorder",
    "RecorderConfig",
    "body_path",
    "body_paths",
    "default_blueprint",
    "geom_rgba",
    "grouped_plots_blueprint",
    "hand_path",
    "mesh_vertices_faces",
    "paper_sim_blueprint",
    "path_segment",
    "pinhole_focal_px",
    "plot_path",
    "quat_wxyz_to_xyzw",
    "rrd_times",
    "summarize_rrd",
    "vertex_normals",
]


class CameraStream:
    """Records depth frames at a limited rate, so long runs stay small.

    Perception sees every 30 Hz frame; the recording keeps one every ``1/rate_hz`` s, with the
    depth image downsampled 2x above 320 px width and at most ``max_points`` cloud points, from
    the pixels of that image: a 640x480 frame costs about 0.3 MB instead of 1.8 MB. Only those
    pixels are read, so the sensor's noise model runs on a quarter of a 640x480 frame.
    """

    def __init__(self, rec: Recorder, rate_hz: float = 10.0, max_points: int = 10_000) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"record rate {rate_hz} Hz must be a positive number")
        self.rec, self.period_s, self.max_points = rec, 1.0 / rate_hz, max_points
        self._next_s = -math.inf

    def maybe_log(self, sim_time_s: float, T_world_cam: np.ndarray, frame) -> bool:
        """Log ``frame`` (a sim DepthFrame: depth, intrinsics, points_cam) if it is due."""
        if sim_time_s + 1e-9 < self._next_s:
            return False
        self._next_s = max(self._next_s + self.period_s, sim_time_s) \
            if math.isfinite(self._next_s) else sim_time_s + self.period_s
        k = frame.intrinsics
        s = 2 if k.width > 320 else 1
        depth = frame.depth[::s, ::s]
        self.rec.log_camera(sim_time_s, T_world_cam, depth.shape[1], depth.shape[0], k.fovy_deg,
                            depth, frame.points_cam(step=s, max_points=self.max_points),
                            max_points=self.max_points)
        return True
