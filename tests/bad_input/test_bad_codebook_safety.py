"""``codebook build``, ``merge`` and ``remove`` never lose, mix or wrongly trust data.

Validate, then write, then swap: a refused command leaves the old codebook byte-identical (every
file's sha256) and nothing beside it (no staging or aside folder, no lock); ``--overwrite`` never
deletes a folder that is not a codebook; object ids come from ``model_info.json`` or ``--ids``,
never from the digits of a name; one mesh is one object; a killed swap is completed or undone by
the next command; a Ray address where nothing answers is refused within seconds. No Blender: the
views are synthetic (conftest's ``synthetic_views``, with a recorded id and a mesh tag).
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_nothing_trusted, cli_error, synthetic_views, write

from codebook import build, maintain
from codebook import manifest as mf
from codebook import cli as codebook_cli
from codebook.search import Codebook
from gen import cli as gen_cli
from gen import views as gviews
from gen.errors import ConfError, InputError, OutputError


@pytest.fixture(scope="module")
def vroot(tmp_path_factory):
    """Views folders of objects 1-3 (ids recorded, meshes m1-m3) and one of object 3's mesh
    without a recorded id."""
    root = tmp_path_factory.mktemp("safeviews")
    for i in (1, 2, 3):
        synthetic_views(root / f"obj_{i:06d}", i, obj_id=i, mesh=f"m{i}")
    synthetic_views(root / "m3_again", 3, mesh="m3")
    return root


@pytest.fixture(scope="module")
def built(vroot, tmp_path_factory):
    """A sound codebook of objects 1 and 2 (step 8)."""
    return build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {1: vroot / "obj_000001", 2: vroot / "obj_000002"},
                      tmp_path_factory.mktemp("safecb") / "cb", log=io.StringIO())


@pytest.fixture
def cb(built, tmp_path):
    out = tmp_path / "cb"
    shutil.copytree(built, out)
    return out


def snapshot(folder: Path) -> dict:
    """{relative path: sha256} of every file below ``folder``."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def beside(folder: Path) -> list[str]:
    """What the codebook commands may leave beside ``folder``: staging and aside folders, locks."""
    parent, n = folder.parent, folder.name
    return sorted(p.name for p in (parent / f".{n}.staging", parent / f".{n}.old", parent / f"{n}.lock")
                  if p.exists())


def assert_intact(folder: Path, before: dict) -> None:
    assert snapshot(folder) == before
    assert beside(folder) == []
    assert maintain.verify(folder) == []


def build_cli(capsys, views, out, *extra, culprits=()):
    argv = ["build", "--views", *[str(v) for v in views], "--out", str(out), "--threads", "1", "--inplane", "0", *extra]
    return cli_error(capsys, codebook_cli.main, argv, "codebook build", *culprits, progress="build: ")


# --- a refused build leaves the old codebook as it was, with and without --overwrite ------------------

def _bad_views(case: str, vroot: Path, tmp: Path):
    """(views folders, extra flags, culprits) of a build that must be refused."""
    v3 = tmp / "obj_000003"
    shutil.copytree(vroot / "obj_000003", v3)
    idx = json.loads((v3 / "views.json").read_text())
    if case == "mistyped_path":
        return [tmp / "obj_00003"], [], [tmp / "obj_00003" / "views.json"]
    if case == "no_views_json":
        (v3 / "views.json").unlink()
        return [v3], [], [v3 / "views.json"]
    if case == "incomplete":
        (v3 / "views.json").write_text(json.dumps(dict(idx, complete=False)))
        return [v3], [], [v3 / "views.json", "incomplete"]
    if case == "views_json_not_json":
        (v3 / "views.json").write_text("{\"K\": [")
        return [v3], [], [v3 / "views.json"]
    if case in ("truncated_view", "missing_view", "empty_view"):
        f = v3 / idx["views"][5]["file"]
        if case == "missing_view":
            f.unlink()
        else:
            f.write_bytes(f.read_bytes()[: 300 if case == "truncated_view" else 0])
        return [v3], [], [f]
    if case == "model_info_not_json":
        (v3 / "model_info.json").write_text("{obj_id: 3")
        return [v3], [], [v3 / "model_info.json"]
    if case == "ids_mismatch":
        return [v3], ["--ids", "4"], [v3, "id 4", "records id 3"]
    if case == "id_zero":
        return [v3], ["--ids", "0"], ["object id 0"]
    if case == "ids_count":
        return [v3], ["--ids", "3", "4"], ["1 inputs but 2 ids"]
    if case == "mesh_twice":
        return [v3, vroot / "m3_again"], ["--ids", "3", "4"], [vroot / "m3_again", "same mesh", "object 3"]
    if case == "mesh_of_object_1":
        m1 = tmp / "m1_again"
        synthetic_views(m1, 9, mesh="m1")
        return [m1], ["--ids", "5"], [m1, "same mesh", "object 1"]
    if case == "bad_descriptor":
        return [v3], ["--descriptor", str(tmp / "nothing.safetensors")], [tmp / "nothing.safetensors"]
    if case == "bad_setting":
        return [v3], ["--set", "shard_entries=0"], ["shard_entries=0"]
    raise AssertionError(case)


