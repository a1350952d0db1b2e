"""Depth rendering against analytic depth, the Xtion noise model, back-projection."""

import math

import mujoco
import numpy as np
import pytest

from sim.camera import DepthCamera, parse_resolution
from sim.depth import Intrinsics, NoiseModel, XtionNoise, backproject, incidence_angle_rad

CLEAN = XtionNoise(enabled=False, range_min_m=0.0, range_max_m=100.0)


def _model(extra: str = "", cam_pos: str = "0 0 1.0", cam_quat: str = "1 0 0 0") -> mujoco.MjModel:
    xml = f"""<mujoco><visual><global offwidth="640" offheight="480"/>
      <map znear="0.025" zfar="4"/>
      <quality numslices="200" numstacks="100"/></visual><statistic extent="2" center="0 0 0"/>
      <worldbody><light pos="0 0 3" dir="0 0 -1"/>
      <geom name="plane" type="box" size="5 5 0.01" pos="0 0 -0.01"/>{extra}
      <camera name="cam" pos="{cam_pos}" quat="{cam_quat}" fovy="45"/></worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def _render(model, w=640, h=480, noise=CLEAN, seed=0):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = DepthCamera(model, "cam", w, h, noise=noise, seed=seed)
    frame = cam.render(data)
    return cam, frame


def test_intrinsics_follow_fovy_and_give_58deg_horizontal():
    k = Intrinsics.from_fovy(45.0, 640, 480)
    assert k.fy == pytest.approx(240 / math.tan(math.radians(22.5)))
    assert k.fovx_deg == pytest.approx(57.82, abs=0.05)
    assert Intrinsics.from_fovy(45.0, 320, 240).fovx_deg == pytest.approx(k.fovx_deg)


@pytest.mark.parametrize("res", [(640, 480), (320, 240)])
@pytest.mark.parametrize("height_m", [0.9, 1.3, 2.5])
def test_plane_depth_matches_analytic_within_1mm(res, height_m):
    cam, frame = _render(_model(cam_pos=f"0 0 {height_m}"), *res)
    assert np.all(frame.depth_m > 0)
    assert np.max(np.abs(frame.depth_m - height_m)) < 1e-3


def test_tilted_plane_depth_matches_ray_intersection():
    # Camera 1.2 m above the plane, pitched 30 deg about x: depth varies across the image.
    q = [math.cos(math.radians(15)), math.sin(math.radians(15)), 0, 0]
    cam, frame = _render(_model(cam_pos="0 0 1.2", cam_quat=" ".join(map(str, q))))
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.array(q))
    rays_w = cam.rays.reshape(-1, 3) @ R.reshape(3, 3).T  # ray with z_c = -1, in world
    t = 1.2 / -rays_w[:, 2]  # plane z = 0 reached at parameter t; planar depth equals t
    expected = t.reshape(cam.height, cam.width)
    hit = expected < 3.0
    assert np.max(np.abs(frame.depth_m[hit] - expected[hit])) < 1e-3


def test_sphere_depth_matches_analytic_within_1mm():
    r, c = 0.15, np.array([0.1, -0.05, 0.2])
    cam, frame = _render(_model(f'<geom type="sphere" size="{r}" pos="{c[0]} {c[1]} {c[2]}"/>',
                                cam_pos="0 0 1.1"))
    cam_pos = np.array([0, 0, 1.1])
    rays = cam.rays.reshape(-1, 3).astype(np.float64)  # in world too: camera is axis-aligned
    oc = cam_pos - c
    b = rays @ oc
    a = np.einsum("ij,ij->i", rays, rays)
    disc = b**2 - a * (oc @ oc - r**2)
    # MuJoCo draws spheres as a tessellated mesh: with 200 slices the facets sit at most
    # r (1 - cos(pi/100)) = 0.07 mm inside the sphere. Leave the silhouette band out.
    hit = disc > 0.1 * disc.max()
    t = (-b[hit] - np.sqrt(disc[hit])) / a[hit]
    got = frame.depth_m.reshape(-1)[hit]
    assert hit.sum() > 5000
    assert np.max(np.abs(got - t)) < 1e-3


def test_noise_sigma_at_1m_within_15_percent_of_model():
    noise = XtionNoise(enabled=True)
    model = _model(cam_pos="0 0 1.0")
    _, clean = _render(model, noise=CLEAN)
    _, noisy = _render(model, noise=noise, seed=3)
    centre = np.s_[100:380, 140:500]  # incidence < 15 deg: the angular term is negligible
    err = (noisy.depth_m - clean.depth_m)[centre]
    expected = float(noise.sigma_m(1.0))
    assert expected == pytest.approx(0.0012 + 0.0019 * 0.36)
    assert abs(np.std(err) / expected - 1.0) < 0.15
    assert abs(np.mean(err)) < 0.1 * expected


def test_noise_is_seeded():
    model = _model(cam_pos="0 0 1.0")
    _, a = _render(model, noise=XtionNoise(), seed=7)
    _, b = _render(model, noise=XtionNoise(), seed=7)
    _, c = _render(model, noise=XtionNoise(), seed=8)
    assert np.array_equal(a.depth_m, b.depth_m)
    assert not np.array_equal(a.depth_m, c.depth_m)


def test_out_of_range_reads_invalid():
    _, near = _render(_model(cam_pos="0 0 0.6"), noise=XtionNoise(enabled=False))
    assert np.all(near.depth_m == 0)
    _, far = _render(_model(cam_pos="0 0 3.8"), noise=XtionNoise(enabled=False))
    assert np.all(far.depth_m == 0)
    _, ok = _render(_model(cam_pos="0 0 1.5"), noise=XtionNoise(enabled=False))
    assert np.all(ok.depth_m > 0)


def test_grazing_incidence_reads_invalid_and_noisier():
    noise = XtionNoise()
    # Nguyen et al.'s angular term: 0.0001/sqrt(z) * theta^2 / (pi/2 - theta)^2 = 0.4 mm at 60 deg
    assert noise.sigma_m(1.0, math.radians(60)) == pytest.approx(0.001884 + 0.0004, rel=1e-4)
    assert noise.sigma_m(1.0, math.radians(70)) > 1.5 * noise.sigma_m(1.0, 0.0)
    # Camera 0.25 m up, pitched 75 deg: the far part of the floor is seen at > 75 deg and
    # 1-3.5 m away.
    q = [math.cos(math.radians(37.5)), math.sin(math.radians(37.5)), 0, 0]
    cam, frame = _render(_model(cam_pos="0 0 0.25", cam_quat=" ".join(map(str, q))),
                         noise=noise)
    _, clean = _render(_model(cam_pos="0 0 0.25", cam_quat=" ".join(map(str, q))),
                       noise=CLEAN)
    theta = incidence_angle_rad(clean.depth_m, cam.intrinsics)
    graze = (theta > math.radians(76)) & (clean.depth_m > 0.8) & (clean.depth_m < 3.5)
    assert graze.sum() > 1000
    assert np.all(frame.depth_m[graze] == 0)


def test_fast_sigma_image_matches_the_formula_on_an_oblique_floor():
    q = [math.cos(math.radians(30)), math.sin(math.radians(30)), 0, 0]  # pitched 60 deg
    cam, clean = _render(_model(cam_pos="0 0 1.2", cam_quat=" ".join(map(str, q))),
                         noise=CLEAN)
    model = NoiseModel(XtionNoise())
    sigma, invalid = model.sigma_image(clean.depth_m, cam.intrinsics)
    theta = incidence_angle_rad(clean.depth_m, cam.intrinsics)
    ok = ~invalid & np.isfinite(theta)
    assert ok.sum() > 50_000 and theta[ok].max() > math.radians(70)
    exact = model.params.sigma_m(clean.depth_m[ok], theta[ok])
    assert np.max(np.abs(sigma[ok] - exact)) < 5e-6  # the angular table's resolution
    assert np.all(invalid[(theta > math.radians(75.5)) & (clean.depth_m > 0)])


def test_gaussian_draws_have_normal_moments_and_bounded_tails():
    x32 = NoiseModel(XtionNoise(), seed=11).standard_normal((1000, 1000))
    assert x32.dtype == np.float32 and x32.shape == (1000, 1000)
    x = x32.astype(np.float64)
    assert abs(x.mean()) < 0.005
    assert abs(x.std() - 1.0) < 0.002
    assert abs(((x - x.mean()) ** 4).mean() / x.var() ** 2 - 3.0) < 0.02
    assert abs(np.mean(np.abs(x) > 2.0) - 0.0455) < 0.002
    assert 4.3 < np.abs(x).max() < 4.34  # the table's outermost quantile
    again = NoiseModel(XtionNoise(), seed=11).standard_normal((1000, 1000))
    assert np.array_equal(again, x32)


def test_incidence_angle_of_a_tilted_plane():
    q = [math.cos(math.radians(15)), math.sin(math.radians(15)), 0, 0]
    cam, frame = _render(_model(cam_pos="0 0 1.2", cam_quat=" ".join(map(str, q))))
    theta = incidence_angle_rad(frame.depth_m, cam.intrinsics)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.array(q))
    rays_w = cam.rays.astype(np.float64) @ R.reshape(3, 3).T
    cos_true = np.abs(rays_w[..., 2]) / np.linalg.norm(rays_w, axis=2)
    inner = np.s_[5:-5, 5:-5]
    ok = frame.depth_m[inner] < 3.0
    err = np.abs(theta[inner] - np.arccos(cos_true[inner]))[ok]
    assert np.degrees(np.max(err)) < 0.5


def test_backprojection_round_trips_pixels():
    k = Intrinsics.from_fovy(45.0, 320, 240)
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.8, 3.5, (240, 320)).astype(np.float32)
    depth[rng.random((240, 320)) < 0.1] = 0.0
    pts = backproject(depth, k.pixel_rays(), organized=True)
    vv, uu = np.nonzero(depth > 0)
    uv = k.project(pts[vv, uu])
    assert np.max(np.abs(uv[:, 0] - (uu + 0.5))) < 1e-3
    assert np.max(np.abs(uv[:, 1] - (vv + 0.5))) < 1e-3
    assert np.allclose(-pts[vv, uu, 2], depth[vv, uu])
    assert np.all(np.isnan(pts[depth == 0]))
    flat = backproject(depth, k.pixel_rays())
    assert flat.shape == (np.count_nonzero(depth), 3)


def test_segmentation_names_the_geom():
    model = _model('<geom name="ball" type="sphere" size="0.1" pos="0 0 0.2"/>')
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = DepthCamera(model, "cam", 320, 240, noise=CLEAN)
    seg = cam.render_segmentation(data)
    ball = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ball")
    plane = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "plane")
    assert seg[120, 160] == ball
    assert seg[5, 5] == plane


def test_bad_inputs():
    with pytest.raises(ValueError, match="unknown resolution '800x600'; allowed: 640x480, 320x240"):
        parse_resolution("800x600")
    with pytest.raises(ValueError, match="unknown camera 'nope' in model"):
        DepthCamera(_model(), "nope", 320, 240)
    with pytest.raises(ValueError, match=r"depth shape \(2, 2\) does not match rays \(3, 3\)"):
        backproject(np.zeros((2, 2)), np.zeros((3, 3, 3)))


def test_noise_model_reseed_restarts_sequence():
    nm = NoiseModel(XtionNoise(), seed=5)
    k = Intrinsics.from_fovy(45, 64, 48)
    d = np.full((48, 64), 1.0, dtype=np.float32)
    a = nm.apply(d, k)
    nm.reseed(5)
    assert np.array_equal(a, nm.apply(d, k))


def _bumpy_depth(h: int = 48, w: int = 64) -> np.ndarray:
    """Clean depth [m] with slopes steep enough to graze, and too near, missing and too far."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    z = 1.3 + 0.5 * np.sin(u / 3.0) * np.cos(v / 5.0) + 0.01 * u
    z[5:9, 10:20] = 0.5  # nearer than the sensor's range
    z[30:, 50:] = 0.0  # no return
    z[::7, ::11] = 4.0  # beyond the range
    return z.astype(np.float32)


