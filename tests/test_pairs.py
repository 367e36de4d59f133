"""Metric training: pair mining (codebook pairs) on a tiny generated case, its refusals of
evaluation frames, and a short training run with the metric loss (codebook train --set pairs=...)."""
from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch

from codebook import metric, pairs, train
from codebook.descriptors import DEFAULT_WEIGHTS, load_descriptor
from gen.errors import ConfError, FormatError, InputError
from gen.formats.bopwrite import SceneWriter
from gen.formats.viewfile import FORMAT, write_view

W, H = 160, 120
K = np.array([[500.0, 0, 79.5], [0, 500.0, 59.5], [0, 0, 1]])
HALF = 60.0   # the object: a textured square z = 0, |x|, |y| <= 60 mm (model frame)


def _texture(x, y):
    """sRGB in [0, 1] of model point (x, y): stripes that differ along both axes."""
    return np.stack([0.5 + 0.4 * np.sin(x / 7.0), 0.5 + 0.4 * np.cos(y / 5.0), 0.5 + 0.3 * np.sin((x + y) / 11.0)], -1)


def _look(R, z, keep=lambda x, y: np.ones_like(x, bool)):
    """The square seen by a camera at distance z along its axis, rotated R: (xyz (H, W, 3) mm, mask)."""
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    x, y = (uu - K[0, 2]) * z / K[0, 0], (vv - K[1, 2]) * z / K[1, 1]
    xyz = np.stack([x, y, np.zeros_like(x)], -1) @ R      # camera-aligned square: model = R^T cam offset
    mask = (np.abs(xyz[..., 0]) <= HALF) & (np.abs(xyz[..., 1]) <= HALF) & keep(xyz[..., 0], xyz[..., 1])
    return xyz, mask


def _scene(folder, frames=2):
    with SceneWriter(folder, K, W, H) as w:
        for _ in range(frames):
            xyz, mask = _look(np.eye(3), 700.0)
            rgb = np.zeros((H, W, 3), np.uint8)
            rgb[mask] = np.rint(_texture(xyz[mask, 0], xyz[mask, 1]) * 255)
            depth = np.where(mask, 700.0, 0.0).astype(np.float32)
            w.add_frame(rgb, depth, [{"obj_id": 1, "R": np.eye(3), "t": [0, 0, 700.0], "mask": mask}],
                        mask.astype(np.int32), xyz=np.where(mask[..., None], xyz, np.nan))
    return folder


def _views(folder, keep=lambda x, y: x < 0):
    """Two views of the square: 0 straight on at 800 mm showing only ``keep`` of it, 1 tilted 50 deg."""
    folder.mkdir(parents=True)
    a = np.radians(50)
    tilt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    views = []
    for i, R in enumerate((np.eye(3), tilt)):
        xyz, mask = _look(np.eye(3), 800.0, keep)
        lin = _texture(xyz[..., 0], xyz[..., 1]) ** 2.2    # write_view stores sRGB of linear colour
        layers = {"rgba": np.concatenate([lin, mask[..., None]], -1).astype(np.float32),
                  "z": np.full((H, W), 800.0, np.float32), "xyz": xyz.astype(np.float32)}
        write_view(folder / f"{i:06d}.exr", layers, (0, 0), (W, H), i)
        views.append({"id": i, "file": f"{i:06d}.exr", "R": R.ravel().tolist(), "t": [0.0, 0.0, 800.0]})
    (folder / "views.json").write_text(json.dumps({"format": FORMAT, "K": K.tolist(), "width": W, "height": H,
                                                   "centre": [0, 0, 0], "complete": True, "views": views}))
    return folder


@pytest.fixture
def case(tmp_path):
    scene = _scene(tmp_path / "ds" / "test" / "000000")
    _views(tmp_path / "views" / "obj_000001")
    return {"ds": tmp_path / "ds", "scene": scene, "views": tmp_path / "views", "tmp": tmp_path}