BAD_VIEWS = ["mistyped_path", "no_views_json", "incomplete", "views_json_not_json", "truncated_view", "missing_view",
             "empty_view", "model_info_not_json", "ids_mismatch", "id_zero", "ids_count", "mesh_twice",
             "mesh_of_object_1", "bad_descriptor", "bad_setting"]


@pytest.mark.parametrize("case,overwrite", [
    pytest.param(c, ow, id=f"{c}-{'overwrite' if ow else 'extend'}") for c in BAD_VIEWS for ow in (True, False)
    if not (ow and c == "mesh_of_object_1")])   # with --overwrite object 1 is not kept, so its mesh is free
def test_a_refused_build_keeps_the_old_codebook(cb, vroot, tmp_path, capsys, case, overwrite):
    views, extra, culprits = _bad_views(case, vroot, tmp_path)
    before = snapshot(cb)
    build_cli(capsys, views, cb, *extra, *(["--overwrite"] if overwrite else []), culprits=culprits)
    assert_intact(cb, before)
    assert Codebook.open(cb, log=None).objects == [1, 2]
    assert_nothing_trusted(tmp_path)


# --- outputs that are not a codebook are refused and left untouched ---------------------------------

def _foreign_output(case: str, tmp: Path, built: Path) -> tuple[Path, str]:
    out = tmp / "out"
    if case == "foreign_manifest_and_shards":
        write(out / "manifest.json", json.dumps({"format": "someone-elses-tool", "files": ["a"]}))
        write(out / "shards" / "a.bin", b"precious")
        return out, str(out / "manifest.json")
    if case == "manifest_not_json":
        write(out / "manifest.json", "not json at all")
        write(out / "shards" / "a.bin", b"precious")
        return out, str(out / "manifest.json")
    if case == "manifest_a_list":
        write(out / "manifest.json", "[1, 2]")
        return out, str(out / "manifest.json")
    if case == "files_without_manifest":
        write(out / "notes.txt", "my notes")
        return out, str(out)
    if case == "only_shards":
        write(out / "shards" / "obj_000001.safetensors", b"precious")
        return out, str(out)
    if case == "a_file":
        write(out, "a file, not a folder")
        return out, str(out)
    if case == "codebook_with_foreign_file":
        shutil.copytree(built, out)
        write(out / "README.txt", "my notes on this codebook")
        return out, "README.txt"
    raise AssertionError(case)


FOREIGN = ["foreign_manifest_and_shards", "manifest_not_json", "manifest_a_list", "files_without_manifest",
           "only_shards", "a_file", "codebook_with_foreign_file"]


@pytest.mark.parametrize("overwrite", [True, False], ids=["overwrite", "plain"])
@pytest.mark.parametrize("case", FOREIGN)
def test_build_into_a_folder_that_is_not_a_codebook(vroot, built, tmp_path, capsys, case, overwrite):
    out, culprit = _foreign_output(case, tmp_path, built)
    before = snapshot(out) if out.is_dir() else out.read_bytes()
    build_cli(capsys, [vroot / "obj_000003"], out, *(["--overwrite"] if overwrite else []), culprits=[culprit])
    assert (snapshot(out) if out.is_dir() else out.read_bytes()) == before
    assert beside(out) == []


