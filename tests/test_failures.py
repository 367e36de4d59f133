"""detect.failures: each ground-truth instance lands in the stage that lost it, on hand-made
detector records whose answer is known by construction."""
from __future__ import annotations

import numpy as np
import pytest

from detect import eval as ev
from detect import failures as fl
from detect.filtering import Mode
from detect.pipeline import Detection
from gen.rotations import rodrigues

OID, D = 3, 100.0                                                   # object id, diameter mm
CENTRE = np.array([25.0, -15.0, 10.0])                              # the codebook's model centre, mm
PTS = np.random.default_rng(0).uniform(-50, 50, (400, 3)) * [1.0, 0.6, 0.4]   # an elongated box's points
R_G = rodrigues(np.array([0.3, -0.5, 0.2]))
T_G = np.array([20.0, -10.0, 700.0])
TRUTH = {"obj_id": OID, "R": R_G, "t": T_G, "visib_fract": 0.8}


def mode(R, t, oid=OID):
    """The Mode whose pose (R, centroid - R @ centre) is (R, t)."""
    return Mode(oid, t + R @ CENTRE, R, 1.0, np.zeros(0, np.int64), 1.0)


def hyp(start, R, t, accepted, score=0.5):
    """A verified hypothesis that started from mode ``start`` and ended at (R, t)."""
    return {"obj_id": start.obj_id, "R": R, "t": t, "accepted": accepted, "score": score, "visible": 0.9,
            "mode_R": start.R, "mode_centroid": start.centroid}


def det(R, t, score=0.5, oid=OID):
    return Detection(oid, R, t, score, 1.0, 0.9, None, np.zeros(0, np.int64))


OFF_T = T_G + [40.0, 0, 0]                                          # 40 mm away: not near, ADD 40 > 0.1 d
OFF_R = R_G @ rodrigues(np.array([0, 0, np.radians(30)]))          # turned 30 degrees: not near
RIGHT, WRONG = mode(R_G, T_G + [3.0, 0, 0]), mode(OFF_R, T_G)


def one(info, found, gt=(TRUTH,), **kw):
    rows = fl.classify(list(gt), info, found, {OID: CENTRE}, {OID: PTS}, {OID: D}, **kw)
    assert len(rows) == 1
    return rows[0]


def test_each_stage_by_construction():
    # found: a detection at the true pose
    assert one({"modes": [RIGHT], "hypotheses": []}, [det(R_G, T_G)])["stage"] == "found"
    # no_mode: the object's only modes are 40 mm or 30 degrees away; another object's right mode does not count
    r = one({"modes": [WRONG, mode(R_G, OFF_T), mode(R_G, T_G, oid=OID + 1)], "hypotheses": []}, [])
    assert r["stage"] == "no_mode" and r["nearest"]["kind"] == "mode" and r["placed"]      # WRONG: right place
    assert not one({"modes": [mode(R_G, OFF_T)], "hypotheses": []}, [])["placed"]
    # ranking: the right mode is there, only the wrong one was verified
    r = one({"modes": [WRONG, RIGHT], "hypotheses": [hyp(WRONG, OFF_R, T_G, True)]}, [det(OFF_R, T_G)])
    assert r["stage"] == "ranking"
    assert r["nearest"]["gap_mm"] == pytest.approx(3.0) and r["nearest"]["gap_deg"] < 1e-6
    # refused: the right mode verified, ICP kept it right, verification refused it
    r = one({"modes": [RIGHT], "hypotheses": [hyp(RIGHT, R_G, T_G, False, score=0.2)]}, [])
    assert r["stage"] == "refused" and r["detail"].startswith("right pose refused: score 0.20")
    # refused: the right mode verified, ICP moved it 40 mm off, then refused
    r = one({"modes": [RIGHT], "hypotheses": [hyp(RIGHT, R_G, OFF_T, False)]}, [])
    assert r["stage"] == "refused" and r["detail"].startswith("ICP moved it off: ADD 40.0 mm")
    # wrong_pose: the right mode accepted after ICP moved it off
    r = one({"modes": [RIGHT], "hypotheses": [hyp(RIGHT, R_G, OFF_T, True)]}, [det(R_G, OFF_T)])
    assert r["stage"] == "wrong_pose" and "ICP moved it off" in r["detail"]
    # wrong_pose: the right pose accepted but a better-scored wrong detection of the object is what came out
    r = one({"modes": [RIGHT, WRONG],
             "hypotheses": [hyp(RIGHT, R_G, T_G, True, 0.6), hyp(WRONG, OFF_R, T_G, True, 0.9)]},
            [det(OFF_R, T_G, 0.9)])
    assert r["stage"] == "wrong_pose" and "lost to another detection" in r["detail"]


