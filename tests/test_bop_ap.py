"""The BOP 2024 6D detection average precision of ``detect eval --protocol bop``
(:mod:`detect.bop_ap`), on cases whose precision / recall curves are worked out by hand."""
from __future__ import annotations

import json

import numpy as np
import pytest

from detect import bop_ap as ap
from detect import bop_score as bs
from detect import eval as ev
from gen.errors import FormatError, InputError
from test_bop_metrics import _dataset

TP, FP, IG = ap.TP, ap.FP, ap.IGNORED


def _ap(scores, kinds, instances):
    return ap.average_precision(*ap.precision_recall(scores, kinds, instances))


# ----------------------------------------------------------------------------- the curve and its AP
def test_three_detections_two_instances_give_the_hand_computed_ap():
    # by score: TP, FP, TP -> recall 0.5, 0.5, 1; precision 1, 0.5, 2/3. The 51 recall levels
    # 0, 0.01, ..., 0.5 see precision 1 at a recall >= them, the 50 levels above see 2/3
    rec, pre = ap.precision_recall([0.9, 0.8, 0.7], [TP, FP, TP], 2)
    assert rec.tolist() == [0.5, 0.5, 1.0] and pre.tolist() == pytest.approx([1.0, 0.5, 2 / 3])
    assert ap.average_precision(rec, pre) == pytest.approx((51 * 1 + 50 * 2 / 3) / 101)


def test_ranking_by_score_decides_the_ap():
    # the same three detections given in another order: sorted by score, the result is the same
    assert _ap([0.7, 0.9, 0.8], [TP, TP, FP], 2) == pytest.approx((51 + 50 * 2 / 3) / 101)
    # the false positive ranked first: precision 0, 1/2, 2/3 at recall 0, 0.5, 1 -> 2/3 at every level
    assert _ap([0.9, 0.8, 0.7], [FP, TP, TP], 2) == pytest.approx(2 / 3)
    # ties keep the order given (the toolkit's stable sort)
    assert _ap([0.5, 0.5], [FP, TP], 1) == pytest.approx(0.5)
    assert _ap([0.5, 0.5], [TP, FP], 1) == 1.0


def test_no_detection_gives_zero_and_a_perfect_run_gives_one():
    assert _ap([], [], 3) == 0.0
    assert _ap([0.9, 0.2, 0.5], [TP, TP, TP], 3) == 1.0
    # a perfect run that then adds false positives below every true one still has AP 1
    assert _ap([0.9, 0.8, 0.1, 0.05], [TP, TP, FP, FP], 2) == 1.0
    # half the instances found, nothing false: precision 1 up to recall 0.5, 0 beyond
    assert _ap([0.9], [TP], 2) == pytest.approx(51 / 101)


def test_ignored_detections_neither_help_nor_hurt():
    base = _ap([0.9, 0.6, 0.3], [TP, FP, TP], 2)
    assert _ap([0.95, 0.9, 0.7, 0.6, 0.3], [IG, TP, IG, FP, TP], 2) == base


# ----------------------------------------------------------------------------- matching
def test_a_duplicate_detection_is_a_false_positive():
    # two estimates on the one instance: the better scored takes it, the second finds it taken
    taken = ap.match(np.array([[0.01], [0.01]]), [0.05, 0.5])
    assert taken.tolist() == [[0, 0], [-1, -1]]
    assert ap.status(taken, np.array([True])).tolist() == [[TP, TP], [FP, FP]]


def test_matching_takes_the_least_error_strictly_below_the_threshold():
    E = np.array([[0.2, 0.1], [0.3, 0.05], [0.1, np.nan]])
    # at 0.25 the first estimate takes instance 1 (0.1), the second finds only 0.3 left: none; the
    # third takes instance 0; at 0.1 nothing is below (strictly); at 0.35 everyone gets one
    assert ap.match(E, [0.1, 0.25, 0.35]).T.tolist() == [[-1, 1, -1], [1, -1, 0], [1, 0, -1]]
    # an instance of low visibility taken: the estimate is ignored, not a false positive
    assert ap.status(ap.match(E, [0.25]), np.array([False, True])).ravel().tolist() == [TP, FP, IG]
    assert ap.match(np.zeros((2, 0)), [0.1]).tolist() == [[-1], [-1]]