@pytest.mark.parametrize("command", ["build", "merge"])
def test_merge_and_build_refuse_the_same_foreign_folders(vroot, built, cb, tmp_path, capsys, command):
    """merge writes only into a new or empty folder: a foreign manifest + shards/ is named, kept."""
    out, culprit = _foreign_output("foreign_manifest_and_shards", tmp_path, built)
    before = snapshot(out)
    if command == "merge":
        one = build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {3: vroot / "obj_000003"}, tmp_path / "one", log=io.StringIO())
        cli_error(capsys, codebook_cli.main, ["merge", cb, one, "--out", out], "codebook merge", culprit)
    else:
        build_cli(capsys, [vroot / "obj_000003"], out, "--overwrite", culprits=[culprit])
    assert snapshot(out) == before and beside(out) == []


@pytest.mark.parametrize("slot", ["staging", "old"])
def test_a_foreign_folder_in_the_staging_or_aside_slot_is_refused(cb, vroot, capsys, slot):
    """Folders named like a staging or aside folder that hold other files are never deleted."""
    d = cb.parent / f".cb.{slot}"
    write(d / "mine.txt", "not a codebook's")
    before = snapshot(cb)
    build_cli(capsys, [vroot / "obj_000003"], cb, culprits=[d])
    assert snapshot(cb) == before and (d / "mine.txt").read_text() == "not a codebook's"


# --- object ids: from metadata, positive, one mesh one object ------------------------------------------

def _ids_case(case: str, vroot: Path, tmp: Path):
    """(views, extra flags, culprits) of a build whose ids are refused."""
    def plain(name, seed=4, **kw):
        return synthetic_views(tmp / name, seed, **kw)
    if case == "one_of_two_without_id":   # numbering the one without an id by position would be a guess
        d = plain("lamp")
        return [vroot / "obj_000003", d], [], [vroot / "obj_000003", d, "has none", "--ids"]
    if case in ("ids_zero", "ids_negative"):
        v = "0" if case == "ids_zero" else "-3"
        return [plain("a")], ["--ids", v], [f"object id {v}"]
    if case == "ids_count":
        return [plain("a"), plain("b", 5)], ["--ids", "7"], ["2 inputs but 1 ids"]
    if case == "ids_vs_model_info":
        return [vroot / "obj_000003"], ["--ids", "6"], [vroot / "obj_000003", "id 6", "records id 3"]
    if case in ("recorded_zero", "recorded_string", "recorded_bool", "recorded_negative"):
        d = plain("r")
        v = {"recorded_zero": 0, "recorded_string": "5", "recorded_bool": True, "recorded_negative": -2}[case]
        (d / "model_info.json").write_text(json.dumps({"obj_id": v}))
        return [d], [], [d / "model_info.json", f"object id {v!r}"]
    if case == "two_folders_record_one_id":
        d = plain("again_3", mesh="another")
        (d / "model_info.json").write_text(json.dumps({"obj_id": 3, "made_from": {"sha256": "ab" * 32}}))
        return [vroot / "obj_000003", d], [], ["would both be object 3", vroot / "obj_000003", d, "--ids"]
    if case == "one_mesh_two_ids":
        return [vroot / "obj_000003", vroot / "m3_again"], ["--ids", "3", "4"], [vroot / "m3_again", "same mesh"]
    if case == "one_folder_two_ids":
        d = plain("a")
        return [d, d], ["--ids", "3", "4"], [d, "objects 3 and 4"]
    raise AssertionError(case)


IDS = ["one_of_two_without_id", "ids_zero",
       "ids_negative", "ids_count", "ids_vs_model_info", "recorded_zero", "recorded_string", "recorded_bool",
       "recorded_negative", "two_folders_record_one_id", "one_mesh_two_ids", "one_folder_two_ids"]


@pytest.mark.parametrize("case", IDS)
def test_object_ids_come_from_metadata(vroot, tmp_path, capsys, case):
    views, extra, culprits = _ids_case(case, vroot, tmp_path)
    build_cli(capsys, views, tmp_path / "new", *extra, culprits=culprits)
    assert not (tmp_path / "new").exists() and beside(tmp_path / "new") == []


