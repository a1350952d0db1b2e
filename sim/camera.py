"""Offscreen depth (and ground-truth segmentation) rendering of a MuJoCo camera."""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.depth import (
    Intrinsics,
    NoiseModel,
    NoisyDepth,
    XtionNoise,
    backproject,
    is_block_key,
    read_only_array,
)
from sim.gl import INSTALL_HINT, RenderBackendError, require_rendering

RESOLUTIONS = {"640x480": (640, 480), "320x240": (320, 240)}


def parse_resolution(text: str) -> tuple[int, int]:
    """'640x480' → (640, 480); only the Xtion's modes are allowed."""
    if text not in RESOLUTIONS:
        raise ValueError(f"unknown resolution '{text}'; allowed: {', '.join(RESOLUTIONS)}")
    return RESOLUTIONS[text]


@dataclass(frozen=True)
class DepthFrame:
    """One depth image as the sensor driver delivers it (no ground truth inside).

    ``depth`` is the (H, W) float32 planar depth [m], 0 = invalid, as perception reads it: a
    :class:`~sim.depth.NoisyDepth` from :meth:`DepthCamera.render` (the render and the noise
    model run on the regions read, ``depth[r0:r1, c0:c1]``, so read a frame before the
    simulation steps on) or a plain array. ``depth_m`` is the whole image.
    """

    time_s: float
    depth: NoisyDepth | np.ndarray
    intrinsics: Intrinsics
    rays: np.ndarray  # (H, W, 3) float32, shared, read-only

    @property
    def depth_m(self) -> np.ndarray:
        """The whole (H, W) float32 planar depth image [m], 0 = invalid (read-only from the
        sensor; a plain ``depth`` array, e.g. one with faults injected, as it is)."""
        return np.asarray(self.depth)

    def points_cam(self, step: int = 1, max_points: int | None = None) -> np.ndarray:
        """(N, 3) valid points in the camera frame C [m]; of every ``step``-th pixel in both
        directions only (only those are read), and at most ``max_points`` of them (see
        :func:`~sim.depth.backproject`)."""
        return backproject(self.depth[::step, ::step], self.rays[::step, ::step],
                           max_points=max_points)

    def points_organized(self) -> np.ndarray:
        """(H, W, 3) points in C [m], NaN where invalid."""
        return backproject(self.depth_m, self.rays, organized=True)


_HIDDEN_GROUP = 5  # a geom group no MjvOption here draws

Window = tuple[int, int, int, int]  # (row0, row1, col0, col1) of an image [px], half-open


def check_window(window, width: int, height: int) -> Window:
    """``window`` as ints, if 0 <= row0 < row1 <= height and 0 <= col0 < col1 <= width."""
    try:
        r0, r1, c0, c1 = (int(v) for v in window)
    except (TypeError, ValueError):
        raise ValueError(f"window {window!r} must be (row0, row1, col0, col1)") from None
    if not (0 <= r0 < r1 <= height and 0 <= c0 < c1 <= width):
        raise ValueError(f"window {window!r} must satisfy 0 <= row0 < row1 <= {height} and "
                         f"0 <= col0 < col1 <= {width}")
    return r0, r1, c0, c1


def sub_frustum(center: float, halfwidth: float, bottom: float, top: float, width: int,
                height: int, window: Window) -> tuple[float, float, float, float]:
    """The frustum (center, halfwidth, bottom, top) [at the near plane, as MuJoCo's
    ``mjvGLCamera``] whose viewport of ``window``'s size shows exactly those pixels of the
    ``width`` x ``height`` image that the given frustum shows (image row 0 at the top; GL
    counts rows from the bottom). A pixel keeps its ray: column c spans
    [left + c w, left + (c + 1) w] with w = 2 halfwidth / width in both."""
    r0, r1, c0, c1 = window
    left = center - halfwidth
    px_w, px_h = 2.0 * halfwidth / width, (top - bottom) / height
    lo, hi = left + c0 * px_w, left + c1 * px_w
    return (0.5 * (lo + hi), 0.5 * (hi - lo), bottom + (height - r1) * px_h,
            bottom + (height - r0) * px_h)


