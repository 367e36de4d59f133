"""Object ids, names and data that moves: one id rule in every command, names beside ids, a
dataset's meshes checked against the codebook's, content (not paths) deciding what is the same.

No Blender (except where marked): the views are synthetic (conftest's ``synthetic_views``) and
``gen render-scenes`` is followed up to the Blender run, whose arguments are checked.
"""
from __future__ import annotations

import io
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import ascii_ply, cli_error, synthetic_views, write

from codebook import build
from codebook import cli as codebook_cli
from codebook import manifest as mf
from detect import cli as detect_cli
from gen import cli as gen_cli

BOX = (60.0, 50.0, 20.0)


def _box(path: Path, size=BOX) -> Path:
    """A box mesh of ``size`` mm centred at the origin, as a PLY file."""
    import trimesh

    from gen.formats.ply import write_ply
    b = trimesh.creation.box(size)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_ply(path, np.asarray(b.vertices), np.asarray(b.faces), None)
    return path


@pytest.fixture(scope="module")
def cb(tmp_path_factory):
    """A one-object codebook (id 1, named 'card') of synthetic card views with a box mesh."""
    from gen.models import Model, save_prepared
    import trimesh
    root = tmp_path_factory.mktemp("idscb")
    views = synthetic_views(root / "obj_000001", 1)
    b = trimesh.creation.box(BOX)
    save_prepared(Model(np.asarray(b.vertices), np.asarray(b.faces), None), views / "model.npz")
    return build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {1: views}, root / "cb", log=io.StringIO(), names={1: "card"})


def run(capsys, cb, dataset, out, *extra):
    code = detect_cli.main([str(a) for a in ["run", "--codebook", cb, "--dataset", dataset, "--out", out,
                                             "--no-pictures", *extra]])
    return code, capsys.readouterr().err


# --- one id rule: gen render-scenes and codebook build agree ---------------------------------------

def test_a_scene_and_a_codebook_of_one_bop_mesh_agree_on_its_id(tmp_path, capsys, monkeypatch):
    """``gen render-scenes --models obj_000005.ply`` and ``codebook build --models obj_000005.ply``
    both make it object 5, and both record where the id came from."""
    from gen import scenes
    mesh = _box(tmp_path / "lmo" / "obj_000005.ply")
    calls = []
    monkeypatch.setattr(scenes, "run_script", lambda script, args, **kw: calls.append([str(a) for a in args]))
    assert gen_cli.main(["render-scenes", "--models", str(mesh), "--out", str(tmp_path / "ds"), "--frames", "1"]) == 0
    args = calls[0]
    assert args[args.index("--ids") + 1] == "5"
    assert (tmp_path / "ds" / "models" / "obj_000005.ply").is_file()
    objects = json.loads(args[args.index("--objects-json") + 1])
    assert objects == {"5": {"name": "obj_000005", "source": str(mesh), "sha256": objects["5"]["sha256"],
                             "obj_id_from": "BOP file name obj_000005.ply"}}

    got = {}
    monkeypatch.setattr(build, "main", lambda conf, inputs, out, **kw: got.update(inputs=inputs, **kw))
    assert codebook_cli.main(["build", "--models", str(mesh), "--out", str(tmp_path / "cb")]) == 0
    assert got["inputs"] == {5: str(mesh)} and got["id_from"] == {5: "BOP file name obj_000005.ply"}
    capsys.readouterr()


