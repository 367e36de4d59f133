"""The appearance check of verification (detect.appearance): a pose turned about a textured
cylinder's axis passes depth and normals but not colour; what it gives where it cannot tell; its
use in the detector's acceptance."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from detect import appearance, hypotheses, pipeline, verification
from gen import raster, surface
from gen.errors import ConfError
from gen.rotations import rodrigues

K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
SHAPE = (480, 640)
# the four quarters of the cylinder's side, by the angle about its axis (sRGB): hues 60+ degrees apart
QUARTERS = np.array([[0.8, 0.1, 0.1], [0.1, 0.7, 0.1], [0.1, 0.2, 0.8], [0.8, 0.7, 0.1]])


def rot(axis, deg):
    return rodrigues(np.radians(deg) * np.asarray(axis, float) / np.linalg.norm(axis))


def quarter_colour(X: np.ndarray) -> np.ndarray:
    """(n, 3) sRGB: the colour of the quarter holding each model point X (n, 3) (angle about z)."""
    q = (np.floor(np.degrees(np.arctan2(X[:, 1], X[:, 0])) / 90.0).astype(int)) % 4
    return QUARTERS[q]


@pytest.fixture(scope="module")
def cylinder():
    """(SurfaceModel, ModelColours, frame, R, t): a cylinder (radius 40 mm, 100 mm long, axis z)
    coloured by quarters, seen from the side at 600 mm in front of a table; the frame's colour is
    made from the quarters directly (not by the module under test), darker (gain 0.7) and noisy,
    as a real camera sees it."""
    import trimesh
    m = trimesh.creation.cylinder(radius=40.0, height=100.0, sections=96)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    v, f = surface.fine_mesh(v, f)                     # vertices every few mm: the colour follows the quarters
    model = surface.sample_surface(v, f, spacing_mm=1.0)
    colours = appearance.model_colours(v, quarter_colour(v), model)
    R, t = rot([1, 0, 0], 90) @ rot([0, 0, 1], 20), np.array([5.0, 0, 600])
    d, _ = raster.render(model, R, t, K, SHAPE)
    rows = np.arange(SHAPE[0])[:, None].repeat(SHAPE[1], 1)
    depth = np.where(d > 0, d, 700 + 0.3 * (rows - 240)).astype(np.float32)
    rng = np.random.default_rng(3)
    rgb = rng.uniform(0.3, 0.6, SHAPE + (3,))          # a mottled background
    on = d > 0
    P = verification.backproject(depth, K)[on]
    rgb[on] = 0.7 * quarter_colour((P - t) @ R) + rng.normal(0, 0.02, (int(on.sum()), 3))
    rgb = (255 * np.clip(rgb, 0, 1)).round().astype(np.uint8)
    return model, colours, verification.prepare_frame(depth, K, rgb), R, t


def checks_of(cylinder, poses, **conf):
    model, colours, frame, _, _ = cylinder
    c = dict(verification.DEFAULTS, **conf)
    return verification.check_many([model] * len(poses), [p[0] for p in poses], [p[1] for p in poses], frame, c,
                                   [colours] * len(poses))


@pytest.mark.parametrize("measure", appearance.MEASURES)
def test_a_pose_turned_about_the_axis_passes_depth_but_scores_low_in_appearance(cylinder, measure):
    _, _, _, R, t = cylinder
    # turned by 90 degrees every quarter shows another colour, but the quarters' borders (the edges) fall where
    # they were: edges are compared on a turn of 45 degrees
    turn = 45 if measure == "edges" else 90
    right, turned = checks_of(cylinder, [(R, t), (R @ rot([0, 0, 1], turn), t)], appearance=measure)
    assert right.score > 0.95 and turned.score > 0.95          # depth and normals cannot tell them apart
    lo, hi = {"hue": (0.2, 0.9), "colour": (0.2, 0.5), "edges": (0.2, 0.5)}[measure]
    assert right.appearance > hi and turned.appearance < lo, (right.appearance, turned.appearance)


def test_colour_and_hue_do_not_change_with_the_frames_brightness(cylinder):
    model, colours, frame, R, t = cylinder
    darker = frame._replace(rgb=(frame.rgb * 0.5).astype(np.uint8))
    for m in ("hue", "colour"):
        c = dict(verification.DEFAULTS, appearance=m)
        a = verification.check(model, R, t, frame, c)
        b = verification.check(model, R, t, darker, c, colours)
        full = verification.check_many([model], [R], [t], frame, c, [colours])[0]
        assert np.isnan(a.appearance)                          # no colours given: not measured
        assert abs(b.appearance - full.appearance) < 0.05, (m, b.appearance, full.appearance)


@pytest.mark.parametrize("measure", appearance.MEASURES)
def test_where_it_cannot_tell_the_appearance_is_nan(cylinder, measure):
    model, colours, frame, R, t = cylinder
    c = dict(verification.DEFAULTS, appearance=measure)
    grey = frame._replace(rgb=np.repeat(frame.rgb.mean(2, keepdims=True).astype(np.uint8), 3, axis=2))
    assert np.isnan(verification.check_many([model], [R], [t], grey, c, [colours])[0].appearance)
    black = frame._replace(rgb=np.zeros_like(frame.rgb))
    assert np.isnan(verification.check_many([model], [R], [t], black, c, [colours])[0].appearance)
    nocolour = frame._replace(rgb=None)
    assert np.isnan(verification.check_many([model], [R], [t], nocolour, c, [colours])[0].appearance)
    off, hidden, plain = verification.check_many(
        [model] * 3, [R] * 3, [t + [2000, 0, 0], t, t], frame, dict(c, appearance_pixels=10 ** 6),
        [colours, colours, None])
    assert off.silhouette == 0 and np.isnan(off.appearance)      # off the image: nothing to compare
    assert np.isnan(hidden.appearance)                          # fewer pixels than appearance_pixels
    assert np.isnan(plain.appearance)                           # a mesh without colours
    assert appearance.model_colours(model.vertices, None, model) is None


def test_colours_that_do_not_match_the_vertices_are_refused(cylinder):
    with pytest.raises(ValueError, match=r"vertex colours \(5, 3\) do not match the vertices \(4, 3\)"):
        appearance.model_colours(np.zeros((4, 3)), np.zeros((5, 3)), cylinder[0])


def test_hue_and_chroma_of_primaries_and_grey():
    hue, chroma = appearance.hue_chroma(np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.5, 0.5, 0.5]]))
    assert np.allclose(hue[:3], [0, 120, -120]) and np.allclose(chroma, [1, 1, 1, 0])


def test_srgb_round_trip():
    c = np.linspace(0, 1, 101)
    assert np.allclose(appearance.linear_to_srgb(appearance.srgb_to_linear(c)), c, atol=1e-12)


class Mode(NamedTuple):
    obj_id: int
    R: np.ndarray
    centroid: np.ndarray
    support: float
    votes: np.ndarray


def test_the_detector_refuses_below_min_appearance_and_not_when_it_is_off(cylinder):
    model, colours, frame, R, t = cylinder
    turned = R @ rot([0, 0, 1], 90)
    chosen = [Mode(1, R, t, 10.0, np.zeros(0, np.int64)), Mode(1, turned, t, 12.0, np.zeros(0, np.int64))]
    on = pipeline.resolve("default")
    assert on["verification"]["appearance"] == "hue"
    found, hyps = hypotheses.verify(lambda o: model, chosen, [t, t], frame, None, on, {1: colours}.get)
    assert [h["accepted"] for h in hyps] == [True, False]
    assert hyps[1]["appearance"] < on["verification"]["min_appearance"] < hyps[0]["appearance"]
    assert len(found) == 1 and np.allclose(found[0].R, hyps[0]["R"])
    off = pipeline.resolve("default", verification={"appearance": "off"})
    _, hyps = hypotheses.verify(lambda o: model, chosen, [t, t], frame, None, off, {1: colours}.get)
    assert [h["accepted"] for h in hyps] == [True, True] and all(np.isnan(h["appearance"]) for h in hyps)
    assert pipeline.resolve("paper")["verification"]["appearance"] == "off"


def test_the_confidence_blends_in_the_appearance_only_where_it_is_known():
    ch = verification.Check(0.9, 0.8, 90, 10, 0, 100, np.zeros((1, 1), bool), 0.2)
    assert verification.confidence(ch, {"appearance_weight": 0.0}) == 0.9
    assert verification.confidence(ch, {}) == 0.9                                  # verification's default: off
    assert verification.confidence(ch, {"appearance_weight": 0.25}) == pytest.approx(0.75 * 0.9 + 0.25 * 0.2)
    assert verification.confidence(ch._replace(appearance=float("nan")), {"appearance_weight": 0.5}) == 0.9


def test_appearance_picks_the_turn_about_the_axis_that_depth_cannot_tell_apart(cylinder):
    """A mode at the right place turned 90 degrees about the cylinder's axis: its turns of 90, 180 and
    270 degrees score alike in depth (within 0.01), and with appearance_weight the screening puts
    the one back at the truth (270) beside it; of the two at one place the detector then keeps the
    right pose, its score still the depth and normal one and its confidence the blend."""
    from detect import turns
    from gen.rotations import angle_deg

    model, colours, frame, R, t = cylinder
    ax = turns.Axis(np.array([0.0, 0.0, 1.0]), np.zeros(3), 0.0)
    wrong = R @ rot([0, 0, 1], 90)
    mode = Mode(1, wrong, t.copy(), 1.0, np.zeros(0, np.int64))
    conf = dict(verification.DEFAULTS, appearance="hue", appearance_weight=0.5)
    geo = checks_of(cylinder, [(wrong @ rot([0, 0, 1], a), t) for a in (0, 90, 180, 270)], appearance="hue")
    assert np.ptp([g.score for g in geo]) < 0.01 and angle_deg(wrong @ rot([0, 0, 1], 270), R) < 1e-6
    out, starts = turns.screen([model], [mode], [t], {1: np.zeros(3)}, {1: ax}, frame, conf, 4, 4, 0, [colours])
    assert len(out) == 2 and out[0] is mode and angle_deg(out[1].R, R) < 1e-6
    np.testing.assert_allclose(starts[1], t, atol=1e-9)
    c = pipeline.resolve("default", verification={"min_appearance": 0.0, "appearance_weight": 0.5})
    found, hyps = hypotheses.verify(lambda o: model, [mode, mode._replace(R=R)], [t, t], frame, None, c,
                                  {1: colours}.get)
    assert len(found) == 1 and angle_deg(found[0].R, R) < 2.0                 # one place: the better one kept
    h = hyps[1]
    assert found[0].score == pytest.approx(h["score"])
    assert found[0].confidence == pytest.approx(0.5 * h["score"] + 0.5 * h["appearance"]) == h["confidence"]
    c0 = pipeline.resolve("default", verification={"min_appearance": 0.0})      # weight 0: the score alone
    found0, hyps0 = hypotheses.verify(lambda o: model, [mode, mode._replace(R=R)], [t, t], frame, None, c0,
                                    {1: colours}.get)
    assert all(h["confidence"] == h["score"] for h in hyps0)


@pytest.mark.parametrize("key,value", [("min_appearance", 1.5), ("min_appearance", float("nan")),
                                       ("appearance", "rgb"), ("appearance_pixels", 0),
                                       ("appearance_weight", 1.5), ("appearance_weight", -0.1)])
def test_a_bad_appearance_setting_is_named(key, value):
    with pytest.raises(ConfError, match=rf"detect: verification\.{key}=.*: expected .*; fix --set verification\.{key}="):
        pipeline.resolve("default", verification={key: value})


def test_the_appearance_benchmarks_replay_refuses_below_the_threshold_and_suppresses_as_verify_does():
    """benchmarks/appearance.py replays acceptance from recorded hypotheses: one refused by the
    threshold, one refused by verification, and of two overlapping ones the better kept."""
    from benchmarks import appearance as bench

    def hyp(t, score, value, accepted=True):
        return {"obj_id": 1, "R": np.eye(3), "t": np.array(t, float), "score": score, "support": 1.0, "visible": 1.0,
                "accepted": accepted} | {m: value for m in bench.MEASURES}

    frames = [{"scene_id": 2, "im_id": 7, "hyps": [hyp([0, 0, 800], 0.9, 0.8), hyp([10, 0, 800], 0.7, 0.9),
                                                   hyp([300, 0, 800], 0.8, 0.05), hyp([-300, 0, 800], 0.95, 0.9, False)]}]
    conf = {"nms_fraction": 0.5, "max_per_object": None, "max_detections": 20}
    m = bench.MEASURES[0]
    rows = bench.replay(frames, conf, m, 0.1, {1: 100.0})
    assert [(r["im_id"], r["score"], r["t"][0]) for r in rows] == [(7, 0.9, 0.0)]
    rows = bench.replay(frames, conf, m, None, {1: 100.0})
    assert [r["score"] for r in rows] == [0.9, 0.8]
