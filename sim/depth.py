"""Depth-camera math, free of rendering: intrinsics, the Xtion noise model, back-projection.

Camera frame ``C`` follows MuJoCo (and Rerun's ``RUB``): +x right, +y up, optical axis along −z.
Depth images hold the *planar* depth z_c = −z (metres along the optical axis), 0 = invalid.
Pixel (u, v) has its centre at (u + 0.5, v + 0.5); row v = 0 is the top of the image.
"""

from __future__ import annotations

import functools
import math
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


def backproject(depth_m: np.ndarray, rays: np.ndarray, organized: bool = False) -> np.ndarray:
    """Camera-frame points [m] from a depth image [m] and precomputed rays.

    Returns the (N, 3) valid points (depth > 0), or with ``organized=True`` the (H, W, 3) image of
    points where invalid pixels are NaN.
    """
    if depth_m.shape != rays.shape[:2]:
        raise ValueError(f"depth shape {depth_m.shape} does not match rays {rays.shape[:2]}")
    if organized:
        pts = rays * depth_m[..., None]
        pts[depth_m <= 0] = np.nan
        return pts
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
    a, b, r2f2 = _ray_terms(intrinsics)
    f = np.float32(intrinsics.fx)
    z = depth_m.astype(np.float32, copy=False)
    zc = z[1:-1, 1:-1]
    zu = z[1:-1, 2:] - z[1:-1, :-2]  # 2 z_u
    zv = z[2:, 1:-1] - z[:-2, 1:-1]  # 2 z_v
    m3 = b * zv
    m3 -= a * zu
    m3 -= (np.float32(2.0) / f) * zc  # 2 m_3
    m2 = zu * zu
    m2 += zv * zv
    m2 += m3 * m3  # 4 |m|²
    num = zc * zc
    num *= np.float32(4.0)  # 4 z²
    cos2 = np.full(z.shape, np.nan, dtype=np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        np.divide(num, m2 * r2f2, out=cos2[1:-1, 1:-1])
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


@dataclass
class NoiseModel:
    """Applies :class:`XtionNoise` to a clean depth image with a seeded generator."""

    params: XtionNoise = field(default_factory=XtionNoise)
    seed: int = 0

    def __post_init__(self) -> None:
        self.reseed(self.seed)

    def reseed(self, seed: int) -> None:
        """Restart the noise sequence from ``seed``."""
        self.seed = seed
        self._rng = np.random.default_rng(seed)

    def apply(self, depth_m: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        """Return a new noisy depth image: range gating always, noise and grazing if enabled."""
        p = self.params
        z = depth_m.astype(np.float32, copy=True)
        out_of_range = (z < p.range_min_m) | (z > p.range_max_m)
        if p.enabled:
            cos2 = incidence_cos2(z, intrinsics)
            with np.errstate(invalid="ignore"):
                out_of_range |= cos2 < np.float32(math.cos(math.radians(p.grazing_max_deg)) ** 2)
                # The angular term is below 10 µm under 20°: evaluate it only where it matters.
                oblique = cos2 < np.float32(math.cos(math.radians(20.0)) ** 2)
            sigma = p.sigma_m(z)
            sigma[oblique] = p.sigma_m(z[oblique], np.arccos(np.sqrt(cos2[oblique])))
            z += sigma * self._rng.standard_normal(z.shape, dtype=np.float32)
        z[out_of_range] = 0.0
        return z