def test_each_image_keeps_its_hundred_best_estimates():
    rows = [{"scene_id": 1, "im_id": 0, "score": s} for s in np.linspace(0, 1, 102)] + \
           [{"scene_id": 1, "im_id": 1, "score": 0.0}]
    kept = ap.top_per_image(rows)
    assert len(kept) == 101 and min(r["score"] for r in kept if r["im_id"] == 0) == pytest.approx(2 / 101)


# ----------------------------------------------------------------------------- on a written dataset
def _est(im, obj, t, score):
    return {"scene_id": 1, "im_id": im, "obj_id": obj, "score": score, "R": np.eye(3), "t": np.asarray(t, float),
            "time": 0.1}


def _perfect(poses):
    return [_est(im, o, t, 0.9 - 0.1 * im) for im, objs in poses.items() for o, t in objs if (im, o) != (1, 2)]


def test_ap_on_a_tiny_dataset(tmp_path):
    """Plate 1 (two instances, both visible) and plate 2 (one visible in image 0, one wholly
    hidden in image 1); see test_bop_metrics._dataset."""
    root, poses = _dataset(tmp_path / "ds")
    res = ev.write_results(tmp_path / "good.csv", _perfect(poses))
    rep = ev.main(res, root, protocol="bop", json_out=tmp_path / "r.json", markdown_out=tmp_path / "r.md")
    assert (rep["AP"], rep["AP_MSSD"], rep["AP_MSPD"]) == (1.0, 1.0, 1.0), ev.table(rep)
    assert rep["ap"]["instances"] == 3 and rep["ap"]["objects"] == 2
    assert json.loads((tmp_path / "r.json").read_text())["per_object"]["2"]["AP"] == 1.0
    assert "| all |  | 3 | 1.000 | 1.000 | 1.000 | 1.000 | 1.000 | 1.000 | 1.000 |" in (tmp_path / "r.md").read_text()
    assert "AP_MSSD  AP_MSPD       AP" in ev.table(rep) and "AP: BOP 2024 6D detection, 3 instances" in ev.table(rep)

    # plate 1 of image 0 20 mm to the right (score 0.9), an exact copy of it (0.5), plate 1 of
    # image 1 exact (0.8): MSSD 20 / (100 sqrt 2) = 0.141 is right from threshold 0.15 on (8 of
    # 10), MSPD 20 px from 25 px (6 of 10). Where the moved one is right: TP, TP, then the copy
    # finds its instance taken: FP -> AP 1. Where it is wrong: FP, TP, TP -> AP 2/3.
    rows = [_est(0, 1, [20, 0, 600], 0.9), _est(0, 1, [0, 0, 600], 0.5), _est(1, 1, [0, 0, 600], 0.8),
            _est(0, 2, [-150, 0, 600], 0.9)]
    rep = ev.main(ev.write_results(tmp_path / "moved.csv", rows), root, protocol="bop")
    o1 = rep["ap"]["per_object"]["1"]
    assert o1["ap"]["mssd"] == pytest.approx([2 / 3] * 2 + [1] * 8)
    assert o1["ap"]["mspd"] == pytest.approx([2 / 3] * 4 + [1] * 6)
    assert rep["per_object"]["1"]["AP_MSSD"] == pytest.approx(2.8 / 3) and o1["AP_MSPD"] == pytest.approx(2.6 / 3)
    assert rep["AP_MSSD"] == pytest.approx((2.8 / 3 + 1) / 2) and rep["AP_MSPD"] == pytest.approx((2.6 / 3 + 1) / 2)
    assert rep["AP"] == pytest.approx((rep["AP_MSSD"] + rep["AP_MSPD"]) / 2)

    # the hidden plate 2 of image 1 (visib_fract 0) found, with the best score of all: ignored,
    # the AP as before; a wrong plate 2 there instead: a false positive above the true one
    hidden = ev.main(ev.write_results(tmp_path / "h.csv", rows + [_est(1, 2, [0, 0, 800], 0.95)]), root, protocol="bop")
    assert hidden["AP"] == rep["AP"] and hidden["ap"]["estimates"] == rep["ap"]["estimates"] + 1
    wrong = ev.main(ev.write_results(tmp_path / "w.csv", rows + [_est(1, 2, [150, 0, 600], 0.95)]), root,
                    protocol="bop")
    assert wrong["ap"]["per_object"]["2"]["AP"] == pytest.approx(0.5)       # precision 0 then 1/2 at recall 1

    # nothing found of plate 2: its AP 0, and it still counts in the mean over objects
    none2 = ev.main(ev.write_results(tmp_path / "n.csv", [r for r in rows if r["obj_id"] == 1]), root, protocol="bop")
    assert none2["ap"]["per_object"]["2"]["AP"] == 0.0
    assert none2["AP_MSSD"] == pytest.approx(2.8 / 3 / 2)