def test_instances_below_min_visib_get_no_row_and_others_keep_their_index():
    low = dict(TRUTH, visib_fract=0.05)
    rows = fl.classify([low, TRUTH], {"modes": [], "hypotheses": []}, [], {OID: CENTRE}, {OID: PTS}, {OID: D})
    assert [(r["index"], r["stage"], r["nearest"]) for r in rows] == [(1, "no_mode", None)]


def test_a_mode_turned_by_a_symmetry_is_near_only_with_the_symmetry():
    S = np.eye(4)
    S[:3, :3] = rodrigues(np.array([0, 0, np.pi]))          # half a turn about the model's z axis
    S[:3, 3] = [2.0, 0, 0]
    syms = fl.symmetry_transforms({"symmetries_discrete": [S.reshape(-1).tolist()]})
    assert syms.shape == (2, 4, 4) and np.allclose(syms[0], np.eye(4))
    turned = mode(R_G @ S[:3, :3], T_G + R_G @ S[:3, 3])
    info = {"modes": [turned], "hypotheses": []}
    assert one(info, [])["stage"] == "no_mode"
    assert one(info, [], symmetric={OID}, symmetries={OID: syms})["stage"] == "ranking"


def test_continuous_symmetries_are_sampled_rotations_about_the_axis():
    syms = fl.symmetry_transforms({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}, steps=12)
    assert syms.shape == (12, 4, 4)
    R = syms[:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12) and np.allclose(R[:, :, 2], [0, 0, 1])
    assert fl.near(R_G @ R[5], T_G, R_G, T_G, syms) and not fl.near(R_G @ R[5], T_G, R_G, T_G)


def test_found_is_the_instances_protocols_matching():
    """Two instances of one object, two detections: the better one takes the instance it fits first;
    the found count equals detect.eval's true positives on the same frame."""
    second = {"obj_id": OID, "R": R_G, "t": T_G + [300.0, 0, 0], "visib_fract": 0.9}
    found = [det(R_G, T_G + [2.0, 0, 0], 0.9), det(OFF_R, second["t"], 0.8)]
    rows = fl.classify([TRUTH, second], {"modes": [], "hypotheses": []}, found, {OID: CENTRE}, {OID: PTS}, {OID: D})
    assert [r["stage"] for r in rows] == ["found", "no_mode"]
    csv = [{"scene_id": 1, "im_id": 0, "obj_id": d.obj_id, "score": d.score, "R": d.R, "t": d.t} for d in found]
    rep = ev.score_instances(csv, {(1, 0): [TRUTH, second]}, {OID: PTS}, {OID: D})
    assert rep["tp"] == sum(r["stage"] == "found" for r in rows) == 1 and rep["fn"] == 1


def test_tally_counts_stages_per_object_and_the_table_lists_them():
    rows = [{"obj_id": 1, "stage": "found"}, {"obj_id": 1, "stage": "ranking"},
            {"obj_id": 2, "stage": "no_mode", "placed": True}]
    tab = fl.tally(rows, {1: "ape"})
    assert tab["per_object"][1] == {"name": "ape", "instances": 2, "found": 1, "no_mode": 0, "ranking": 1,
                                    "refused": 0, "wrong_pose": 0, "no_mode_placed": 0, "recall": 0.5}
    assert tab["total"]["instances"] == 3 and tab["total"]["recall"] == pytest.approx(1 / 3)
    md = fl.markdown(tab).splitlines()
    assert md[0] == "| object | instances | found | no_mode (placed) | ranking | refused | wrong_pose | recall |"
    assert md[2] == "| ape (1) | 2 | 1 | 0 (0) | 1 | 0 | 0 | 0.500 |"
    assert md[-1].startswith("| **all** | 3 | 1 | 1 (1) | 1 |")


