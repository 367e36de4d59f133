"""Plausibility checks at the detector's boundary: an impossible setting,
an unusable codebook or a mesh moved away is one error before the first frame; a frame whose
depth is scaled or 8-bit, or whose K does not fit the image, is refused with one line naming the
value, instead of giving wrong or no detections without a word."""
from __future__ import annotations

import io
import math
import shutil

import numpy as np
import pytest
from conftest import cli_error, synthetic_views

from detect import cli as detect_cli
from detect import filtering, sampling, verification, voting
from gen.errors import ConfError, InputError

# LM-O's Kinect intrinsics (lmo/camera.json), for its 640x480 images
K_LMO = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
NAN, INF = float("nan"), float("inf")


def _build(root, ids=(1,)):
    """A codebook of synthetic card views (the views at 800 mm), each object with a box mesh."""
    import trimesh

    from codebook import build
    from gen.models import Model, save_prepared
    views = {}
    for oid in ids:
        views[oid] = synthetic_views(root / f"obj_{oid:06d}", oid)
        box = trimesh.creation.box((60.0, 50.0, 10.0 + 10.0 * oid))
        save_prepared(Model(np.asarray(box.vertices), np.asarray(box.faces), None), views[oid] / "model.npz")
    return build.main({"step": 8, "threads": 1, "inplane": [0.0]}, views, root / "cb", log=io.StringIO())


@pytest.fixture(scope="module")
def cb(tmp_path_factory):
    return _build(tmp_path_factory.mktemp("boundary"), (1, 2))


@pytest.fixture(scope="module")
def det(cb):
    from detect.pipeline import Detector
    return Detector(cb)


def _written(out) -> list[str]:
    return sorted(str(p) for p in out.rglob("*")) if out.exists() else []


# ---------------------------------------------------------------------------------------------
# the configuration: every key, impossible values refused by resolve and by `detect run --set`

BAD = [
    ("step", 0), ("step", -1), ("step", 2.5), ("step", True), ("step", "8"),
    ("sampling.skip_plane", 1), ("sampling.skip_plane", "yes"),
    ("sampling.plane_mm", 0), ("sampling.plane_mm", NAN), ("sampling.plane_mm", -8.0),
    ("sampling.min_fraction", 1.5), ("sampling.min_fraction", -0.1),
    ("sampling.iterations", 0), ("sampling.iterations", 1.5), ("sampling.seed", -1), ("sampling.seed", "a"),
    ("k", 0), ("k", -1), ("k", True), ("k", 1.5), ("k", "3"), ("k", INF), ("k", [3]),
    ("distinct", 0), ("distinct", -3), ("distinct", 1.5), ("distinct", True), ("distinct", "3"),
    ("turns", 0), ("turns", 2.5), ("turns", False), ("turn_stride", 0), ("turn_stride", NAN),
    ("turn_icp_iterations", -1), ("turn_icp_iterations", 1.5), ("turn_faces", -1), ("turn_faces", 1.5),
    ("alternatives", -1), ("alternatives", 2.5), ("alternatives", True), ("alternatives_deg", 0),
    ("alternatives_deg", 181), ("alternatives_deg", NAN),
    ("tau", NAN), ("tau", INF), ("tau", -INF), ("tau", 0), ("tau", -1), ("tau", 2.5), ("tau", True), ("tau", "1.4"),
    ("tau", [1.4]),
    ("weight_scale", 0), ("weight_scale", -0.5), ("weight_scale", NAN), ("weight_scale", INF),
    ("ray_correction", 0), ("ray_correction", "true"),
    ("hypotheses", 0), ("hypotheses", False), ("hypotheses", -5),
    ("round_robin", 1), ("hypotheses_per_target", -1), ("hypotheses_per_target", 2.0), ("best_per_target", "no"),
    ("vote_hypotheses", -1), ("vote_hypotheses", NAN), ("vote_hypotheses_deg", -1), ("vote_hypotheses_deg", 181),
    ("vote_hypotheses_deg", NAN),
    ("filtering.cell", 0), ("filtering.cell", 2.5), ("filtering.min_votes", 0), ("filtering.max_candidates", 0),
    ("filtering.max_candidates", -3), ("filtering.shift_mm", 0), ("filtering.shift_mm", INF),
    ("filtering.shift_deg", 0), ("filtering.shift_deg", 200), ("filtering.iterations", 0),
    ("filtering.modes_per_candidate", 0), ("filtering.next_mode_share", 1.5), ("filtering.next_mode_share", NAN),
    ("verification.icp_iterations", -1), ("verification.icp_iterations", 3.5), ("verification.icp_max_mm", 0),
    ("verification.icp_max_mm", NAN), ("verification.icp_points", 0), ("verification.icp_revisit", 0),
    ("verification.depth_tol_mm", -10), ("verification.depth_tol_mm", NAN), ("verification.icp_normal_px", 0),
    ("verification.normal_tol_deg", -5), ("verification.normal_tol_deg", 270), ("verification.normal_px", 0),
    ("verification.min_score", 1.5), ("verification.min_score", NAN), ("verification.min_visible", -0.1),
    ("verification.stride", 0), ("verification.stride", True), ("verification.threads", 0),
    ("verification.threads", 2.5),
    ("verification.appearance", "rgb"), ("verification.min_appearance", 1.5),
    ("verification.min_appearance", -2), ("verification.min_appearance", NAN), ("verification.min_appearance", "0.1"),
    ("verification.appearance_pixels", 0), ("verification.appearance_pixels", 10.5),
    ("verification.appearance_weight", 1.5), ("verification.appearance_weight", -0.1),
    ("verification.appearance_weight", NAN), ("verification.appearance_weight", "0.3"),
    ("nms_fraction", -0.1), ("nms_fraction", 1.5), ("nms_fraction", NAN),
    ("max_detections", 0), ("max_detections", INF), ("max_per_object", 0), ("max_per_object", 1.5),
    ("device", "tpu"), ("device", 0), ("device", "CPU"),
    ("batch_size", 0), ("batch_size", -512), ("batch_size", "512"),
]


