"""Bad codebook inputs: views folders, flags and settings of ``codebook build``, damaged codebook
folders, descriptor files, queries of ``Codebook.search``, merge and remove. No Blender: the views
are synthetic (a textured card facing each camera, depth and object coordinates exact)."""
from __future__ import annotations

import io
import json
import shutil

import numpy as np
import pytest
from conftest import assert_nothing_trusted, cli_error, synthetic_views, views_index

from codebook import build, maintain
from codebook import cli as codebook_cli
from codebook.search import Codebook
from gen.errors import ConfError, FormatError, InputError, OutputError


@pytest.fixture(scope="module")
def two_views(tmp_path_factory):
    """Two synthetic views folders, each with a box mesh as its model.npz (the mesh the detector
    verifies with; a codebook whose objects have none is not sound)."""
    root = tmp_path_factory.mktemp("cbviews")
    return {oid: synthetic_views(root / f"obj_{oid:06d}", oid, obj_id=oid, mesh=f"m{oid}") for oid in (1, 2)}


@pytest.fixture(scope="module")
def built(two_views, tmp_path_factory):
    """A sound two-object codebook (step 8), copied per test by ``codebook``."""
    return build.main({"step": 8, "threads": 1, "inplane": [0.0]}, two_views, tmp_path_factory.mktemp("cb") / "cb", log=io.StringIO())


@pytest.fixture
def codebook(built, tmp_path):
    out = tmp_path / "cb"
    shutil.copytree(built, out)
    return out


def build_cli(capsys, views, out, *extra, culprits=()):
    """A refused build: its error line, after at most its progress lines (a view found broken
    while encoding is named once the build has started)."""
    argv = ["build", "--views", *[str(v) for v in views], "--out", str(out), "--threads", "1", "--inplane", "0", *extra]
    return cli_error(capsys, codebook_cli.main, argv, "codebook build", *culprits, progress="build: ")


# --- views folders --------------------------------------------------------------------------------

