"""Bad view folders: a broken ``views.json`` is refused by its one reader
(gen.formats.viewfile.read_views_index) and by every command that reads it: ``gen check-views``,
``codebook pool``, ``gen render-views`` resuming into the folder, and the contact sheet."""
from __future__ import annotations

import json

import pytest
from conftest import assert_nothing_trusted, cli_error, write

from codebook import cli as codebook_cli
from gen import cli as gen_cli
from gen.errors import FormatError
from gen.formats.viewfile import read_views_index
from gen.preview import contact_sheet


def _set(p, **kw):
    return dict(p, **kw)


def _view(p, i, **kw):
    views = [dict(v) for v in p["views"]]
    views[i].update(kw)
    return dict(p, views=views)


def _drop(p, key):
    return {k: v for k, v in p.items() if k != key}


def _drop_view_key(p, i, key):
    views = [dict(v) for v in p["views"]]
    del views[i][key]
    return dict(p, views=views)


# name: (how the valid index is broken: a function of it, or raw text; words of the message)
BAD_INDEX = {
    "truncated_json": ('{"format": "patchvote-views/1", "K": [[200', "not valid JSON"),
    "empty_file": ("", "not valid JSON"),
    "a_list": ("[1, 2, 3]", "expected a JSON object"),
    "missing_K": (lambda p: _drop(p, "K"), "missing keys ['K']"),
    "missing_views": (lambda p: _drop(p, "views"), "missing keys ['views']"),
    "missing_width": (lambda p: _drop(p, "width"), "missing keys ['width']"),
    "width_negative": (lambda p: _set(p, width=-160), "width must be a positive integer"),
    "K_zero_focal": (lambda p: _set(p, K=[[0, 0, 79.5], [0, 200, 59.5], [0, 0, 1]]), "focal lengths"),
    "K_strings": (lambda p: _set(p, K="572 573 325 242"), "K: expected 9 finite numbers"),
    "views_not_a_list": (lambda p: _set(p, views={"0": p["views"][0]}), "views must be a list"),
    "view_not_an_object": (lambda p: _set(p, views=p["views"][:3] + [7]), "views[3] must be an object"),
    "view_without_R": (lambda p: _drop_view_key(p, 5, "R"), "view 5 lacks ['R']"),
    "view_R_scaled": (lambda p: _view(p, 4, R=[2 * x for x in p["views"][4]["R"]]), "view 4: R is not a rotation"),
    "view_R_reflection": (lambda p: _view(p, 6, R=[-x for x in p["views"][6]["R"]]), "view 6: R is not a rotation"),
    "view_R_nan": (lambda p: _view(p, 2, R=[float("nan")] * 9), "view 2 R: expected 9 finite numbers"),
    "view_t_short": (lambda p: _view(p, 7, t=[0, 0]), "view 7 t: expected 3 finite numbers"),
    "view_file_escapes": (lambda p: _view(p, 1, file="../../etc/passwd.exr"), "view 1: file must be a plain"),
    "view_id_string": (lambda p: _view(p, 3, id="3"), "views[3] has id '3'"),
}


@pytest.fixture(params=sorted(BAD_INDEX))
def bad_views(request, views_folder):
    d, p = views_folder
    how, words = BAD_INDEX[request.param]
    write(d / "views.json", how if isinstance(how, str) else json.dumps(how(p)))
    return d, words


def test_the_valid_index_reads(views_folder):
    d, p = views_folder
    assert read_views_index(d) == p


def test_reader_refuses(bad_views):
    d, words = bad_views
    with pytest.raises(FormatError) as e:
        read_views_index(d)
    assert str(d / "views.json") in str(e.value) and words in str(e.value)


def test_check_views_refuses(bad_views, capsys):
    d, words = bad_views
    cli_error(capsys, gen_cli.main, ["check-views", d], "gen check-views", d / "views.json", words)


def test_pool_refuses(bad_views, tmp_path, capsys):
    d, words = bad_views
    out = tmp_path / "pool.npy"
    cli_error(capsys, codebook_cli.main, ["pool", "--inputs", d, "--out", out], "codebook pool",
              d / "views.json", words)
    assert not out.exists() and not out.with_suffix(".json").exists()
    assert_nothing_trusted(tmp_path)


@pytest.mark.parametrize("case", ["truncated_json", "missing_K", "view_R_scaled"])
def test_render_views_resume_refuses(case, views_folder, good_ply, tmp_path, capsys):
    """Rendering into a folder whose index is broken stops before Blender, saying to --overwrite."""
    d, p = views_folder
    how, words = BAD_INDEX[case]
    write(d / "views.json", how if isinstance(how, str) else json.dumps(how(p)))
    cli_error(capsys, gen_cli.main, ["render-views", "--model", good_ply, "--out", d, "--level", "0", "--width",
                                     "160", "--height", "120", "--K", "200", "200", "79.5", "59.5"],
              "gen render-views", d / "views.json", words, "--overwrite")
    assert not (d / "model.npz").exists()


@pytest.mark.parametrize("case", ["a_list", "view_without_R"])
def test_contact_sheet_refuses(case, views_folder, tmp_path):
    d, p = views_folder
    how, words = BAD_INDEX[case]
    write(d / "views.json", how if isinstance(how, str) else json.dumps(how(p)))
    with pytest.raises(FormatError, match=words.replace("[", r"\[").replace("]", r"\]")):
        contact_sheet(d, tmp_path / "sheet.png")
    assert not (tmp_path / "sheet.png").exists()


def test_check_views_of_a_folder_without_index(tmp_path, capsys):
    (tmp_path / "nothing").mkdir()
    cli_error(capsys, gen_cli.main, ["check-views", tmp_path / "nothing"], "gen check-views",
              tmp_path / "nothing", "not a views folder")


def _view_exr(path, nan_in: str):
    """A one-view file with NaN in the colour or the depth channel (outside the object)."""
    import numpy as np

    from gen.formats.exr import write_exr
    from gen.formats.viewfile import FORMAT
    H, W = 120, 160
    m = np.zeros((H, W), bool)
    m[40:80, 60:100] = True
    z = np.where(m, 500.0, 0).astype(np.float32)
    rgb = np.full((H, W), 0.5, np.float16)
    if nan_in == "depth":
        z[10:20, 10:20] = np.nan
    else:
        rgb = rgb.copy()
        rgb[50, 70] = np.nan
    xyz = np.where(m, 1.0, np.nan).astype(np.float32)
    write_exr(path, {"R": rgb, "G": rgb, "B": rgb, "depth.Z": z, "xyz.X": xyz, "xyz.Y": xyz, "xyz.Z": xyz,
                     "mask.Y": m.astype(np.float16)}, (W, H), strings={"patchvote.format": FORMAT,
                                                                      "patchvote.view": "0"})
    return path


@pytest.mark.parametrize("nan_in, words", [("depth", "channel depth.Z are NaN"), ("colour", "channel R, G, B are NaN")])
def test_view_with_nan_is_refused(nan_in, words, views_folder, tmp_path, capsys):
    from gen.formats.viewfile import read_view
    d, p = views_folder
    exr = _view_exr(d / "000000.exr", nan_in)
    with pytest.raises(FormatError, match=words):
        read_view(exr)
    out = tmp_path / "pool.npy"
    cli_error(capsys, codebook_cli.main, ["pool", "--inputs", d, "--out", out, "--set", "view_sensor=false"],
              "codebook pool", exr, words)
    assert not out.exists() and not out.with_suffix(".json").exists()
    assert_nothing_trusted(tmp_path)
