"""The BOP 2019 pose errors (MSSD, MSPD, VSD), the symmetries they use and the average recall of
``detect eval --protocol bop``, on constructed cases whose values are worked out by hand."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from detect import bop_metrics as bm
from detect import bop_score as bs
from detect import eval as ev
from gen.raster import render_many
from gen.errors import FormatError, InputError

F = 600.0
K = np.array([[F, 0, 320.5], [0, F, 240.5], [0, 0, 1]])   # 1 mm at z = 600 is 1 px; square edges fall between centres
SHAPE = (480, 640)


def rot(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    x = np.radians(deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(x) * k + (1 - np.cos(x)) * k @ k


def plate(side=100.0):
    """A square of ``side`` mm in the model's z = 0 plane (two triangles), facing the camera at R = I."""
    h = side / 2
    v = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], float)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def box_corners(size=(80.0, 60.0, 40.0)):
    s = np.asarray(size) / 2
    return np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * s


def about(axis, offset=(0, 0, 0)):
    """models_info's continuous symmetry about ``axis`` through ``offset``."""
    return {"symmetries_continuous": [{"axis": list(axis), "offset": list(offset)}]}


def sym4(R, t=(0, 0, 0)):
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = R, t
    return m.reshape(-1).tolist()


# ----------------------------------------------------------------------------- MSSD, MSPD, symmetries
def test_a_translation_gives_mssd_its_length_and_mspd_the_nearest_points_shift():
    pts = np.array([[0, 0, -100.0], [30, 0, 0], [0, 20, 100]])
    R, t = np.eye(3), np.array([0, 0, 1000.0])
    assert bm.mssd(R, t + [6, 8, 0], R, t, pts) == pytest.approx(10.0, abs=1e-12)
    assert bm.mssd(R, t + [0, 0, -7], R, t, pts) == pytest.approx(7.0, abs=1e-12)
    # a 10 mm shift along x moves a point at depth z by F * 10 / z px: the most for the nearest (z = 900)
    assert bm.mspd(R, t + [10, 0, 0], R, t, K, pts) == pytest.approx(F * 10 / 900, abs=1e-9)
    # identity only, and None, are the same set
    assert bm.mssd(R, t + [1, 0, 0], R, t, pts, [(np.eye(3), np.zeros(3))]) == bm.mssd(R, t + [1, 0, 0], R, t, pts)


def test_a_rotation_moves_the_farthest_point_by_its_chord():
    pts = box_corners()                                     # every corner 50 mm from the z axis
    Rg, t = rot([1, 2, 0.5], 40), np.array([20, -10, 800.0])
    Re = Rg @ rot([0, 0, 1], 60)                            # 60 degrees about the model's z axis
    assert bm.mssd(Re, t, Rg, t, pts) == pytest.approx(2 * 50 * math.sin(math.radians(30)), abs=1e-9)
    # about the x axis: corners at sqrt(30^2 + 20^2) from it
    Re = Rg @ rot([1, 0, 0], 90)
    assert bm.mssd(Re, t, Rg, t, pts) == pytest.approx(2 * math.hypot(30, 20) * math.sin(math.radians(45)), abs=1e-9)


