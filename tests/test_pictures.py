"""detect.pictures' detections picture and detect.drawing: what a reader relies on (the estimate and
the ground truth in their own colours on their own outlines, labels apart and inside the frame, one
crop per detection, the names used), on a synthetic frame with a cube whose silhouette is known."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from detect import drawing
from detect import pictures as pics

H, W = 120, 160
K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])


def cube(side: float = 40.0):
    """A closed cube mesh, (8, 3) float mm and (12, 3) int, centred on the origin."""
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64) * side / 2
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return SimpleNamespace(vertices=v, faces=np.array(f, np.int64))


def square(x0, y0, x1, y1):
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def detection(obj_id, t, mask, score=0.9):
    return SimpleNamespace(obj_id=obj_id, R=np.eye(3), t=np.asarray(t, np.float64), score=score, mask=mask)


def overlap(a, b) -> int:
    """Pixels two boxes (x0, y0, x1, y1) share."""
    return max(0, min(a[2], b[2]) - max(a[0], b[0])) * max(0, min(a[3], b[3]) - max(a[1], b[1]))


def frame():
    return np.full((H, W, 3), 128, np.uint8)


def colour_at(img, col):
    return (img == np.asarray(col, np.uint8)).all(2)


def truth_silhouette(t):
    from gen.raster import silhouettes
    m = cube()
    return silhouettes([(m.vertices, m.faces)], [np.eye(3)], [np.asarray(t, np.float64)], K, (H, W))[0]


def test_estimate_and_truth_are_drawn_on_their_own_outlines_in_their_own_colours():
    t_gt = [-40.0, 0.0, 400.0]                       # the cube, left of the centre
    est = square(100, 40, 130, 70)                   # a detection elsewhere: the outlines apart
    gt = [{"obj_id": 8, "R": np.eye(3), "t": np.array(t_gt)}]
    pic = pics.detections_picture(frame(), K, [detection(8, [60.0, 0, 400], est)], {8: "driller"}, gt,
                                  {8: cube()})
    img = pic.image[:H, :W]
    strip = pic.image[H:, :W]                        # the legend: a swatch of each line under the frame
    assert colour_at(strip, pics.TRUTH).any() and colour_at(strip, pics.ESTIMATE).any()
    sil = truth_silhouette(t_gt)
    assert sil.sum() > 100
    blue, orange = colour_at(img, pics.TRUTH), colour_at(img, pics.ESTIMATE)
    assert blue.sum() > 20 and orange.sum() > 20
    on_truth = drawing.outline(sil, 2)
    on_est = drawing.outline(est, 2)
    assert not (blue & ~on_truth).any()              # the ground truth's colour only on its outline,
    assert (blue & on_truth).sum() >= on_truth.sum() // 3   # dashed: a good part of it
    orange_outside_labels = orange.copy()
    for x0, y0, x1, y1 in pic.labels:
        orange_outside_labels[y0:y1, x0:x1] = False
    assert not (orange_outside_labels & ~drawing.grow(on_est, 1) & ~_leader_pixels(img, pic)).any()
    assert (orange & on_est).sum() == on_est.sum()   # the estimate's outline solid, all of it


def _leader_pixels(img, pic):
    """Pixels a leader line may take: between each label and its object (a generous band)."""
    m = np.zeros(img.shape[:2], bool)
    for x0, y0, x1, y1 in pic.labels:
        m[max(y0 - 40, 0): y1 + 40, max(x0 - 40, 0): x1 + 40] = True
    return m


def test_one_crop_per_detection_beside_the_frame_and_the_picture_holds_them():
    dets = [detection(1, [0, 0, 400], square(10 + 25 * k, 20, 30 + 25 * k, 50), 0.9 - 0.1 * k) for k in range(5)]
    pic = pics.detections_picture(frame(), K, dets, {}, None, {})
    assert len(pic.tiles) == 5
    hgt, wid = pic.image.shape[:2]
    for x0, y0, x1, y1 in pic.tiles:
        assert x0 >= W and x1 <= wid and y1 <= hgt and x1 - x0 == pics.TILE
        tile = pic.image[y0:y1, x0:x1]
        assert colour_at(tile[: pics.TILE], pics.ESTIMATE).any()     # the crop shows the outline
    boxes = pic.tiles
    assert all(overlap(a, b) == 0 for i, a in enumerate(boxes) for b in boxes[i + 1:])
    assert pic.image.shape[1] == W + pics.GAP + len({b[0] for b in boxes}) * (pics.TILE + pics.GAP)


def test_no_detection_gives_the_frame_and_its_legend_only():
    pic = pics.detections_picture(frame(), K, [], {}, None, {})
    assert pic.tiles == [] and pic.labels == [] and pic.image.shape[1] == W and pic.image.shape[0] > H
    assert not colour_at(pic.image, pics.TRUTH).any()                 # no ground truth, no swatch


def test_labels_say_name_and_score_lie_in_the_frame_and_do_not_overlap():
    h, w = 2 * H, 2 * W
    mask = np.zeros((h, w), bool)
    mask[100:140, 140:180] = True                    # ten detections at one place: the labels must move apart
    dets = [detection(8, [0, 0, 400], mask, 0.95 - 0.05 * k) for k in range(10)]
    pic = pics.detections_picture(np.full((h, w, 3), 128, np.uint8), K, dets, {8: "driller"}, None, {})
    assert len(pic.labels) == 10
    for k, (x0, y0, x1, y1) in enumerate(pic.labels, 1):
        assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h
        assert (x1 - x0, y1 - y0) == drawing.text_size(f"#{k} driller {dets[k - 1].score:.2f}")
        box = pic.image[y0:y1, x0:x1]
        assert (box == 0).all(2).sum() > 10 and colour_at(box, pics.ESTIMATE).sum() > box.size // 6   # text on the box
    labs = pic.labels
    assert all(overlap(a, b) == 0 for i, a in enumerate(labs) for b in labs[i + 1:])
    gaps = [max(140 - x1, x0 - 180, 100 - y1, y0 - 140, 0) for x0, y0, x1, y1 in labs]
    assert max(gaps) <= 5 * (labs[0][3] - labs[0][1] + 1), gaps   # stacked around the object, not strewn


def test_an_object_without_a_name_is_labelled_by_its_id():
    pic = pics.detections_picture(frame(), K, [detection(5, [0, 0, 400], square(60, 50, 90, 80), 0.5)], {}, None, {})
    x0, y0, x1, y1 = pic.labels[0]
    assert (x1 - x0, y1 - y0) == drawing.text_size("#1 object 5 0.50")


def test_a_missed_ground_truth_instance_is_outlined_and_labelled_not_found():
    t_gt = [-40.0, 0.0, 400.0]
    gt = [{"obj_id": 8, "R": np.eye(3), "t": np.array(t_gt)}]
    pic = pics.detections_picture(frame(), K, [], {8: "driller"}, gt, {8: cube()})
    assert len(pic.labels) == 1
    x0, y0, x1, y1 = pic.labels[0]
    assert (x1 - x0, y1 - y0) == drawing.text_size("not found: driller")
    assert colour_at(pic.image[y0:y1, x0:x1], pics.TRUTH).any()
    assert (colour_at(pic.image[:H, :W], pics.TRUTH) & drawing.outline(truth_silhouette(t_gt), 2)).sum() > 20


def test_ground_truth_of_an_object_without_a_model_is_left_out():
    gt = [{"obj_id": 3, "R": np.eye(3), "t": np.array([0.0, 0, 400])}]
    pic = pics.detections_picture(frame(), K, [], {}, gt, {8: cube()})
    assert pic.labels == [] and not colour_at(pic.image[:H, :W], pics.TRUTH).any()


def test_each_detection_is_matched_to_the_nearest_free_instance_of_its_object():
    gt = [{"obj_id": 1, "t": [0, 0, 500]}, {"obj_id": 1, "t": [100, 0, 500]}, {"obj_id": 2, "t": [0, 0, 500]}]
    m = np.zeros((H, W), bool)
    found = [detection(1, [90, 0, 500], m), detection(1, [95, 0, 500], m), detection(1, [0, 0, 500], m),
             detection(4, [0, 0, 500], m)]
    assert pics.match_truth(found, gt) == [1, 0, None, None]
    assert pics.match_truth(found, None) == [None] * 4


@pytest.mark.parametrize("n", [1, 4, 12])
def test_place_labels_keeps_every_label_inside_and_apart(n):
    boxes = [(150, 110, 160, 120)] * n                 # all at the bottom right corner
    placed = drawing.place_labels([(40, 15)] * n, boxes, (H, W))
    assert all(0 <= x0 and x1 <= W and 0 <= y0 and y1 <= H for x0, y0, x1, y1 in placed)
    assert all(overlap(a, b) == 0 for i, a in enumerate(placed) for b in placed[i + 1:])


def test_crop_pads_past_the_image_and_scales_masks_by_nearest():
    img = np.arange(H * W * 3, dtype=np.uint8).reshape(H, W, 3)
    box = drawing.square_around((0, 0, 20, 20))
    assert box[0] < 0 and box[2] - box[0] == box[3] - box[1]
    out = drawing.crop(img, box, 50)
    assert out.shape == (50, 50, 3) and (out[0, 0] == 0).all()      # past the image: black
    m = drawing.crop(square(0, 0, 20, 20), box, 50)
    assert m.dtype == bool and m.shape == (50, 50) and 0 < m.sum() < 2500


def test_pose_notes_give_the_error_against_the_matched_instance_or_say_why_there_is_none():
    Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])          # 90 degrees about z
    gt = [{"obj_id": 1, "R": Rz, "t": [0.0, 0, 500]}]
    m = np.zeros((H, W), bool)
    found = [detection(1, [3, 4, 500], m), detection(1, [50, 0, 500], m), detection(2, [0, 0, 500], m)]
    notes = pics.pose_notes(found, gt, pics.match_truth(found, gt))
    assert notes == ["t 5.0 mm, R 90.0°", "ground truth matched to #1", "not in the ground truth"]
    assert pics.pose_notes(found[:1], None, [None]) == ["ground truth not known"]


def test_detect_run_hands_the_pictures_the_scenes_ground_truth_or_none(tmp_path, monkeypatch):
    """``detect run`` on a BOP scene gives the frame's scene_gt.json entry to the pictures, and None
    (not known, rather than "nothing there") for a scene without scene_gt.json."""
    import io

    from detect import run
    from gen.formats.bopscene import BopScene
    from gen.formats.bopwrite import SceneWriter

    d = tmp_path / "ds" / "test" / "000000"
    mask = square(60, 40, 100, 80)
    depth = np.where(mask, 700.0, 800.0).astype(np.float32)
    with SceneWriter(d, K, W, H) as wr:
        wr.add_frame(frame(), depth, [{"obj_id": 1, "R": np.eye(3), "t": [0, 0, 700.0], "mask": mask}],
                     mask.astype(np.int32))
    seen = []
    monkeypatch.setattr(pics, "frame_pictures", lambda *a, gt=None, **k: seen.append(gt))

    class Found:                         # a detector that finds nothing and reports what run records
        def __call__(self, rgb, depth, K, objects=None, info=None):
            info.update(timings={"total": 0.0}, hypotheses=[])
            return []

    run.detect_frame(Found(), BopScene(d), "test", 0, 0, [1], tmp_path / "out", True, io.StringIO())
    assert len(seen) == 1 and [g["obj_id"] for g in seen[0]] == [1] and np.allclose(seen[0][0]["t"], [0, 0, 700])
    (d / "scene_gt.json").unlink()
    run.detect_frame(Found(), BopScene(d), "test", 0, 0, [1], tmp_path / "out2", True, io.StringIO())
    assert seen[1] is None
