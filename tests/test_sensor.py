import json
import math

import numpy as np
import pytest
from scipy import ndimage

from gen import sensor

K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])  # LM-O
H, W = 480, 640
XR = ((np.arange(W) - K[0, 2]) / K[0, 0])[None, :] * np.ones((H, 1))
YR = ((np.arange(H) - K[1, 2]) / K[1, 1])[:, None] * np.ones((1, W))
ALL_OFF = {k: {"enabled": False} for k, v in sensor.DEPTH_DEFAULTS.items() if isinstance(v, dict)}


def only(name, **extra):
    p = {k: dict(v) for k, v in ALL_OFF.items()}
    p[name] = {"enabled": True, **extra}
    return p


def plane(z0, tilt_deg):
    """Plane through (0, 0, z0) turned by tilt about the camera y axis: depth and true angle theta."""
    a = math.radians(tilt_deg)
    n = np.array([math.sin(a), 0.0, math.cos(a)])
    den = n[0] * XR + n[2]
    s = np.where(den > 1e-6, z0 * n[2] / np.where(den > 1e-6, den, 1), 0.0)
    theta = np.arccos(np.clip(np.abs(den) / np.sqrt(XR ** 2 + YR ** 2 + 1), 0, 1))
    return s, theta


BOX = dict(z=700.0, x=(-60.0, 60.0), y=(-50.0, 50.0))


def scene(z0=900.0, tilt=30.0):
    """Tilted plane with a fronto-parallel box face in front. Returns depth float32, box mask."""
    d, theta = plane(z0, tilt)
    bx, by = XR * BOX["z"], YR * BOX["z"]
    box = (bx >= BOX["x"][0]) & (bx <= BOX["x"][1]) & (by >= BOX["y"][0]) & (by <= BOX["y"][1]) & (d > BOX["z"])
    d = np.where(box, BOX["z"], d)
    theta = np.where(box, np.arccos(1 / np.sqrt(XR ** 2 + YR ** 2 + 1)), theta)
    return d.astype(np.float32), box, theta


def test_all_off_is_bit_exact_and_seed_is_deterministic():
    z, _, _ = scene()
    for p in ({"enabled": False}, ALL_OFF):
        out = sensor.apply_depth(z, K, np.random.default_rng(0), p)
        assert out.dtype == np.float32 and out.tobytes() == z.tobytes()
    a = sensor.apply_depth(z, K, np.random.default_rng(5))
    b = sensor.apply_depth(z, K, np.random.default_rng(5))
    c = sensor.apply_depth(z, K, np.random.default_rng(6))
    assert a.tobytes() == b.tobytes() and a.tobytes() != c.tobytes()


def test_axial_noise_grows_with_distance_as_modelled():
    stds = []
    for z0 in (700.0, 1500.0):
        z, theta = plane(z0, 20.0)
        z = z.astype(np.float32)
        out = sensor.apply_depth(z, K, np.random.default_rng(1))
        win = (slice(140, 340), slice(220, 420))
        ok = out[win] > 0
        r = (out[win] - z[win])[ok]
        want = float(np.sqrt(np.mean(sensor.axial_sigma_mm(z[win], theta[win]) ** 2)))
        assert abs(r.mean()) < 0.1 * want
        assert r.std() == pytest.approx(want, rel=0.12), (z0, r.std(), want)  # quantisation included
        stds.append(r.std())
    model = sensor.axial_sigma_mm(1500.0, math.radians(20)) / sensor.axial_sigma_mm(700.0, math.radians(20))
    assert stds[1] / stds[0] == pytest.approx(model, rel=0.15)