@contextlib.contextmanager
def hidden_geoms(model: mujoco.MjModel, hide: np.ndarray):
    """Within the block, the geoms where ``hide`` is True are in a group that is not drawn
    (``mjv_updateScene`` reads ``geom_group``; physics does not)."""
    if not hide.any():
        yield
        return
    saved = model.geom_group.copy()
    model.geom_group[hide] = _HIDDEN_GROUP
    try:
        yield
    finally:
        model.geom_group[:] = saved


class FrustumCuller:
    """Which geoms' bounding spheres (``geom_rbound``) lie wholly outside a camera's frustum, or
    outside the part of it that shows one window of the image.

    Conservative: a geom is culled only if its bounding sphere is on the outer side of one of
    the four side planes or entirely behind the camera, so the rendered pixels cannot change
    (a geom culled for a window has no fragment in it). Planes (``rbound`` 0, infinite) are
    never culled. A window's planes are those of its pixels grown by
    :attr:`WINDOW_MARGIN_PX` on every side, so no rounding of a pixel edge can cull a geom
    that reaches into the window.
    """

    WINDOW_MARGIN_PX = 1

    def __init__(self, model: mujoco.MjModel, camera_id: int, width: int, height: int) -> None:
        self.camera_id = camera_id
        self.width, self.height = int(width), int(height)
        self._ty = math.tan(math.radians(float(model.cam_fovy[camera_id])) / 2)
        self._tx = self._ty * self.width / self.height
        self._rbound = model.geom_rbound.copy()
        self._cullable = self._rbound > 0
        self._normals = self.side_normals(None)

    def side_normals(self, window: Window | None) -> np.ndarray:
        """(4, 3) outward unit normals of the side planes (right, left, top, bottom) in the
        camera frame C (optical axis -z, y up) of the whole frustum or of ``window``'s part.

        The window's part is :func:`sub_frustum`'s, on the plane z = -1 (x / -z and y / -z
        in [-tx, tx] and [-ty, ty]); a point p is outside a plane when n . p > 0 (by more than
        r, a sphere of radius r)."""
        tx, ty = self._tx, self._ty
        if window is None:
            u0, u1, v0, v1 = -tx, tx, -ty, ty
        else:
            r0, r1, c0, c1 = window
            m = self.WINDOW_MARGIN_PX
            centre, half, v0, v1 = sub_frustum(0.0, tx, -ty, ty, self.width, self.height,
                                               (r0 - m, r1 + m, c0 - m, c1 + m))
            u0, u1 = centre - half, centre + half
        # right: x / -z <= u1; left: x / -z >= u0; top: y / -z <= v1; bottom: y / -z >= v0.
        n = np.array([[1.0, 0.0, u1], [-1.0, 0.0, -u0], [0.0, 1.0, v1], [0.0, -1.0, -v0]])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def outside(self, data: mujoco.MjData, window: Window | None = None) -> np.ndarray:
        """(ngeom,) bool: True for geoms the camera cannot see at this state (in ``window``,
        (row0, row1, col0, col1) of the image, if given)."""
        normals = self._normals if window is None else self.side_normals(window)
        c = data.cam_xpos[self.camera_id]
        R = data.cam_xmat[self.camera_id].reshape(3, 3)
        p_cam = (data.geom_xpos - c) @ R  # rows: geom centres in the camera frame
        out = (p_cam @ normals.T > self._rbound[:, None]).any(axis=1)
        out |= p_cam[:, 2] > self._rbound
        return out & self._cullable


