"""Bad training inputs: pool settings out of range (``codebook pool``), pools that are not plain
float32 patch arrays in [-1, 1] (``codebook train``, naming the input file and never
unpickling), a conf file that is not JSON, starting weights that hold NaN."""
from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from conftest import assert_nothing_trusted, cli_error, write

from codebook import cli as codebook_cli
from codebook.descriptors import make_descriptor, save_descriptor
from codebook.train import open_inputs
from gen.errors import FormatError



POOL_SETS = {
    "patches_per_frame_negative": "patches_per_frame=-5",
    "patches_per_frame_zero": "patches_per_frame=0",
    "patches_per_frame_string": "patches_per_frame=many",
    "patches_per_frame_fraction": "patches_per_frame=2.5",
    "object_share_above_one": "object_share=1.5",
    "object_share_negative": "object_share=-0.1",
    "object_share_string": "object_share=half",
    "max_frames_zero": "max_frames=0",
    "metric_size_zero": "metric_size_mm=0",
    "view_sensor_not_bool": "view_sensor=1",
}


def test_the_valid_pool_is_cut(scene, tmp_path, capsys):
    out = tmp_path / "pool.npy"
    assert codebook_cli.main(["pool", "--inputs", str(scene), "--out", str(out), "--set", "patches_per_frame=5"]) == 0
    assert np.load(out).shape == (10, 4, 32, 32)


@pytest.mark.parametrize("case", sorted(POOL_SETS))
def test_pool_refuses_setting(case, scene, tmp_path, capsys):
    item = POOL_SETS[case]
    key, _, value = item.partition("=")
    out = tmp_path / "pool.npy"
    cli_error(capsys, codebook_cli.main, ["pool", "--inputs", scene, "--out", out, "--set", item], "codebook pool",
              f"pool setting {key}=", value)
    assert not out.exists() and not out.with_suffix(".json").exists()
    assert_nothing_trusted(tmp_path)


def _patches(n=20, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (n, 4, 32, 32)).astype(np.float32)


def _save(path, a):
    np.save(path, a)
    return path