def test_a_recorded_id_is_used_and_agreeing_ids_pass(vroot, tmp_path, capsys):
    """The positive side: ids from model_info.json (whatever the folder's name), --ids that agree."""
    d = tmp_path / "lvl0_obj_000005"
    shutil.copytree(vroot / "obj_000003", d)
    assert codebook_cli.main(["build", "--views", str(d), "--out", str(tmp_path / "a"), "--threads", "1", "--inplane", "0"]) == 0
    assert Codebook.open(tmp_path / "a", log=None).objects == [3]
    assert codebook_cli.main(["build", "--views", str(vroot / "obj_000001"), "--ids", "1", "--out",
                              str(tmp_path / "b"), "--threads", "1", "--inplane", "0"]) == 0
    assert Codebook.open(tmp_path / "b", log=None).objects == [1]
    capsys.readouterr()


@pytest.mark.parametrize("name", ["lvl0_obj_000005", "v2_obj_000005", "views_block", "obj_000005"])
def test_a_views_folder_without_a_recorded_id_is_numbered_by_position(tmp_path, name):
    """No model_info.json: the digits of the folder's name are never taken for an id; a lone
    folder is object 1, its position (the one rule of every command), and says so."""
    from codebook.inputs import object_ids_from
    d = synthetic_views(tmp_path / name, 4)
    assert object_ids_from([d], None, "views") == {1: (str(d), "position 1 of --views")}


@pytest.mark.parametrize("name", ["mesh.ply", "obj_5.ply", "obj_000000.ply", "lvl0_obj_000005.ply",
                                  "obj_0000050.ply"])
def test_a_mesh_without_a_bop_name_is_numbered_by_position(tmp_path, name):
    """Only a BOP model name obj_NNNNNN.ply (id > 0) carries an id; any other is its position."""
    from codebook.inputs import object_ids_from
    from conftest import ascii_ply
    m = write(tmp_path / name, ascii_ply())
    assert object_ids_from([m], None, "models") == {1: (str(m), "position 1 of --models")}


@pytest.mark.parametrize("names,ids,culprits", [
    (["mesh.ply"], ["0"], ["object id 0"]), (["mesh.ply"], ["-3"], ["object id -3"]),
    (["obj_000005.ply", "mesh.ply"], None, ["obj_000005.ply", "mesh.ply", "has none", "--ids"]),
    (["a/obj_000005.ply", "b/obj_000005.ply"], None, ["a/obj_000005.ply", "b/obj_000005.ply",
                                                      "would both be object 5", "--ids"])])
def test_mesh_ids_that_would_be_a_guess_are_refused(tmp_path, capsys, names, ids, culprits):
    from conftest import ascii_ply
    ms = [write(tmp_path / n, ascii_ply(verts=np.asarray(VERTS_OF[k]))) for k, n in enumerate(names)]
    argv = ["build", "--models", *ms, "--out", tmp_path / "cb", *(["--ids", *ids] if ids else [])]
    cli_error(capsys, codebook_cli.main, argv, "codebook build", *culprits)
    assert not (tmp_path / "cb").exists() and beside(tmp_path / "cb") == []


VERTS_OF = [[[0, 0, 0], [40, 0, 0], [0, 40, 0], [0, 0, 40]], [[0, 0, 0], [50, 0, 0], [0, 70, 0], [0, 0, 40]]]


def test_one_mesh_file_under_two_ids(tmp_path, capsys):
    from conftest import ascii_ply
    a, b = write(tmp_path / "a.ply", ascii_ply()), write(tmp_path / "b.ply", ascii_ply())
    cli_error(capsys, codebook_cli.main, ["build", "--models", a, b, "--ids", "1", "2", "--out", tmp_path / "cb"],
              "codebook build", b, "same mesh", "object 1")
    assert not (tmp_path / "cb").exists()


@pytest.mark.parametrize("key,error,words", [
    (0, ConfError, "object id 0"), (-1, ConfError, "object id -1"), (True, ConfError, "object id True"),
    ("5", ConfError, "object id '5'"), (2.0, ConfError, "object id 2.0"), (5, InputError, "records object 3")])