def test_a_pair_is_one_surface_point_and_unmatched_centres_are_counted(case):
    out = pairs.main({"per_instance": 200, "tolerance_mm": 3.0}, [case["ds"]], case["tmp"] / "p.npz",
                     views=case["views"], log=io.StringIO())
    z = np.load(out)
    n = len(z["obj_id"])
    assert z["scene"].shape == z["view"].shape == (n, 4, 32, 32) and n > 50
    # the two centres show the same surface point within the tolerance, as both images say
    assert np.linalg.norm(z["scene_xyz"] - z["view_xyz"], axis=1).max() <= 3.0
    scene_xyz, _ = _look(np.eye(3), 700.0)
    view_xyz, _ = _look(np.eye(3), 800.0)
    u, v = z["scene_uv"].T
    assert np.allclose(z["scene_xyz"], scene_xyz[v, u], atol=1e-3)
    u, v = z["view_uv"].T
    assert np.allclose(z["view_xyz"], view_xyz[v, u], atol=1e-3)
    # the straight-on view is chosen, never the tilted one; the view hides x > 0, so no pair is there
    assert set(z["view_id"].tolist()) == {0} and np.abs(z["direction_deg"]).max() < 1e-3
    assert z["scene_xyz"][:, 0].max() <= 3.0
    # and the two patches of a pair look alike (colour), far more than patches of shuffled pairs
    same = np.abs(z["scene"][:, :3] - z["view"][:, :3]).mean()
    other = np.abs(z["scene"][:, :3] - np.roll(z["view"][:, :3], n // 2, 0)).mean()
    assert same < 0.5 * other
    rec = json.loads((case["tmp"] / "p.json").read_text())
    assert rec["pairs"] == n and rec["dropped"] > 50                   # the centres on the hidden half
    assert [(r["image_id"], r["kept"] + r["dropped"]) for r in rec["per_frame"]] == [(0, 200), (1, 200)]
    assert sum(r["kept"] for r in rec["per_frame"]) == n
    # up to date: a second call skips; other settings are refused
    assert pairs.main({"per_instance": 200}, [case["ds"]], out, views=case["views"], log=io.StringIO()) == out
    with pytest.raises(FileExistsError, match="other inputs or settings"):
        pairs.main({"per_instance": 10}, [case["ds"]], out, views=case["views"], log=io.StringIO())


def test_no_pair_is_an_error_naming_the_frames_and_objects(tmp_path):
    _scene(tmp_path / "ds" / "test" / "000000")
    _views(tmp_path / "v1" / "obj_000001", keep=lambda x, y: x > HALF)       # shows nothing of the square
    with pytest.raises(InputError, match=r"000000 image 0; 000000 image 1\] and objects \[1\].*within 3.0 mm"):
        pairs.main({}, [tmp_path / "ds"], tmp_path / "p.npz", views=tmp_path / "v1", log=io.StringIO())
    _views(tmp_path / "v2" / "obj_000002")
    with pytest.raises(InputError, match="none has a views folder"):
        pairs.main({}, [tmp_path / "ds"], tmp_path / "p.npz", views=tmp_path / "v2", log=io.StringIO())
    assert not (tmp_path / "p.npz").exists()
    with pytest.raises(ConfError, match="tolerance_mm=0"):
        pairs.main({"tolerance_mm": 0}, [tmp_path / "ds"], tmp_path / "p.npz", views=tmp_path / "v2")


def _split(folder, name, ids, source="lmo/test/000002"):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "split.json").write_text(json.dumps({"source": source, "split": name, "image_ids": ids}))
    return folder


def test_evaluation_frames_are_refused_naming_them(case):
    ev = _split(case["tmp"] / "eval", "eval", [1, 5])
    # the inputs' split is not 'train'
    _split(case["ds"], "eval", [0, 1])
    with pytest.raises(InputError, match=r"frames 0, 1: a semi-real dataset of split 'eval'"):
        pairs.main({}, [case["ds"]], case["tmp"] / "p.npz", views=case["views"])
    # a train split whose frames overlap the given evaluation split's
    _split(case["ds"], "train", [0, 1])
    with pytest.raises(InputError, match=r"frames 1 are also in the evaluation split .*eval/split.json"):
        pairs.main({}, [case["ds"]], case["tmp"] / "p.npz", views=case["views"], eval_split=ev)
    assert not (case["tmp"] / "p.npz").exists()
    # the same ids of another source are other frames
    other = _split(case["tmp"] / "eval2", "eval", [1, 5], source="lmo/test/000003")
    assert pairs.main({"per_instance": 8}, [case["ds"]], case["tmp"] / "p.npz", views=case["views"],
                      eval_split=other, log=io.StringIO()).is_file()


def _conf(**kw):
    src = load_descriptor(DEFAULT_WEIGHTS)
    return dict({"iterations": 2, "warmup": 1, "batch_size": 8, "pair_batch": 8, "lr": 1e-4, "threads": 1,
                 "feature_activation": src.feature_activation, "colour_weight": src.colour_weight,
                 "init_weights": str(DEFAULT_WEIGHTS), "checkpoint_every": 1, "log_every": 1}, **kw)


@pytest.fixture
def pair_file(case):
    p = pairs.main({"per_instance": 40}, [case["ds"]], case["tmp"] / "p.npz", views=case["views"],
                   log=io.StringIO())
    z = np.load(p)
    np.save(case["tmp"] / "pool.npy", np.concatenate([z["scene"], z["view"]]))
    return p


def test_metric_training_is_seeded_resumable_and_loadable(case, pair_file):
    pool = case["tmp"] / "pool.npy"
    conf = _conf(pairs=str(pair_file))
    a = train.main(conf, pool, case["tmp"] / "a", log=io.StringIO())
    train.main(conf, pool, case["tmp"] / "b", log=io.StringIO(), max_steps=1)
    b = train.main(conf, pool, case["tmp"] / "b", log=io.StringIO())
    wa, wb, w0 = load_descriptor(a), load_descriptor(b), load_descriptor(DEFAULT_WEIGHTS)
    sa, sb, s0 = wa.state_dict(), wb.state_dict(), w0.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)                    # resumed = uninterrupted
    assert not all(torch.equal(sa[k], s0[k]) for k in sa)                # and it trained
    assert (wa.architecture, wa.config()) == (w0.architecture, w0.config())   # the codebook takes it
    rec = json.loads((case["tmp"] / "a" / "train.json").read_text())
    assert rec["complete"] and rec["pairs"]["pairs"] == len(np.load(pair_file)["obj_id"])
    # another pairs file under the same name is another run
    z = dict(np.load(pair_file))
    np.savez(pair_file, **{k: v[: len(v) // 2] for k, v in z.items()})
    with pytest.raises(FileExistsError, match="pairs"):
        train.main(conf, pool, case["tmp"] / "a", log=io.StringIO())


@pytest.mark.parametrize("key, value, match", [
    ("metric_loss", "cosine", "metric_loss must be one of"), ("metric_weight", 0, "metric_weight must be > 0"),
    ("temperature", -1, "temperature must be in"), ("margin", 5, "margin must be in"),
    ("pair_batch", 1, "pair_batch must be a whole number >= 2")])
def test_bad_metric_settings_are_refused(tmp_path, key, value, match):
    with pytest.raises(InputError, match=match):
        train.full_conf(_conf(**{key: value}))


def test_a_pairs_file_that_is_not_one_is_refused(tmp_path):
    pool = tmp_path / "pool.npy"
    np.save(pool, np.zeros((4, 4, 32, 32), np.float32))
    with pytest.raises(FileNotFoundError, match="mine one with codebook pairs"):
        train.main(_conf(pairs=str(tmp_path / "none.npz")), pool, tmp_path / "o", log=io.StringIO())
    np.savez(tmp_path / "bad.npz", scene=np.zeros((4, 4, 32, 32), np.float32))
    with pytest.raises(FormatError, match=r"lacks the columns \['view', 'view_xyz', 'obj_id'\]"):
        train.main(_conf(pairs=str(tmp_path / "bad.npz")), pool, tmp_path / "o", log=io.StringIO())
    assert not (tmp_path / "o").exists()


def test_the_metric_loss_prefers_the_true_pairs():
    g = torch.Generator().manual_seed(0)
    s = metric.unit(torch.randn(16, 8, generator=g), torch.zeros(8))
    v = metric.unit(s + 0.1 * torch.randn(16, 8, generator=g), torch.zeros(8))
    none = torch.zeros(16, 16, dtype=torch.bool)
    for kind in metric.LOSSES:
        good = metric.loss(s, v, none, kind, 0.1, 0.2)
        bad = metric.loss(s, v.roll(1, 0), none, kind, 0.1, 0.2)
        assert good < bad
    # a row whose every other pair is marked "same" has no negative: it adds nothing, and no NaN
    all_same = torch.ones(16, 16, dtype=torch.bool)
    assert metric.loss(s, v, all_same, "triplet", 0.1, 0.2) == 0
    assert torch.isfinite(metric.loss(s, v, all_same, "infonce", 0.1, 0.2))


def _cli_error(capsys, argv) -> str:
    """``codebook pairs`` with argv: exit 2 and one stderr line 'codebook pairs: error: ...'."""
    from codebook import cli
    try:
        code = cli.main(["pairs", *[str(a) for a in argv]])
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("codebook pairs: error: "), (code, err)
    return err[0]


def test_the_pairs_command_names_bad_input(case, capsys):
    """The CLI's refusals: evaluation frames, no pair, a views folder of no object, a bad setting;
    each one line naming the culprit, no pairs file left."""
    out = case["tmp"] / "p.npz"
    _split(case["ds"], "eval", [0, 1])
    assert "frames 0, 1: a semi-real dataset of split 'eval'" in _cli_error(
        capsys, ["--inputs", case["ds"], "--views", case["views"], "--out", out])
    (case["ds"] / "split.json").unlink()
    _views(case["tmp"] / "half" / "obj_000001", keep=lambda x, y: x > HALF)
    line = _cli_error(capsys, ["--inputs", case["ds"], "--views", case["tmp"] / "half", "--out", out])
    assert "objects [1]" in line and "000000 image 0" in line, line
    line = _cli_error(capsys, ["--inputs", case["ds"], "--views", case["tmp"] / "nothing", "--out", out])
    assert str(case["tmp"] / "nothing") in line, line
    assert "tolerance_mm=-1" in _cli_error(capsys, ["--inputs", case["ds"], "--views", case["views"], "--out", out,
                                                    "--set", "tolerance_mm=-1"])
    assert not out.exists() and not out.with_suffix(".json").exists()