def test_noisy_depth_regions_hold_the_whole_images_floats():
    k = Intrinsics.from_fovy(45, 64, 48)
    clean = _bumpy_depth()
    whole = NoiseModel(XtionNoise(), seed=3).apply(clean, k)
    assert (whole == 0).mean() > 0.1 and np.count_nonzero(whole != clean) > 0.8 * whole.size
    rng = np.random.default_rng(0)
    for _trial in range(20):  # every read order, overlaps, borders, one pixel, empty
        img = NoiseModel(XtionNoise(), seed=3).frame(clean, k)
        for _ in range(6):
            r0, r1 = sorted(rng.integers(0, 49, 2))
            c0, c1 = sorted(rng.integers(0, 65, 2))
            rk, ck = rng.integers(1, 4, 2) if _trial % 2 else (1, 1)  # strided reads too
            np.testing.assert_array_equal(img[r0:r1:rk, c0:c1:ck], whole[r0:r1:rk, c0:c1:ck])
        np.testing.assert_array_equal(img[0:1, 63:64], whole[0:1, 63:64])
        np.testing.assert_array_equal(np.asarray(img), whole)
    off = NoiseModel(CLEAN, seed=3).frame(clean, k)
    np.testing.assert_array_equal(off[10:20, 5:40], clean[10:20, 5:40])