def _nested(key: str, value) -> dict:
    out: dict = {}
    node = out
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return out


def _keys(conf: dict, prefix: str = "") -> list[str]:
    return [k for n, v in conf.items() for k in (_keys(v, f"{prefix}{n}.") if isinstance(v, dict) and v
                                                  else [f"{prefix}{n}"])]


@pytest.mark.parametrize("key,value", BAD, ids=[f"{k}={v!r}" for k, v in BAD])
def test_resolve_refuses_an_impossible_value(key, value):
    from detect.pipeline import resolve
    with pytest.raises(ConfError) as e:
        resolve("default", **_nested(key, value))
    msg = str(e.value)
    assert f"{key}={value!r}: expected" in msg and "\n" not in msg


def test_every_setting_has_a_rule_and_a_bad_case():
    """A setting added later without a rule, or a rule without a case here, fails this test."""
    from detect.checks import RULES
    from detect.pipeline import DEFAULTS
    assert sorted(_keys(DEFAULTS)) == sorted(RULES)
    assert sorted({k for k, _ in BAD}) == sorted(RULES)


@pytest.mark.parametrize("preset", ["default", "paper", "fast", "single-protocol"])
def test_every_preset_resolves_within_the_rules(preset):
    from detect.pipeline import resolve
    c = resolve(preset)
    assert 0 < c["tau"] <= 2
    assert resolve(preset, **c) == c    # a resolved conf (conf.json) is valid input again


@pytest.mark.parametrize("over", [
    {"tau": 2.0}, {"tau": 1e-3}, {"hypotheses_per_target": 0}, {"vote_hypotheses": 0}, {"max_per_object": 1},
    {"filtering": {"max_candidates": None}}, {"filtering": {"max_candidates": 3}}, {"nms_fraction": 0},
    {"verification": {"icp_iterations": 0, "min_score": 1.0, "min_visible": 0.0}}, {"sampling": {"seed": 7}},
    {"weight_scale": 1e6},
], ids=str)
def test_values_at_the_edge_of_their_range_are_accepted(over):
    from detect.pipeline import resolve
    c = resolve("default", **over)
    for k, v in over.items():
        assert (c[k] == dict(c[k], **v)) if isinstance(v, dict) else c[k] == v