def test_an_object_absent_from_its_image_is_not_scored_and_one_seen_only_hidden_is_left_out(tmp_path):
    root, poses = _dataset(tmp_path / "ds")
    ds = bs.load_dataset(root)
    models = bs.load_models(ds, {1, 2})
    rows = _perfect(poses)
    full = ap.evaluate(rows, ds["gt"], ds["scenes"], models)
    # image 1 without its (hidden) plate 2 in the ground truth: a plate 2 estimate there is of an
    # object absent from its image, which the toolkit does not score (no true, no false positive)
    gt = {f: [i for i in v if f != (1, 1) or i["obj_id"] == 1] for f, v in ds["gt"].items()}
    absent = ap.evaluate(rows + [_est(1, 2, [150, 0, 600], 0.95)], gt, ds["scenes"], models)
    assert absent["AP"] == full["AP"] == 1.0 and absent["unscored"] == 1 and full["unscored"] == 0
    # image 1 alone: plate 2 has only its hidden instance there, so it is no object of the AP
    one = ap.evaluate(rows, {(1, 1): ds["gt"][(1, 1)]}, ds["scenes"], models)
    assert list(one["per_object"]) == ["1"] and one["instances"] == 1
    with pytest.raises(InputError, match=r"no ground-truth instance with visib_fract >= 0.1 in the 1 frames"):
        ap.evaluate(rows, {(1, 1): [i for i in ds["gt"][(1, 1)] if i["obj_id"] == 2]}, ds["scenes"], models)


def test_the_image_width_is_read_from_the_frame_and_a_bad_file_is_named(tmp_path):
    root, poses = _dataset(tmp_path / "ds")
    sc = bs.load_dataset(root)["scenes"][1]
    assert ap.image_width(sc, 0) == 640
    sc.path("depth", 0).write_bytes(b"not a png at all, but long enough")
    with pytest.raises(FormatError, match=r"depth/000000.png: not a PNG file"):
        ap.image_width(sc, 0)


def test_targets_of_hidden_instances_only_give_ar_and_no_ap(tmp_path):
    # image 1 with its plate 1 made 5 % visible: a targets file naming it has AR targets (the
    # n most visible instances, whatever their visibility) but nothing for AP to find
    root, poses = _dataset(tmp_path / "ds")
    info = root / "test" / "000001" / "scene_gt_info.json"
    data = json.loads(info.read_text())
    data["1"][0]["visib_fract"] = 0.05
    info.write_text(json.dumps(data))
    tg = tmp_path / "test_targets_bop19.json"
    tg.write_text(json.dumps([{"im_id": 1, "inst_count": 1, "obj_id": 1, "scene_id": 1}]))
    rep = ev.main(ev.write_results(tmp_path / "r.csv", _perfect(poses)), root, protocol="bop", targets=tg)
    assert rep["AR"] == 1.0 and rep["AP"] is None and rep["ap"] is None and rep["per_object"]["1"]["AP"] is None
    assert "    1 obj_000001        1    1.000    1.000    1.000    1.000        -        -        -" in ev.table(rep)