def test_the_first_region_read_is_computed_with_the_hint_in_one_block():
    k = Intrinsics.from_fovy(45, 64, 48)
    clean = _bumpy_depth()
    whole = NoiseModel(XtionNoise(), seed=5).apply(clean, k)
    blocks = []
    lazy = np.full_like(clean, np.nan)  # a clean image made where it is read: NaN elsewhere

    def ensure(r0, r1, c0, c1):
        blocks.append((r0, r1, c0, c1))
        lazy[r0:r1, c0:c1] = clean[r0:r1, c0:c1]

    img = NoiseModel(XtionNoise(), seed=5).frame(lazy, k, ensure=ensure, hint=(10, 30, 20, 50))
    np.testing.assert_array_equal(img[12:20, 8:30], whole[12:20, 8:30])
    assert blocks == [(9, 31, 7, 51)]  # the union, and the neighbours the incidence reads
    assert img.computed_fraction == 20 * 42 / 3072
    np.testing.assert_array_equal(img[25:30, 40:50], whole[25:30, 40:50])  # in the union
    assert len(blocks) == 1
    np.testing.assert_array_equal(img[0:48:2, 0:64:2], whole[::2, ::2])  # outside: computed
    assert blocks[1] == (0, 48, 0, 64)
    assert img.reads == [(12, 20, 8, 30), (25, 30, 40, 50), (0, 47, 0, 63)]
    strided = NoiseModel(XtionNoise(), seed=5).frame(clean, k, hint=(10, 30, 20, 50))
    strided[0:10:2, 0:10]  # a strided first read is computed alone, the hint not with it
    assert strided.computed_fraction == 5 * 10 / 3072
    np.asarray(strided)
    assert strided.reads[-1] == (0, 48, 0, 64)
    for bad in ((-1, 30, 20, 50), (10, 49, 20, 50), (10, 10, 20, 50), (10, 30, 50, 20)):
        with pytest.raises(ValueError, match=rf"^hint \({bad[0]}, {bad[1]}, {bad[2]}, {bad[3]}\) "
                                             r"must satisfy 0 <= row0 < row1 <= 48 and "
                                             r"0 <= col0 < col1 <= 64$"):
            NoiseModel(XtionNoise(), seed=5).frame(clean, k, hint=bad)

