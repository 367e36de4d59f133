"""The compiled kernels of verification against the numpy code they replaced (kept in
tests/_raster_reference.py and tests/_icp_reference.py): the z-buffer (gen.zbuffer, behind
gen.raster.rasterise) and ICP's front-surface selection and iterations (detect.icp_steps, behind
detect.verification.icp_many) give the same pixels, faces, depths, normals and poses."""
from __future__ import annotations

import numpy as np
import pytest

from _icp_reference import _front, icp_many_numpy
from _raster_reference import key_order, nearest_per_key, rasterise_numpy
from detect import icp_steps, verification
from gen import raster, surface
from gen.rotations import rodrigues

K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1.0]])


def _meshes():
    import trimesh
    box = trimesh.creation.box(extents=(80.0, 60.0, 40.0))
    ball = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
    # an open mesh (no face planes: nothing culled) wound both ways
    cup = trimesh.creation.cylinder(radius=25.0, height=50.0, sections=24)
    open_v, open_f = np.asarray(cup.vertices), np.asarray(cup.faces)[:-24]
    open_f = np.where(np.arange(len(open_f))[:, None] % 2 == 0, open_f, open_f[:, ::-1])
    out = []
    for v, f in [(box.vertices, box.faces), (ball.vertices, ball.faces), (open_v, open_f)]:
        model = surface.sample_surface(np.asarray(v), np.asarray(f), spacing_mm=1.0)
        out.append(model)
    return out


def _poses(rng, n):
    """n poses: most in view at 400-900 mm, one partly outside the image, one crossing z = 1 mm,
    one behind the camera."""
    Rs = list(rodrigues(rng.normal(size=(n, 3))))
    ts = [np.array([rng.uniform(-150, 150), rng.uniform(-100, 100), rng.uniform(400, 900)]) for _ in range(n)]
    ts[1] = np.array([330.0, 0, 500])         # cut by the image's right edge
    ts[2] = np.array([0.0, 0, 10])            # corners at and behind z = 1 mm
    ts[3] = np.array([0.0, 0, -600])          # behind the camera
    return Rs, ts