def test_the_api_checks_ids_and_recorded_ids(vroot, tmp_path, key, error, words):
    with pytest.raises(error, match=words.replace("(", r"\(")):
        build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {key: vroot / "obj_000003"}, tmp_path / "cb", log=io.StringIO())
    assert not (tmp_path / "cb").exists() and beside(tmp_path / "cb") == []


@pytest.mark.parametrize("name,given,want", [
    ("obj_000005.ply", None, (5, "BOP file name obj_000005.ply")), ("obj_5.ply", None, None),
    ("lvl0_obj_000005.ply", None, None), ("obj_000000.ply", None, None), ("mesh.ply", 7, (7, "--obj-id")),
    ("obj_000005.ply", 9, (9, "--obj-id"))])
def test_render_views_object_id(name, given, want):
    assert gviews.object_id(Path("/x") / name, given) == want


@pytest.mark.parametrize("value,words", [("0", "--obj-id 0"), ("-3", "--obj-id -3"),
                                         ("abc", "--obj-id: invalid int value")])
def test_render_views_refuses_a_bad_obj_id(tmp_path, capsys, value, words):
    from conftest import ascii_ply
    m = write(tmp_path / "m.ply", ascii_ply())
    cli_error(capsys, gen_cli.main, ["render-views", "--model", m, "--out", tmp_path / "v", "--obj-id", value],
              "gen render-views", words)
    assert not (tmp_path / "v").exists()


def test_render_views_refuses_to_change_a_recorded_id(tmp_path, capsys):
    """A views folder recorded as object 3 is not silently relabelled 5 (it may be in codebooks)."""
    from conftest import ascii_ply
    m = write(tmp_path / "m.ply", ascii_ply())
    info = write(tmp_path / "v" / "model_info.json", json.dumps({"obj_id": 3, "obj_id_from": "--obj-id"}))
    cli_error(capsys, gen_cli.main, ["render-views", "--model", m, "--out", tmp_path / "v", "--obj-id", "5"],
              "gen render-views", info, "records object 3", "--overwrite")
    assert json.loads(info.read_text())["obj_id"] == 3 and sorted(os.listdir(tmp_path / "v")) == ["model_info.json"]


# --- remove ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("objects,error,words", [
    (["1", "1"], "codebook remove", "object 1 given twice"), (["2", "1", "2"], "codebook remove", "object 2 given twice"),
    (["7"], "codebook remove", "objects [7] are not in"), (["0"], "codebook remove", "object id 0"),
    (["-3"], "codebook remove", "object id -3"), (["1", "2"], "codebook remove", "would leave"),
    (["x"], "codebook remove", "--objects: invalid int value")])
def test_remove_refusals_leave_the_codebook(cb, capsys, objects, error, words):
    before = snapshot(cb)
    cli_error(capsys, codebook_cli.main, ["remove", cb, "--objects", *objects], error, words)
    assert_intact(cb, before)


@pytest.mark.parametrize("tamper", ["record_names_other_shard", "shard_list_reassigned", "stray_shard_record"])
def test_remove_never_deletes_another_objects_shard(cb, capsys, tamper):
    """A manifest whose record of object 1 names object 2's shard (or lists object 2's shard as
    object 1's) makes 'remove 1' refuse, naming the manifest and the shard; nothing is deleted."""
    m = json.loads((cb / "manifest.json").read_text())
    two = "obj_000002.safetensors"
    if tamper == "record_names_other_shard":
        m["objects"]["1"]["shards"] = [two]
    elif tamper == "shard_list_reassigned":
        m["objects"]["1"]["shards"] = [two]
        for s in m["shards"]:
            if s["file"] == two:
                s["obj_id"] = 1
    else:
        m["shards"].append(dict(next(s for s in m["shards"] if s["file"] == two), file="obj_000001-x.safetensors",
                                obj_id=1))
        m["shards"].sort(key=lambda s: (s["obj_id"], s["file"]))   # in the order a manifest keeps them
    m["digest"] = mf.digest(m)   # a consistent digest: the records themselves must be refused
    (cb / "manifest.json").write_text(json.dumps(m))
    before = snapshot(cb)
    line = cli_error(capsys, codebook_cli.main, ["remove", cb, "--objects", "1"], "codebook remove",
                     cb / "manifest.json")
    assert (two in line) or ("obj_000001-x" in line)
    assert "rebuild the codebook" in line
    assert snapshot(cb) == before and beside(cb) == []