def test_noise_stays_within_the_stated_bound_on_smooth_surfaces():
    z, box, _ = scene()
    out = sensor.apply_depth(z, K, np.random.default_rng(2))
    shadow = sensor.projector_shadow(z, K[0, 0])
    labels = np.where(box, 1, 0) + np.where(shadow, 2, 0)
    edge = np.zeros_like(box)
    edge[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    edge[1:] |= labels[1:] != labels[:-1]
    interior = ~ndimage.binary_dilation(edge, iterations=5) & ~shadow
    interior[:5], interior[-5:], interior[:, :5], interior[:, -5:] = False, False, False, False
    sel = interior & (out > 0)
    assert sel.sum() > 0.8 * H * W
    err = np.abs(out - z)[sel]
    bound = sensor.depth_noise_bound(z[sel], K[0, 0])
    assert np.all(err <= bound), float((err / bound).max())
    assert np.quantile(err / bound, 0.999) > 0.1  # the bound is not vacuous (~0.2 at these angles)
    assert (out == 0).mean() < 0.05


def test_shadow_band_matches_a_ray_cast_from_the_projector():
    z, box, _ = scene()
    out = sensor.apply_depth(z, K, np.random.default_rng(3), only("shadow"))
    got = (out == 0) & (z > 0)
    # ray-cast: segment from the plane point P to the projector C = (75, 0, 0) crossing the box face
    P = np.stack([XR * z, YR * z, z.astype(np.float64)], -1)
    t = 1 - BOX["z"] / P[..., 2]
    X = P + t[..., None] * (np.array([75.0, 0, 0]) - P)
    want = (~box) & (P[..., 2] > BOX["z"]) & (X[..., 0] >= BOX["x"][0]) & (X[..., 0] <= BOX["x"][1]) \
        & (X[..., 1] >= BOX["y"][0]) & (X[..., 1] <= BOX["y"][1])
    assert want.sum() > 1000 and got.sum() > 1000
    near = ndimage.binary_dilation(want ^ ndimage.binary_erosion(want, structure=np.ones((1, 3))), structure=np.ones((1, 5)))
    assert np.all((got == want) | near)
    cols = np.nonzero(box.any(0))[0]
    assert not got[:, cols[-1] + 1:].any()  # nothing on the side away from the projector
    assert got[:, :cols[0]].sum() == got.sum()  # the whole band lies left of the box (projector at +x)
    mirrored = sensor.apply_depth(z, K, np.random.default_rng(3), only("shadow", projector_side=-1))
    mirrored = (mirrored == 0) & (z > 0)
    assert mirrored[:, cols[-1] + 1:].sum() > 300 and not mirrored[:, :cols[0]].any()


def test_grazing_angles_are_dropped():
    z, theta = plane(800.0, 70.0)
    z = z.astype(np.float32)
    est, _, _ = sensor.surface_angle(z, K)
    inner = (z > 0) & (np.abs(np.degrees(est - theta)) < 0.5)
    assert inner.mean() > 0.8  # the finite-difference normals agree with the analytic ones
    out = sensor.apply_depth(z, K, np.random.default_rng(4), only("grazing"))
    deg = np.degrees(theta)
    assert np.all(out[(deg > 81) & (z > 0)] == 0) and ((deg > 81) & (z > 0)).sum() > 5000
    assert np.all(out[(deg < 74) & (z > 0)] > 0)
    full = sensor.apply_depth(z, K, np.random.default_rng(4))
    assert (full[(deg > 81) & (z > 0)] == 0).mean() > 0.98


def test_lateral_noise_frays_the_box_edge():
    z, box, _ = scene()
    out = sensor.apply_depth(z, K, np.random.default_rng(5), only("lateral"))
    rows = np.nonzero(box.any(1))[0][5:-5]
    right = np.nonzero(box.any(0))[0][-1]
    band = (slice(rows[0], rows[-1]), slice(right - 2, right + 3))
    changed = (np.abs(out - z) > 20)[band]
    assert 0.05 < changed.mean() < 0.6
    edge = ndimage.binary_dilation(box, iterations=8) & ~ndimage.binary_erosion(box, iterations=8)
    flat = ~edge & ~sensor.projector_shadow(z, K[0, 0])
    assert np.array_equal(out[flat], z[flat])  # smooth surfaces keep their own value


def test_quantisation_steps_are_kinect_disparities():
    z = (1200 + 300 * XR + 200 * YR).astype(np.float32)
    out = sensor.apply_depth(z, K, np.random.default_rng(6), only("quantize"))
    v = out[z > 0]
    k = 75.0 * K[0, 0] * 8 / v.astype(np.float64)
    assert np.abs(k - np.rint(k)).max() < 1e-3
    assert len(np.unique(v)) < 0.01 * len(np.unique(z[z > 0]))
    half = 0.51 * sensor.quantization_step_mm(z[z > 0], K[0, 0])
    assert np.all(np.abs(v - z[z > 0]) <= half)


def test_range_and_dropout():
    z = np.full((40, 50), 1000.0, np.float32)
    z[:10] = 300.0
    z[10:20] = 5000.0
    Ks = np.array([[60.0, 0, 25], [0, 60.0, 20], [0, 0, 1]])
    out = sensor.apply_depth(z, Ks, np.random.default_rng(7), only("range"))
    assert np.all(out[:20] == 0) and np.array_equal(out[20:], z[20:])
    big = np.full((200, 200), 1000.0, np.float32)
    out = sensor.apply_depth(big, Ks, np.random.default_rng(7), only("dropout", prob=0.1))
    assert (out == 0).mean() == pytest.approx(0.1, abs=0.01)


def test_parameters_resolve_and_serialise():
    r = sensor.resolved({"axial": {"scale": 2.0}}, {"blur": {"enabled": False}})
    assert r["depth"]["axial"] == {**sensor.DEPTH_DEFAULTS["axial"], "scale": 2.0}
    assert r["color"]["blur"]["enabled"] is False and r["color"]["noise"] == sensor.COLOR_DEFAULTS["noise"]
    assert json.loads(json.dumps(r)) == r
    assert sensor.resolve_depth(r["depth"]) == r["depth"]
    with pytest.raises(ValueError, match="unknown depth sensor setting 'axial.sigma'"):
        sensor.resolve_depth({"axial": {"sigma": 1}})
    assert sensor.DEPTH_DEFAULTS["axial"]["scale"] == 1.0  # defaults untouched


def test_axial_sigma_units():
    # Nguyen et al. in metres: 0.0012 + 0.0019 (z - 0.4)^2 at small angles; here in mm
    assert float(sensor.axial_sigma_mm(1000.0, 0.0)) == pytest.approx(1000 * (0.0012 + 0.0019 * 0.36), rel=1e-5)
    assert float(sensor.lateral_sigma_px(0.0)) == pytest.approx(0.8)
    th = math.radians(60)
    assert float(sensor.axial_sigma_mm(2000.0, th)) == pytest.approx(
        1000 * (0.0012 + 0.0019 * 1.6 ** 2 + 0.0001 / math.sqrt(2) * th ** 2 / (math.pi / 2 - th) ** 2), rel=1e-5)


# --------------------------------------------------------------------------- colour
COLOR_OFF = {k: {"enabled": False} for k, v in sensor.COLOR_DEFAULTS.items() if isinstance(v, dict)}


def test_colour_all_off_returns_the_input():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (30, 40, 3)).astype(np.uint8)
    for p in ({"enabled": False}, COLOR_OFF):
        assert np.array_equal(sensor.apply_color(img, rng, p), img)
    f = rng.random((30, 40, 3)).astype(np.float32)
    assert np.array_equal(sensor.apply_color(f, rng, {"enabled": False}), np.rint(f * 255).astype(np.uint8))


