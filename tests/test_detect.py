"""The detector's pieces: votes with the viewing-ray correction, vote filtering and mean shift, ICP,
the depth/normal check, plane sampling, ADD/ADI and the BOP CSV (its renderer: test_raster.py)."""
from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from codebook.search import Hits
from codebook.votes import quat_from_matrix
from detect import eval as ev
from detect import filtering, sampling, verification
from detect.voting import cast_votes, ray_rotations
from gen import raster, surface
from gen.errors import FormatError
from gen.rotations import angle_deg, rodrigues

REPO = Path(__file__).resolve().parents[1]
K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])


def rot(axis, deg):
    """(3, 3): a rotation by ``deg`` degrees about ``axis`` (any length)."""
    return rodrigues(np.radians(deg) * np.asarray(axis, float) / np.linalg.norm(axis))


def angle(R1, R2):
    return float(angle_deg(R1, R2))


def test_ray_rotations_take_a_onto_b_by_the_smallest_rotation():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 3)) + [0, 0, 4]
    b = rng.normal(size=(50, 3)) + [0, 0, 4]
    C = ray_rotations(a, b)
    an, bn = a / np.linalg.norm(a, axis=1, keepdims=True), b / np.linalg.norm(b, axis=1, keepdims=True)
    assert np.allclose(np.einsum("nij,nj->ni", C, an), bn, atol=1e-9)
    assert np.allclose(C @ np.swapaxes(C, 1, 2), np.eye(3), atol=1e-9) and np.allclose(np.linalg.det(C), 1)
    # smallest: the angle of C equals the angle between the rays
    ang = np.degrees(np.arccos(np.clip((np.trace(C, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert np.allclose(ang, np.degrees(np.arccos(np.einsum("ni,ni->n", an, bn))), atol=1e-6)


def _hits(p_view, offset, R_view, d=0.2, obj=3):
    n = len(p_view)
    q = np.repeat(quat_from_matrix(R_view)[None], n, 0)
    return Hits(np.full((n, 1), d, np.float32), np.full((n, 1), obj, np.int32), np.arange(n)[:, None],
                offset[:, None].astype(np.float32), q[:, None].astype(np.float32), p_view[:, None].astype(np.float32))


def test_a_vote_off_the_optical_axis_recovers_the_pose_only_with_the_ray_correction():
    """A view's patches seen by a camera panned by C (the scene: the object off the image centre)
    vote for the panned pose within 0.3 mm and 0.3 degree with the correction; without it the
    rotation is off by the pan angle. (The correction knows each patch's ray, not the camera's
    roll about it: patches near the view's axis, as here, make that residual small.)"""
    R_v, c_v = rot([1, 2, 0.5], 40), np.array([0.0, 0.0, 800.0])   # the view: object centre on the axis
    p_v = c_v + np.array([[20.0, -10, -30], [-25, 15, -20]])          # patch centres on its surface
    for deg in (5, 15, 25):
        C = rot([0.3, 1, 0], deg)                                     # the scene camera, panned
        s = p_v @ C.T
        votes = cast_votes(s, _hits(p_v, c_v - p_v, R_v), tau=1.0)
        assert np.linalg.norm(votes.centroids - C @ c_v, axis=1).max() < 0.3
        assert all(angle(R, C @ R_v) < 0.3 for R in votes.rotations)
        plain = cast_votes(s, _hits(p_v, c_v - p_v, R_v), tau=1.0, ray_correction=False)
        assert all(abs(angle(R, C @ R_v) - deg) < 0.01 for R in plain.rotations)
        assert np.linalg.norm(plain.centroids - C @ c_v, axis=1).min() > 0.5 * deg
    assert np.allclose(votes.weights, np.exp(-0.2))
    assert len(cast_votes(s, _hits(p_v, c_v - p_v, R_v, d=1.5), tau=1.0)) == 0


def _cluster(rng, centre, R, n, obj, spread_mm=4.0, spread_deg=2.0):
    c = centre + rng.normal(0, spread_mm, (n, 3))
    Rs = np.stack([rot(rng.normal(size=3), abs(rng.normal(0, spread_deg))) @ R for _ in range(n)])
    return c, Rs, np.full(n, obj)


def test_find_modes_recovers_two_objects_among_clutter():
    from detect.voting import Votes
    rng = np.random.default_rng(1)
    A = (np.array([60.0, -40, 700]), rot([0, 1, 0], 30), 1)
    B = (np.array([-120.0, 50, 900]), rot([1, 0, 1], 100), 2)
    parts = [_cluster(rng, *A[:2], 300, A[2]), _cluster(rng, *B[:2], 200, B[2])]
    noise_c = np.stack([rng.uniform(-300, 300, 400), rng.uniform(-200, 200, 400), rng.uniform(500, 1200, 400)], 1)
    noise_R = np.stack([rot(rng.normal(size=3), rng.uniform(0, 180)) for _ in range(400)])
    parts.append((noise_c, noise_R, rng.integers(1, 3, 400)))
    c = np.concatenate([p[0] for p in parts])
    R = np.concatenate([p[1] for p in parts])
    o = np.concatenate([p[2] for p in parts]).astype(np.int32)
    n = len(c)
    votes = Votes(c, R, np.ones(n), o, np.arange(n), np.arange(n), np.zeros(n, np.float32))
    modes, grids = filtering.find_modes(votes, K, (480, 640))
    best = {}
    for m in modes:
        best.setdefault(m.obj_id, m)
    for centre, Rt, oid in (A, B):
        m = best[oid]
        assert np.linalg.norm(m.centroid - centre) < 2.0, (oid, m.centroid)
        assert angle(m.R, Rt) < 1.0
        assert m.support > 100
    assert set(grids) == {1, 2}


def test_a_second_rotation_at_one_place_becomes_a_second_mode():
    """Votes at one place split between two rotations 120 degrees apart (3:2): one mode per
    candidate finds the stronger alone; two find both, each within 1 degree, the weaker second;
    a weaker share than next_mode_share is not kept."""
    from detect.voting import Votes
    rng = np.random.default_rng(2)
    centre = np.array([30.0, 20, 750])
    R1, R2 = rot([0, 0, 1], 10), rot([0, 0, 1], 130)
    parts = [_cluster(rng, centre, R1, 300, 1), _cluster(rng, centre, R2, 200, 1)]
    c = np.concatenate([p[0] for p in parts])
    R = np.concatenate([p[1] for p in parts])
    n = len(c)
    votes = Votes(c, R, np.ones(n), np.ones(n, np.int32), np.arange(n), np.arange(n), np.zeros(n, np.float32))
    one, _ = filtering.find_modes(votes, K, (480, 640), {"max_candidates": 1, "modes_per_candidate": 1})
    assert len(one) == 1 and angle(one[0].R, R1) < 1.0
    two, _ = filtering.find_modes(votes, K, (480, 640), {"max_candidates": 1, "modes_per_candidate": 2})
    assert len(two) == 2 and angle(two[0].R, R1) < 1.0 and angle(two[1].R, R2) < 1.0
    assert two[0].support > two[1].support and not set(two[0].votes) & set(two[1].votes)
    strict, _ = filtering.find_modes(votes, K, (480, 640), {"max_candidates": 1, "modes_per_candidate": 2,
                                                           "next_mode_share": 0.9})
    assert len(strict) == 1


def test_top_votes_are_the_most_confident_of_the_object_without_near_duplicates():
    """The paper's LineMOD-protocol hypotheses: object 1's votes by weight; a vote within 25 mm
    and 15 degrees of a mode or of a vote kept before is left out, one farther in place or turned
    more is kept; other objects' votes never; at most n."""
    from detect.voting import Votes
    c = np.array([[0, 0, 800.0], [5, 0, 800], [0, 0, 800], [100, 0, 800], [0, 0, 800], [0, 3, 800]])
    R = np.stack([np.eye(3), np.eye(3), rot([0, 0, 1], 40), np.eye(3), np.eye(3), rot([1, 0, 0], 10)])
    w = np.array([0.9, 0.8, 0.7, 0.6, 0.99, 0.5])
    o = np.array([1, 1, 1, 1, 2, 1], np.int32)
    votes = Votes(c, R, w, o, np.arange(6), np.arange(6), np.zeros(6, np.float32))
    got = filtering.top_votes(votes, 1, 10, [], 25.0, 15.0)
    # 0 kept; 1 (5 mm, same rotation) a duplicate of 0; 2 turned 40 degrees kept; 3 100 mm away kept;
    # 4 another object's; 5 (3 mm, 10 degrees) a duplicate of 0
    assert [int(m.votes[0]) for m in got] == [0, 2, 3]
    assert [m.support for m in got] == [0.9, 0.7, 0.6] and all(m.obj_id == 1 for m in got)
    assert np.allclose(got[1].R, R[2]) and np.allclose(got[2].centroid, c[3])
    assert [int(m.votes[0]) for m in filtering.top_votes(votes, 1, 2, [], 25.0, 15.0)] == [0, 2]
    # a mode already verified there takes vote 0's place (and so vote 1's and 5's)
    mode = filtering.Mode(1, np.array([0, 0, 801.0]), rot([0, 1, 0], 5), 3.0, np.arange(2), 1.0)
    assert [int(m.votes[0]) for m in filtering.top_votes(votes, 1, 10, [mode], 25.0, 15.0)] == [2, 3]


def test_rotation_alternatives_are_the_best_supported_other_rotations_at_the_modes_place():
    """At a mode's place (votes within 25 mm of its centroid, its object's only): each vote's support
    is the weight within 15 degrees of its rotation; returned strongest first are those more than 30
    degrees from the mode's rotation and from each other, at the mode's centroid, at most n."""
    from detect.voting import Votes
    Ra, Rb, Rc = np.eye(3), rot([0, 0, 1], 60), rot([1, 0, 0], 100)
    rows = ([(Ra, [0, 0, 800.0], 1, 1.0)] * 6 +                  # the mode's own rotation
            [(Rb @ rot([0, 1, 0], 4), [3, 0, 800.0], 1, 1.0)] * 2 + [(Rb, [0, 4, 802.0], 1, 1.0)] * 2 +
            [(Rb @ rot([1, 0, 0], 25), [0, 0, 800.0], 1, 1.5)] +   # 25 degrees from Rb: its own, weaker cluster
            [(Rc, [0, 0, 795.0], 1, 0.8)] * 3 +
            [(rot([0, 1, 0], 150), [60, 0, 800.0], 1, 9.0)] +       # 60 mm away
            [(rot([1, 1, 0], 120), [0, 0, 800.0], 2, 9.0)])         # another object's
    votes = Votes(np.array([r[1] for r in rows]), np.stack([r[0] for r in rows]), np.array([r[3] for r in rows]),
                  np.array([r[2] for r in rows], np.int32), np.arange(len(rows)), np.arange(len(rows)),
                  np.zeros(len(rows), np.float32))
    mode = filtering.Mode(1, np.array([1.0, 1.0, 800.0]), rot([0, 0, 1], 5), 6.0, np.arange(6), 1.0)
    got = filtering.rotation_alternatives(votes, mode, 5, 25.0, 15.0, 30.0)
    # Rb's 4 votes (support 4; the weight-1.5 vote 25 degrees from Rb is outside their 15-degree kernel), then
    # Rc's 3 (2.4); the weight-1.5 vote (support 1.5) lies within 30 degrees of Rb's pick, so it is left out,
    # and so are the mode's own rotation (6), the vote 60 mm away and the other object's
    assert len(got) == 2, [m.support for m in got]
    assert angle_deg(got[0].R, Rb) < 5 and got[0].support == pytest.approx(4.0)
    assert angle_deg(got[1].R, Rc) < 1e-6 and got[1].support == pytest.approx(2.4)
    assert sorted(got[0].votes.tolist()) == [6, 7, 8, 9] and sorted(got[1].votes.tolist()) == [11, 12, 13]
    assert all(m.obj_id == 1 and np.array_equal(m.centroid, mode.centroid) for m in got)
    assert [angle_deg(m.R, Rb) < 5 for m in filtering.rotation_alternatives(votes, mode, 1, 25.0, 15.0, 30.0)] == [True]
    assert filtering.rotation_alternatives(votes, mode, 0, 25.0, 15.0, 30.0) == []
    # the mode itself turned to Rb: Rb's cluster is its own now, and Ra's 6 votes come first
    at_b = mode._replace(R=Rb)
    got = filtering.rotation_alternatives(votes, at_b, 5, 25.0, 15.0, 30.0)
    assert angle_deg(got[0].R, Ra) < 1e-6 and got[0].support == pytest.approx(6.0)
    assert not any(angle_deg(m.R, Rb) <= 30 for m in got)


def test_per_object_keeps_each_objects_best_in_order_and_the_single_protocol_preset_sets_it():
    from types import SimpleNamespace

    from detect import hypotheses, pipeline
    found = [SimpleNamespace(obj_id=o, score=s) for o, s in ((5, 0.9), (1, 0.8), (5, 0.7), (1, 0.6), (2, 0.5))]
    assert [(d.obj_id, d.score) for d in hypotheses.per_object(found, 1)] == [(5, 0.9), (1, 0.8), (2, 0.5)]
    assert [(d.obj_id, d.score) for d in hypotheses.per_object(found, 2)] == [(5, 0.9), (1, 0.8), (5, 0.7), (1, 0.6),
                                                                              (2, 0.5)]
    assert hypotheses.per_object(found, None) == found
    c = pipeline.resolve("single-protocol")
    assert (c["vote_hypotheses"], c["k"], c["max_per_object"]) == (100, 1, 1)
    assert pipeline.resolve("linemod-protocol") == c            # its old name, still accepted
    assert pipeline.preset_name("linemod-protocol") == "single-protocol"
    assert pipeline.resolve()["vote_hypotheses"] == 0 and pipeline.resolve()["max_per_object"] is None


def _box_mesh(size=(80.0, 60.0, 40.0)):
    import trimesh
    m = trimesh.creation.box(extents=size)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_check_accepts_the_true_pose_refuses_a_shifted_one_and_a_pose_flush_on_the_table():
    v, f = _box_mesh()
    model = surface.sample_surface(v, f, spacing_mm=1.0)
    R, t = rot([1, 1, 0], 35), np.array([10.0, -5, 600])
    table = np.full((480, 640), 0, np.float32)
    rows = np.arange(480)[:, None].repeat(640, 1)
    table[:] = 650 + 0.4 * (rows - 240)              # a tilted plane behind the object
    d, _ = raster.render(model, R, t, K, (480, 640))
    scene = np.where(d > 0, d, table).astype(np.float32)
    frame = verification.prepare_frame(scene, K)
    conf = dict(verification.DEFAULTS)
    good = verification.check(model, R, t, frame, conf)
    assert good.score > 0.95 and good.visible > 0.9
    shifted = verification.check(model, R, t + [30, 0, 0], frame, conf)
    assert shifted.score < 0.6
    # a pose in front of the table, away from the object: the table is seen behind it
    flush = verification.check(model, R, np.array([-150.0, 80, 600]), frame, conf)
    assert flush.score < 0.2
    # ICP brings a pose 8.4 mm and 4 degrees off back within 0.5 mm and 0.5 degree
    R0, t0 = rot([0, 0, 1], 4) @ R, t + [6, -5, 3]
    R1, t1, rms = verification.icp(model, R0, t0, frame, conf)
    assert np.linalg.norm(t1 - t) < 0.5 and angle(R1, R) < 0.5 and rms < 0.5, (np.linalg.norm(t1 - t), angle(R1, R))


def test_batched_verification_equals_one_hypothesis_at_a_time():
    """A frame's hypotheses go through ICP, the check and the rasteriser together: each result is
    the one it gets alone (poses within 1e-9, identical pixel counts and images), including a
    hypothesis that leaves the scene (too few pairs: rms inf, pose where it stopped) and two
    different meshes in one pass."""
    import trimesh
    v, f = _box_mesh()
    box = surface.sample_surface(v, f, spacing_mm=1.0)
    s = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
    ball = surface.sample_surface(np.asarray(s.vertices), np.asarray(s.faces), spacing_mm=1.0)
    R, t = rot([1, 1, 0], 35), np.array([10.0, -5, 600])
    rows = np.arange(480)[:, None].repeat(640, 1)
    d, _ = raster.render(box, R, t, K, (480, 640))
    ds, _ = raster.render(ball, np.eye(3), np.array([-120.0, 40, 560]), K, (480, 640))
    scene = np.where(d > 0, d, 650 + 0.4 * (rows - 240)).astype(np.float32)
    scene = np.where((ds > 0) & ((ds < scene) | (scene == 0)), ds, scene).astype(np.float32)
    frame = verification.prepare_frame(scene, K)
    conf = dict(verification.DEFAULTS)
    models = [box, ball, box, box]
    Rs = [rot([0, 0, 1], 4) @ R, rot([1, 0, 0], 5), R, R]
    ts = [t + [6, -5, 3], np.array([-115.0, 36, 565]), t + [30, 0, 0], np.array([0.0, 0, -500])]   # the last behind the camera
    many = verification.icp_many(models, Rs, ts, frame, conf)
    for m, R0, t0, got in zip(models, Rs, ts, many):
        one = verification.icp(m, R0, t0, frame, conf)
        assert np.abs(got[0] - one[0]).max() < 1e-9 and np.abs(got[1] - one[1]).max() < 1e-9
        assert got[2] == one[2] or abs(got[2] - one[2]) < 1e-9
    assert np.isinf(many[3][2]) and np.allclose(many[3][1], ts[3])
    assert np.linalg.norm(many[0][1] - t) < 0.5 and many[1][2] < 0.5
    checks = verification.check_many(models[:3], [r[0] for r in many[:3]], [r[1] for r in many[:3]], frame, conf)
    for m, r, c in zip(models, many, checks):
        one = verification.check(m, r[0], r[1], frame, conf)
        assert c[:6] == one[:6] and np.array_equal(c.mask, one.mask)
    assert checks[0].score > 0.95 and checks[1].score > 0.95 and checks[2].score < 0.6
    dd, nn = raster.render_many([(box.vertices, box.faces), (ball.vertices, ball.faces)], [R, np.eye(3)],
                                   [t, [-120.0, 40, 560]], K, (480, 640))
    assert np.array_equal(dd[0], d) and np.array_equal(dd[1], ds)
    assert np.array_equal(nn[0], raster.render(box, R, t, K, (480, 640))[1])


@pytest.mark.blender
def test_sampling_skips_the_dominant_plane_and_keeps_the_object():
    """A tilted table with a box on it: the plane is found (normal within 0.5 degree, offset within
    1 mm, facing the camera), every grid centre on the box is kept, nearly every one on the table
    skipped; the box alone has no dominant plane when planes must spread beyond its diameter (as
    the detector asks), though its largest face holds a fifth of its samples."""
    v, f = _box_mesh()
    model = surface.sample_surface(v, f, spacing_mm=1.0)
    R, t = rot([1, 1, 0], 35), np.array([10.0, -5, 560])
    rows, cols = np.mgrid[0:480, 0:640]
    n = np.array([0.0, -0.35, -1.0]) / np.linalg.norm([0.0, -0.35, -1.0])   # the table: n . x + 650 = 0
    ray = np.stack([(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones_like(cols, float)], -1)
    table = (650.0 / -(ray @ n)).astype(np.float32)                # planar depth of the plane per pixel
    table += np.random.default_rng(0).normal(0, 1.0, table.shape).astype(np.float32)   # 1 mm noise
    d, _ = raster.render(model, R, t, K, (480, 640))
    scene = np.where(d > 0, d, table).astype(np.float32)
    s = sampling.sample(scene, K, 8, min_extent_mm=model.diameter)
    assert s.plane is not None
    nn = s.plane[:3]
    assert np.degrees(np.arccos(min(1.0, abs(nn @ n)))) < 0.5 and abs(abs(s.plane[3]) - 650) < 1.0
    assert s.plane[3] > 0                                           # the camera on its positive side
    on_box = d[s.centres[:, 1], s.centres[:, 0]] > 0
    grid_box = (d[4::8, 4::8] > 0).sum()
    assert on_box.sum() == grid_box                                  # no box centre skipped
    assert (~on_box).sum() < 0.02 * len(s.on_plane)                  # the table is (almost) all skipped
    assert (d[s.on_plane[:, 1], s.on_plane[:, 0]] == 0).all()
    box = np.where(d > 0, d, 0).astype(np.float32)
    alone = sampling.sample(box, K, 8, min_extent_mm=model.diameter)
    assert alone.plane is None and len(alone.on_plane) == 0 and len(alone.centres) == grid_box
    assert sampling.sample(box, K, 8).plane is not None        # a face, without the extent rule
    off = sampling.sample(scene, K, 8, {"skip_plane": False}, model.diameter)
    assert off.plane is None and len(off.centres) == len(s.centres) + len(s.on_plane)


def test_add_and_adi():
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 50, (500, 3))
    R, t = rot([1, 0, 0], 20), np.array([0, 0, 500.0])
    assert ev.add_error(R, t, R, t, pts) == 0
    assert abs(ev.add_error(R, t + [3, 4, 0], R, t, pts) - 5.0) < 1e-9
    flip = rot([0, 0, 1], 180)
    sym = np.concatenate([pts, pts @ flip.T])       # an object symmetric under the flip
    assert ev.adi_error(R @ flip, t, R, t, sym) < 1e-9 < ev.add_error(R @ flip, t, R, t, sym)


def test_results_csv_round_trip_and_bad_files(tmp_path):
    rows = [{"scene_id": 2, "im_id": 7, "obj_id": 5, "score": 0.875, "R": rot([1, 2, 3], 50), "t": np.array([1.5, -20.25, 800.125]),
             "time": 0.3125}]
    p = ev.write_results(tmp_path / "r.csv", rows)
    back = ev.read_results(p)
    assert back[0]["obj_id"] == 5 and np.allclose(back[0]["R"], rows[0]["R"], atol=1e-8)
    assert np.allclose(back[0]["t"], rows[0]["t"], atol=1e-4) and back[0]["time"] == 0.3125
    (tmp_path / "bad.csv").write_text("scene_id,im_id,obj_id,score,R,t\n")
    with pytest.raises(FormatError, match=r"bad.csv: missing columns \['time'\]"):
        ev.read_results(tmp_path / "bad.csv")
    (tmp_path / "bad2.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n1,2,3,0.5,2 0 0 0 1 0 0 0 1,0 0 500,0.1\n")
    with pytest.raises(FormatError, match="line 2: R is not a rotation"):
        ev.read_results(tmp_path / "bad2.csv")


def test_protocols_count_what_they_should():
    pts = np.random.default_rng(0).normal(0, 30, (300, 3))
    R, t = np.eye(3), np.array([0, 0, 600.0])
    gt = {(1, 0): [{"obj_id": 1, "R": R, "t": t, "visib_fract": 1.0}, {"obj_id": 2, "R": R, "t": t + [100, 0, 0],
                                                                        "visib_fract": 0.05}]}
    rows = [{"scene_id": 1, "im_id": 0, "obj_id": 1, "score": 0.9, "R": R, "t": t + [2, 0, 0], "time": 0},
            {"scene_id": 1, "im_id": 0, "obj_id": 1, "score": 0.5, "R": R, "t": t + [60, 0, 0], "time": 0},
            {"scene_id": 1, "im_id": 0, "obj_id": 2, "score": 0.8, "R": R, "t": t + [100, 0, 0], "time": 0}]
    d = {1: 100.0, 2: 100.0}
    lm = ev.score_single(rows, gt, {1: pts, 2: pts}, d)
    assert lm["per_object"][1]["correct"] == 1 and lm["per_object"][2]["correct"] == 1
    inst = ev.score_instances(rows, gt, {1: pts, 2: pts}, d, min_visib=0.1)
    # obj 1: one right, one duplicate (false positive); obj 2 is below min_visib: neither counted
    assert inst["per_object"][1] == {**inst["per_object"][1], "tp": 1, "fp": 1, "fn": 0}
    assert inst["tp"] == 1 and inst["fp"] == 1 and inst["fn"] == 0


@pytest.mark.slow
@pytest.mark.blender
def test_detect_finds_the_built_in_objects_in_a_generated_scene(tmp_path, builtin_frame):
    """End to end: views of the three built-in objects (level 1), a codebook, one generated
    'occlusion' frame (sensor model on), ``detect run`` under the LineMOD protocol, ``detect eval``:
    every target's pose within 0.1 of its diameter (ADD), and pictures written. (Reached with the
    descriptor fine-tuned on flat-coloured pairs, the default since 2026-12-25; before it the
    detector found 1 of the 3, the lamp.)"""
    from detect import cli as detect_cli
    models, cb, ds = builtin_frame["models"], builtin_frame["codebook"], builtin_frame["dataset"]
    out = tmp_path / "det"
    assert detect_cli.main(["run", "--codebook", str(cb), "--dataset", str(ds), "--protocol", "single",
                            "--out", str(out)]) == 0
    rep = ev.main(out / "results.csv", ds, protocol="single")
    assert rep["targets"] == len(models) and rep["rate"] == 1.0, ev.table(rep)
    pics = next((out / "pictures" / "test").iterdir())                 # pictures/<split>/<frame>/
    assert {"samples.png", "votes.png", "detections.png", "segmentation.png"} <= {p.name for p in pics.iterdir()}


@pytest.mark.slow
@pytest.mark.blender
def test_detect_demo_runs_from_nothing_and_resumes(tmp_path):
    """``detect demo`` (coarse views, one frame): views, codebook, scene, detections, the report
    and its pictures; the report's correct count is ``detect eval``'s; a second run redoes no
    stage (views and codebook skipped, the frame's detections kept) and reports the same."""
    from detect import demo
    if shutil.which("blender") is None and not (REPO / ".venv-bpy" / "bin" / "python").is_file():
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("a Blender backend is required in CI")
        pytest.skip("no Blender backend")
    conf = {"level": 1, "frames": 1, "samples": 4}
    log = io.StringIO()
    path = demo.main(conf, None, tmp_path / "demo", log=log)
    import json
    rep = json.loads(path.read_text())
    assert rep["targets"] == 3 and {r["obj_id"] for r in rep["rows"]} == {1, 2, 3}
    assert all(Path(p).is_file() for p in rep["pictures"]) and len(rep["pictures"]) == 1
    ev_rep = ev.main(Path(rep["results"]), Path(rep["scene"]), protocol="single")
    assert sum(p["correct"] for p in ev_rep["per_object"].values()) == rep["found"]
    assert ev_rep["symmetric"] == [3]                      # the lamp's symmetry reached models_info.json
    for r in rep["rows"]:
        if r["found"]:
            assert 0 <= r["add"] and 0 <= r["adi"] <= r["add"] + 1e-9 and 0 <= r["R_err_deg"] <= 180
    frame = next((tmp_path / "demo" / "detections" / "frames").rglob("*.json"))      # frames/<split>/
    stamp = frame.stat().st_mtime_ns
    log2 = io.StringIO()
    again = json.loads(demo.main(conf, None, tmp_path / "demo", log=log2).read_text())
    assert "already in" in log2.getvalue() and frame.stat().st_mtime_ns == stamp
    assert again["rows"] == rep["rows"]


def test_a_dataset_made_again_in_place_is_not_taken_for_the_one_detected(tmp_path):
    """run_frames resumes from the frame records only while the scenes' camera and ground truth (and
    the codebook's manifest) are those it detected on (their sha256 is part of conf.json) and the
    frame's own images are (their size, mtime and sha256 are in the frame's record)."""
    import json

    from detect import run as drun
    from gen.errors import OutputError
    from gen.formats.bopscene import file_fingerprint

    class Scene:  # what run_frames reads of a BopScene: its folder, its files and its frames
        def __init__(self, d):
            self.dir = d

        def path(self, kind, im):
            return self.dir / kind / f"{im:06d}.png"

        def frame(self, im):
            return {"rgb": np.zeros((4, 4, 3), np.uint8), "depth": np.zeros((4, 4), np.float32), "K": np.eye(3),
                    "files": {k: file_fingerprint(self.path(k, im)) for k in ("rgb", "depth")}}

    calls = []

    def det(rgb, depth, K, objects=None, info=None):
        calls.append(1)
        info.update(timings={"total": 1.0}, hypotheses=[])
        return []

    d = tmp_path / "ds" / "000001"
    for k in ("rgb", "depth"):
        (d / k).mkdir(parents=True)
        (d / k / "000000.png").write_bytes(b"image " + k.encode())
    (d / "scene_camera.json").write_text("{}")
    (d / "scene_gt.json").write_text('{"0": []}')
    frames = [(Scene(d), "", 1, 0, [1])]
    out = tmp_path / "out"
    out.mkdir()
    record = {"conf": {}, "inputs": {"dataset": str(d.parent), "codebook": None}}
    drun.run_frames(det, frames, record, out, False, False, io.StringIO())
    drun.run_frames(det, frames, record, out, False, False, io.StringIO())
    assert len(calls) == 1                                   # resumed: the frame is on disk
    fp = json.loads((out / "conf.json").read_text())["fingerprints"]["scenes"]
    assert list(fp) == [str(d.resolve())] and len(fp[str(d.resolve())]) == 64
    (d / "rgb" / "000000.png").write_bytes(b"image RGB")     # another image, the JSON byte-identical
    drun.run_frames(det, frames, record, out, False, False, io.StringIO())
    assert len(calls) == 2                                   # detected again
    os.utime(d / "rgb" / "000000.png", ns=(1, 1))            # touched, the same bytes: reused
    drun.run_frames(det, frames, record, out, False, False, io.StringIO())
    assert len(calls) == 2
    (d / "scene_gt.json").write_text('{"0": [{"obj_id": 1}]}')  # the same folder, made again
    with pytest.raises(OutputError, match="another configuration or inputs"):
        drun.run_frames(det, frames, record, out, False, False, io.StringIO())
    drun.run_frames(det, frames, record, out, True, False, io.StringIO())
    assert len(calls) == 3                                   # with overwrite: detected again
