"""gen.rotations: the one rotation check, the angle between rotations, Rodrigues."""
import numpy as np
import pytest

from gen.errors import InputError
from gen.rotations import ROTATION_TOL, angle_deg, is_rotation, rodrigues


def test_is_rotation_takes_rounded_annotations_and_refuses_what_is_no_rotation():
    R = rodrigues(np.array([0.3, -1.2, 0.5]))
    assert is_rotation(R)
    # annotations keep a few digits: LM-O's scene_gt.json reaches |R R^T - I| = 0.0096, as R * 1.0048 does
    assert is_rotation(np.round(R, 2)) and is_rotation(R * 1.0048)
    assert np.abs((R * 1.0048) @ (R * 1.0048).T - np.eye(3)).max() == pytest.approx(0.0096, abs=1e-4)
    assert 0.0096 < ROTATION_TOL < 0.04
    assert not is_rotation(2 * R)                    # scaled
    assert not is_rotation(R * 1.02)                 # |R R^T - I| = 0.04
    assert not is_rotation(-R)                       # a reflection: det -1
    assert not is_rotation(np.diag([1.0, 1.0, -1.0]))
    assert not is_rotation(np.full((3, 3), np.nan))
    assert not is_rotation(np.eye(4)) and not is_rotation(np.eye(3)[:2])


def test_angle_between_rotations_is_the_rotation_angle_and_broadcasts():
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    for deg in (0.0, 1e-3, 30.0, 90.0, 179.0, 180.0):
        Rb = rodrigues(axis * np.radians(deg))
        Ra = rodrigues(np.array([0.0, 0.4, 0.1]))
        assert float(angle_deg(Ra, Ra @ Rb)) == pytest.approx(deg, abs=2e-5)
    Rs = rodrigues(np.random.default_rng(0).normal(size=(4, 3)))
    Rv = rodrigues(np.random.default_rng(1).normal(size=(6, 3)))
    pairs = angle_deg(Rs[:, None], Rv[None])
    assert pairs.shape == (4, 6) and pairs[2, 5] == pytest.approx(float(angle_deg(Rs[2], Rv[5])))
    assert np.allclose(angle_deg(Rs, Rs), 0, atol=1e-5)


def test_rodrigues_turns_about_its_axis_by_its_length():
    R = rodrigues(np.array([0.0, 0.0, np.pi / 2]))
    assert np.allclose(R @ [1.0, 0, 0], [0, 1.0, 0]) and np.allclose(R @ [0, 0, 1.0], [0, 0, 1.0])
    w = np.random.default_rng(2).normal(size=(2, 5, 3))
    Rs = rodrigues(w)
    assert Rs.shape == (2, 5, 3, 3) and all(is_rotation(r) for r in Rs.reshape(-1, 3, 3))
    assert np.allclose(np.einsum("...ij,...j->...i", Rs, w), w)           # the axis stays put
    assert np.array_equal(rodrigues(np.zeros(3)), np.eye(3))
    with pytest.raises(InputError, match=r"rotvec: expected shape \(\.\.\., 3\), got \(4, 2\)"):
        rodrigues(np.zeros((4, 2)))


def test_inplane_turn_between_cameras_is_the_roll_about_the_optical_axis():
    """``inplane_deg(Rz(a) @ R, R)`` is a for any R and a in (-180, 180], batched; a tilt adds nothing
    to the angle when there is no roll."""
    from gen.rotations import inplane_deg
    rng = np.random.default_rng(3)
    R = np.stack([rodrigues(rng.normal(size=3)) for _ in range(6)])
    a = np.array([-179.0, -60.0, 0.0, 15.0, 90.0, 180.0])
    c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
    Rz = np.zeros((6, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1
    np.testing.assert_allclose(inplane_deg(Rz @ R, R), a, atol=1e-9)
    assert inplane_deg(rodrigues([0.3, 0.0, 0.0]) @ R[0], R[0]) == pytest.approx(0.0, abs=1e-9)
