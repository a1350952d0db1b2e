"""Depth-camera math, free of rendering: intrinsics, the Xtion noise model, back-projection.

Camera frame ``C`` follows MuJoCo (and Rerun's ``RUB``): +x right, +y up, optical axis along −z.
Depth images hold the *planar* depth z_c = −z (metres along the optical axis), 0 = invalid.
Pixel (u, v) has its centre at (u + 0.5, v + 0.5); row v = 0 is the top of the image.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an ideal, distortion-free camera [pixels]."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fovy(cls, fovy_deg: float, width: int, height: int) -> Intrinsics:
        """MuJoCo's convention: ``fovy`` spans the full image height, square pixels."""
        if not 0.0 < fovy_deg < 180.0:
            raise ValueError(f"fovy {fovy_deg} deg is outside (0, 180)")
        if width <= 0 or height <= 0:
            raise ValueError(f"image size {width}x{height} must be positive")
        f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
        return cls(width, height, f, f, width / 2.0, height / 2.0)

    @property
    def fovx_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width / (2.0 * self.fx)))

    @property
    def fovy_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.height / (2.0 * self.fy)))

    def matrix(self) -> np.ndarray:
        """The 3x3 K in the computer-vision convention (x right, y down, z forward)."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) float32 rays in frame C with z = −1, so that ``p = ray * depth``."""
        u = (np.arange(self.width, dtype=np.float64) + 0.5 - self.cx) / self.fx
        v = -(np.arange(self.height, dtype=np.float64) + 0.5 - self.cy) / self.fy
        rays = np.empty((self.height, self.width, 3), dtype=np.float32)
        rays[..., 0] = u[None, :]
        rays[..., 1] = v[:, None]
        rays[..., 2] = -1.0
        return rays

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) [u, v] of camera-frame points (N, 3) in front of the camera."""
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        z = -p[:, 2]
        u = self.cx + self.fx * p[:, 0] / z
        v = self.cy - self.fy * p[:, 1] / z
        return np.stack([u, v], axis=1)


def backproject(depth_m: np.ndarray, rays: np.ndarray, organized: bool = False,
                max_points: int | None = None) -> np.ndarray:
    """Camera-frame points [m] from a depth image [m] and precomputed rays.

    Returns the (N, 3) valid points (depth > 0) in row-major pixel order, or with
    ``organized=True`` the (H, W, 3) image of points where invalid pixels are NaN.
    ``max_points``: of N > max_points valid pixels only every k-th, k = ⌈N / max_points⌉, is
    back-projected (the points a full back-projection thinned that way would keep).
    """
    if depth_m.shape != rays.shape[:2]:
        raise ValueError(f"depth shape {depth_m.shape} does not match rays {rays.shape[:2]}")
    if organized:
        pts = rays * depth_m[..., None]
        pts[depth_m <= 0] = np.nan
        return pts
    if max_points is not None:
        if max_points < 1:
            raise ValueError(f"max_points must be >= 1, got {max_points}")
        idx = np.flatnonzero(depth_m > 0)
        if len(idx) > max_points:
            idx = idx[:: math.ceil(len(idx) / max_points)]
        v, u = np.divmod(idx, depth_m.shape[1])  # no copy of a strided view's whole image
        return rays[v, u] * depth_m[v, u].astype(np.float32, copy=False)[:, None]
    valid = depth_m > 0
    z = depth_m[valid].astype(np.float32, copy=False)
    out = np.empty((z.size, 3), dtype=np.float32)
    # Per-component masks are ~4x faster than gathering (N, 3) rows with a 2-D mask.
    np.multiply(rays[..., 0][valid], z, out=out[:, 0])
    np.multiply(rays[..., 1][valid], z, out=out[:, 1])
    np.multiply(rays[..., 2][valid], z, out=out[:, 2])
    return out


def incidence_angle_rad(depth_m: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Angle [rad] between each pixel's viewing ray and the surface normal (float32, NaN on the
    one-pixel border); see :func:`incidence_cos`."""
    return np.arccos(incidence_cos(depth_m, intrinsics))