def test_recall_by_size_puts_each_instance_in_one_bin():
    rows = [{"stage": "found", "size_px": 30.0}, {"stage": "no_mode", "size_px": 59.9},
            {"stage": "found", "size_px": 60.0}, {"stage": "refused", "size_px": 75.0},
            {"stage": "found", "size_px": 400.0}]
    bins = fl.by_size(rows, (60, 80, 100))
    assert [(b["lo"], b["hi"]) for b in bins] == [(0, 60), (60, 80), (80, 100), (100, None)]
    assert [b["instances"] for b in bins] == [2, 2, 0, 1]
    assert [b["found"] for b in bins] == [1, 1, 0, 1] and bins[0]["no_mode"] == 1 and bins[1]["refused"] == 1
    assert bins[0]["recall"] == 0.5 and np.isnan(bins[2]["recall"]) and bins[3]["recall"] == 1.0
    md = fl.size_markdown(bins).splitlines()
    assert md[2].startswith("| < 60 | 2 | 1 | 1 |") and md[4].startswith("| 80-100 | 0 |") and md[4].endswith("| - |")
    assert md[5].startswith("| >= 100 | 1 |")


@pytest.mark.blender
def test_the_benchmark_classifies_every_instance_of_a_generated_frame(tmp_path, builtin_frame, monkeypatch):
    """End to end: views of the three built-in objects (level 1), a codebook, one generated
    'occlusion' frame, ``benchmarks.failures``: one row per instance visible enough, its found
    count the instances protocol's true positives on the detections it recorded, one picture
    per miss, the table written."""
    import json

    from benchmarks import failures as bench
    ds = builtin_frame["dataset"]
    rep = bench.main({}, {"codebook": builtin_frame["codebook"], "dataset": ds}, tmp_path / "out")
    gt, points, diameters, symmetric = ev.ground_truth(ds)
    visible = [g for insts in gt.values() for g in insts if g["visib_fract"] >= 0.1]
    assert len(rep["rows"]) == rep["table"]["total"]["instances"] == len(visible) > 0
    assert all(r["stage"] in fl.STAGES for r in rep["rows"])
    scored = ev.score_instances([dict(d, R=np.array(d["R"]), t=np.array(d["t"])) for d in rep["detections"]], gt,
                                points, diameters, symmetric)
    assert rep["table"]["total"]["found"] == scored["tp"]
    misses = sorted(p.name for p in (tmp_path / "out" / "misses").iterdir())
    assert len(misses) == len(visible) - scored["tp"]
    assert all(any(n.endswith(f"_obj{r['obj_id']:02d}_gt{r['index']}_{r['stage']}.png") for n in misses)
               for r in rep["rows"] if r["stage"] != "found")
    assert json.loads((tmp_path / "out" / "failures.json").read_text())["table"]["total"] == rep["table"]["total"]
    assert sum(b["instances"] for b in rep["by_size"]) == len(visible)
    assert sum(b["found"] for b in rep["by_size"]) == scored["tp"]
    assert all(0 < r["size_px"] < 2000 for r in rep["rows"])
    md = (tmp_path / "out" / "failures.md").read_text().splitlines()
    assert any(line.startswith("| **all** |") for line in md)
    assert rep["true_positives"] == scored["tp"] and rep["detected"] == len(rep["detections"])
    assert rep["precision"] == (scored["tp"] / len(rep["detections"]) if rep["detections"] else 0.0)
    assert f"Precision {rep['precision']:.3f} ({scored['tp']} of {len(rep['detections'])} detections right)" in md[-1]
    # --named: the detector is told each frame's annotated objects, and the report says so
    import detect

    asked = []
    call = detect.Detector.__call__

    def spy(self, rgb, depth, K, objects=None, info=None):
        asked.append(objects)
        return call(self, rgb, depth, K, objects=objects, info=info)

    monkeypatch.setattr(detect.Detector, "__call__", spy)
    named = bench.main({"named": True}, {"codebook": builtin_frame["codebook"], "dataset": ds}, tmp_path / "named")
    assert asked == [sorted({int(g["obj_id"]) for g in insts}) for _, insts in sorted(gt.items())]
    assert named["named"] and len(named["rows"]) == len(visible)
    assert "objects named (each frame its annotated ones)" in (tmp_path / "named" / "failures.md").read_text()