STAGES = {
    "sampling.plane_mm": lambda: sampling.sample(np.full((60, 80), 800.0, np.float32), K_LMO, 4, {"plane_mm": NAN}),
    "filtering.cell": lambda: filtering.find_modes(None, K_LMO, (480, 640), {"cell": 0}),
    "filtering.max_candidates": lambda: filtering.find_modes(None, K_LMO, (480, 640), {"max_candidates": -1}),
    "verification.stride": lambda: verification.check_many([], [], [], None, {"stride": 0}),
    "verification.icp_max_mm": lambda: verification.icp_many([], [], [], None, {"icp_max_mm": INF}),
    "tau": lambda: voting.cast_votes(np.zeros((0, 3)), None, NAN),
    "weight_scale": lambda: voting.cast_votes(np.zeros((0, 3)), None, 1.0, 0.0),
}


@pytest.mark.parametrize("key", list(STAGES))
def test_each_stage_refuses_an_impossible_setting_given_to_it_alone(key):
    with pytest.raises(ConfError, match=f"detect: {key}="):
        STAGES[key]()


CLI = [("tau", "NaN", NAN), ("tau", "Infinity", INF), ("tau", "3", 3), ("k", "0", 0), ("k", "true", True),
       ("k", "abc", "abc"), ("step", "-1", -1), ("step", "2.5", 2.5), ("weight_scale", "0", 0),
       ("filtering.cell", "0", 0), ("verification.min_score", "NaN", NAN), ("sampling.iterations", "0", 0),
       ("nms_fraction", "2", 2), ("batch_size", "0", 0), ("max_detections", "-1", -1)]


@pytest.mark.parametrize("key,text,value", CLI, ids=[f"{k}={t}" for k, t, _ in CLI])
def test_detect_run_refuses_an_impossible_setting_before_any_frame(cb, scene, tmp_path, capsys, key, text, value):
    out = tmp_path / "out"
    cli_error(capsys, detect_cli.main, ["run", "--codebook", cb, "--dataset", scene, "--out", out, "--no-pictures",
                                        "--set", f"{key}={text}"], "detect run", f"{key}={value!r}: expected")
    assert _written(out) == []          # no conf.json, no frames, no results.csv


# ---------------------------------------------------------------------------------------------
# the codebook and the meshes: refused at construction, once


def test_a_detector_on_an_emptied_codebook_names_the_folder(tmp_path, scene, capsys):
    from codebook.cli import main as codebook_cli
    from detect.pipeline import Detector
    from codebook import manifest as mf
    folder = _build(tmp_path / "e", (1,))
    # 'codebook remove' refuses to remove the last object; a codebook emptied otherwise (its manifest
    # rewritten without objects, as an older remove left it) is what the detector must refuse
    assert codebook_cli(["remove", str(folder), "--objects", "1"]) == 2
    m = mf.read(folder)
    m.update(objects={}, shards=[], index=None)
    mf.write(folder, m)
    capsys.readouterr()
    with pytest.raises(InputError) as e:
        Detector(folder)
    assert str(folder) in str(e.value) and "holds no objects" in str(e.value) and "codebook build" in str(e.value)
    out = tmp_path / "out"
    cli_error(capsys, detect_cli.main, ["run", "--codebook", folder, "--dataset", scene, "--out", out],
              "detect run", folder, "holds no objects")
    assert _written(out) == []


def test_a_codebook_object_without_entries_is_refused(cb):
    from codebook.search import Codebook
    from detect.pipeline import Detector
    full = Codebook.open(cb, log=None)
    keep = full.arrays["obj_ids"] != 2
    part = Codebook(full.folder, full.manifest, {k: v[keep] for k, v in full.arrays.items()}, full.index)
    with pytest.raises(InputError, match=r"objects \[2\] have no entries"):
        Detector(part)
    empty = Codebook(full.folder, dict(full.manifest, objects={}), {k: v[:0] for k, v in full.arrays.items()},
                     full.index)
    with pytest.raises(InputError, match="holds no objects"):
        Detector(empty)


def test_meshes_moved_away_are_one_error_at_construction(tmp_path, scene, capsys):
    from detect.pipeline import Detector
    folder = _build(tmp_path / "m", (1, 2))
    moved = tmp_path / "m" / "obj_000002" / "model.npz"
    shutil.move(moved, tmp_path / "elsewhere.npz")
    with pytest.raises(InputError) as e:
        Detector(folder)
    assert "object 2" in str(e.value) and str(moved) in str(e.value)
    out = tmp_path / "out"
    cli_error(capsys, detect_cli.main, ["run", "--codebook", folder, "--dataset", scene, "--out", out,
                                        "--no-pictures"], "detect run", "object 2", moved)
    assert _written(out) == []          # not once per frame: no frame file, no empty results.csv