def test_meshes_without_bop_names_are_numbered_alike_by_both_commands(tmp_path, capsys, monkeypatch):
    from gen import scenes
    a, b = _box(tmp_path / "driller.ply"), _box(tmp_path / "cat.ply", (40.0, 30.0, 20.0))
    calls = []
    monkeypatch.setattr(scenes, "run_script", lambda script, args, **kw: calls.append([str(x) for x in args]))
    assert gen_cli.main(["render-scenes", "--models", str(a), str(b), "--out", str(tmp_path / "ds"), "--frames", "1"]) == 0
    objects = json.loads(calls[0][calls[0].index("--objects-json") + 1])
    assert {k: (v["name"], v["obj_id_from"]) for k, v in objects.items()} == {
        "1": ("driller", "position 1 of --models"), "2": ("cat", "position 2 of --models")}
    got = {}
    monkeypatch.setattr(build, "main", lambda conf, inputs, out, **kw: got.update(inputs=inputs, **kw))
    assert codebook_cli.main(["build", "--models", str(a), str(b), "--out", str(tmp_path / "cb")]) == 0
    assert got["inputs"] == {1: str(a), 2: str(b)}
    capsys.readouterr()


@pytest.mark.parametrize("case", ["same_bop_name", "bop_and_other", "ids_twice"])
def test_render_scenes_refuses_ids_that_would_be_a_guess(tmp_path, capsys, case):
    a = _box(tmp_path / "a" / "obj_000005.ply")
    b = {"same_bop_name": tmp_path / "b" / "obj_000005.ply", "bop_and_other": tmp_path / "driller.ply",
         "ids_twice": tmp_path / "cat.ply"}[case]
    _box(b, (40.0, 30.0, 20.0))
    extra = ["--ids", "3", "3"] if case == "ids_twice" else []
    culprits = {"same_bop_name": [a, b, "would both be object 5", "--ids"],
                "bop_and_other": [a, b, "has none", "--ids"], "ids_twice": [a, b, "given twice"]}[case]
    cli_error(capsys, gen_cli.main, ["render-scenes", "--models", a, b, "--out", tmp_path / "ds", *extra],
              "gen render-scenes", *culprits)
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize("recorded", [[None], [None, None, (3, "model_info.json")]])
def test_the_id_rule_refuses_recorded_ids_of_another_count(recorded):
    """One recorded id (or None) per input: a list of another length would drop inputs unnumbered."""
    from gen.errors import ConfError
    from gen.formats.bop import object_ids
    with pytest.raises(ConfError, match=f"--views: 2 inputs but {len(recorded)} recorded ids"):
        object_ids(["a", "b"], None, recorded, "--views")


# --- names ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("names,culprits", [
    (["card"], ["2 inputs but 1 names"]), (["card", "card"], ["'card' is given twice", "objects 1 and 2"]),
    (["card", " "], ["' '", "not a name"]), (["a", "b", "c"], ["2 inputs but 3 names"])])
def test_names_must_match_the_inputs(tmp_path, capsys, names, culprits):
    v1 = synthetic_views(tmp_path / "v1", 1, obj_id=1, mesh="m1")
    v2 = synthetic_views(tmp_path / "v2", 2, obj_id=2, mesh="m2")
    cli_error(capsys, codebook_cli.main, ["build", "--views", v1, v2, "--names", *names, "--out", tmp_path / "cb"],
              "codebook build", *culprits)
    assert not (tmp_path / "cb").exists()


def test_a_codebook_records_names_and_reads_those_without(tmp_path, capsys):
    v1 = synthetic_views(tmp_path / "v1", 1, obj_id=1, mesh="m1")
    v2 = synthetic_views(tmp_path / "v2", 2, obj_id=2, mesh="driller")
    assert codebook_cli.main(["build", "--views", str(v1), str(v2), "--names", "ape", "--out", str(tmp_path / "x"),
                              "--threads", "1", "--inplane", "0"]) == 2   # (one name for two inputs)
    assert codebook_cli.main(["build", "--views", str(v1), str(v2), "--out", str(tmp_path / "cb"), "--threads", "1", "--inplane", "0"]) == 0
    m = mf.read(tmp_path / "cb")
    assert mf.object_names(m) == {1: "m1", 2: "driller"}   # the stem of the mesh each was made from
    assert m["objects"]["1"]["obj_id_from"].endswith("model_info.json (--obj-id)")
    # a codebook written before names were recorded: the name is its source's stem
    for o in m["objects"].values():
        del o["name"]
    mf.write(tmp_path / "cb", m)
    assert mf.object_names(mf.read(tmp_path / "cb")) == {1: "v1", 2: "v2"}
    capsys.readouterr()