def test_remove_removes_only_that_object(cb, capsys):
    before = snapshot(cb)
    assert codebook_cli.main(["remove", str(cb), "--objects", "2"]) == 0
    after = snapshot(cb)
    assert "shards/obj_000002.safetensors" not in after
    assert after["shards/obj_000001.safetensors"] == before["shards/obj_000001.safetensors"]
    assert Codebook.open(cb, log=None).objects == [1] and maintain.verify(cb) == [] and beside(cb) == []
    capsys.readouterr()


# --- merge ----------------------------------------------------------------------------------------------

@pytest.fixture
def third(vroot, tmp_path):
    return build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {3: vroot / "obj_000003"}, tmp_path / "three", log=io.StringIO())


@pytest.mark.parametrize("damage", ["truncated_shard", "shard_of_another_object", "missing_shard", "not_a_codebook"])
def test_merge_with_a_bad_source_writes_nothing(cb, third, tmp_path, capsys, damage):
    shard = third / "shards" / "obj_000003.safetensors"
    culprit = shard
    if damage == "truncated_shard":
        shard.write_bytes(shard.read_bytes()[:-50])
    elif damage == "missing_shard":
        shard.unlink()
    elif damage == "shard_of_another_object":   # object 1's shard under object 3's name, checksums made to agree
        data = (cb / "shards" / "obj_000001.safetensors").read_bytes()
        shard.write_bytes(data)
        m = json.loads((third / "manifest.json").read_text())
        m["shards"][0].update(sha256=hashlib.sha256(data).hexdigest(), bytes=len(data))
        m["digest"] = mf.digest(m)
        (third / "manifest.json").write_text(json.dumps(m))
    else:
        (third / "manifest.json").unlink()
        culprit = third / "manifest.json"
    before = snapshot(cb)
    cli_error(capsys, codebook_cli.main, ["merge", cb, third, "--out", tmp_path / "m"], "codebook merge", culprit)
    assert not (tmp_path / "m").exists() and beside(tmp_path / "m") == []
    assert snapshot(cb) == before


@pytest.mark.parametrize("into", ["first_source", "other_codebook", "non_empty_folder"])
def test_merge_into_an_existing_folder_is_refused(cb, third, built, tmp_path, capsys, into):
    if into == "first_source":
        out, words = cb, "already holds a codebook"
    elif into == "other_codebook":
        out, words = tmp_path / "other", "already holds a codebook"
        shutil.copytree(built, out)
    else:
        out, words = tmp_path / "other", "holds no codebook manifest.json"
        write(out / "x.txt", "mine")
    before = snapshot(out)
    cli_error(capsys, codebook_cli.main, ["merge", cb, third, "--out", out], "codebook merge", out, words)
    assert snapshot(out) == before and beside(out) == []


def test_merge_into_an_empty_folder_is_whole(cb, third, tmp_path, capsys):
    (tmp_path / "m").mkdir()
    assert codebook_cli.main(["merge", str(cb), str(third), "--out", str(tmp_path / "m")]) == 0
    capsys.readouterr()
    assert Codebook.open(tmp_path / "m", log=None).objects == [1, 2, 3] and maintain.verify(tmp_path / "m") == []
    assert beside(tmp_path / "m") == []


# --- a swap a kill interrupted is completed or undone; locks are shared ------------------------------------

def _run(command, cb, vroot, tmp):
    log = io.StringIO()
    if command == "build":
        build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {1: vroot / "obj_000001", 2: vroot / "obj_000002"}, cb, log=log)
    elif command == "remove":
        maintain.remove(cb, [2], log=log)
    else:
        one = build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {3: vroot / "obj_000003"}, tmp / "one", log=io.StringIO())
        two = build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {1: vroot / "obj_000001"}, tmp / "two", log=io.StringIO())
        with pytest.raises(OutputError, match="already holds a codebook"):   # once restored
            maintain.merge([one, two], cb, log=log)
    return log.getvalue()


