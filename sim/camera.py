"""Offscreen depth (and ground-truth segmentation) rendering of a MuJoCo camera."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from sim.depth import Intrinsics, NoiseModel, XtionNoise, backproject
from sim.gl import INSTALL_HINT, RenderBackendError, require_rendering

RESOLUTIONS = {"640x480": (640, 480), "320x240": (320, 240)}


def parse_resolution(text: str) -> tuple[int, int]:
    """'640x480' → (640, 480); only the Xtion's modes are allowed."""
    if text not in RESOLUTIONS:
        raise ValueError(f"unknown resolution '{text}'; allowed: {', '.join(RESOLUTIONS)}")
    return RESOLUTIONS[text]


@dataclass(frozen=True)
class DepthFrame:
    """One depth image as the sensor driver delivers it (no ground truth inside)."""

    time_s: float
    depth_m: np.ndarray  # (H, W) float32 planar depth [m], 0 = invalid
    intrinsics: Intrinsics
    rays: np.ndarray  # (H, W, 3) float32, shared, read-only

    def points_cam(self) -> np.ndarray:
        """(N, 3) valid points in the camera frame C [m]."""
        return backproject(self.depth_m, self.rays)

    def points_organized(self) -> np.ndarray:
        """(H, W, 3) points in C [m], NaN where invalid."""
        return backproject(self.depth_m, self.rays, organized=True)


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

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """A new (H, W) float32 planar depth image [m], row 0 at the top."""
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, data, self._opt, None, self._cam, self._catmask,
                               self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(None, self._zbuf, self._rect, self._ctx)
        out = self._zbuf[::-1] + self._c  # the GL buffer is bottom-up
        np.divide(self._d, out, out=out)
        return out

    def close(self) -> None:
        if self._ctx is not None:
            self._gl.make_current()
            self._ctx.free()
            self._ctx = None
            self._gl.free()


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

    @property
    def width(self) -> int:
        return self.intrinsics.width

    @property
    def height(self) -> int:
        return self.intrinsics.height

    def render_clean(self, data: mujoco.MjData) -> np.ndarray:
        """Noise-free planar depth [m] straight from the z-buffer (0 beyond the far plane)."""
        depth = self._renderer.render(data)
        depth[depth >= self._renderer.far_m * 0.999] = 0.0
        return depth

    def render(self, data: mujoco.MjData) -> DepthFrame:
        """A sensor frame: clean render, then the noise and validity model."""
        depth = self.noise.apply(self.render_clean(data), self.intrinsics)
        return DepthFrame(float(data.time), depth, self.intrinsics, self.rays)

    def render_segmentation(self, data: mujoco.MjData,
                            only_geoms: np.ndarray | None = None) -> np.ndarray:
        """(H, W) int32 geom id per pixel, −1 for background. Ground truth: metrics only.

        ``only_geoms``: render these geoms alone (everything else hidden), e.g. to count the
        pixels an unobstructed view of the bone would have.
        """
        if self._seg_renderer is None:
            self._seg_renderer = mujoco.Renderer(self.model, height=self.height, width=self.width)
            self._seg_renderer.enable_segmentation_rendering()
        saved = None
        if only_geoms is not None:
            hidden_group = 5  # not drawn by the default MjvOption
            saved = self.model.geom_group.copy()
            self.model.geom_group[:] = hidden_group
            self.model.geom_group[np.asarray(only_geoms, dtype=int)] = saved[only_geoms]
        try:
            self._seg_renderer.update_scene(data, camera=self.camera_id)
        finally:
            if saved is not None:
                self.model.geom_group[:] = saved
        seg = self._seg_renderer.render()
        ids = seg[..., 0].copy()
        ids[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        return ids

    def close(self) -> None:
        self._renderer.close()
        if self._seg_renderer is not None:
            self._seg_renderer.close()