def _trunc(path):
    _save(path, _patches())
    b = path.read_bytes()
    path.write_bytes(b[: len(b) // 2])
    return path


def _header_only(path):
    _save(path, _patches())
    path.write_bytes(path.read_bytes()[:70])
    return path


def _with(value, where=(3, 2, 5, 5)):
    def make(path):
        a = _patches()
        a[where] = value
        return _save(path, a)
    return make


BAD_POOLS = {
    "truncated": (_trunc, "not a readable .npy"),
    "header_only": (_header_only, "not a readable .npy"),
    "object_dtype": (lambda p: (np.save(p, np.array([{"x": 1}] * 4, dtype=object), allow_pickle=True), p)[1],
                     "not a readable .npy"),
    "pickle": (lambda p: (p.write_bytes(pickle.dumps(_patches())), p)[1], "never unpickles"),
    "text": (lambda p: write(p, "patch,value\n1,2\n"), "not a readable .npy"),
    "npz_archive": (lambda p: (np.savez(open(p, "wb"), patches=_patches()), p)[1], ".npz archive"),
    "nan": (_with(np.nan), "1 of 20 patches hold NaN"),
    "inf": (_with(-np.inf), "1 of 20 patches hold NaN"),
    "out_of_range": (_with(5.0), "1 hold values outside [-1, 1]"),
    "wrong_shape": (lambda p: _save(p, _patches()[:, :3]), "expected (N, 4, 32, 32) float32"),
    "float64": (lambda p: _save(p, _patches().astype(np.float64)), "expected (N, 4, 32, 32) float32"),
    "empty": (lambda p: _save(p, np.zeros((0, 4, 32, 32), np.float32)), "no patches"),
}


@pytest.fixture(params=sorted(BAD_POOLS))
def bad_pool(request, tmp_path):
    make, words = BAD_POOLS[request.param]
    (tmp_path / "in").mkdir()
    return make(tmp_path / "in" / "my pool.npy"), words


def test_the_valid_pool_opens(tmp_path):
    assert len(open_inputs(_save(tmp_path / "ok.npy", _patches()))[0]) == 20


def test_open_inputs_refuses(bad_pool):
    path, words = bad_pool
    with pytest.raises(ValueError) as e:  # FormatError or InputError, both ValueError
        open_inputs(path)
    assert words in str(e.value)
    if words != "no patches":
        assert str(path) in str(e.value)
    if "not a readable" in words or "unpickles" in words or "NaN" in words or ".npz" in words:
        assert isinstance(e.value, FormatError)


def test_train_refuses(bad_pool, tmp_path, capsys):
    path, words = bad_pool
    out = tmp_path / "run"
    line = cli_error(capsys, codebook_cli.main, ["train", "--inputs", path, "--out", out,
                                                 "--set", "iterations=2", "warmup=0", "batch_size=4"], "codebook train", words)
    if words != "no patches":
        assert str(path) in line
    assert str(out) not in line  # the input is named, not the output
    assert not out.exists()
    assert_nothing_trusted(tmp_path, out)


def test_train_refuses_a_conf_file_that_is_not_json(tmp_path, capsys):
    conf = write(tmp_path / "conf.json", "{iterations: 5}")
    pool = _save(tmp_path / "ok.npy", _patches())
    out = tmp_path / "run"
    cli_error(capsys, codebook_cli.main, ["train", "--inputs", pool, "--out", out, "--conf", conf],
              "codebook train", conf, "not valid JSON")
    assert not out.exists()


def _refuses_start(tmp_path, capsys, m, *words):
    """``codebook train`` from the starting weights ``m`` (saved here) is refused naming the file and ``words``."""
    w = save_descriptor(m, tmp_path / "start.safetensors")
    pool = _save(tmp_path / "ok.npy", _patches())
    out = tmp_path / "run"
    cli_error(capsys, codebook_cli.main, ["train", "--inputs", pool, "--out", out, "--set", "iterations=2",
                                          "warmup=0", "batch_size=4", "feature_dim=32", f"init_weights={w}"],
              "codebook train", w, *words)
    assert_nothing_trusted(tmp_path, out)


def test_train_refuses_starting_weights_with_nan(tmp_path, capsys):
    m = make_descriptor("cae", 32)
    with torch.no_grad():
        next(iter(m.parameters()))[0] = float("nan")
    _refuses_start(tmp_path, capsys, m, "NaN")


TRAIN_SETS = {   # conf values of the colour keys and of a zero-step run, with what the error names
    "colour_weight_zero": (["colour_weight=0"], "colour_weight must be a number in (0, 1]"),
    "colour_weight_above_one": (["colour_weight=1.5"], "colour_weight must be a number in (0, 1]"),
    "colour_weight_string": (["colour_weight=half"], "colour_weight must be a number in (0, 1]"),
    "jitter_gain_below_one": (['colour_jitter={"gain": 0.5}'], "colour_jitter needs gain >= 1"),
    "jitter_white_balance_too_wide": (['colour_jitter={"white_balance": 0.8}'], "white_balance in [0, 0.5]"),
    "jitter_unknown_key": (['colour_jitter={"hue": 0.1}'], "hue"),
    "zero_steps_without_weights": (["iterations=0"], "0 only with init_weights"),
}


@pytest.mark.parametrize("case", sorted(TRAIN_SETS))
def test_train_refuses_colour_settings_out_of_range(case, tmp_path, capsys):
    sets, words = TRAIN_SETS[case]
    pool = _save(tmp_path / "ok.npy", _patches())
    out = tmp_path / "run"
    cli_error(capsys, codebook_cli.main, ["train", "--inputs", pool, "--out", out, "--set", "warmup=0",
                                          "batch_size=4", *sets], "codebook train", words)
    assert not out.exists()
    assert_nothing_trusted(tmp_path, out)


def test_starting_weights_with_a_bad_colour_weight_are_named(tmp_path, capsys):
    m = make_descriptor("cae", 32)
    m.patch = dict(m.patch, colour_weight=3.0)     # as a foreign or edited file would hold it
    _refuses_start(tmp_path, capsys, m, "colour_weight must be a number in (0, 1]")
