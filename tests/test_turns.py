"""Turned hypotheses (detect.turns): the roundest axis of a mesh, turned poses that keep the axis
fixed, and a screening that picks the right turn from depth."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from detect import pipeline, turns, verification
from gen import raster, surface
from gen.errors import ConfError
from gen.rotations import angle_deg, rodrigues

K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
SHAPE = (480, 640)


class Mode(NamedTuple):
    obj_id: int
    centroid: np.ndarray
    R: np.ndarray
    support: float


def rot(axis, deg):
    return rodrigues(np.radians(deg) * np.asarray(axis, float) / np.linalg.norm(axis))


@pytest.fixture(scope="module")
def jug():
    """(SurfaceModel, frame, R, t): a cylinder (radius 40 mm, 120 mm tall, axis z through (10, -5, 0))
    with a box handle on one side (the can's case: round but for a small part), seen from 30 degrees
    above its top at 650 mm in front of a table. (Seen from the side, a turn that hides the handle
    behind the body scores as well as the truth: the check counts what the model would show, not
    what of the scene it leaves unexplained.)"""
    import trimesh
    body = trimesh.creation.cylinder(radius=40.0, height=120.0, sections=64)
    handle = trimesh.creation.box(extents=(30.0, 16.0, 60.0))
    handle.apply_translation((52.0, 0.0, 0.0))
    m = trimesh.util.concatenate([body, handle])
    m.apply_translation((10.0, -5.0, 0.0))
    v, f = surface.fine_mesh(np.asarray(m.vertices), np.asarray(m.faces))
    model = surface.sample_surface(v, f, spacing_mm=2.0)
    R, t = rot([1, 0, 0], 150) @ rot([0, 0, 1], 30), np.array([10.0, 20.0, 650.0])
    d, _ = raster.render(model, R, t, K, SHAPE)
    rows = np.arange(SHAPE[0])[:, None].repeat(SHAPE[1], 1)
    depth = np.where(d > 0, d, 760 + 0.3 * (rows - 240)).astype(np.float32)
    return model, verification.prepare_frame(depth, K), R, t


def test_the_roundest_axis_of_a_body_of_revolution_with_a_handle_is_its_axis(jug):
    model = jug[0]
    ax = turns.roundest_axis(model.points)
    assert abs(abs(ax.direction @ [0, 0, 1]) - 1) < 1e-3, ax.direction       # within 2.6 degrees of z
    # through the sample's centroid, which the handle pulls 7 mm off the cylinder's axis
    np.testing.assert_allclose(ax.point, np.asarray(model.points, np.float64).mean(0), atol=1e-9)
    assert np.linalg.norm(ax.point[:2] - [10.0, -5.0]) < 10.0, ax.point
    # a sphere's every axis is round: spread about the subsample's spacing (2 mm); the jug's handle makes it
    # several times larger
    import trimesh
    s = trimesh.creation.icosphere(subdivisions=4, radius=50.0)
    sphere = surface.sample_surface(np.asarray(s.vertices), np.asarray(s.faces), spacing_mm=2.0)
    round_spread = turns.roundest_axis(sphere.points).spread
    assert round_spread < 2.0 and 3 * round_spread < ax.spread, (round_spread, ax.spread)
    with pytest.raises(ValueError, match="at least 4 finite surface points, got 3"):
        turns.roundest_axis(np.zeros((3, 3)))


def test_a_turn_keeps_the_axis_where_it_was_and_turns_the_rest():
    """x_cam of a model point under the turned pose equals the original pose applied to the point
    turned about the axis through ax.point (1e-9 mm); points on the axis do not move; the modes
    come first, unchanged, then turns - 1 turns of each."""
    rng = np.random.default_rng(0)
    ax = turns.Axis(np.array([0.0, 0.6, 0.8]), np.array([5.0, -3.0, 12.0]), 0.0)
    centre = np.array([1.0, 2.0, 3.0])
    R, t = rot([1, 2, 3], 40), np.array([30.0, -20.0, 700.0])
    modes = [Mode(4, R @ centre + t, R, 1.0), Mode(4, R @ centre + t + 5, R, 0.5)]
    out = turns.turned(modes, {4: ax}, {4: centre}, 4)
    assert len(out) == 8 and out[0] is modes[0] and out[1] is modes[1]
    x = rng.normal(0, 50, (20, 3))
    for j, m in enumerate(out[2:5], start=1):
        t2 = m.centroid - m.R @ centre
        Ra = rot(ax.direction, 90.0 * j)
        np.testing.assert_allclose(x @ m.R.T + t2, (x - ax.point) @ Ra.T @ R.T + ax.point @ R.T + t, atol=1e-9)
        on_axis = ax.point + 37.0 * ax.direction
        np.testing.assert_allclose(m.R @ on_axis + t2, R @ on_axis + t, atol=1e-9)
        assert abs(angle_deg(m.R, R) - min(90.0 * j, 360.0 - 90.0 * j)) < 1e-6
    assert turns.turned(modes, {4: ax}, {4: centre}, 1) == modes


def test_screening_puts_a_turn_beside_a_mode_turned_the_wrong_way_that_verifies_to_the_truth(jug):
    """A mode at the right place turned 135 degrees about the jug's axis, which ICP alone does not
    undo: the screening adds one turn, whose full verification (ICP, check) ends within 2 degrees
    and 3 mm of the truth and is accepted."""
    model, frame, R, t = jug
    ax = turns.roundest_axis(model.points)
    centre = np.zeros(3)
    wrong = R @ rot(ax.direction, 135.0)
    t_wrong = t + R @ ax.point - wrong @ ax.point     # turned about the axis: the axis stays where the truth has it
    mode = Mode(1, wrong @ centre + t_wrong, wrong, 1.0)
    conf = dict(verification.DEFAULTS)
    out, starts = turns.screen([model], [mode], [t_wrong], {1: centre}, {1: ax}, frame, conf, 8, 4, 3)
    assert len(out) == 2 and out[0] is mode and np.array_equal(starts[0], t_wrong)
    (R0, t0, _), (R1, t1, _) = verification.icp_many([model] * 2, [m.R for m in out], starts, frame, conf)
    assert angle_deg(R0, R) > 20.0                      # the mode by itself stays wrong
    assert angle_deg(R1, R) < 2.0 and np.linalg.norm(t1 - t) < 3.0, (angle_deg(R1, R), t1 - t)
    assert verification.check(model, R1, t1, frame, conf).score > conf["min_score"]
    # turns 1: nothing screened, nothing added
    assert turns.screen([model], [mode], [t_wrong], {1: centre}, {1: ax}, frame, conf, 1, 4, 3) == ([mode], [t_wrong])


def test_screening_puts_the_best_extra_rotation_beside_a_mode_with_turns_off(jug):
    """A mode tilted 60 degrees off the truth about a horizontal axis (no turn about the jug's own axis
    mends that): of the extra rotations given for it (one 40 degrees off the other way, one 4 degrees
    off the truth, which verifies) the screening puts the near one beside the mode, with its own start; given none,
    nothing is added; one list per mode or a ValueError naming the counts."""
    model, frame, R, t = jug
    ax = turns.roundest_axis(model.points)
    centre = np.array([10.0, -5.0, 0.0])
    c = R @ centre + t
    wrong = R @ rot([1, 0, 0], 60.0)
    mode = Mode(1, c, wrong, 1.0)
    start = c - wrong @ centre
    near, far = R @ rot([0, 1, 1], 4.0), R @ rot([1, 0, 0], -40.0)
    extra = [[mode._replace(R=far), mode._replace(R=near)]]
    conf = dict(verification.DEFAULTS)
    out, starts = turns.screen([model], [mode], [start], {1: centre}, {1: ax}, frame, conf, 1, 4, 0, None, extra)
    assert len(out) == 2 and out[0] is mode and out[1].R is near
    np.testing.assert_allclose(starts[1], c - near @ centre, atol=1e-9)
    assert verification.check(model, near, starts[1], frame, conf).score > conf["min_score"]
    assert verification.check(model, wrong, start, frame, conf).score < conf["min_score"]
    assert turns.screen([model], [mode], [start], {1: centre}, {1: ax}, frame, conf, 1, 4, 0, None, [[]]) == (
        [mode], [start])
    with pytest.raises(ValueError, match="2 lists for 1 modes"):
        turns.screen([model], [mode], [start], {1: centre}, {1: ax}, frame, conf, 1, 4, 0, None, [[], []])


@pytest.mark.parametrize("key,value", [("turns", 0), ("turn_stride", 0), ("turn_icp_iterations", -1), ("turns", 2.5),
                                       ("alternatives", -1), ("alternatives", 1.5), ("alternatives_deg", 0)])
def test_a_bad_turn_setting_is_named(key, value):
    with pytest.raises(ConfError, match=key):
        pipeline.resolve(**{key: value})