def test_the_detector_loads_every_model_and_knows_the_view_distances(det):
    assert sorted(det.models) == [1, 2]
    assert det.view_range == (800.0, 800.0)     # the card views: every patch centre at the view distance


# ---------------------------------------------------------------------------------------------
# frames


def _frame(h=480, w=640, z=800.0):
    rgb = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    depth = np.full((h, w), z, np.float32)
    depth[:, :40] = 0                           # some pixels without measurement
    depth[200:300, 300:400] = z - 100.5         # an object in front of the wall
    return rgb, depth, K_LMO.copy()


def _holes(d, value, n=50):
    d = d.copy()
    d.reshape(-1)[np.random.default_rng(1).choice(d.size, n, replace=False)] = value
    return d


def _K(change):
    K = K_LMO.copy()
    change(K)
    return K


FRAMES = {
    "depth x10": (lambda r, d, K: (r, d * 10, K), "looks scaled"),
    "depth x0.1": (lambda r, d, K: (r, d * 0.1, K), "looks scaled"),
    "depth x0.001 (metres)": (lambda r, d, K: (r, d * 0.001, K), "looks like metres"),
    "8-bit depth values": (lambda r, d, K: (r, np.where(d > 0, np.round(d / 4), 0).astype(np.float32), K),
                           "looks like an 8-bit image"),
    "8-bit depth dtype": (lambda r, d, K: (r, (d / 4).astype(np.uint8), K), "dtype uint8"),
    "16-bit raw depth": (lambda r, d, K: (r, d.astype(np.uint16), K), "got uint16"),
    "all-zero depth": (lambda r, d, K: (r, d * 0, K), "has no valid pixel"),
    "negative depth": (lambda r, d, K: (r, _holes(d, -5.0), K), "50 of 307200 pixels are negative"),
    "NaN depth": (lambda r, d, K: (r, _holes(d, np.nan), K), "50 of 307200 pixels are NaN or infinite"),
    "infinite depth": (lambda r, d, K: (r, _holes(d, np.inf), K), "are NaN or infinite"),
    "all-NaN depth": (lambda r, d, K: (r, d * np.nan, K), "has no valid pixel"),
    "depth of another size": (lambda r, d, K: (r, d[:240], K), "rgb is 640x480 but depth is 640x240"),
    "depth with channels": (lambda r, d, K: (r, d[..., None], K), "depth: expected shape (N, N)"),
    "grey rgb": (lambda r, d, K: (r[..., 0], d, K), "rgb: expected shape (N, N, 3)"),
    "rgba": (lambda r, d, K: (np.dstack([r, r[..., :1]]), d, K), "rgb: expected shape (N, N, 3)"),
    "float rgb": (lambda r, d, K: (r / 255.0, d, K), "rgb: expected dtype uint8"),
    "rgb of another size": (lambda r, d, K: (r[:, :320], d, K), "rgb is 320x480 but depth is 640x480"),
    "K doubled": (lambda r, d, K: (r, d, _K(lambda k: k.__setitem__(slice(0, 2), k[:2] * 2))),
                  "principal point (650.522, 484.098) lies outside the 640x480 image"),
    "K fx 0": (lambda r, d, K: (r, d, _K(lambda k: k.__setitem__((0, 0), 0))), "focal lengths must be positive"),
    "K fy negative": (lambda r, d, K: (r, d, _K(lambda k: k.__setitem__((1, 1), -573))),
                      "focal lengths must be positive"),
    "K with NaN": (lambda r, d, K: (r, d, _K(lambda k: k.__setitem__((1, 2), np.nan))), "must be finite"),
    "K with skew": (lambda r, d, K: (r, d, _K(lambda k: k.__setitem__((0, 1), 2.0))), "no skew"),
    "K bottom row": (lambda r, d, K: (r, d, _K(lambda k: k.__setitem__((2, 2), 2.0))), "no skew"),
    "K principal point negative": (lambda r, d, K: (r, d, _K(lambda k: k.__setitem__((0, 2), -3.0))),
                                   "principal point (-3, 242.049) lies outside"),
    "K 3x4": (lambda r, d, K: (r, d, np.hstack([K, np.zeros((3, 1))])), "K: expected shape (3, 3), got (3, 4)"),
    "K flat": (lambda r, d, K: (r, d, K.reshape(-1)), "K: expected shape (3, 3), got (9,)"),
    "K of text": (lambda r, d, K: (r, d, np.full((3, 3), "x")), "K: expected a numeric array"),
}