@pytest.mark.parametrize("key,value,words", [
    ("name", "", "objects.1.name = ''"), ("name", 5, "objects.1.name = 5"), ("name", "a\nb", "objects.1.name"),
    ("obj_id_from", 3, "objects.1.obj_id_from = 3"), ("mesh_sha256", "abc", "objects.1.mesh_sha256 = 'abc'")])
def test_a_manifest_with_a_bad_name_or_provenance_is_refused(cb, tmp_path, key, value, words):
    from gen.errors import FormatError
    out = tmp_path / "cb"
    shutil.copytree(cb, out)
    m = json.loads((out / "manifest.json").read_text())
    m["objects"]["1"][key] = value
    m["digest"] = mf.digest(m)
    (out / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(FormatError, match=words.replace("\n", "")):
        mf.read(out)


def test_names_reach_the_frame_records_and_the_tables(cb, scene, tmp_path, capsys):
    from detect import demo
    from detect import eval as ev
    from detect.pipeline import Detector
    from detect.run import read_frame_record
    assert Detector(cb).names == {1: "card"}
    root = scene.parents[1]
    _box(root / "models" / "obj_000001.ply")
    code, err = run(capsys, cb, root, tmp_path / "o")
    assert code == 0, err
    recs = [read_frame_record(f) for f in sorted((tmp_path / "o" / "frames").rglob("*.json"))]
    dets = [d for r in recs for d in r["detections"]]
    assert dets and all(d["name"] == "card" for d in dets)
    assert detect_cli.main(["eval", "--results", str(tmp_path / "o" / "results.csv"), "--dataset", str(root)]) == 0
    out = capsys.readouterr().out
    assert any(line.split()[:2] == ["1", "card"] for line in out.splitlines()), out
    rep = ev.main(tmp_path / "o" / "results.csv", root, protocol="linemod")
    assert rep["names"] == {"1": "card"}
    row = {"im_id": 0, "obj_id": 1, "found": False, "metric": "ADD", "correct": False}
    text = demo.table({"codebook": str(cb), "rows": [row], "found": 0, "targets": 1, "pictures": []})
    assert text.splitlines()[1].split()[:3] == ["0", "1", "card"]


# --- a dataset's meshes against the codebook's ----------------------------------------------------

def test_a_dataset_mesh_of_another_object_under_the_codebook_id_is_refused(cb, scene, tmp_path, capsys):
    root = scene.parents[1]
    ply = write(root / "models" / "obj_000001.ply", ascii_ply())   # a tetrahedron, not the codebook's box
    cli_error(capsys, detect_cli.main, ["run", "--codebook", cb, "--dataset", root, "--out", tmp_path / "o",
                                        "--no-pictures"],
              "detect run", ply, "the dataset's object 1", f"codebook {cb}'s object 1", "card",
              cb.parent / "obj_000001" / "model.npz", "--ids")
    assert not (tmp_path / "o").exists()


def test_a_same_shaped_copy_of_the_mesh_is_accepted_with_a_note(cb, scene, tmp_path, capsys):
    root = scene.parents[1]
    _box(root / "models" / "obj_000001.ply")
    code, err = run(capsys, cb, root, tmp_path / "o")
    assert code == 0 and "note:" in err and "has its shape" in err, err


def test_a_dataset_without_the_codebook_object_mesh_is_not_checked(cb, scene, tmp_path, capsys):
    root = scene.parents[1]
    write(root / "models" / "obj_000002.ply", ascii_ply())   # another id: not the codebook's
    code, err = run(capsys, cb, root, tmp_path / "o")
    assert code == 0 and "note:" not in err, err


# --- data that moves stays valid --------------------------------------------------------------------

def test_a_symlinked_scene_folder_is_found(cb, scene, tmp_path, capsys):
    from detect.run import frames_of
    real = tmp_path / "elsewhere" / "000000"
    real.parent.mkdir()
    shutil.move(str(scene), real)
    os.symlink(real, scene)
    root = scene.parents[1]
    assert [(f[1], f[2], f[3]) for f in frames_of({"dataset": str(root)})] == [("test", 0, 0), ("test", 0, 1)]
    split = tmp_path / "ds2"
    split.mkdir()
    os.symlink(root / "test", split / "test")   # a linked split folder too
    assert len(frames_of({"dataset": str(split)})) == 2
    _box(root / "models" / "obj_000001.ply")
    code, err = run(capsys, cb, root, tmp_path / "o")
    assert code == 0, err
    assert (tmp_path / "o" / "results.csv").read_text().count("\n") >= 1
    rep = tmp_path / "report.json"   # and scored through the link
    assert detect_cli.main(["eval", "--results", str(tmp_path / "o" / "results.csv"), "--dataset", str(root),
                            "--json", str(rep)]) == 0, capsys.readouterr().err
    assert json.loads(rep.read_text())["frames"] == 2


def test_a_symlinked_scene_folder_given_as_the_dataset_is_run_scored_and_checked(cb, scene, tmp_path, capsys):
    """``--dataset root/test/000000`` where 000000 links to a folder elsewhere: the dataset's root
    (and its models/) is looked for above the link, not above the folder it points to."""
    real = tmp_path / "elsewhere" / "000000"
    real.parent.mkdir()
    shutil.move(str(scene), real)
    os.symlink(real, scene)
    root = scene.parents[1]
    ply = write(root / "models" / "obj_000001.ply", ascii_ply())   # not the codebook's box: refused
    cli_error(capsys, detect_cli.main, ["run", "--codebook", cb, "--dataset", scene, "--out", tmp_path / "bad",
                                        "--no-pictures"], "detect run", ply, "the dataset's object 1")
    _box(ply)
    code, err = run(capsys, cb, scene, tmp_path / "o")
    assert code == 0 and "has its shape" in err, err     # the mesh check ran, and passed with a note
    rep = tmp_path / "report.json"
    assert detect_cli.main(["eval", "--results", str(tmp_path / "o" / "results.csv"), "--dataset", str(scene),
                            "--json", str(rep)]) == 0, capsys.readouterr().err
    assert json.loads(rep.read_text())["frames"] == 2
    rep = tmp_path / "single.json"
    assert detect_cli.main(["eval", "--results", str(tmp_path / "o" / "results.csv"), "--dataset", str(scene),
                            "--protocol", "single", "--json", str(rep)]) == 0, capsys.readouterr().err
    assert json.loads(rep.read_text())["frames"] == 2
    targets = write(tmp_path / "targets.json", json.dumps([{"scene_id": 0, "im_id": i, "obj_id": 1, "inst_count": 1}
                                                            for i in (0, 1)]))
    assert detect_cli.main(["eval", "--results", str(tmp_path / "o" / "results.csv"), "--dataset", str(scene),
                            "--protocol", "bop", "--targets", str(targets)]) == 0, capsys.readouterr().err


def test_a_views_folder_that_moved_is_the_same_object(tmp_path, capsys):
    """A codebook object built from a views folder, given again from the folder's new place with
    the same content: kept (its entries untouched), with a note, and the record follows the move,
    so the codebook stays sound once the old folder is gone; not 'already in the codebook'."""
    from codebook import maintain
    v = synthetic_views(tmp_path / "a" / "v", 1, obj_id=1, mesh="m1")
    assert codebook_cli.main(["build", "--views", str(v), "--out", str(tmp_path / "cb"), "--threads", "1", "--inplane", "0"]) == 0
    before = mf.read(tmp_path / "cb")
    moved = tmp_path / "b" / "v"
    shutil.move(v, moved)
    capsys.readouterr()
    assert codebook_cli.main(["build", "--views", str(moved), "--out", str(tmp_path / "cb"), "--threads", "1", "--inplane", "0"]) == 0
    err = capsys.readouterr().err
    assert "skipping" in err and "note" in err and str(v) in err and str(moved) in err, err
    after = mf.read(tmp_path / "cb")
    assert after["shards"] == before["shards"] and after["index"] == before["index"]
    assert (after["objects"]["1"]["views"], after["objects"]["1"]["source"]["path"]) == (str(moved), str(moved))
    assert maintain.verify(tmp_path / "cb") == []


@pytest.mark.blender
def test_render_views_from_a_moved_mesh_of_the_same_content_keeps_the_views(tmp_path, capsys):
    small = ["--level", "0", "--width", "160", "--height", "120", "--K", "200", "200", "79.5", "59.5",
             "--radii", "400"]
    a = write(tmp_path / "shared" / "obj_000001.ply", ascii_ply())
    assert gen_cli.main(["render-views", "--model", str(a), "--out", str(tmp_path / "v"), *small]) == 0
    before = {p.name: p.read_bytes() for p in (tmp_path / "v").iterdir() if p.suffix in (".exr", ".npz")}
    b = tmp_path / "elsewhere" / "obj_000001.ply"
    b.parent.mkdir()
    shutil.copy(a, b)
    capsys.readouterr()
    assert gen_cli.main(["render-views", "--model", str(b), "--out", str(tmp_path / "v"), *small]) == 0
    err = capsys.readouterr().err
    assert "note" in err and "same content" in err and "skipping" in err, err
    assert {p.name: p.read_bytes() for p in (tmp_path / "v").iterdir() if p.suffix in (".exr", ".npz")} == before


def test_a_move_and_new_names_survive_a_build_that_resumes_in_staging(tmp_path, capsys, monkeypatch):
    """Extending a codebook is killed before its swap; the same command, rerun with both views
    folders moved (the old object's and the one built in staging) and new --names, continues in
    the staging folder without building again: the codebook then names the moved folders and the
    new names, and verifies with the old folders gone."""
    from codebook import maintain
    v1 = synthetic_views(tmp_path / "a" / "v1", 1, obj_id=1, mesh="m1")
    v2 = synthetic_views(tmp_path / "v2", 2, obj_id=2, mesh="m2")
    out = tmp_path / "cb"
    assert codebook_cli.main(["build", "--views", str(v1), "--out", str(out), "--threads", "1", "--inplane", "0"]) == 0
    real = build.write_index

    def killed(*a, **kw):
        raise KeyboardInterrupt
    monkeypatch.setattr(build, "write_index", killed)
    assert codebook_cli.main(["build", "--views", str(v1), str(v2), "--out", str(out), "--threads", "1", "--inplane", "0"]) == 130
    assert (out.parent / ".cb.staging" / "manifest.json").is_file()   # object 2 built there, not swapped in
    monkeypatch.setattr(build, "write_index", real)
    moved, moved2 = tmp_path / "b" / "v1", tmp_path / "b" / "v2"
    shutil.move(v1, moved)
    shutil.move(v2, moved2)
    capsys.readouterr()
    assert codebook_cli.main(["build", "--views", str(moved), str(moved2), "--names", "cup", "bowl", "--out",
                              str(out), "--threads", "1", "--inplane", "0"]) == 0
    err = capsys.readouterr().err
    assert str(moved) in err and str(moved2) in err and "is now named 'cup' (was 'm1')" in err, err
    assert "build: [1/" not in err, err   # object 2 was not built again
    m = mf.read(out)
    for oid, p in (("1", moved), ("2", moved2)):
        assert (m["objects"][oid]["views"], m["objects"][oid]["source"]["path"]) == (str(p), str(p))
    assert mf.object_names(m) == {1: "cup", 2: "bowl"}
    assert maintain.verify(out) == []


def test_new_names_on_a_rerun_rename_the_objects_already_built(tmp_path, capsys):
    """--names on a rerun whose objects are all built: the names change (with a note each), the
    entries and index stay; objects given no new name keep theirs."""
    v1 = synthetic_views(tmp_path / "v1", 1, obj_id=1, mesh="m1")
    v2 = synthetic_views(tmp_path / "v2", 2, obj_id=2, mesh="m2")
    out = tmp_path / "cb"
    assert codebook_cli.main(["build", "--views", str(v1), str(v2), "--names", "ape", "cat", "--out", str(out),
                              "--threads", "1", "--inplane", "0"]) == 0
    before = mf.read(out)
    capsys.readouterr()
    assert codebook_cli.main(["build", "--views", str(v1), str(v2), "--names", "ape", "duck", "--out", str(out),
                              "--threads", "1", "--inplane", "0"]) == 0
    err = capsys.readouterr().err
    assert "object 2 is now named 'duck' (was 'cat')" in err and "'ape'" not in err, err
    after = mf.read(out)
    assert mf.object_names(after) == {1: "ape", 2: "duck"}
    assert after["shards"] == before["shards"] and after["index"] == before["index"]
    capsys.readouterr()
    assert codebook_cli.main(["build", "--views", str(v1), str(v2), "--out", str(out), "--threads", "1", "--inplane", "0"]) == 0
    assert mf.object_names(mf.read(out)) == {1: "ape", 2: "duck"}   # no --names: the names stay
    capsys.readouterr()


@pytest.mark.parametrize("change,same", [("path", True), ("sha256", False), ("units_in_file", False),
                                          ("faces", False), ("width", False)])
def test_a_views_plan_compares_the_model_by_content_not_path(change, same):
    """What the render script decides a views folder holds (no Blender): a plan whose model lies
    elsewhere with the same content is the same plan, with a note naming both paths."""
    from conftest import views_index

    from gen import viewplan
    a = dict(views_index(), model={"path": "/old/m.ply", "sha256": "ab" * 32, "units_in_file": "mm", "vertices": 4,
                                   "faces": 4, "colored": True})
    b = json.loads(json.dumps(a))
    new = {"path": "/new/m.ply", "sha256": "cd" * 32, "units_in_file": "m", "faces": 5, "width": 320}[change]
    (b if change == "width" else b["model"])[change] = new
    assert viewplan.same_plan(a, b) is same
    note = viewplan.moved_note(a, b)
    assert (note is not None and "/old/m.ply" in note and "/new/m.ply" in note) if same else note is None
    assert viewplan.moved_note(a, a) is None


SMALL_VIEWS = ["--level", "0", "--width", "160", "--height", "120", "--K", "200", "200", "79.5", "59.5",
               "--radii", "400"]


def _interrupt(folder: Path) -> dict:
    """Make a complete views folder look like an interrupted render: its first view removed and
    views.json marked incomplete; returns {file name: bytes} of the views left."""
    idx = json.loads((folder / "views.json").read_text())
    (folder / idx["views"][0]["file"]).unlink()
    (folder / "views.json").write_text(json.dumps(dict(idx, complete=False)))
    return {p.name: p.read_bytes() for p in folder.glob("*.exr")}


@pytest.mark.blender
def test_an_interrupted_views_folder_that_moved_resumes(tmp_path, capsys):
    """A views folder moved part way (its views.json names the prepared model at the old place):
    rendering into its new place keeps the views it holds, renders the missing one, with a note."""
    a = write(tmp_path / "obj_000001.ply", ascii_ply())
    assert gen_cli.main(["render-views", "--model", str(a), "--out", str(tmp_path / "old" / "v"), *SMALL_VIEWS]) == 0
    kept = _interrupt(tmp_path / "old" / "v")
    moved = tmp_path / "new" / "v"
    moved.parent.mkdir()
    shutil.move(tmp_path / "old" / "v", moved)
    capsys.readouterr()
    assert gen_cli.main(["render-views", "--model", str(a), "--out", str(moved), *SMALL_VIEWS]) == 0, \
        capsys.readouterr().err
    err = capsys.readouterr().err
    assert "note" in err and str(tmp_path / "old" / "v" / "model.npz") in err and "same content" in err, err
    idx = json.loads((moved / "views.json").read_text())
    assert idx["complete"] and idx["model"]["path"] == str(moved / "model.npz")   # the record follows the move
    after = {p.name: p.read_bytes() for p in moved.glob("*.exr")}
    assert len(after) == len(idx["views"]) == len(kept) + 1
    assert all(after[n] == b for n, b in kept.items())


@pytest.mark.blender
def test_the_render_script_resumes_from_a_moved_mesh_of_the_same_content(tmp_path):
    """render_views.py given a mesh directly (not a prepared model): the same file at another path
    resumes the folder, with a note; a mesh of other content is still refused, naming both."""
    from gen.errors import BlenderError
    from gen.launcher import run_script
    a = write(tmp_path / "shared" / "m.ply", ascii_ply())
    out = tmp_path / "v"
    run_script("gen/render_views.py", ["--model", a, "--out", out, *SMALL_VIEWS], echo=None)
    kept = _interrupt(out)
    b = tmp_path / "elsewhere" / "m.ply"
    b.parent.mkdir()
    shutil.copy(a, b)
    text = run_script("gen/render_views.py", ["--model", b, "--out", out, *SMALL_VIEWS], echo=None)
    assert "note" in text and str(a) in text and str(b) in text, text
    idx = json.loads((out / "views.json").read_text())
    assert idx["complete"] and idx["model"]["path"] == str(b)
    after = {p.name: p.read_bytes() for p in out.glob("*.exr")}
    assert len(after) == len(kept) + 1 and all(after[n] == v for n, v in kept.items())
    small = np.array([[0, 0, 0], [30, 0, 0], [0, 30, 0], [0, 0, 30]], float)   # another tetrahedron
    c = write(tmp_path / "other" / "m.ply", ascii_ply(verts=small))
    with pytest.raises(BlenderError) as e:
        run_script("gen/render_views.py", ["--model", c, "--out", out, *SMALL_VIEWS], echo=None)
    assert str(b) in str(e.value) and str(c) in str(e.value) and "--overwrite" in str(e.value)


@pytest.mark.blender
def test_a_rendered_scene_and_a_built_codebook_of_one_bop_mesh_agree_on_its_id(tmp_path, capsys):
    """The real commands, end to end: the scene's ground truth and the codebook both say object 5."""
    from codebook.search import Codebook
    from gen.formats import bop
    mesh = _box(tmp_path / "lmo" / "obj_000005.ply")
    assert gen_cli.main(["render-scenes", "--models", str(mesh), "--out", str(tmp_path / "ds"), "--frames", "1",
                         "--width", "160", "--height", "120", "--K", "200", "200", "79.5", "59.5", "--samples", "1",
                         "--no-sensor"]) == 0
    scene = tmp_path / "ds" / "test" / "000000"
    assert {g["obj_id"] for g in bop.read_scene_gt(scene / "scene_gt.json")[0]} == {5}
    meta = json.loads((scene / "scene_meta.json").read_text())
    assert meta["objects"]["5"]["obj_id_from"] == "BOP file name obj_000005.ply"
    assert meta["objects"]["5"]["name"] == "obj_000005"
    assert codebook_cli.main(["build", "--models", str(mesh), "--out", str(tmp_path / "cb"), "--threads", "1", "--inplane", "0",
                              "--set", "render.level=0", "render.width=160", "render.height=120",
                              "render.K=[[200,0,79.5],[0,200,59.5],[0,0,1]]"]) == 0
    cb = Codebook.open(tmp_path / "cb", log=None)
    assert cb.objects == [5]
    rec = cb.manifest["objects"]["5"]
    assert (rec["name"], rec["obj_id_from"]) == ("obj_000005", "BOP file name obj_000005.ply")
    capsys.readouterr()