class _DepthRenderer:
    """A lean offscreen depth path: its own GL context, scene and MjrContext, geoms only, and the
    reversed-Z buffer linearised in float32 into a reused buffer.

    ``mujoco.Renderer`` does the same through float64 and fresh allocations every frame, and
    also draws decor; this path measured ~1 ms less per 320x240 frame. float32 is enough here:
    with near 0.05 m and far 8 m the buffer value at 1 m is ~0.047, 7 significant digits.
    """

    def __init__(self, model: mujoco.MjModel, camera_id: int, width: int, height: int) -> None:
        self.model = model
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=max(1000, 2 * model.ngeom))
        # Segment colouring: no lighting or textures are needed for depth (as mujoco.Renderer).
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = camera_id
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._zbuf = np.empty((height, width), dtype=np.float32)
        near = model.vis.map.znear * model.stat.extent
        far = model.vis.map.zfar * model.stat.extent
        self.far_m = far
        # Inverse of the reversed-Z perspective mapping, as in mujoco.Renderer.render.
        c = -(far + near) / (far - near)
        d = -(2.0 * far * near) / (far - near)
        self._c = np.float32(-0.5 * c - 0.5)
        self._d = np.float32(-0.5 * d)
        self._catmask = int(mujoco.mjtCatBit.mjCAT_STATIC | mujoco.mjtCatBit.mjCAT_DYNAMIC)
        self._culler = FrustumCuller(model, camera_id, width, height)

    def render(self, data: mujoco.MjData, only_geoms: np.ndarray | None = None,
               window: Window | None = None) -> np.ndarray:
        """A new (H, W) float32 planar depth image [m], row 0 at the top.

        Geoms wholly outside the view frustum (of ``window``'s pixels, if given) are not sent
        to GL (the pixels are the same, tested; it saves the vertex work of the arm behind the
        camera and, for a window, of everything beside it). ``only_geoms``: draw these alone.
        ``window`` (row0, row1, col0, col1): only those pixels, as their (row1 - row0,
        col1 - col0) block, drawn into a viewport of that size through the matching part of
        the frustum (:func:`sub_frustum`): a pixel's ray is the same, so is its depth to float
        rounding (within 3 um in a lab run, the same pixels covered). The fill and read-back
        shrink with the window, and the vertex work with the geoms it culls.
        """
        self._gl.make_current()
        if window is not None:
            window = check_window(window, self._rect.width, self._rect.height)
            if window == (0, self._rect.height, 0, self._rect.width):
                window = None
        hide = self._culler.outside(data, window)  # a new array each call
        if only_geoms is not None:
            keep = np.zeros_like(hide)
            keep[np.asarray(only_geoms, dtype=int)] = True
            hide |= ~keep
        with hidden_geoms(self.model, hide):
            mujoco.mjv_updateScene(self.model, data, self._opt, None, self._cam, self._catmask,
                                   self._scene)
        rect, zbuf = self._rect, self._zbuf
        if window is not None:
            r0, r1, c0, c1 = window
            for cam in (self._scene.camera[0], self._scene.camera[1]):  # mono: their average
                halfwidth = cam.frustum_width or (0.5 * self._rect.width / self._rect.height
                                                  * (cam.frustum_top - cam.frustum_bottom))
                (cam.frustum_center, cam.frustum_width, cam.frustum_bottom,
                 cam.frustum_top) = sub_frustum(cam.frustum_center, halfwidth,
                                                cam.frustum_bottom, cam.frustum_top,
                                                self._rect.width, self._rect.height,
                                                window)
            rect = mujoco.MjrRect(0, 0, c1 - c0, r1 - r0)
            zbuf = np.empty((r1 - r0, c1 - c0), dtype=np.float32)
        mujoco.mjr_render(rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(None, zbuf, rect, self._ctx)
        out = zbuf[::-1] + self._c  # the GL buffer is bottom-up
        np.divide(self._d, out, out=out)
        return out

    def close(self) -> None:
        if self._ctx is not None:
            self._gl.make_current()
            self._ctx.free()
            self._ctx = None
            self._gl.free()


HINT_MARGIN_PX_PER_640 = 8
"""How far [px at 640 wide] the next frame's reads are expected to lie outside the last
frame's (:meth:`DepthCamera._hint`). In the lab's crossing at 0.2 m/s the tracker's and cone
watch's regions moved by at most 2 px a frame at 640x480 and 1 px at 320x240 (measured:
2026-12-22); 8 px also covers a faster camera, and a read outside costs a second render (of
that read's block), not a wrong pixel."""


class StaleFrameError(RuntimeError):
    """A lazily drawn depth frame was read after the state it shows had changed."""


def _state_stamp(data: mujoco.MjData) -> tuple:
    """The state a depth frame of ``data`` shows: its time (a frame is of one instant, so it
    goes stale when the time moves on, even if nothing moved) and the geoms' and cameras' poses
    (which a forward pass changes at the same time). The model is not stamped: nothing here
    changes geom groups, sizes or the camera's fovy while a frame is being read (the bone-only
    render hides geoms within its own render and restores them)."""
    return (float(data.time), data.geom_xpos.tobytes(), data.geom_xmat.tobytes(),
            data.cam_xpos.tobytes(), data.cam_xmat.tobytes())


class LazyCleanDepth:
    """The clean planar depth [m] of one simulation state, (H, W) float32, 0 = invalid (ground
    truth), drawn where it is read.

    A block is rendered, whole, when a reader first asks for pixels that no earlier render of
    this state covered, through the sub-frustum of that block (:meth:`DepthCamera.render_clean`
    with ``window``); a pixel keeps the value it was first drawn with. The sensor frame's first
    read covers where its readers are expected (:meth:`DepthCamera._hint`), so one render
    usually serves the frame. A pixel's depth depends on the block it was drawn in by float
    rounding only (within 10 um, the same pixels covered: tests/test_scene.py).

    In the lab the tracker and the cone watch read ~6 % of the image (their block, grown for its
    motion, is ~8 %): its render took 2.4 against 9.3 ms for the whole image at 640x480 and 1.8
    against 5.1 ms at 320x240 (measured 2026-12-22). What a frame's readers see depends only on
    what they read, in which order, and on the last frame's reads: a reader that comes after
    them (the recording, the ground truth) adds pixels but changes none they read.

    The state must not change before the last read: a read that needs a render after it did
    raises :class:`StaleFrameError`. ``lazy[r0:r1, c0:c1]`` (positive steps) draws that block
    and returns a read-only view; ``np.asarray(lazy)`` the whole image.
    """

    def __init__(self, camera: DepthCamera, data: mujoco.MjData) -> None:
        self._camera, self._data = camera, data
        self.stamp = _state_stamp(data)  # the state it shows (its time first)
        h, w = camera.height, camera.width
        self.buffer = np.empty((h, w), dtype=np.float32)  # valid where _drawn
        self._drawn = np.zeros((h, w), dtype=bool)
        self._blocks: list[Window] = []  # rendered
        self.renders = 0

    @property
    def drawn_fraction(self) -> float:
        """The share of the pixels rendered so far [0-1] (a diagnostic)."""
        return float(self._drawn.mean())

    def ensure(self, r0: int, r1: int, c0: int, c1: int) -> None:
        """Draw whatever of the block [r0:r1, c0:c1] is not drawn yet."""
        for b in self._blocks:
            if b[0] <= r0 and r1 <= b[1] and b[2] <= c0 and c1 <= b[3]:
                return
        if self._drawn[r0:r1, c0:c1].all():
            return
        if _state_stamp(self._data) != self.stamp:
            raise StaleFrameError(
                f"the depth frame of t={self.stamp[0]:.3f} s was read after the simulation "
                f"moved on (now t={float(self._data.time):.3f} s); read a frame before "
                "stepping, or read it whole first (frame.depth_m) to keep it")
        block = self._camera.render_clean(self._data, window=(r0, r1, c0, c1))
        self.renders += 1
        out, drawn = self.buffer[r0:r1, c0:c1], self._drawn[r0:r1, c0:c1]
        if drawn.any():
            np.copyto(out, block, where=~drawn)
        else:
            out[...] = block
        drawn[...] = True
        self._blocks.append((r0, r1, c0, c1))

    def __getitem__(self, key):
        h, w = self.buffer.shape
        if is_block_key(key):
            rr, cc = range(*key[0].indices(h)), range(*key[1].indices(w))
            if len(rr) and len(cc):
                self.ensure(rr[0], rr[-1] + 1, cc[0], cc[-1] + 1)
            view = self.buffer[key].view()
        else:
            self.ensure(0, h, 0, w)
            view = self.buffer[key]
        if isinstance(view, np.ndarray):
            view.flags.writeable = False
        return view

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        h, w = self.buffer.shape
        self.ensure(0, h, 0, w)
        return read_only_array(self.buffer, dtype, copy)

    def __repr__(self) -> str:
        h, w = self.buffer.shape
        return f"LazyCleanDepth({w}x{h}, t={self.stamp[0]:.3f} s, {self.renders} renders)"


class DepthCamera:
    """Renders planar depth from a named camera of a compiled model.

    ``noise`` defaults to the Xtion model; pass ``XtionNoise(enabled=False)`` for clean depth
    (range gating 0.8–3.5 m still applies unless the range is widened).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: str,
        width: int,
        height: int,
        noise: XtionNoise | None = None,
        seed: int = 0,
    ) -> None:
        require_rendering()
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            raise ValueError(f"unknown camera '{camera}' in model")
        self.model = model
        self.camera = camera
        self.camera_id = cam_id
        self.intrinsics = Intrinsics.from_fovy(float(model.cam_fovy[cam_id]), width, height)
        self.rays = self.intrinsics.pixel_rays()
        self.rays.setflags(write=False)
        self.noise = NoiseModel(noise if noise is not None else XtionNoise(), seed=seed)
        try:
            self._renderer = _DepthRenderer(model, cam_id, width, height)
        except Exception as err:  # the GL stack raises many different types
            raise RenderBackendError(
                f"cannot create an offscreen renderer ({type(err).__name__}: "
                f"{str(err).splitlines()[0] if str(err) else ''}); {INSTALL_HINT}"
            ) from err
        self._seg_renderer: mujoco.Renderer | None = None
        # (the state's stamp, the clean depth) behind the last sensor frame
        self._last_clean: tuple[tuple, np.ndarray | LazyCleanDepth] | None = None
        self._last_depth: NoisyDepth | None = None  # the last lazy frame's (for its reads)

    @property
    def width(self) -> int:
        return self.intrinsics.width

    @property
    def height(self) -> int:
        return self.intrinsics.height

    def render_clean(self, data: mujoco.MjData, only_geoms: np.ndarray | None = None,
                     window: Window | None = None) -> np.ndarray:
        """Noise-free planar depth [m] straight from the z-buffer (0 beyond the far plane).

        ``only_geoms``: these geoms alone (ground truth, e.g. an unobstructed view of the bone).
        ``window`` (row0, row1, col0, col1): that block of the image alone (see
        :meth:`window_of`).
        """
        depth = self._renderer.render(data, only_geoms, window)
        depth[depth >= self._renderer.far_m * 0.999] = 0.0
        return depth

    def window_of(self, data: mujoco.MjData, points_world_m: np.ndarray,
                  margin_px: int = 2) -> Window | None:
        """The image block (row0, row1, col0, col1) that holds the projection of the convex
        hull of ``points_world_m`` (N, 3) at this state, grown by ``margin_px`` and clipped to
        the image; the whole image if a point is not in front of the camera (its projection
        is then unbounded), None if the hull projects outside the image."""
        c = data.cam_xpos[self.camera_id]
        R = data.cam_xmat[self.camera_id].reshape(3, 3)
        p = (np.asarray(points_world_m, dtype=float) - c) @ R  # camera frame: x right, y up
        k, W, H = self.intrinsics, self.width, self.height
        depth = -p[:, 2]
        if not np.all(depth > 1e-6):
            return 0, H, 0, W
        u = k.cx + k.fx * p[:, 0] / depth  # a pixel's column is floor(u), its row floor(v)
        v = k.cy - k.fy * p[:, 1] / depth
        c0 = max(0, math.floor(float(u.min())) - margin_px)
        c1 = min(W, math.floor(float(u.max())) + 1 + margin_px)
        r0 = max(0, math.floor(float(v.min())) - margin_px)
        r1 = min(H, math.floor(float(v.max())) + 1 + margin_px)
        return (r0, r1, c0, c1) if r0 < r1 and c0 < c1 else None

    def render(self, data: mujoco.MjData, lazy: bool = True, predict: bool = True
               ) -> DepthFrame:
        """A sensor frame of the state ``data`` is in: the clean depth, with the noise and
        validity model applied to the pixels that are read (see :class:`~sim.depth.NoisyDepth`).

        ``lazy`` (the default): the clean depth is drawn where the frame is read, too
        (:class:`LazyCleanDepth`), so every read must come before the state changes; a frame
        to keep is read whole first (``frame.depth_m``). ``lazy=False`` draws it all now.
        ``predict`` (with ``lazy``): the first read is drawn together with where the last lazy
        frame was read (:meth:`_hint`); False draws only what is read.
        """
        if lazy:
            clean = LazyCleanDepth(self, data)
            stamp, buffer, ensure = clean.stamp, clean.buffer, clean.ensure
            hint = self._hint() if predict else None
        else:
            clean = buffer = self.render_clean(data)
            buffer.flags.writeable = False  # shared by the frame and the ground truth
            stamp, ensure, hint = _state_stamp(data), None, None
        self._last_clean = (stamp, clean)
        depth = self.noise.frame(buffer, self.intrinsics, ensure, hint)
        self._last_depth = depth if lazy else None
        return DepthFrame(float(data.time), depth, self.intrinsics, self.rays)

    def _hint(self) -> Window | None:
        """Where the next frame will be read, from the last lazy frame's reads: the block
        that holds those of at most a quarter of the image (perception's regions, not a
        recording's whole image), grown by ``HINT_MARGIN_PX_PER_640`` (scaled to the width)
        for their motion between frames; None without such reads."""
        if self._last_depth is None:
            return None
        W, H = self.width, self.height
        small = [w for w in self._last_depth.reads
                 if (w[1] - w[0]) * (w[3] - w[2]) <= W * H // 4]
        if not small:
            return None
        m = max(1, round(HINT_MARGIN_PX_PER_640 * W / 640))
        return (max(0, min(w[0] for w in small) - m), min(H, max(w[1] for w in small) + m),
                max(0, min(w[2] for w in small) - m), min(W, max(w[3] for w in small) + m))

    def clean_depth_now(self, data: mujoco.MjData):
        """The noise-free depth [m] of the state ``data`` is in now (ground truth): the one
        behind the last sensor frame if that shows this state (an array, or a
        :class:`LazyCleanDepth` that draws what is sliced from it), else a fresh whole
        render."""
        if self._last_clean is not None and self._last_clean[0] == _state_stamp(data):
            return self._last_clean[1]
        return self.render_clean(data)

    def render_segmentation(self, data: mujoco.MjData,
                            only_geoms: np.ndarray | None = None) -> np.ndarray:
        """(H, W) int32 geom id per pixel, −1 for background. Ground truth: metrics only.

        ``only_geoms``: render these geoms alone (everything else hidden), e.g. to count the
        pixels an unobstructed view of the bone would have.
        """
        if self._seg_renderer is None:
            self._seg_renderer = mujoco.Renderer(self.model, height=self.height, width=self.width)
            self._seg_renderer.enable_segmentation_rendering()
        hide = np.zeros(self.model.ngeom, dtype=bool)
        if only_geoms is not None:
            hide[:] = True
            hide[np.asarray(only_geoms, dtype=int)] = False
        with hidden_geoms(self.model, hide):
            self._seg_renderer.update_scene(data, camera=self.camera_id)
        seg = self._seg_renderer.render()
        ids = seg[..., 0].copy()
        ids[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        return ids

    def close(self) -> None:
        self._renderer.close()
        if self._seg_renderer is not None:
            self._seg_renderer.close()
