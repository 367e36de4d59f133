import numpy as np
import pytest

from gen import conventions as cv
from gen.rotations import rodrigues
from gen.viewsampling import icosahedron, inplane, look_at, sample_views

K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("level,n", [(0, 12), (1, 42), (2, 162), (3, 642)])
def test_icosahedron_counts_and_unit_norm(level, n):
    v, f = icosahedron(level)
    assert v.shape == (n, 3)
    assert f.shape == (20 * 4 ** level, 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
    # refined icosahedra keep the coarser vertices first
    if level:
        np.testing.assert_array_equal(icosahedron(level - 1)[0], v[: len(icosahedron(level - 1)[0])])


def test_icosahedron_is_evenly_spread():
    v, _ = icosahedron(2)
    d = np.linalg.norm(v[:, None] - v[None], axis=2) + np.eye(len(v)) * 9
    nn = d.min(1)
    assert nn.max() / nn.min() < 1.3


def test_views_look_at_centre_with_orthonormal_rotations():
    centre = np.array([5.0, -3.0, 12.0])
    s = sample_views(level=1, radii=[400.0, 900.0], inplane_deg=[0, 30], centre=centre)
    assert len(s["R"]) == 42 * 2 * 2
    for R, t, r in zip(s["R"], s["t"], s["radius"]):
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        c = R @ centre + t  # the centre in camera coordinates lies on the optical axis
        np.testing.assert_allclose(c[:2], 0.0, atol=1e-9)
        assert c[2] == pytest.approx(r)


def test_hemisphere_keeps_upper_views_and_image_up_is_model_up():
    s = sample_views(level=2, hemisphere=True)
    assert (s["direction"][:, 2] >= -1e-9).all() and len(s["R"]) < 162
    R, t = look_at(np.array([800.0, 0, 0]))
    # model +z projects upwards in the image (smaller row)
    uv = cv.project(np.array([[0, 0, 0], [0, 0, 50.0]]), K, R, t)
    assert uv[1, 1] < uv[0, 1]


def test_inplane_rotation_turns_image():
    R, t = look_at(np.array([0, -800.0, 0]))
    R2 = inplane(R, 90)
    p = np.array([[0.0, 0, 100.0]])
    a = (R @ p.T).ravel() + 0
    b = (R2 @ p.T).ravel()
    np.testing.assert_allclose(b[:2], [-a[1], a[0]], atol=1e-9)


def test_blender_camera_round_trip_and_object_matrix_agree():
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        t = rng.normal(size=3) * 100 + [0, 0, 800]
        M = cv.blender_camera_from_pose(R, t)
        R2, t2 = cv.pose_from_blender_camera(M)
        np.testing.assert_allclose(R2, R, atol=1e-12)
        np.testing.assert_allclose(t2, t, atol=1e-9)
        # a model point in front of the camera: Blender camera space (object matrix) = flipped OpenCV
        X = rng.normal(size=3) * 50
        xb = (cv.blender_object_matrix(R, t) @ np.append(X, 1))[:3]
        xcv = R @ X + t
        np.testing.assert_allclose(xb, xcv * [1, -1, -1], atol=1e-9)
        xw = np.linalg.inv(M) @ np.append(X, 1)
        np.testing.assert_allclose(xw[:3], xb, atol=1e-9)


def test_blender_intrinsics_pixel_centre_convention():
    b = cv.blender_intrinsics(K, 640, 480)
    assert b["lens"] == pytest.approx(572.4114 * 36 / 640)
    assert b["y_scale"] == pytest.approx(573.57043 / 572.4114)
    # principal point at the exact image centre (cx = 319.5 in OpenCV) needs no shift
    Kc = K.copy()
    Kc[0, 2], Kc[1, 2] = 319.5, 239.5
    bc = cv.blender_intrinsics(Kc, 640, 480)
    assert bc["shift_x"] == pytest.approx(0.0) and bc["shift_y"] == pytest.approx(0.0)


@pytest.mark.parametrize("bad,msg", [
    (np.eye(2), "expected shape (3, 3)"),
    ([[500, 0, 320], [0, -500, 240], [0, 0, 1]], "focal lengths must be positive"),
    ([[500, 3, 320], [0, 500, 240], [0, 0, 1]], "no skew"),
    ([[500, 0, 320], [0, 500, np.nan], [0, 0, 1]], "finite"),
])
def test_invalid_intrinsics_are_named(bad, msg):
    with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        cv.check_intrinsics(bad, 640, 480)


def test_check_shape_names_argument():
    with pytest.raises(ValueError, match=r"depth: expected shape \(N, N\), got \(3,\)"):
        cv.check_shape("depth", np.zeros(3), (None, None))


def test_project_maps_any_leading_shape_and_gives_nan_behind_the_camera():
    P = np.array([[10.0, -20.0, 500.0], [0.0, 0.0, 0.0], [5.0, 5.0, -400.0]])
    uv = cv.project(P, K)
    assert np.allclose(uv[0], [K[0, 0] * 10 / 500 + K[0, 2], K[1, 1] * -20 / 500 + K[1, 2]])
    assert np.isnan(uv[1:]).all()                          # no pixel at or behind z = 0
    assert np.isnan(cv.project(P[:1], K, min_z=600.0)).all()
    assert np.isfinite(cv.project(P[2:], K, min_z=None)).all()   # divided by its own z, as bop_toolkit
    assert cv.project(np.tile(P[:1], (2, 4, 1)), K).shape == (2, 4, 2)
    with pytest.raises(cv.InputError, match=r"points: expected shape \(\.\.\., 3\), got \(5, 2\)"):
        cv.project(np.zeros((5, 2)), K)


def test_project_equals_the_homogeneous_product_with_skew_and_a_pose():
    rng = np.random.default_rng(0)
    P = rng.uniform([-100, -100, 300], [100, 100, 900], (50, 3))
    Ks = np.array([[600.0, 3.5, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])   # a skewed camera
    h = P @ Ks.T
    assert np.allclose(cv.project(P, Ks), h[:, :2] / h[:, 2:], atol=1e-9)
    R = rodrigues(np.array([0.3, -0.5, 0.2]))
    t = np.array([5.0, -7.0, 20.0])
    h = (P @ R.T + t) @ Ks.T
    assert np.allclose(cv.project(P, Ks, R, t), h[:, :2] / h[:, 2:], atol=1e-9)


def test_backproject_projects_back():
    rng = np.random.default_rng(1)
    depth = rng.uniform(500, 900, (6, 7)).astype(np.float32)
    depth[0, 0] = 0
    P = cv.backproject(depth, K, offset=(100, 50))
    assert np.isnan(P[0, 0]).all()
    uv = cv.project(P[1:].reshape(-1, 3), K)
    vv, uu = np.mgrid[1:6, 0:7]
    np.testing.assert_allclose(uv[:, 0], (uu + 100).ravel(), atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], (vv + 50).ravel(), atol=1e-9)


@pytest.mark.parametrize("scale,unit", [(1.0, "mm"), (0.001, "m")])
def test_detect_units(scale, unit):
    v = np.array([[0, 0, 0], [100.0, 80, 60]]) * scale
    assert cv.detect_units(v) == unit


def test_detect_units_refuses_ambiguous_extent():
    with pytest.raises(ValueError, match="fits neither millimetres .* pass --units"):
        cv.detect_units(np.array([[0, 0, 0], [9.0, 0, 0]]), "tiny.ply")
