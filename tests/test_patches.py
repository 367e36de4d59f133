"""Patch extraction (codebook/patches.py) and local votes (codebook/votes.py).

Scenes are generated analytically in numpy: textured planes and a ray-cast box.
"""
import numpy as np
import pytest

from codebook.patches import (PATCH_SIZE, centre_points, extract_patches, foreground_centres,
                              grid_centres)
from codebook.votes import global_votes, matrix_from_quat, quat_from_matrix, view_votes

W, H = 640, 480
K = np.array([[572.0, 0.0, 320.0], [0.0, 572.0, 240.0], [0.0, 0.0, 1.0]])


def rays(K, w=W, h=H):
    """(H, W, 3) camera rays with z = 1 through every pixel centre."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)


def texture(a, b):
    """Smooth colour pattern in metric plane coordinates a, b (mm) -> (..., 3) in [0, 1]."""
    return np.stack([0.5 + 0.35 * np.sin(2 * np.pi * a / 70.0),
                     0.5 + 0.35 * np.cos(2 * np.pi * b / 55.0),
                     0.5 + 0.2 * np.sin(2 * np.pi * (a + b) / 90.0)], -1)


def plane_view(distance, tilt_deg=0.0, K=K):
    """A textured plane through (0, 0, distance), rotated by tilt about the camera y axis.

    Returns rgb (H, W, 3) float32 in [0, 1], depth (H, W) float32 mm, and a function
    mapping plane coordinates (a, b) in mm to pixel coordinates.
    """
    th = np.radians(tilt_deg)
    e1 = np.array([np.cos(th), 0.0, -np.sin(th)])   # in-plane axes
    e2 = np.array([0.0, 1.0, 0.0])
    n = np.cross(e1, e2)
    p0 = np.array([0.0, 0.0, distance])
    r = rays(K)
    z = (n @ p0) / (r @ n)
    P = r * z[..., None]
    a, b = (P - p0) @ e1, (P - p0) @ e2
    to_px = lambda ab: (lambda X: (X @ K.T)[:, :2] / (X @ K.T)[:, 2:])(p0 + ab[:, :1] * e1 + ab[:, 1:] * e2)
    return texture(a, b).astype(np.float32), z.astype(np.float32), to_px


# --- scale invariance ------------------------------------------------------------------

@pytest.mark.parametrize("tilt", [0.0, 30.0])
def test_same_surface_at_400_and_800_mm_gives_the_same_patches(tilt):
    ab = np.array([[0.0, 0.0], [25.0, -20.0], [-30.0, 15.0], [40.0, 30.0], [-35.0, -25.0]])
    patches = []
    for dist in (400.0, 800.0):
        rgb, depth, to_px = plane_view(dist, tilt)
        p, kept = extract_patches(rgb, depth, K, to_px(ab))
        assert len(kept) == len(ab)
        patches.append(p)
    near, far = patches
    assert near.shape == (len(ab), 4, 32, 32) and near.dtype == np.float32
    assert np.abs(near - far).mean() < 0.1
    assert np.abs(near[:, 3] - far[:, 3]).mean() < 0.02
    assert near[:, :3].std() > 0.1  # the texture is really there


def test_patch_covers_the_metric_window_with_fx_and_fy():
    # Colour ramps linear in metric X (red) and Y (green): bilinear sampling is exact,
    # so each sample must sit at its metric cell centre. fx != fy tests both axes.
    Kxy = np.array([[600.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    z0 = 700.0
    r = rays(Kxy)
    X, Y = r[..., 0] * z0, r[..., 1] * z0
    rgb = np.stack([0.5 + X / 1000.0, 0.5 + Y / 1000.0, np.full_like(X, 0.25)], -1).astype(np.float32)
    depth = np.full((H, W), z0, np.float32)
    centres = np.array([[320, 240], [300, 200], [350.5, 260.25]])
    p, kept = extract_patches(rgb, depth, Kxy, centres, metric_size_mm=50.0)
    g = ((np.arange(32) + 0.5) / 32 - 0.5) * 50.0
    for i, (u, v) in enumerate(centres):
        Xc, Yc = (u - 320) * z0 / 600.0, (v - 240) * z0 / 500.0
        want_r = 2 * (0.5 + (Xc + g[None, :]) / 1000.0) - 1
        want_g = 2 * (0.5 + (Yc + g[:, None]) / 1000.0) - 1
        np.testing.assert_allclose(p[i, 0], np.broadcast_to(want_r, (32, 32)), atol=1e-4)
        np.testing.assert_allclose(p[i, 1], np.broadcast_to(want_g, (32, 32)), atol=1e-4)
        np.testing.assert_allclose(p[i, 2], -0.5, atol=1e-5)
        np.testing.assert_allclose(p[i, 3], 0.0, atol=1e-5)


def test_depth_is_demeaned_clamped_and_holes_are_far():
    depth = np.full((H, W), 600.0, np.float32)
    depth[:, 330:] = 620.0             # a 20 mm step right of the centre: +0.4
    depth[:225, :] = 900.0             # far background above: clamped to +1
    depth[255:, :] = 300.0             # near occluder below: clamped to -1
    depth[238:243, 300:305] = 0.0      # a hole left of the centre, not at it
    rgb = np.full((H, W, 3), 128, np.uint8)
    p, kept = extract_patches(rgb, depth, K, np.array([[320, 240]]))
    d = p[0, 3]
    s = 50.0 / 600.0 * 572.0 / 32      # pixels per sample
    col = lambda u: int((u - 320) / s + 16)
    row = lambda v: int((v - 240) / s + 16)
    assert d[16, col(326)] == pytest.approx(0.0, abs=1e-5)
    assert d[16, col(334)] == pytest.approx(0.4, abs=1e-5)
    assert d[row(219), 16] == 1.0 and d[row(261), 16] == -1.0
    assert d[row(240.5), col(302.5)] == pytest.approx(1.0, abs=1e-5)   # inside the hole
    assert d.min() >= -1.0 and d.max() <= 1.0
    np.testing.assert_allclose(p[0, :3], 2 * 128 / 255 - 1, atol=1e-6)


def test_uint8_and_float_colour_agree_and_bad_range_raises():
    rng = np.random.default_rng(0)
    rgb8 = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), 500.0, np.float32)
    c = np.array([[100, 100], [500, 300]])
    a, _ = extract_patches(rgb8, depth, K, c)
    b, _ = extract_patches(rgb8.astype(np.float32) / 255, depth, K, c)
    np.testing.assert_allclose(a, b, atol=1e-6)
    with pytest.raises(ValueError, match="rgb.*0, 1"):
        extract_patches(rgb8.astype(np.float32), depth, K, c)


# --- validation ------------------------------------------------------------------------

def test_shape_errors_name_the_argument():
    rgb = np.zeros((H, W, 3), np.float32)
    depth = np.full((H, W), 500.0, np.float32)
    c = np.array([[10, 10]])
    with pytest.raises(ValueError, match="rgb"):
        extract_patches(rgb[:, :, :2], depth, K, c)
    with pytest.raises(ValueError, match="rgb"):
        extract_patches(rgb[:100], depth, K, c)
    with pytest.raises(ValueError, match="depth"):
        extract_patches(rgb, depth[..., None], K, c)
    with pytest.raises(ValueError, match="centres"):
        extract_patches(rgb, depth, K, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="K"):
        extract_patches(rgb, depth, K[:2], c)
    with pytest.raises(ValueError, match="rgb.*dtype"):
        extract_patches(rgb.astype(np.int32), depth, K, c)
    with pytest.raises(ValueError, match="depth.*dtype"):
        extract_patches(rgb, depth.astype(str), K, c)
    with pytest.raises(ValueError, match="mask"):
        foreground_centres(np.zeros((2, 3, 4), bool), 2)


def test_depth_in_metres_is_refused():
    rgb = np.zeros((H, W, 3), np.float32)
    depth = np.full((H, W), 0.6, np.float32)
    with pytest.raises(ValueError, match="metres"):
        extract_patches(rgb, depth, K, np.array([[10, 10]]))
    with pytest.raises(ValueError, match="metres"):
        grid_centres(depth)


def test_centres_without_depth_are_skipped():
    rgb, depth, _ = plane_view(500.0)
    depth[100, 200] = 0.0
    depth[300, 400] = np.nan                 # NaN counts as no depth
    c = np.array([[10, 10], [200, 100], [50, 60], [400, 300], [700, 10], [-3, 5], [320, 240]])
    p, kept = extract_patches(rgb, depth, K, c)
    np.testing.assert_array_equal(kept, [0, 2, 6])
    assert p.shape == (3, 4, PATCH_SIZE, PATCH_SIZE)
    ref, _ = extract_patches(rgb, depth, K, c[kept])
    np.testing.assert_array_equal(p, ref)
    pts, kept2 = centre_points(depth, K, c)
    np.testing.assert_array_equal(kept2, kept)
    empty, none = extract_patches(rgb, depth, K, np.array([[200, 100]]))
    assert empty.shape == (0, 4, 32, 32) and none.shape == (0,)


def test_grid_and_foreground_centres():
    depth = np.full((H, W), 500.0, np.float32)
    depth[:, :320] = 0.0
    c = grid_centres(depth, step=8)
    assert c.dtype == np.int64 and c.shape == (60 * 40, 2)
    assert np.all(c % 8 == 4) and np.all(depth[c[:, 1], c[:, 0]] > 0)
    mask = np.zeros((H, W), bool)
    mask[100:120, 200:230] = True
    f = foreground_centres(mask, step=4)
    assert len(f) == 5 * 7 + 1 * 0 and np.all(mask[f[:, 1], f[:, 0]])
    assert len(foreground_centres(mask, step=1)) == mask.sum()
    with pytest.raises(ValueError, match="step"):
        grid_centres(depth, step=0)


def test_a_frame_of_patches_is_vectorised_and_fast():
    import time
    rgb, depth, _ = plane_view(600.0, 20.0)
    c = grid_centres(depth, 8)
    extract_patches(rgb, depth, K, c[:10])
    t = time.perf_counter()
    p, kept = extract_patches(rgb, depth, K, c)
    assert len(kept) == 4800 and p.shape == (4800, 4, 32, 32)
    assert time.perf_counter() - t < 2.0   # generous: ~50 ms on 2 cores


# --- local votes on a ray-cast box ------------------------------------------------------

def rot(ax, ay, az):
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def render_box(R, t, lo, hi, K=K):
    """Ray-cast an axis-aligned model box [lo, hi] (mm) at pose (R, t).

    Returns depth (H, W) float32 mm (0 = background), object coordinates (H, W, 3)
    float32 mm (NaN = background) and the mask.
    """
    r = rays(K).reshape(-1, 3)
    o = -R.T @ t                        # camera centre in the model frame
    d = r @ R                           # ray directions in the model frame (rows: R^T r)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tnear = np.nanmax(np.minimum(t1, t2), axis=1)
    tfar = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tnear <= tfar) & (tnear > 0)
    z = np.where(hit, tnear, 0.0)       # rays have camera z = 1, so the parameter is depth
    X = np.where(hit[:, None], o + z[:, None] * d, np.nan)
    return z.reshape(H, W).astype(np.float32), X.reshape(H, W, 3).astype(np.float32), hit.reshape(H, W)


@pytest.fixture(scope="module")
def box_view():
    R = rot(0.4, -0.7, 0.3)
    t = np.array([30.0, -20.0, 650.0])
    lo, hi = np.array([-40.0, -25.0, -10.0]), np.array([50.0, 35.0, 30.0])  # origin off-centre
    depth, X, mask = render_box(R, t, lo, hi)
    return R, t, lo, hi, depth, X, mask


def test_votes_of_every_view_patch_point_to_the_centroid(box_view):
    R, t, lo, hi, depth, X, mask = box_view
    c = foreground_centres(mask, step=3)
    assert len(c) > 300
    v = view_votes(depth, K, R, t, c, obj_coords=X)
    assert len(v.kept) == len(c)
    np.testing.assert_allclose(v.points + v.offsets, np.broadcast_to(t, v.points.shape), atol=1e-6)
    np.testing.assert_allclose(matrix_from_quat(v.quaternions), np.broadcast_to(R, (len(c), 3, 3)), atol=1e-9)
    # With an explicit model centre the votes point to R @ centre + t.
    mc = (lo + hi) / 2
    v2 = view_votes(depth, K, R, t, c, obj_coords=X, model_centre=mc)
    np.testing.assert_allclose(v2.points + v2.offsets, np.broadcast_to(R @ mc + t, v.points.shape), atol=1e-6)
    # A scene patch at the same 3D point, matched to these entries, votes for the pose.
    cen, q = global_votes(v.points, v.offsets, v.quaternions)
    np.testing.assert_allclose(cen, np.broadcast_to(t, cen.shape), atol=1e-6)
    cen3, q3 = global_votes(v.points[:5], np.repeat(v.offsets[:5, None], 3, 1), np.repeat(v.quaternions[:5, None], 3, 1))
    assert cen3.shape == (5, 3, 3) and q3.shape == (5, 3, 4)
    np.testing.assert_allclose(cen3, np.broadcast_to(t, cen3.shape), atol=1e-6)


def test_view_votes_skip_background_and_check_units(box_view):
    R, t, lo, hi, depth, X, mask = box_view
    c = np.array([[0, 0], [int(np.flatnonzero(mask.any(0))[5]), int(np.flatnonzero(mask[:, np.flatnonzero(mask.any(0))[5]])[0])]])
    v = view_votes(depth, K, R, t, c, obj_coords=X)
    np.testing.assert_array_equal(v.kept, [1])
    with pytest.raises(ValueError, match="obj_coords disagree"):
        view_votes(depth, K, R, t / 1000.0, foreground_centres(mask, 5), obj_coords=X)
    with pytest.raises(ValueError, match="R"):
        view_votes(depth, K, 2 * R, t, c)


def test_quaternion_round_trip_including_half_turns():
    rng = np.random.default_rng(1)
    Rs = [rot(*rng.uniform(-np.pi, np.pi, 3)) for _ in range(50)]
    Rs += [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]), np.eye(3)]
    Rs = np.array(Rs)
    q = quat_from_matrix(Rs)
    assert q.shape == (len(Rs), 4) and np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(matrix_from_quat(q), Rs, atol=1e-12)


def test_scene_votes_with_the_view_rotation_hit_the_scene_pose(box_view):
    # The scene shows the box with the view's rotation at another translation. Match
    # each scene patch to the view entry on the nearest model point (a perfect feature
    # match): the vote misses the scene centroid by no more than the two model points differ.
    from scipy.spatial import cKDTree
    R, t, lo, hi, depth, X, mask = box_view
    vc = foreground_centres(mask, step=1)
    v = view_votes(depth, K, R, t, vc, obj_coords=X)
    Xv = X[vc[v.kept, 1], vc[v.kept, 0]]
    t2 = np.array([-60.0, 45.0, 820.0])
    depth2, X2, mask2 = render_box(R, t2, lo, hi)
    sc = grid_centres(depth2, step=4)
    s, kept = centre_points(depth2, K, sc)
    Xs = X2[sc[kept, 1], sc[kept, 0]]
    dist, j = cKDTree(Xv).query(Xs)
    assert len(kept) > 50 and dist.max() < 3.0
    cen, q = global_votes(s, v.offsets[j], v.quaternions[j])
    err = np.linalg.norm(cen - t2, axis=1)
    assert np.all(err <= dist + 1e-3)
    np.testing.assert_allclose(matrix_from_quat(q), np.broadcast_to(R, (len(kept), 3, 3)), atol=1e-9)


def test_chunked_extraction_equals_one_call(monkeypatch):
    import codebook.patches as cp
    rgb, depth, _ = plane_view(500.0, 25.0)
    c = grid_centres(depth, 16)
    whole, k1 = extract_patches(rgb, depth, K, c)
    monkeypatch.setattr(cp, "_CHUNK", 97)
    parts, k2 = extract_patches(rgb, depth, K, c)
    np.testing.assert_array_equal(k1, k2)
    np.testing.assert_array_equal(whole, parts)


def test_an_inplane_turned_cut_is_the_plain_cut_of_the_turned_image():
    """inplane_deg=90 at pixel p is the plain patch of the image turned by a camera roll of +90
    degrees (x_cam' = Rz(90) x_cam: np.rot90(k=-1) with the principal point at the image centre),
    at p's image there, to float32 rounding; 0 is the plain cut bit for bit; -90 is not the same
    patch (the sign matters); per-centre angles give each centre's own cut."""
    rng = np.random.default_rng(3)
    n = 129
    c = (n - 1) / 2
    K2 = np.array([[500.0, 0, c], [0, 500.0, c], [0, 0, 1]])
    yy, xx = np.mgrid[0:n, 0:n] / n
    rgb = np.stack([0.5 + 0.4 * np.sin(6 * xx + 3 * yy + k) * np.cos(4 * yy - k) for k in range(3)], -1)
    depth = (600 + 40 * np.sin(5 * xx) * np.cos(7 * yy) + rng.normal(0, 0.0, (n, n))).astype(np.float32)
    rgb = rgb.astype(np.float32)
    p = np.array([[70.0, 50.0], [64.0, 64.0], [40.0, 80.0]])
    q = np.stack([c - (p[:, 1] - c), c + (p[:, 0] - c)], 1)   # (du, dv) -> (-dv, du)
    turned, _ = extract_patches(rgb, depth, K2, p, inplane_deg=90.0)
    plain_there, _ = extract_patches(np.rot90(rgb, -1).copy(), np.rot90(depth, -1).copy(), K2, q)
    assert np.abs(turned - plain_there).max() < 1e-4
    other, _ = extract_patches(rgb, depth, K2, p, inplane_deg=-90.0)
    assert np.abs(other - plain_there).max() > 0.1
    zero, _ = extract_patches(rgb, depth, K2, p, inplane_deg=0.0)
    assert np.array_equal(zero, extract_patches(rgb, depth, K2, p)[0])
    mixed, _ = extract_patches(rgb, depth, K2, p, inplane_deg=np.array([90.0, 0.0, -90.0]))
    assert np.abs(mixed[0] - turned[0]).max() < 1e-6 and np.abs(mixed[1] - zero[1]).max() < 1e-6
    assert np.abs(mixed[2] - other[2]).max() < 1e-6
    with pytest.raises(ValueError, match="inplane_deg"):
        extract_patches(rgb, depth, K2, p, inplane_deg=np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ValueError, match="inplane_deg"):
        extract_patches(rgb, depth, K2, p, inplane_deg=np.zeros(2))