def test_symmetry_sets_are_sampled_as_the_bop_toolkit_samples_them():
    flip = rot([0, 0, 1], 180)
    assert len(bm.symmetry_transformations({"diameter": 100})) == 1
    disc = bm.symmetry_transformations({"diameter": 100, "symmetries_discrete": [sym4(flip)]})
    assert len(disc) == 2 and np.allclose(disc[1][0], flip)
    cont = bm.symmetry_transformations({"diameter": 100, **about([0, 0, 2])})
    assert len(cont) == math.ceil(math.pi / 0.01) == 315 and np.allclose(cont[0][0], np.eye(3))
    assert np.allclose(cont[1][0], rot([0, 0, 1], 360 / 315))
    both = bm.symmetry_transformations({"diameter": 100, "symmetries_discrete": [sym4(rot([1, 0, 0], 180))],
                                        "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]})
    assert len(both) == 630
    # an axis through an offset: the offset point stays put
    off = bm.symmetry_transformations({"diameter": 1, **about([0, 0, 1], [5, 0, 0])}, 0.5)
    assert len(off) == 7 and all(np.allclose(R @ [5, 0, 0] + t, [5, 0, 0]) for R, t in off)
    with pytest.raises(FormatError, match=r"obj 3: symmetries_discrete\[0\] must be 16 numbers"):
        bm.symmetry_transformations({"symmetries_discrete": [[1, 0, 0]]}, name="obj 3")
    with pytest.raises(FormatError, match=r"symmetries_continuous\[0\] must be"):
        bm.symmetry_transformations({"symmetries_continuous": [{"axis": [0, 0, 1]}]})
    # a number of angles instead of a step: exactly that many, whatever the float division would give
    assert len(bm.symmetry_transformations({**about([0, 0, 1])}, angles=61)) == 61
    with pytest.raises(InputError, match=r"angles must be a positive number of samples, got 0"):
        bm.symmetry_transformations({**about([0, 0, 1])}, angles=0)


def test_a_symmetric_object_turned_by_its_symmetry_has_no_error():
    Rg, t = rot([1, -1, 0.3], 25), np.array([30, 20, 700.0])
    box = box_corners()
    syms = bm.symmetry_transformations({"diameter": 108, "symmetries_discrete": [sym4(rot([0, 0, 1], 180))]})
    Re = Rg @ rot([0, 0, 1], 180)
    assert bm.mssd(Re, t, Rg, t, box, syms) < 1e-9 and bm.mspd(Re, t, Rg, t, K, box, syms) < 1e-9
    assert bm.mssd(Re, t, Rg, t, box) == pytest.approx(100.0)        # without the symmetry: the chord 2 * 50
    # a cylinder (radius 50, height 100) about z: any turn is within the sampling's step of a symmetry
    a = np.radians(np.arange(0, 360, 10))
    cyl = np.concatenate([np.stack([50 * np.cos(a), 50 * np.sin(a), np.full_like(a, z)], 1) for z in (-50, 50)])
    syms = bm.symmetry_transformations({"diameter": 141.4, **about([0, 0, 1])})
    for deg in (37.0, 8 * 360 / 315, 200.3):
        Re = Rg @ rot([0, 0, 1], deg)
        # the nearest sample is at most half a step (pi / 315 rad) away: a chord of at most 50 * pi / 315 mm
        assert bm.mssd(Re, t, Rg, t, cyl, syms) <= 50 * math.pi / 315 + 1e-9
        assert bm.mspd(Re, t, Rg, t, K, cyl, syms) < 1.0          # that half millimetre at ~0.7 m: under a pixel
    assert bm.mssd(Rg @ rot([0, 0, 1], 8 * 360 / 315), t, Rg, t, cyl, syms) < 1e-9
    assert bm.mssd(Rg @ rot([1, 0, 0], 30), t, Rg, t, cyl, syms) > 20     # not a symmetry


def test_the_bounded_search_over_many_symmetries_finds_the_brute_force_minimum(monkeypatch):
    rng = np.random.default_rng(4)
    pts = rng.normal(0, 40, (3000, 3))
    syms = bm.symmetry_transformations({"diameter": 100, "symmetries_discrete": [sym4(rot([1, 0, 0], 180))],
                                        "symmetries_continuous": [{"axis": [0, 1, 1], "offset": [3, 0, 0]}]})
    Rg, t = rot([0.2, 1, 0], 50), np.array([10, 0, 900.0])
    for Re, te in [(Rg @ syms[400][0], t + Rg @ syms[400][1] + [1, 2, 0]), (rot([1, 1, 1], 20) @ Rg, t + [5, 0, 9])]:
        fast = bm.mssd(Re, te, Rg, t, pts, syms), bm.mspd(Re, te, Rg, t, K, pts, syms)
        brute = [min(bm.mssd(Re, te, Rg, t, pts, [s]) for s in syms),
                 min(bm.mspd(Re, te, Rg, t, K, pts, [s]) for s in syms)]
        assert fast == pytest.approx(brute, abs=1e-12)
    monkeypatch.setattr(bm, "_CHUNK", 10 ** 12)        # everything in one block, no bounds
    assert bm.mssd(Re, te, Rg, t, pts, syms) == pytest.approx(fast[0], abs=1e-12)


# ----------------------------------------------------------------------------- VSD
def _scene(mesh, R, t, background=1000.0):
    d, _ = render_many([mesh], [R], [t], K, SHAPE)
    return np.where(d[0] > 0, d[0], background)


def test_vsd_is_zero_at_the_true_pose_and_one_for_a_pose_too_far_in_depth():
    mesh = plate()                      # diameter 100 sqrt(2) mm
    d = 100 * math.sqrt(2)
    R, t = np.eye(3), np.array([0, 0, 600.0])
    scene = _scene(mesh, R, t)
    e = bm.vsd(R, t, R, t, scene, K, 15, bm.VSD_TAUS, mesh, True, d)
    assert e.shape == (10,) and np.all(e == 0)
    # 80 mm nearer: every pixel seen at both poses is 80 mm (> 0.5 d = 70.7 mm) off, and the rest is
    # in one mask only: 1 for every tau
    assert np.all(bm.vsd(R, t - [0, 0, 80], R, t, scene, K, 15, bm.VSD_TAUS, mesh, True, d) == 1)
    # and 80 mm farther: hidden behind the plate, seen only where the true pose is visible
    assert np.all(bm.vsd(R, t + [0, 0, 80], R, t, scene, K, 15, bm.VSD_TAUS, mesh, True, d) == 1)
    # missing depth counts as visible (the 'bop19' visibility): the true pose still scores 0
    assert np.all(bm.vsd(R, t, R, t, np.zeros(SHAPE), K, 15, [0.05], mesh, True, d) == 0)
    # nothing visible at either pose: 1
    wall = np.full(SHAPE, 300.0)
    assert np.all(bm.vsd(R, t, R, t, wall, K, 15, [0.05, 0.3], mesh, True, d) == 1)


def test_vsd_of_an_occluded_object_counts_only_its_visible_part():
    """The true square covers columns 271..370 and rows 191..290; an occluder at 300 mm hides
    columns <= 320. A pose 20 mm to the right covers columns 291..390 at the same depth: visible
    in 321..390 (its pixels in front of the occluder's region are not), the true pose in 321..370.
    Union 70 columns, intersection 50 at equal depth: VSD = 20 / 70 for every tau (1/3 unoccluded)."""
    mesh = plate()
    d = 100 * math.sqrt(2)
    R, t = np.eye(3), np.array([0, 0, 600.0])
    cols = np.arange(640)[None, :].repeat(480, 0)
    free = _scene(mesh, R, t)
    scene = np.where(cols <= 320, 300.0, free)
    e = bm.vsd(R, t + [20, 0, 0], R, t, scene, K, 15, bm.VSD_TAUS, mesh, True, d)
    assert np.allclose(e, 2 / 7, atol=1e-12)
    assert np.allclose(bm.vsd(R, t + [20, 0, 0], R, t, free, K, 15, bm.VSD_TAUS, mesh, True, d), 1 / 3, atol=1e-12)
    # 5 mm farther on the visible half: distances 5 * ray / d, below every tau from 0.05 on (5 / 141 = 0.035)
    assert np.all(bm.vsd(R, t + [0, 0, 5], R, t, scene, K, 15, bm.VSD_TAUS, mesh, True, d)
                  == bm.vsd(R, t + [0, 0, 5], R, t, scene, K, 15, [0.05], mesh, True, d)[0])
    # not normalised: taus in mm; the truncated-linear cost of the ECCVW 2016 paper
    assert bm.vsd(R, t, R, t, scene, K, 15, [10.0], mesh, False, None)[0] == 0
    assert bm.vsd(R, t, R, t, scene, K, 15, [10.0], mesh, False, None, cost_type="tlinear")[0] == 0


# ----------------------------------------------------------------------------- AR on a tiny dataset
def _dataset(root):
    """Scene 1 of a BOP dataset (depth_scale 0.1): image 0 shows plate 1 (100 mm) at x = 0 and plate
    2 (60 mm) at x = -150, both at z = 600; image 1 shows plate 1, with plate 2 at z = 800 wholly
    hidden behind it (visib_fract 0, no target)."""
    from gen.formats.bop import models_info_entry
    from gen.formats.bopwrite import SceneWriter, write_dataset_info

    models = {1: plate(100.0), 2: plate(60.0)}
    write_dataset_info(root, {"K": K, "width": 640, "height": 480, "depth_scale": 0.1},
                       {k: {"vertices": v, "faces": f} for k, (v, f) in models.items()},
                       {k: models_info_entry(v) for k, (v, _) in models.items()})
    poses = {0: [(1, np.array([0, 0, 600.0])), (2, np.array([-150, 0, 600.0]))],
             1: [(1, np.array([0, 0, 600.0])), (2, np.array([0, 0, 800.0]))]}
    with SceneWriter(root / "test" / "000001", K, 640, 480, depth_scale=0.1) as w:
        for im, objs in poses.items():
            d, _ = render_many([models[o] for o, _ in objs], [np.eye(3)] * len(objs), [t for _, t in objs], K, SHAPE)
            front = np.where(d > 0, d, np.inf).argmin(0)
            seen = (d > 0).any(0)
            inst = np.where(seen, front + 1, 0)
            depth = np.where(seen, np.where(d > 0, d, np.inf).min(0), 1000.0)
            w.add_frame(np.zeros((480, 640, 3), np.uint8), depth,
                        [{"obj_id": o, "R": np.eye(3), "t": t, "mask": d[j] > 0} for j, (o, t) in enumerate(objs)],
                        inst, im_id=im)
    return root, poses


def _rows(poses, shift=(0, 0, 0)):
    rows = []
    for im, objs in poses.items():
        for o, t in objs:
            rows.append({"scene_id": 1, "im_id": im, "obj_id": o, "score": 0.9, "R": np.eye(3),
                         "t": t + (shift if (im, o) == (0, 1) else 0), "time": 0.1})
    return rows


def test_average_recall_on_a_tiny_dataset(tmp_path):
    root, poses = _dataset(tmp_path / "ds")
    good = ev.write_results(tmp_path / "good.csv", _rows(poses))
    rep = ev.main(good, root, protocol="bop", json_out=tmp_path / "r.json", markdown_out=tmp_path / "r.md")
    assert rep["targets"] == 3 and rep["frames"] == 2
    from gen.formats.bopscene import BopScene
    depth, _ = bs._depth(BopScene(root / "test" / "000001"), 0)      # PNG units * depth_scale 0.1 = mm
    assert depth[240, 320] == 600 and depth[0, 0] == 1000
    assert (rep["AR"], rep["AR_VSD"], rep["AR_MSSD"], rep["AR_MSPD"]) == (1.0, 1.0, 1.0, 1.0), ev.table(rep)
    assert json.loads((tmp_path / "r.json").read_text())["AR"] == 1.0
    md = (tmp_path / "r.md").read_text()
    assert "| all |  | 3 | 1.000 | 1.000 | 1.000 | 1.000 |" in md
    assert "| 2 | obj_000002 | 1 |" in md   # each object's name beside its id (the dataset's model file stem)
    # plate 1 of image 0 20 mm (20 px at z = 600) to the right, and an exact estimate of it with a
    # lower score (beyond the top-1 of its single instance: not scored):
    # VSD = 2 * 20 / (100 + 20) = 1/3 for every tau: correct at 0.35..0.5, 4 of 10 thresholds;
    # MSSD = 20 / (100 sqrt 2) = 0.141: 0.15..0.5, 8 of 10; MSPD = 20 px * 640 / 640: 25..50, 6 of 10
    rows = _rows(poses, (20, 0, 0)) + [{**_rows(poses)[0], "score": 0.5}]
    shifted = ev.write_results(tmp_path / "shift.csv", rows)
    rep = ev.main(shifted, root, protocol="bop")
    o1, o2 = rep["per_object"]["1"], rep["per_object"]["2"]
    assert o1["targets"] == 2 and o2["targets"] == 1 and o2["AR"] == 1.0
    assert o1["recall"]["mssd"] == [0.5, 0.5] + [1.0] * 8 and o1["recall"]["mspd"] == [0.5] * 4 + [1.0] * 6
    assert o1["recall"]["vsd"] == [[0.5] * 6 + [1.0] * 4] * 10
    assert o1["AR_VSD"] == pytest.approx(0.7) and o1["AR_MSSD"] == pytest.approx(0.9)
    assert o1["AR_MSPD"] == pytest.approx(0.8) and o1["AR"] == pytest.approx(0.8)
    # over all 3 targets: VSD (6 * 2/3 + 4) / 10, MSSD (2 * 2/3 + 8) / 10, MSPD (4 * 2/3 + 6) / 10
    assert rep["AR_VSD"] == pytest.approx(0.8) and rep["AR_MSSD"] == pytest.approx(2.8 / 3)
    assert rep["AR_MSPD"] == pytest.approx(2.6 / 3) and rep["AR"] == pytest.approx((0.8 + 2.8 / 3 + 2.6 / 3) / 3)
    assert "    1 obj_000001        2    0.700    0.900    0.800    0.800" in ev.table(rep)
    # a targets file: only plate 1 of image 0
    tg = tmp_path / "test_targets_bop19.json"
    tg.write_text(json.dumps([{"im_id": 0, "inst_count": 1, "obj_id": 1, "scene_id": 1}]))
    rep = ev.main(shifted, root, protocol="bop", targets=tg)
    assert rep["targets"] == 1 and list(rep["per_object"]) == ["1"]
    assert (rep["AR_VSD"], rep["AR_MSSD"], rep["AR_MSPD"]) == pytest.approx((0.4, 0.8, 0.6))
    assert rep["AR"] == pytest.approx(0.6)


def test_the_command_line_writes_the_bop_tables(tmp_path, capsys):
    from detect import cli

    root, poses = _dataset(tmp_path / "ds")
    res = ev.write_results(tmp_path / "r.csv", _rows(poses))
    md = tmp_path / "t.md"
    assert cli.main(["eval", "--results", str(res), "--dataset", str(root), "--protocol", "bop", "--json",
                     str(tmp_path / "t.json"), "--markdown", str(md)]) == 0
    out = capsys.readouterr().out
    assert "BOP 2019 protocol, 2 frames, 3 targets" in out and "AR_MSPD" in out
    assert md.read_text().startswith("BOP 2019 protocol") and json.loads((tmp_path / "t.json").read_text())["AR"] == 1
    # --targets belongs to the BOP protocol
    assert cli.main(["eval", "--results", str(res), "--dataset", str(root), "--targets", str(md)]) == 2
    assert "read by protocol 'bop' only" in capsys.readouterr().err
    # the other protocols' tables as Markdown too
    assert cli.main(["eval", "--results", str(res), "--dataset", str(root), "--markdown", str(md)]) == 0
    text = md.read_text()
    assert "| all |  | 3 | 0 | 0 | 1.000 | 1.000 | 1.000 |" in text
    assert "| obj | name | tp | fp | fn | precision | recall | F1 |\n|---:|---:|---:|---:|---:|---:|---:|---:|\n" in text


def test_markdown_tables_have_a_header_a_separator_per_column_and_one_line_per_row():
    from gen.formats.markdown import md_table

    assert md_table(["a", "b"], [[1, "x"], [2.5, None]]) == "| a | b |\n|---|---|\n| 1 | x |\n| 2.5 | None |\n"
    assert md_table(["n"], [], align="---:") == "| n |\n|---:|\n"


def test_matching_is_greedy_by_score_to_the_least_error_below_the_threshold():
    # two instances, two estimates: the first (best score) takes instance 1 (error 0.1 < 0.2),
    # leaving the second only instance 0 (0.3): below 0.35 but not below 0.25
    E = np.array([[0.2, 0.1], [0.3, 0.05]])[..., None]
    assert bs.greedy_tp(E, np.array([0.25, 0.35]), np.array([True, True])).tolist() == [1, 2]
    assert bs.greedy_tp(E, np.array([0.25, 0.35]), np.array([True, False])).tolist() == [1, 1]
    insts = [{"obj_id": 1, "visib_fract": v} for v in (0.2, 0.9, 0.05, 0.5)]
    assert bs.default_targets({(1, 0): insts}) == {(1, 0): {1: 3}}
    assert bs.valid_mask(insts, {1: 2}).tolist() == [False, True, False, True]


# ----------------------------------------------------------------------------- bad input
def test_bad_input_names_what_is_missing(tmp_path):
    root, poses = _dataset(tmp_path / "ds")
    res = ev.write_results(tmp_path / "r.csv", _rows(poses))
    tg = tmp_path / "targets.json"
    tg.write_text(json.dumps([{"im_id": 5, "inst_count": 1, "obj_id": 1, "scene_id": 1}]))
    with pytest.raises(InputError, match=r"targets.json: scene 1 image 5 is not in .*ground truth"):
        ev.main(res, root, protocol="bop", targets=tg)
    tg.write_text(json.dumps([{"im_id": 1, "inst_count": 1, "obj_id": 7, "scene_id": 1}]))
    with pytest.raises(InputError, match="scene 1 image 1 has no ground-truth instance of object 7"):
        ev.main(res, root, protocol="bop", targets=tg)
    tg.write_text(json.dumps([{"im_id": 1, "obj_id": 1, "scene_id": 1}]))
    with pytest.raises(FormatError, match=r"targets.json: entry 0 .*inst_count"):
        ev.main(res, root, protocol="bop", targets=tg)
    (root / "test" / "000001" / "depth" / "000000.png").unlink()
    with pytest.raises(InputError, match=r"depth/000000.png: missing; the BOP protocol's VSD needs"):
        ev.main(res, root, protocol="bop")
    (root / "test" / "000001" / "scene_gt_info.json").unlink()
    with pytest.raises(InputError, match=r"scene_gt_info.json: missing; the BOP protocol needs each instance's visib"):
        ev.main(res, root, protocol="bop")
    (root / "models" / "models_info.json").unlink()
    with pytest.raises(InputError, match=r"no models/models_info.json .*needs each object's diameter and symmetries"):
        ev.main(res, root, protocol="bop")