def test_later_frames_do_not_depend_on_what_was_read():
    k = Intrinsics.from_fovy(45, 64, 48)
    clean = _bumpy_depth()
    a, b = NoiseModel(XtionNoise(), seed=8), NoiseModel(XtionNoise(), seed=8)
    a.frame(clean, k)  # nothing read
    np.asarray(b.frame(clean, k))  # all read
    np.testing.assert_array_equal(np.asarray(a.frame(clean, k)), np.asarray(b.frame(clean, k)))


def test_noisy_depth_reads_like_a_read_only_array():
    k = Intrinsics.from_fovy(45, 64, 48)
    clean = _bumpy_depth()
    whole = NoiseModel(XtionNoise(), seed=1).apply(clean, k)
    img = NoiseModel(XtionNoise(), seed=1).frame(clean, k)
    assert (img.shape, img.ndim, img.dtype, img.size) == ((48, 64), 2, np.float32, 3072)
    block = img[4:12, -20:]
    assert img.computed_fraction == pytest.approx(8 * 20 / 3072)
    with pytest.raises(ValueError, match="read-only"):
        block[0, 0] = 1.0
    np.testing.assert_array_equal(img[1::2, ::3], whole[1::2, ::3])
    assert img.computed_fraction == pytest.approx((8 * 20 + 24 * 22 - 4 * 7) / 3072)
    np.testing.assert_array_equal(img[-1:, 3:9:2], whole[-1:, 3:9:2])
    np.testing.assert_array_equal(img[::2, 3], whole[::2, 3])  # any other index: whole image
    assert img.computed_fraction == 1.0
    np.testing.assert_array_equal(img[whole > 1.0], whole[whole > 1.0])
    assert not np.asarray(img).flags.writeable
    copy = np.array(img)
    copy[0, 0] = 7.0
    assert img[0:1, 0:1][0, 0] == whole[0, 0] and np.asarray(img, dtype=np.float64).dtype == float
    assert img[40:99, -5:0].shape == (8, 0)  # clipped like an array's slice
    assert repr(img) == "NoisyDepth(64x48, noise on)"


def test_backproject_at_most_max_points_keeps_what_thinning_the_whole_cloud_keeps():
    k = Intrinsics.from_fovy(45, 64, 48)
    depth = _bumpy_depth()
    rays = k.pixel_rays()
    for d, r in ((depth, rays), (depth[1::2, ::3], rays[1::2, ::3])):  # strided views too
        every = backproject(d, r)
        for cap in (1, 7, 100, len(every), 10**6):
            step = math.ceil(len(every) / cap) if len(every) > cap else 1
            np.testing.assert_array_equal(backproject(d, r, max_points=cap), every[::step])
    with pytest.raises(ValueError, match="^max_points must be >= 1, got 0$"):
        backproject(depth, rays, max_points=0)