def incidence_cos(depth_m: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Cosine of the incidence angle per pixel (float32, NaN on the one-pixel border), from
    central differences of the depth image alone; see :func:`incidence_cos2`."""
    return np.sqrt(incidence_cos2(depth_m, intrinsics))


@functools.lru_cache(maxsize=8)
def _ray_terms(intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, |r|²·f²) on the interior pixels, cached per camera mode."""
    k = intrinsics
    f = np.float32(k.fx)
    a = ((np.arange(1, k.width - 1, dtype=np.float32) + 0.5 - k.cx) / f)[None, :]
    b = (-(np.arange(1, k.height - 1, dtype=np.float32) + 0.5 - k.cy) / f)[:, None]
    r2f2 = (a * a + b * b + np.float32(1.0)) * f * f
    return a, b, r2f2


def incidence_cos2(depth_m: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """cos² of the incidence angle per pixel (float32, NaN on the one-pixel border).

    With p(u, v) = z(u, v) r(u, v) and r = (a, b, −1), the normal n = ∂p/∂u × ∂p/∂v gives
    cos θ = (z/f) / (|m| |r|) with m = (−z_u, z_v, −a z_u + b z_v − z/f). Squared, no square
    root or arccos is needed for the validity test, which keeps this at a few ms for 640×480.
    """
    z = depth_m.astype(np.float32, copy=False)
    return _incidence_cos2_block(z, intrinsics, slice(0, z.shape[0]), slice(0, z.shape[1]))


def _pixel_range(s: slice, n: int) -> tuple[int, int, int, int, int]:
    """A slice over ``n`` pixels (positive step) as (start, step, count, lo, hi): its pixels
    ``lo:hi`` (counted along the slice) are off the image's one-pixel border."""
    start, stop, step = s.indices(n)
    count = len(range(start, stop, step))
    lo = 1 if start == 0 else 0
    hi = count - 1 if count and start + (count - 1) * step == n - 1 else count
    return start, step, count, lo, max(lo, hi)


def _incidence_cos2_block(z: np.ndarray, intrinsics: Intrinsics, rows: slice, cols: slice,
                          border: float = math.nan) -> np.ndarray:
    """:func:`incidence_cos2` of the float32 image ``z`` on the pixels ``z[rows, cols]`` alone
    (slices with positive steps; the same floats: every operation is per pixel and reads the
    pixel's own four neighbours), ``border`` on the image's one-pixel border."""
    h, w = z.shape
    r0, rk, nr, i0, i1 = _pixel_range(rows, h)
    c0, ck, nc, j0, j1 = _pixel_range(cols, w)
    cos2 = np.full((nr, nc), border, dtype=np.float32)
    if i1 > i0 and j1 > j0:
        # the interior pixels, as image slices: centre, and shifted by one pixel each way
        u0, v0 = r0 + i0 * rk, c0 + j0 * ck
        u1, v1 = r0 + (i1 - 1) * rk + 1, c0 + (j1 - 1) * ck + 1

        def at(dr: int, dc: int) -> tuple[slice, slice]:
            return slice(u0 + dr, u1 + dr, rk), slice(v0 + dc, v1 + dc, ck)

        a, b, r2f2 = _ray_terms(intrinsics)  # over the interior: index - 1
        a, b, r2f2 = a[:, at(-1, -1)[1]], b[at(-1, -1)[0]], r2f2[at(-1, -1)]
        f = np.float32(intrinsics.fx)
        zc = z[at(0, 0)]
        zu = z[at(0, 1)] - z[at(0, -1)]  # 2 z_u
        zv = z[at(1, 0)] - z[at(-1, 0)]  # 2 z_v
        m3 = b * zv
        m3 -= a * zu
        m3 -= (np.float32(2.0) / f) * zc  # 2 m_3
        m2 = zu * zu
        m2 += zv * zv
        m2 += m3 * m3  # 4 |m|²
        num = zc * zc
        num *= np.float32(4.0)  # 4 z²
        with np.errstate(invalid="ignore", divide="ignore"):
            np.divide(num, m2 * r2f2, out=cos2[i0:i1, j0:j1])
    np.minimum(cos2, np.float32(1.0), out=cos2)
    return cos2


@dataclass(frozen=True)
class XtionNoise:
    """Axial noise and validity of a Kinect-class structured-light sensor.

    σ_z(z, θ) = 0.0012 + 0.0019 (z − 0.4)² + 0.0001/√z · θ²/(π/2 − θ)²  [m]
    (Nguyen, Izadi, Lovell, "Modeling Kinect sensor noise", 3DIMPVT 2012, eq. for the axial noise;
    the first two terms are DESIGN.md §5). Pixels outside [range_min_m, range_max_m] (ASUS Xtion
    PRO LIVE: 0.8–3.5 m) or seen at incidence above ``grazing_max_deg`` read invalid (0).
    ``grazing_max_deg`` = 75° is our choice: Nguyen et al. measured up to about 70–80°.
    """

    enabled: bool = True
    sigma_base_m: float = 0.0012
    sigma_quad_m_per_m2: float = 0.0019
    z_ref_m: float = 0.4
    angular_coef_m: float = 0.0001
    range_min_m: float = 0.8
    range_max_m: float = 3.5
    grazing_max_deg: float = 75.0

    def sigma_m(self, z_m: np.ndarray, theta_rad: np.ndarray | float = 0.0) -> np.ndarray:
        """Axial standard deviation [m] at planar depth z [m] and incidence θ [rad]."""
        z = np.asarray(z_m, dtype=np.float32)
        th = np.minimum(np.nan_to_num(np.asarray(theta_rad, dtype=np.float32)), np.float32(1.5))
        f32 = np.float32
        dz = z - f32(self.z_ref_m)
        sigma = f32(self.sigma_base_m) + f32(self.sigma_quad_m_per_m2) * dz**2
        with np.errstate(divide="ignore", invalid="ignore"):
            angular = f32(self.angular_coef_m) / np.sqrt(np.maximum(z, f32(1e-6)))
            angular = angular * th**2 / (f32(np.pi / 2) - th) ** 2
        return sigma + angular


# Gaussian deviates by inverse-CDF lookup: 16-bit uniform draws index a table of the standard
# normal's quantiles at (i + 0.5) / 2^16. The draws are exact Gaussian quantiles quantised to
# 1/65536 of probability, with the tails cut at ±4.33 σ (1 draw in 65536 lands in the outermost
# cell); mean, σ and kurtosis match a Gaussian to < 0.2 % (tests/test_depth.py). It is ~4x
# cheaper than numpy's ziggurat at 640x480 (0.6 against 2.4-3.3 ms, measured on one core).
_GAUSS_LEVELS = 1 << 16
# The angular term's θ²/(π/2 − θ)² tabulated over cos²θ (bin centres); with 16384 bins it is
# within 1.5 µm of the formula over 0-75° (measured), far below the axial noise.
_ANGULAR_BINS = 1 << 14


@functools.lru_cache(maxsize=1)
def _normal_quantiles() -> np.ndarray:
    from scipy.special import ndtri

    return ndtri((np.arange(_GAUSS_LEVELS) + 0.5) / _GAUSS_LEVELS).astype(np.float32)


@functools.lru_cache(maxsize=1)
def _angular_table() -> np.ndarray:
    cos2 = (np.arange(_ANGULAR_BINS) + 0.5) / _ANGULAR_BINS
    theta = np.minimum(np.arccos(np.sqrt(cos2)), 1.5)  # the clamp of XtionNoise.sigma_m
    return (theta**2 / (np.pi / 2 - theta) ** 2).astype(np.float32)


def _sigma_block(p: XtionNoise, z: np.ndarray, intrinsics: Intrinsics, rows: slice,
                 cols: slice) -> tuple[np.ndarray | None, np.ndarray]:
    """(σ_z [m] float32 or None with the noise off, the pixels that read invalid) on the
    pixels ``z[rows, cols]`` of the clean float32 image ``z`` [m]; see
    :meth:`NoiseModel.sigma_image`. Every step is per pixel (the incidence reads each pixel's
    neighbours), so a block holds the floats of the same pixels of the whole image."""
    f32 = np.float32
    zb = z[rows, cols]
    invalid = zb < f32(p.range_min_m)
    invalid |= zb > f32(p.range_max_m)
    if not p.enabled:
        return None, invalid
    # no gradient on the image's border: cos² = 1 there, no angular term, never grazing
    cos2 = _incidence_cos2_block(z, intrinsics, rows, cols, border=1.0)
    with np.errstate(invalid="ignore"):
        invalid |= cos2 < f32(math.cos(math.radians(p.grazing_max_deg)) ** 2)
    with np.errstate(invalid="ignore"):  # NaN only where z = 0 (invalid anyway)
        idx = np.multiply(cos2, f32(_ANGULAR_BINS), out=cos2).astype(np.intp)
    np.clip(idx, 0, _ANGULAR_BINS - 1, out=idx)
    zs = np.maximum(zb, f32(1e-6))
    sigma = np.take(_angular_table(), idx)
    sigma *= f32(p.angular_coef_m)
    sigma /= np.sqrt(zs, out=zs)
    dz = zb - f32(p.z_ref_m)
    dz *= dz
    dz *= f32(p.sigma_quad_m_per_m2)
    sigma += dz
    sigma += f32(p.sigma_base_m)
    return sigma, invalid


class NoisyDepth:
    """One sensor frame's planar depth [m], (H, W) float32, 0 = invalid: a clean render with
    :class:`XtionNoise` applied to the pixels that are read, when they are first read.

    The frame's Gaussian draws are taken when it is made (:meth:`NoiseModel.frame`), so any
    region holds the floats the whole image holds (bit for bit, tested), and later frames draw
    the same numbers whatever was read of this one. A reader that needs a part of the image
    pays for that part: the lab's tracker and cone watch read about 4 % and 6 % of a 640×480
    frame (the noise of a whole frame takes 4-9 ms there), its recording every other pixel.

    ``image[r0:r1:k, c0:c1:l]`` (positive steps) is a read-only view of those pixels;
    ``np.asarray(image)`` the whole image, read-only; any other index reads the whole image
    first. The clean render it starts from is ground truth and stays private: a reader only
    ever gets noisy pixels.

    ``ensure(row0, row1, col0, col1)``, if given, is called before the clean pixels of that
    block (half-open [px]) are read, the block of the pixels to noise grown by the one-pixel
    neighbourhood the incidence reads: a clean image that is itself made where it is read
    (``sim.camera.LazyCleanDepth``) fills them then. ``hint`` (row0, row1, col0, col1, within
    the image), if given, is where the readers are expected: if the frame's first read has no
    step, it is computed together with the hint, in one block (where two regions overlap, as
    the lab's tracker's and cone watch's do, their common pixels are computed once); after a
    strided first read the hint is not used. :attr:`reads` lists the blocks asked for, for the
    next frame's hint.
    """

    __slots__ = ("_clean", "_draws", "_params", "_k", "_out", "_done", "_whole", "_ensure",
                 "_hint", "reads")

    def __init__(self, clean_m: np.ndarray, draws: np.ndarray | None, params: XtionNoise,
                 intrinsics: Intrinsics,
                 ensure: Callable[[int, int, int, int], None] | None = None,
                 hint: tuple[int, int, int, int] | None = None) -> None:
        self._clean = clean_m
        self._draws = draws  # (H, W) uint16 indices into the normal quantiles; None: no noise
        self._params = params
        self._k = intrinsics
        self._out = np.empty_like(clean_m)
        self._done: list[tuple[range, range]] = []  # the (rows, columns) computed
        self._whole = False
        self._ensure = ensure
        h, w = clean_m.shape
        if hint is not None:
            r0, r1, c0, c1 = (int(v) for v in hint)
            if not (0 <= r0 < r1 <= h and 0 <= c0 < c1 <= w):
                raise ValueError(f"hint {tuple(hint)!r} must satisfy 0 <= row0 < row1 <= {h} and "
                                 f"0 <= col0 < col1 <= {w}")
            hint = (r0, r1, c0, c1)
        self._hint = hint
        self.reads: list[tuple[int, int, int, int]] = []  # (row0, row1, col0, col1) asked for

    @property
    def shape(self) -> tuple[int, int]:
        return self._clean.shape

    ndim = 2
    dtype = np.dtype(np.float32)

    @property
    def size(self) -> int:
        return self._clean.size

    @property
    def computed_fraction(self) -> float:
        """The share of the pixels the noise model has run on so far [0-1] (a diagnostic)."""
        if self._whole:
            return 1.0
        done = np.zeros(self._clean.shape, dtype=bool)
        for rows, cols in self._done:
            done[_as_slice(rows), _as_slice(cols)] = True
        return float(done.mean())

    def region(self, rows: slice, cols: slice) -> np.ndarray:
        """The pixels ``[rows, cols]`` (slices with positive steps, clipped to the image like
        an array's) as a read-only view [m]."""
        h, w = self._clean.shape
        if (rows.step or 1) < 1 or (cols.step or 1) < 1:
            raise ValueError(f"NoisyDepth regions need positive steps, got {rows}, {cols}")
        rr, cc = range(*rows.indices(h)), range(*cols.indices(w))
        if len(rr) and len(cc):
            self.reads.append((rr[0], rr[-1] + 1, cc[0], cc[-1] + 1))
        if not self._whole and len(rr) and len(cc) and not any(
                _covers(r, rr) and _covers(c, cc) for r, c in self._done):
            fr, fc = rr, cc
            if self._hint is not None and not self._done and rr.step == 1 and cc.step == 1:
                r0, r1, c0, c1 = self._hint
                fr = range(min(rr.start, r0), max(rr.stop, r1))
                fc = range(min(cc.start, c0), max(cc.stop, c1))
            self._fill(_as_slice(fr), _as_slice(fc))
            self._done.append((fr, fc))
        view = self._out[_as_slice(rr), _as_slice(cc)].view()
        view.flags.writeable = False
        return view

    def _fill(self, rows: slice, cols: slice) -> None:
        if self._ensure is not None:  # the clean pixels read: the block and its neighbours
            h, w = self._clean.shape
            rr, cc = range(*rows.indices(h)), range(*cols.indices(w))
            self._ensure(max(0, rr[0] - 1), min(h, rr[-1] + 2), max(0, cc[0] - 1),
                         min(w, cc[-1] + 2))
        sigma, invalid = _sigma_block(self._params, self._clean, self._k, rows, cols)
        out = self._out[rows, cols]
        if sigma is None:
            out[...] = self._clean[rows, cols]
        else:
            sigma *= np.take(_normal_quantiles(), self._draws[rows, cols])
            np.add(self._clean[rows, cols], sigma, out=out)
        out[invalid] = 0.0

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        h, w = self._clean.shape
        self.reads.append((0, h, 0, w))
        if not self._whole:
            self._fill(slice(None), slice(None))
            self._whole = True
        return read_only_array(self._out, dtype, copy)

    def __getitem__(self, key):
        if is_block_key(key):
            return self.region(*key)
        return np.asarray(self)[key]

    def __repr__(self) -> str:
        h, w = self._clean.shape
        return f"NoisyDepth({w}x{h}, noise {'on' if self._draws is not None else 'off'})"


def is_block_key(key) -> bool:
    """Is ``key`` two slices with positive (or no) steps, ``image[r0:r1:k, c0:c1:l]``?"""
    return (isinstance(key, tuple) and len(key) == 2 and all(
        isinstance(s, slice) and (s.step is None or s.step > 0) for s in key))


def read_only_array(image: np.ndarray, dtype=None, copy=None) -> np.ndarray:
    """``image`` as ``__array__(dtype, copy)`` returns it for an image object that owns it: a
    read-only view, or a converted or copied array."""
    out = image.view()
    out.flags.writeable = False
    if dtype is not None and np.dtype(dtype) != out.dtype:
        return out.astype(dtype)
    return out.copy() if copy else out


def _as_slice(r: range) -> slice:
    return slice(r.start, r.stop, r.step)


def _covers(done: range, want: range) -> bool:
    """Is every index of ``want`` (non-empty) in ``done``?"""
    if done.step == 1:
        return done.start <= want.start and want[-1] < done.stop
    return (want.step % done.step == 0 and want.start in done and want[-1] in done)


@dataclass
class NoiseModel:
    """Applies :class:`XtionNoise` to a clean depth image with a seeded generator.

    The hot path evaluates σ_z exactly in z and through a table in the incidence (see
    ``_ANGULAR_BINS``), and draws the Gaussian by inverse-CDF lookup (see ``_GAUSS_LEVELS``);
    :meth:`XtionNoise.sigma_m` is the reference formula.
    """

    params: XtionNoise = field(default_factory=XtionNoise)
    seed: int = 0

    def __post_init__(self) -> None:
        self.reseed(self.seed)

    def reseed(self, seed: int) -> None:
        """Restart the noise sequence from ``seed``."""
        self.seed = seed
        self._bits = np.random.SFC64(seed)

    def _draws(self, shape: tuple[int, ...]) -> np.ndarray:
        """The next ``shape`` 16-bit uniform draws (indices into the normal quantiles)."""
        n = math.prod(shape)
        return self._bits.random_raw(-(-n // 4)).view(np.uint16)[:n].reshape(shape)

    def standard_normal(self, shape: tuple[int, ...]) -> np.ndarray:
        """float32 N(0, 1) draws of ``shape`` from this model's generator (see module note)."""
        return np.take(_normal_quantiles(), self._draws(shape))

    def frame(self, depth_m: np.ndarray, intrinsics: Intrinsics,
              ensure: Callable[[int, int, int, int], None] | None = None,
              hint: tuple[int, int, int, int] | None = None) -> NoisyDepth:
        """The noisy image of a clean planar depth image [m], computed where it is read (see
        :class:`NoisyDepth`, also for ``ensure`` and ``hint``); this frame's draws are taken
        from the generator now. The clean image is kept, not copied: a pixel must not change
        once ``ensure`` has covered it (or at all, without ``ensure``)."""
        z = depth_m.astype(np.float32, copy=False)
        draws = self._draws(z.shape) if self.params.enabled else None
        return NoisyDepth(z, draws, self.params, intrinsics, ensure, hint)

    def apply(self, depth_m: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        """Return a new noisy depth image: range gating always, noise and grazing if enabled."""
        return np.array(self.frame(depth_m, intrinsics), copy=True)

    def sigma_image(self, depth_m: np.ndarray, intrinsics: Intrinsics
                    ) -> tuple[np.ndarray | None, np.ndarray]:
        """(σ_z per pixel [m] float32, or None with the noise off; the pixels that read
        invalid) for a clean planar depth image [m]."""
        z = depth_m.astype(np.float32, copy=False)
        return _sigma_block(self.params, z, intrinsics, slice(None), slice(None))