def test_colour_noise_blur_and_gains():
    flat = np.full((200, 200, 3), 100, np.uint8)
    p = {**COLOR_OFF, "noise": {"enabled": True, "a": 0.05, "b": 2.0}}
    out = sensor.apply_color(flat, np.random.default_rng(1), p).astype(np.float64)
    assert out.std() == pytest.approx(math.sqrt(0.05 * 100 + 2.0), rel=0.05)  # rounding adds 1/12 DN^2
    assert out.mean() == pytest.approx(100, abs=0.1)
    img = np.random.default_rng(2).random((40, 50, 3)).astype(np.float32) * 255
    ours = sensor.gaussian_blur(img, 0.7)
    ref = ndimage.gaussian_filter(img, (0.7, 0.7, 0), mode="nearest", truncate=3 / 0.7)  # radius ceil(3 sigma)
    np.testing.assert_allclose(ours, ref, atol=1e-3)
    p = {**COLOR_OFF, "white_balance": {"enabled": True, "gains": [1.1, 1.0, 0.9], "jitter": 0.0}}
    assert sensor.apply_color(flat, np.random.default_rng(3), p)[0, 0].tolist() == [110, 100, 90]
    p = {**COLOR_OFF, "vignetting": {"enabled": True, "strength": 0.2}}
    v = sensor.apply_color(flat, np.random.default_rng(3), p)
    assert v[0, 0, 0] == 80 and v[100, 100, 0] == 100
    a = sensor.apply_color(img / 255, np.random.default_rng(9))
    assert a.dtype == np.uint8 and a.tobytes() == sensor.apply_color(img / 255, np.random.default_rng(9)).tobytes()