def test_a_folder_without_views_json(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    build_cli(capsys, [tmp_path / "empty"], tmp_path / "cb", culprits=[tmp_path / "empty" / "views.json"])
    assert_nothing_trusted(tmp_path)
    assert not (tmp_path / "cb" / "manifest.json").exists()


@pytest.mark.parametrize("case,words", [
    ("incomplete", "the render is incomplete"), ("not_json", "not valid JSON"), ("no_K", "missing keys ['K']"),
    ("R_scaled", "not a rotation"), ("no_centre", "no 'centre'")])
def test_a_broken_views_index(two_views, tmp_path, capsys, case, words):
    d = tmp_path / "obj_000001"
    shutil.copytree(two_views[1], d)
    p = json.loads((d / "views.json").read_text())
    if case == "incomplete":
        p["complete"] = False
    elif case == "no_K":
        del p["K"]
    elif case == "R_scaled":
        p["views"][2]["R"] = [2 * x for x in p["views"][2]["R"]]
    elif case == "no_centre":
        del p["centre"]
    (d / "views.json").write_text("{\"K\": [1, 2" if case == "not_json" else json.dumps(p))
    line = build_cli(capsys, [d], tmp_path / "cb", culprits=[d / "views.json"])
    assert words in line
    assert not (tmp_path / "cb" / "shards").exists() or not list((tmp_path / "cb" / "shards").iterdir())


@pytest.mark.parametrize("damage", ["truncated", "empty", "missing"])
def test_a_damaged_view_file_is_named(two_views, tmp_path, capsys, damage):
    d = tmp_path / "obj_000001"
    shutil.copytree(two_views[1], d)
    f = d / "000004.exr"
    if damage == "missing":
        f.unlink()
    else:
        f.write_bytes(f.read_bytes()[: 200 if damage == "truncated" else 0])
    build_cli(capsys, [d], tmp_path / "cb", culprits=[f])
    assert not list((tmp_path / "cb" / "shards").glob("*.safetensors"))


def test_a_views_folder_without_foreground_at_this_step(tmp_path, capsys):
    d = synthetic_views(tmp_path / "obj_000001", obj_id=1)
    build_cli(capsys, [d], tmp_path / "cb", "--step", "500", culprits=[d, "no view has a foreground patch"])


# --- flags and settings -----------------------------------------------------------------------------

@pytest.mark.parametrize("extra,words", [
    (["--step", "0"], "step=0"), (["--step", "-3"], "step=-3"), (["--step", "abc"], "--step: invalid int value"),
    (["--workers", "-1"], "workers=-1"), (["--threads", "-1"], "threads"), (["--set", "workers=true"], "workers=True"),
    (["--set", "index.train_per_cell=0"], "train_per_cell=0"), (["--executor", "spark"], "spark"),
    (["--index", "annoy"], "annoy"), (["--set", "shard_entries=0"], "shard_entries=0"),
    (["--set", "feature_dtype=float64"], "feature_dtype='float64'"), (["--set", "index.nprobe=0"], "nprobe=0"),
    (["--set", "index.nlist=-4"], "nlist=-4"), (["--index", "ivfpq", "--set", "index.pq_m=7"], "pq_m=7"),
    (["--set", "stp=4"], "unknown build setting 'stp'"), (["--set", "index.kind=ivf"], "kind"),
    (["--index", "ivfsq", "--set", "index.cell_size=0"], "cell_size=0"),
    (["--index", "ivffs", "--set", "index.refine=true"], "refine=True"),
    (["--index", "ivffs", "--set", "index.pq_m=48"], "pq_m=48"),
    (["--ids", "1", "2"], "1 inputs but 2 ids"),
    (["--inplane", "0", "200"], "inplane=[0.0, 200.0]"), (["--inplane", "15", "15"], "inplane=[15.0, 15.0]"),
    (["--inplane", "nan"], "inplane=[nan]"), (["--inplane", "ten"], "--inplane: invalid float value"),
])
def test_bad_flags_and_settings(two_views, tmp_path, capsys, extra, words):
    line = build_cli(capsys, [two_views[1]], tmp_path / "cb", *extra, culprits=[words])
    assert not (tmp_path / "cb").exists() or not list((tmp_path / "cb").glob("shards/*.safetensors")), line


def test_the_same_id_twice(tmp_path, capsys):
    a, b = synthetic_views(tmp_path / "a", 1), synthetic_views(tmp_path / "b", 2)   # no recorded ids
    build_cli(capsys, [a, b], tmp_path / "cb", "--ids", "3", "3", culprits=["given twice", a, b])


def test_no_inputs_at_all(tmp_path, capsys):
    cli_error(capsys, codebook_cli.main, ["build", "--out", str(tmp_path / "cb")], "codebook build",
              "one of the arguments --views --models is required")


@pytest.mark.parametrize("kind,words", [("missing", "no such weights file"), ("pickle", "never pickles"),
                                        ("text", "not a safetensors file")])
def test_a_bad_descriptor_file(two_views, tmp_path, capsys, kind, words):
    w = tmp_path / "w.safetensors"
    if kind == "pickle":
        w.write_bytes(b"\x80\x04\x95 a pickle")
    elif kind == "text":
        w.write_text("weights")
    build_cli(capsys, [two_views[1]], tmp_path / "cb", "--descriptor", str(w), culprits=[w, words])
    assert not (tmp_path / "cb").exists()


# --- codebooks that exist ----------------------------------------------------------------------------

def test_an_object_present_needs_replace(codebook, tmp_path, capsys):
    other = synthetic_views(tmp_path / "other_obj_000001", 7)
    build_cli(capsys, [other], codebook, "--ids", "1", "--step", "8", culprits=["object 1 is already in", "--replace"])


def test_another_step_into_an_existing_codebook(codebook, two_views, capsys):
    build_cli(capsys, [two_views[1]], codebook, "--step", "4", culprits=[codebook, "step: 8 vs 4", "--overwrite"])


def test_a_folder_being_written_is_refused(codebook, tmp_path):
    """A lock held by a live process (pid 1 here) refuses the build and leaves the codebook as it was
    (the lock is the sibling file ``<codebook>.lock``, shared by build, merge and remove)."""
    (codebook.parent / f"{codebook.name}.lock").write_text(json.dumps({"pid": 1, "host": __import__("socket").gethostname(),
                                                "started": "2026-01-01T00:00:00Z", "what": "codebook build"}))
    with pytest.raises(OutputError, match=r"another writer is at work \(process 1 "):
        build.main({"step": 8}, {3: synthetic_views(tmp_path / "v3", 3, obj_id=3)}, codebook, log=io.StringIO())
    assert "3" not in json.loads((codebook / "manifest.json").read_text())["objects"]


@pytest.mark.parametrize("damage,words", [
    ("manifest_not_json", "manifest.json: not valid JSON"), ("manifest_foreign", "not a patchvote codebook manifest"),
    ("manifest_version", "codebook format version 99"), ("shard_truncated", "obj_000002.safetensors: checksum"),
    ("shard_missing", "obj_000002.safetensors"), ("index_junk", "index.faiss: checksum"),
    ("no_manifest", "no codebook manifest")])
def test_a_damaged_codebook_is_named_by_open_info_and_verify(codebook, capsys, damage, words):
    m = json.loads((codebook / "manifest.json").read_text())
    shard = codebook / "shards" / "obj_000002.safetensors"
    if damage == "manifest_not_json":
        (codebook / "manifest.json").write_text("{\"format\": ")
    elif damage == "manifest_foreign":
        (codebook / "manifest.json").write_text(json.dumps(dict(m, format="something-else")))
    elif damage == "manifest_version":
        (codebook / "manifest.json").write_text(json.dumps(dict(m, format_version=99)))
    elif damage == "shard_truncated":
        shard.write_bytes(shard.read_bytes()[:-64])
    elif damage == "shard_missing":
        shard.unlink()
    elif damage == "index_junk":
        (codebook / "index.faiss").write_bytes(b"junk")
    else:
        (codebook / "manifest.json").unlink()
    with pytest.raises(FormatError, match=words.replace("(", r"\(").replace(")", r"\)")):
        Codebook.open(codebook, log=None)
    assert codebook_cli.main(["verify", str(codebook)]) == 1
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    if damage.startswith(("manifest", "no_manifest")):
        cli_error(capsys, codebook_cli.main, ["info", str(codebook)], "codebook info", codebook, words)


# --- queries ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("case,error,words", [
    ("wrong_dim", InputError, "features: expected shape (N, 128), got (5, 64)"),
    ("one_dim", InputError, "features: expected shape (N, 128), got (128,)"),
    ("raw_features", InputError, "5 of 5 rows are not unit vectors"),
    ("nan", InputError, "1 of 5 rows are not unit vectors"),
    ("strings", InputError, "expected a numeric array"),
    ("k0", InputError, "k=0"), ("unknown_object", InputError, "objects [9] are not in codebook"),
])
def test_bad_queries(built, case, error, words):
    cb = Codebook.open(built, log=None)
    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 128)).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    kw = {}
    if case == "wrong_dim":
        q = q[:, :64]
    elif case == "one_dim":
        q = q[0]
    elif case == "raw_features":
        q = q * 3
    elif case == "nan":
        q[2, 5] = np.nan
    elif case == "strings":
        q = np.full((5, 128), "a")
    elif case == "k0":
        kw["k"] = 0
    else:
        kw["objects"] = [9]
    with pytest.raises(error) as e:
        cb.search(q, **kw)
    assert words in str(e.value)