@pytest.mark.parametrize("command", ["build", "remove", "merge"])
def test_a_kill_after_the_first_rename_is_undone(cb, vroot, tmp_path, command):
    """Killed after the old codebook was renamed aside, before the staging folder came in (none
    complete): the next command restores the old codebook first."""
    before = snapshot(cb)
    os.rename(cb, cb.parent / ".cb.old")
    log = _run(command, cb, vroot, tmp_path)
    assert "restored" in log
    if command != "remove":
        assert snapshot(cb) == before
    assert beside(cb) == [] and maintain.verify(cb) == []


def test_a_kill_between_the_renames_is_completed(cb, built, vroot, tmp_path):
    """The staging folder was complete (its mark removed) and the old codebook aside: the swap is
    finished, the new codebook kept."""
    new = build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {3: vroot / "obj_000003"}, tmp_path / "new", log=io.StringIO())
    want = snapshot(new)
    os.rename(cb, cb.parent / ".cb.old")
    os.rename(new, cb.parent / ".cb.staging")
    log = io.StringIO()
    build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {3: vroot / "obj_000003"}, cb, log=log)   # nothing left to do
    assert "completed the swap" in log.getvalue() and "up to date" in log.getvalue()
    assert snapshot(cb) == want and beside(cb) == []


@pytest.mark.parametrize("leftover", ["whole", "partly_deleted", "empty"])
def test_an_aside_copy_left_after_the_swap_is_deleted(cb, vroot, tmp_path, leftover):
    aside = cb.parent / ".cb.old"
    shutil.copytree(cb, aside)
    if leftover == "partly_deleted":
        (aside / "manifest.json").unlink()
        (aside / "index.faiss").unlink()
    elif leftover == "empty":
        shutil.rmtree(aside)
        aside.mkdir()
    before = snapshot(cb)
    _run("build", cb, vroot, tmp_path)
    assert snapshot(cb) == before and beside(cb) == []


@pytest.mark.parametrize("stale", ["other_step", "other_command", "no_mark"])
def test_a_stale_staging_folder_is_discarded(cb, built, vroot, tmp_path, stale):
    """A staging folder left by a build of other settings, by another command, or without its mark
    is ours and discarded; the build starts afresh and gives the codebook an uninterrupted one gives."""
    st = cb.parent / ".cb.staging"
    shutil.copytree(built, st)
    mark = {"command": "codebook build", "key": "0" * 64} if stale == "other_step" else \
        {"command": "codebook remove", "key": None}
    if stale != "no_mark":
        (st / ".staging.json").write_text(json.dumps(mark))
    fresh = build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {1: vroot / "obj_000001", 2: vroot / "obj_000002",
                                                    3: vroot / "obj_000003"}, tmp_path / "fresh", log=io.StringIO())
    build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {3: vroot / "obj_000003"}, cb, log=io.StringIO())
    assert beside(cb) == []
    a, b = mf.read(fresh), mf.read(cb)
    assert [s["sha256"] for s in a["shards"]] == [s["sha256"] for s in b["shards"]]
    assert a["index"]["sha256"] == b["index"]["sha256"]


def test_extending_links_the_unchanged_shards(cb, vroot):
    shard = cb / "shards" / "obj_000001.safetensors"
    ino = shard.stat().st_ino
    build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {3: vroot / "obj_000003"}, cb, log=io.StringIO())
    assert (cb / "shards" / "obj_000001.safetensors").stat().st_ino == ino   # hard-linked, not re-encoded
    assert Codebook.open(cb, log=None).objects == [1, 2, 3] and beside(cb) == []


@pytest.mark.parametrize("command", ["build", "remove", "merge"])
def test_build_merge_and_remove_share_one_lock(cb, vroot, tmp_path, command):
    """A live writer's lock (pid 1) beside the codebook refuses all three; nothing changes."""
    (cb.parent / "cb.lock").write_text(json.dumps({"pid": 1, "host": socket.gethostname(),
                                                   "started": "2026-01-01T00:00:00Z", "what": "codebook build"}))
    before = snapshot(cb)
    with pytest.raises(OutputError, match=r"another writer is at work \(process 1 "):
        if command == "build":
            build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {3: vroot / "obj_000003"}, cb, log=io.StringIO())
        elif command == "remove":
            maintain.remove(cb, [2], log=io.StringIO())
        else:
            shutil.rmtree(cb)
            cb.mkdir()
            before = {}
            one = build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {3: vroot / "obj_000003"}, tmp_path / "1", log=io.StringIO())
            two = build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {2: vroot / "obj_000002"}, tmp_path / "2", log=io.StringIO())
            maintain.merge([one, two], cb, log=io.StringIO())
    assert snapshot(cb) == before