@pytest.mark.parametrize("case", list(FRAMES))
def test_check_frame_refuses_a_frame_with_one_line_naming_the_value(det, case):
    change, words = FRAMES[case]
    rgb, depth, K = change(*_frame())
    with pytest.raises(InputError) as e:
        det.check_frame(rgb, depth, K)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_a_scaled_depth_message_gives_the_band_and_the_detector_refuses_it_too(det):
    rgb, depth, K = _frame()
    with pytest.raises(InputError) as e:
        det(rgb, depth * 10, K)
    assert "median valid depth 8000 mm" in str(e.value) and "800 to 800 mm; accepted 160 to 4000" in str(e.value)


@pytest.mark.parametrize("scale", [0.21, 1.0, 3.0, 4.9])
def test_depth_within_the_band_passes(det, scale):
    rgb, depth, K = _frame()
    assert det.check_frame(rgb, depth * np.float32(scale), K) is None
    assert det.check_frame(rgb, depth.astype(np.float64) * scale, K) is None


def _pngs(tmp_path, depth):
    from gen.formats.png import write_png
    rgb, _, _ = _frame()
    write_png(tmp_path / "rgb.png", rgb)
    write_png(tmp_path / "depth.png", depth)
    return tmp_path / "rgb.png", tmp_path / "depth.png"


MM = np.full((480, 640), 800, np.uint16) + (np.arange(640, dtype=np.uint16) % 7)   # a wall at 800-806 mm
ONE = {
    "8-bit depth PNG": (np.full((480, 640), 200, np.uint8), 1.0, K_LMO, "looks like an 8-bit image"),
    "depth PNG in cm": (MM // 10, 1.0, K_LMO, "looks like an 8-bit image (or depth in cm)"),
    "--depth-scale 0.1 on mm": (MM, 0.1, K_LMO, "looks scaled"),
    "--depth-scale 10 on mm": (MM, 10.0, K_LMO, "median valid depth 8030 mm"),
    "doubled K": (MM, 1.0, np.diag([2.0, 2.0, 1.0]) @ K_LMO,
                  "principal point (650.522, 484.098) lies outside the 640x480 image"),
}


@pytest.mark.parametrize("case", list(ONE))
def test_detect_run_on_one_frame_refuses_it_with_one_line(cb, tmp_path, capsys, case):
    depth, scale, K, words = ONE[case]
    rgb_png, depth_png = _pngs(tmp_path, depth)
    out = tmp_path / "out"
    cli_error(capsys, detect_cli.main, ["run", "--codebook", cb, "--rgb", rgb_png, "--depth", depth_png, "--K",
                                        K[0, 0], K[1, 1], K[0, 2], K[1, 2], "--depth-scale", scale, "--out", out],
              "detect run", words)
    assert not (out / "detections.json").exists() and not (out / "pictures").exists()


def test_detect_run_on_one_plausible_frame_writes_its_record_and_refuses_to_overwrite_it(cb, tmp_path, capsys):
    import json
    rgb_png, depth_png = _pngs(tmp_path, MM)
    out = tmp_path / "out"
    argv = ["run", "--codebook", cb, "--rgb", rgb_png, "--depth", depth_png, "--K", K_LMO[0, 0], K_LMO[1, 1],
            K_LMO[0, 2], K_LMO[1, 2], "--out", out, "--no-pictures"]
    assert detect_cli.main([str(a) for a in argv]) == 0
    rec = json.loads((out / "detections.json").read_text())
    assert rec["inputs"]["rgb"] == str(rgb_png) and rec["inputs"]["codebook"] == str(cb)
    assert rec["timings_ms"] and isinstance(rec["detections"], list) and not (out / "pictures").exists()
    for d in rec["detections"]:
        assert set(d) == {"obj_id", "name", "score", "support", "visible", "R", "t"} and d["obj_id"] in (1, 2)
        assert np.asarray(d["R"]).shape == (3, 3) and len(d["t"]) == 3
    before = (out / "detections.json").read_bytes()
    capsys.readouterr()
    cli_error(capsys, detect_cli.main, argv, "detect run", out / "detections.json", "--overwrite")
    assert (out / "detections.json").read_bytes() == before


def test_a_conf_error_comes_before_the_codebook_is_opened(tmp_path):
    from detect.pipeline import Detector
    with pytest.raises(ConfError, match="k=0: expected"):
        Detector(tmp_path / "no-codebook-here", conf={"k": 0})


def test_the_generated_scenes_pass(det, scene):
    from gen.formats.bopscene import BopScene
    sc = BopScene(scene)
    for im in sc.image_ids():
        f = sc.frame(im)
        det.check_frame(f["rgb"], f["depth"], f["K"])


def _lmo_depth(root, sc, im, models):
    """A plausible depth of a real LM-O frame (the release has none): its annotated objects' evaluation
    meshes at their ground-truth poses, in front of the table they stand on (the plane below their
    lowest points, normal their models' z axis), as the Kinect sees it out to 4 m."""
    from gen.raster import render_many
    from gen.models import load_model
    gt = sc.gt[im]
    for g in gt:
        if g["obj_id"] not in models:
            m = load_model(root / "models_eval" / f"obj_{g['obj_id']:06d}.ply")
            models[g["obj_id"]] = (m.vertices, m.faces)
    K = sc.camera[im]["K"]
    d, _ = render_many([models[g["obj_id"]] for g in gt], [g["R"] for g in gt], [g["t"] for g in gt], K, (480, 640))
    n = np.mean([g["R"][:, 2] for g in gt], 0)
    n /= np.linalg.norm(n)
    off = min(float(((models[g["obj_id"]][0] @ g["R"].T + g["t"]) @ n).min()) for g in gt)
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    ray = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((480, 640))], -1)
    with np.errstate(divide="ignore"):
        z = off / (ray @ n)
    table = np.where((z > 0) & (z < 4000), z, 0)
    objs = np.where(d > 0, d, np.inf).min(0)
    return np.where(np.isfinite(objs) & ((objs < table) | (table == 0)), objs, table).astype(np.float32)