# --- merge and remove -----------------------------------------------------------------------------------

def test_merge_refusals(codebook, built, two_views, tmp_path, capsys):
    cli_error(capsys, codebook_cli.main, ["merge", str(codebook), str(built), "--out", str(tmp_path / "m")],
              "codebook merge", "objects ['1', '2'] are also in another")
    assert not (tmp_path / "m" / "manifest.json").exists()
    other = build.main({"step": 4, "threads": 1}, {5: synthetic_views(tmp_path / "v5", 1, obj_id=5)}, tmp_path / "s4",
                       log=io.StringIO())
    cli_error(capsys, codebook_cli.main, ["merge", str(codebook), str(other), "--out", str(tmp_path / "m")],
              "codebook merge", "step: 8 vs 4")
    cli_error(capsys, codebook_cli.main, ["merge", str(codebook), str(other), "--out", str(codebook)],
              "codebook merge", "already holds a codebook")
    cli_error(capsys, codebook_cli.main, ["merge", str(codebook), "--out", str(tmp_path / "m")],
              "codebook merge", "at least two")


def test_remove_refusals(codebook, tmp_path, capsys):
    cli_error(capsys, codebook_cli.main, ["remove", str(codebook), "--objects", "7"], "codebook remove",
              "objects [7] are not in")
    assert maintain.verify(codebook) == [] and Codebook.open(codebook, log=None).objects == [1, 2]
    (tmp_path / "nothing").mkdir()
    cli_error(capsys, codebook_cli.main, ["remove", str(tmp_path / "nothing"), "--objects", "1"], "codebook remove",
              tmp_path / "nothing" / "manifest.json")
    assert not (tmp_path / "nothing" / ".lock").exists()


def test_conf_errors_are_conf_errors(two_views, tmp_path):
    with pytest.raises(ConfError, match="step=0"):
        build.main({"step": 0}, {1: two_views[1]}, tmp_path / "cb", log=io.StringIO())