# --- Ray: an address where nothing answers fails within seconds ----------------------------------------------

@pytest.mark.parametrize("address,words", [
    ("127.0.0.1:1", "no Ray cluster answers"), ("ray://127.0.0.1:1", "no Ray cluster answers"),
    ("10.255.255.1:6379", "no Ray cluster answers"), ("no-port-here", "expected HOST:PORT"),
    ("host:99999999", "expected HOST:PORT")])
def test_ray_with_an_unreachable_address_fails_quickly(vroot, tmp_path, capsys, address, words):
    """Where something answers on the port but no Ray (a proxy that accepts every connection),
    Ray's own join gives up after about 20 s; that is one line too, not a hang."""
    if address.startswith("10."):
        pytest.importorskip("ray")
        words = "Ray cluster"
    t0 = time.time()
    build_cli(capsys, [vroot / "obj_000001"], tmp_path / "cb", "--executor", "ray", "--address", address,
              culprits=[address, words])
    assert time.time() - t0 < 45
    assert not (tmp_path / "cb").exists() and beside(tmp_path / "cb") == []



@pytest.mark.blender
def test_render_views_records_the_object_id_that_build_reads(tmp_path, capsys):
    """gen render-views --obj-id N (or a BOP file name) writes the id into model_info.json, and
    codebook build takes it from there, whatever the folder is called."""
    from conftest import ascii_ply
    small = ["--level", "0", "--width", "160", "--height", "120", "--K", "200", "200", "79.5", "59.5",
             "--radii", "400"]
    m = write(tmp_path / "tetra.ply", ascii_ply())
    assert gen_cli.main(["render-views", "--model", str(m), "--out", str(tmp_path / "v2_views"), "--obj-id", "7",
                         *small]) == 0
    bop = write(tmp_path / "obj_000004.ply", ascii_ply(verts=np.array([[0, 0, 0], [50, 0, 0], [0, 70, 0], [0, 0, 40]],
                                                                       float)))   # another mesh
    assert gen_cli.main(["render-views", "--model", str(bop), "--out", str(tmp_path / "lvl0_b"), *small]) == 0
    capsys.readouterr()
    a = json.loads((tmp_path / "v2_views" / "model_info.json").read_text())
    b = json.loads((tmp_path / "lvl0_b" / "model_info.json").read_text())
    assert (a["obj_id"], a["obj_id_from"]) == (7, "--obj-id")
    assert (b["obj_id"], b["obj_id_from"]) == (4, "BOP file name obj_000004.ply")
    assert codebook_cli.main(["build", "--views", str(tmp_path / "v2_views"), str(tmp_path / "lvl0_b"), "--out",
                              str(tmp_path / "cb"), "--threads", "1", "--inplane", "0"]) == 0
    assert Codebook.open(tmp_path / "cb", log=None).objects == [4, 7]
    capsys.readouterr()


@pytest.mark.parametrize("mesh,want", [("/data/models/obj_000007.ply", 7), ("/data/lvl0_obj_000007.ply", None),
                                       ("/data/v2_obj_000007.ply", None), ("/data/obj_7.ply", None), (None, None)])
def test_views_rendered_straight_in_blender_take_the_bop_name_of_their_mesh(tmp_path, capsys, mesh, want):
    """Views rendered by ``blender -b -P gen/render_views.py`` have no model_info.json: their id is
    the BOP file name of the mesh views.json says they show, never digits of another name (then
    their position, 1)."""
    from codebook.inputs import object_ids_from
    d = synthetic_views(tmp_path / "obj_000003", 3)
    idx = json.loads((d / "views.json").read_text())
    if mesh is not None:
        idx["model"] = {"path": mesh, "sha256": "0" * 64}
    (d / "views.json").write_text(json.dumps(idx))
    where = "position 1 of --views" if want is None else "BOP file name obj_000007.ply of the mesh its views.json names"
    assert object_ids_from([d], None) == {want or 1: (str(d), where)}