@pytest.mark.parametrize("stride", [1, 2, 8])
def test_the_compiled_z_buffer_draws_what_the_numpy_one_drew(stride):
    """Same covered pixels, in the same order (image, then pixel); the same face at each, and where
    two faces tie in depth (both drew it), depths within 1e-6 mm; depths within 1e-9 mm and normals
    within 1e-9 elsewhere; with face planes (culled) and without; three meshes, one of them open."""
    rng = np.random.default_rng(4)
    models = _meshes()
    n = 12
    Rs, ts = _poses(rng, n)
    ms = [models[i % 3] for i in range(n)]
    Ks = K.copy()
    Ks[:2] /= stride
    shape = ((480 + stride - 1) // stride, (640 + stride - 1) // stride)
    for planes in (None, [m.coarse_planes for m in ms]):
        args = ([(m.coarse_vertices, m.coarse_faces) for m in ms], Rs, ts, Ks, shape, planes)
        want, got = rasterise_numpy(*args), raster.rasterise(*args)
        assert len(got.pixel) > 1000
        assert np.array_equal(want.image, got.image) and np.array_equal(want.pixel, got.pixel)
        same = want.face == got.face
        assert same.mean() > 0.999
        assert np.abs(want.depth - got.depth)[same].max() < 1e-9
        assert np.abs(want.depth - got.depth)[~same].max(initial=0) < 1e-6
        assert np.abs(want.normal - got.normal)[same].max() < 1e-9
    assert [m.coarse_planes is None for m in models] == [False, False, True]


def test_the_z_buffer_keeps_the_nearest_triangle_and_draws_nothing_for_nothing():
    """Two squares, the nearer drawn over the farther; no meshes and a mesh wholly behind the camera
    give no pixels; a face index out of range is refused, naming the count."""
    v = np.array([[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    fr = raster.rasterise([(v, f), (v, f)], [np.eye(3)] * 2, [[0, 0, 600], [0, 0, 500]], K, (480, 640))
    counts = np.bincount(fr.image, minlength=2)
    # a 100 mm square at 600 and 500 mm covers about (100 f / z)^2 pixels
    assert abs(counts[0] - (100 * 573.0 / 600) ** 2) < 0.02 * counts[0] and counts[1] > counts[0]
    # the square 100 mm behind (faces 0, 1) and the nearer one (faces 2, 3) in one image: the nearer is seen
    near = raster.rasterise([(np.concatenate([v + [0, 0, 100], v]), np.concatenate([f, f + 4]))], [np.eye(3)],
                            [[0, 0, 500]], K, (480, 640))
    assert len(near.face) == counts[1] and np.all(near.face >= 2) and np.allclose(near.depth, 500.0)
    assert np.allclose(near.normal, [0, 0, -1])
    # a corner that is not a number drops its triangle, not the mesh; NaN face planes cull (never drawn)
    bad = v.copy()
    bad[3] = np.nan
    half = raster.rasterise([(bad, f)], [np.eye(3)], [[0, 0, 500]], K, (480, 640))
    assert 0.45 * counts[1] < len(half.pixel) < 0.55 * counts[1] and np.all(half.face == 0)
    culled = raster.rasterise([(v, f)], [np.eye(3)], [[0, 0, 500]], K, (480, 640), [np.full((2, 4), np.nan)])
    assert len(culled.pixel) == 0
    # a skewed camera draws what the numpy rasteriser drew; a K with fx <= 0 is refused
    Ks = K.copy()
    Ks[0, 1] = 40.0
    a = raster.rasterise([(v, f)], [np.eye(3)], [[10, 5, 500]], Ks, (480, 640))
    b = rasterise_numpy([(v, f)], [np.eye(3)], [[10, 5, 500]], Ks, (480, 640))
    assert len(a.pixel) > 1000 and np.array_equal(a.pixel, b.pixel)
    with pytest.raises(ValueError, match="fx, fy > 0"):
        raster.rasterise([(v, f)], [np.eye(3)], [[0, 0, 500]], np.diag([-500.0, 500, 1]), (480, 640))
    assert len(raster.rasterise([], [], [], K, (480, 640)).pixel) == 0
    assert len(raster.rasterise([(v, f)], [np.eye(3)], [[0, 0, -500]], K, (480, 640)).pixel) == 0
    with pytest.raises(ValueError, match="4 vertices"):
        raster.rasterise([(v, f + 1)], [np.eye(3)], [[0, 0, 500]], K, (480, 640))


def test_the_reference_z_buffer_helpers_are_right():
    """The reference's nearest_per_key picks per key the smallest z (a two-key lexsort), ordered by
    key; its key_order sorts by key, then z."""
    rng = np.random.default_rng(3)
    key = rng.integers(0, 500, 4000)
    z = rng.random(4000) * 900 + 300
    order = np.lexsort((z, key))
    first = np.r_[True, key[order][1:] != key[order][:-1]]
    assert np.array_equal(nearest_per_key(key, z), order[first])
    assert np.array_equal(key_order(key, z), order)
    assert len(nearest_per_key(np.zeros(0, np.int64), np.zeros(0))) == 0


def test_the_compiled_front_selection_picks_what_the_numpy_one_picked():
    """Per hypothesis and 2 x 2 pixel block the nearest point inside the image, ordered by
    hypothesis then block, for points partly outside the image and behind the camera."""
    rng = np.random.default_rng(5)
    g = np.sort(rng.integers(0, 9, 30000))
    P = np.stack([rng.uniform(-400, 400, 30000), rng.uniform(-300, 300, 30000), rng.uniform(-50, 900, 30000)], 1)
    assert np.array_equal(icp_steps.front(P, g, K, 480, 640, 2), _front(P, g, K, 480, 640))
    assert len(icp_steps.front(np.zeros((0, 3)), np.zeros(0, np.int64), K, 480, 640, 2)) == 0


def _scene(models, rng):
    """A tilted table with the box and the ball on it, depth holes punched in."""
    rows = np.arange(480)[:, None].repeat(640, 1)
    scene = (650 + 0.4 * (rows - 240)).astype(np.float32)
    truth = [(rodrigues(np.radians(35) * np.array([1, 1, 0]) / np.sqrt(2)), np.array([10.0, -5, 600])),
             (np.eye(3), np.array([-120.0, 40, 560]))]
    for m, (R, t) in zip(models, truth):
        d, _ = raster.render(m, R, t, K, (480, 640))
        scene = np.where((d > 0) & (d < scene), d, scene).astype(np.float32)
    scene[rng.random(scene.shape) < 0.05] = 0
    return verification.prepare_frame(scene, K), truth


@pytest.mark.parametrize("conf", [{}, {"icp_revisit": 2, "icp_iterations": 7, "icp_normal_px": 2}])
def test_compiled_icp_moves_every_hypothesis_as_the_numpy_one_did(conf):
    """Poses within 1e-9 (rad, mm) and rms within 1e-9 mm of the numpy ICP, for hypotheses that
    converge, one that starts off the object, one that leaves the image (rms inf, where it stopped),
    with the selection revisited within the iterations or not."""
    rng = np.random.default_rng(6)
    box, ball, _ = _meshes()
    frame, truth = _scene([box, ball], rng)
    c = dict(verification.DEFAULTS, **conf)
    (Rb, tb), (Rs, ts) = truth
    models = [box, ball, box, box, ball]
    R0 = [rodrigues(np.radians(4) * np.array([0, 0, 1.0])) @ Rb, rodrigues(np.radians(6) * np.array([1.0, 0, 0])),
          Rb, Rb, np.eye(3)]
    t0 = [tb + [6, -5, 3], ts + [5, -4, 5], tb + [30, 0, 0], np.array([0.0, 0, -500]), np.array([900.0, 0, 600])]
    want = icp_many_numpy(models, R0, t0, frame, c)
    got = verification.icp_many(models, R0, t0, frame, c)
    for (Rw, tw, rw), (Rg, tg, rg) in zip(want, got):
        assert np.abs(Rw - Rg).max() < 1e-9 and np.abs(tw - tg).max() < 1e-9
        assert (np.isinf(rw) and np.isinf(rg)) or abs(rw - rg) < 1e-9
    assert np.linalg.norm(got[0][1] - tb) < 1.0 and got[1][2] < 1.0
    assert np.isinf(got[3][2]) and np.isinf(got[4][2])
    assert icp_steps.EDGE_MM == verification.EDGE_MM


def test_threads_split_the_work_without_changing_a_result():
    """The z-buffer's images and ICP's hypotheses drawn and aligned on 1, 2 or 5 threads
    (gen.threads) give identical fragments and poses; split covers every item once, in order."""
    from gen import threads
    assert threads.split([1, 1, 1, 1], 2) == [(0, 2), (2, 4)]
    for w, k in (([5, 0, 0, 1], 3), ([1, 2, 3, 4, 5, 6], 3), (np.ones(10), 4)):
        r = threads.split(w, k)
        assert 1 <= len(r) <= k and r[0][0] == 0 and r[-1][1] == len(w)
        assert all(a < b for a, b in r) and all(r[i][1] == r[i + 1][0] for i in range(len(r) - 1))
    assert threads.split([1, 2, 3, 4, 5, 6], 3) == [(0, 3), (3, 4), (4, 6)]
    assert threads.split([], 2) == [] and threads.split([3], 4) == [(0, 1)]
    rng = np.random.default_rng(7)
    models = _meshes()
    Rs, ts = _poses(rng, 9)
    ms = [models[i % 3] for i in range(9)]
    args = ([(m.coarse_vertices, m.coarse_faces) for m in ms], Rs, ts, K, (480, 640), [m.coarse_planes for m in ms])
    one = raster.rasterise(*args, threads=1)
    for n in (2, 5):
        many = raster.rasterise(*args, threads=n)
        assert all(np.array_equal(a, b) for a, b in zip(one, many))
    box, ball, _ = _meshes()
    frame, truth = _scene([box, ball], rng)
    (Rb, tb), (Rs_, ts_) = truth
    models = [box, ball, box, box, ball, box]
    R0 = [Rb, np.eye(3), Rb, Rb, np.eye(3), Rb]
    t0 = [tb + [6, -5, 3], ts_ + [5, -4, 5], tb + [30, 0, 0], np.array([0.0, 0, -500]), np.array([900.0, 0, 600]),
          tb + [-4, 2, 8]]
    ref = verification.icp_many(models, R0, t0, frame, dict(verification.DEFAULTS, threads=1))
    for n in (2, 5):
        got = verification.icp_many(models, R0, t0, frame, dict(verification.DEFAULTS, threads=n))
        for a, b in zip(ref, got):
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and (a[2] == b[2])


def test_compiled_scene_normals_equal_the_numpy_ones():
    """detect.verification.scene_normals (compiled) against the numpy version, bit for bit, at every
    pixel of a frame with depth holes and edges, for 1 and 3 px baselines, NaN where it was NaN."""
    from _icp_reference import scene_normals_numpy
    rng = np.random.default_rng(8)
    frame, _ = _scene(_meshes()[:2], rng)
    v, u = np.divmod(np.arange(480 * 640), 640)
    for px in (1, 3):
        want = scene_normals_numpy(frame.points, v, u, px)
        got = verification.scene_normals(frame.points, v, u, px)
        assert got.dtype == np.float32 and np.isnan(want).any()
        assert np.array_equal(want, got, equal_nan=True) and np.isnan(got).any(1).sum() == np.isnan(got).sum() / 3
    # pixels given as a scalar and an array broadcast, as numpy's did; unequal lengths are refused
    row = verification.scene_normals(frame.points, 240, np.arange(100, 140), 3)
    want = scene_normals_numpy(frame.points, np.full(40, 240), np.arange(100, 140), 3)
    assert row.shape == (40, 3) and np.array_equal(row, want, equal_nan=True)
    with pytest.raises(ValueError):
        verification.scene_normals(frame.points, np.arange(3), np.arange(40), 3)