def test_real_lmo_frames_pass_and_their_scaled_depth_or_doubled_K_does_not(det, shared_data):
    from gen.formats.bopscene import BopScene
    from gen.formats.png import read_png
    root = shared_data / "lmo"
    sc = BopScene(root / "test" / "000002")
    models: dict = {}
    for im in sc.image_ids(need_depth=False)[:3]:
        rgb = read_png(sc.path("rgb", im))[..., :3]
        K = sc.camera[im]["K"]
        np.testing.assert_allclose(K, K_LMO)
        depth = _lmo_depth(root, sc, im, models)
        assert 600 < np.median(depth[depth > 0]) < 1500
        det.check_frame(rgb, depth, K)
        for scale, words in ((10, "looks scaled"), (0.1, "looks scaled"), (0.001, "looks like metres")):
            with pytest.raises(InputError, match=words):
                det.check_frame(rgb, depth * np.float32(scale), K)
        with pytest.raises(InputError, match="lies outside the 640x480 image"):
            det.check_frame(rgb, depth, np.diag([2.0, 2.0, 1.0]) @ K)


def test_the_module_check_frame_returns_the_frame_as_the_detector_reads_it():
    from detect.pipeline import check_frame
    rgb, depth, K = _frame()
    r, d, k = check_frame(rgb, depth.astype(np.float64) * 10, K.tolist())   # no codebook: no view distances
    assert r is rgb and d.dtype == np.float32 and k.dtype == np.float64 and math.isclose(float(d.max()), 8000)


@pytest.mark.parametrize("key,value", [("hypotheses", 0), ("nms_fraction", 1.5), ("verification.icp_iterations", -1)])
def test_the_linemod_baseline_checks_the_settings_it_shares(key, value):
    """detect linemod takes the detector's verification settings: the same rules refuse them."""
    from detect import linemod

    node: dict = {}
    cur = node
    *parents, last = key.split(".")
    for p in parents:
        cur = cur.setdefault(p, {})
    cur[last] = value
    with pytest.raises(ConfError, match=f"detect linemod: {key}={value}"):
        linemod.resolve("default", **node)
    linemod.resolve("default")   # the defaults pass
