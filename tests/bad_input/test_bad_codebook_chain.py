"""The codebook's checksum chain: damaged, crafted or stale manifests, shards,
index files and views. Every case is refused by ``Codebook.open`` (FormatError, one line naming the
file and the key) or listed by ``codebook verify`` (exit 1 naming it), or both; never a wrong
result served silently. Crafted manifests carry a recomputed digest (what a hostile writer would
do), so each case tests the check it names, not the digest. No Blender: synthetic views (a card
facing each camera) with a box mesh as their model.npz."""
from __future__ import annotations

import copy
import hashlib
import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import box_model, cli_error, synthetic_views

from codebook import build
from codebook import cli as codebook_cli
from codebook import index as cbindex
from codebook import manifest as mf
from codebook.manifest_check import OBJECT_KEYS, OPTIONAL_OBJECT_KEYS
from codebook.search import Codebook
from codebook.shard import read_shard, shard_bytes
from gen.errors import FormatError, InputError


@pytest.fixture(scope="module")
def two_views(tmp_path_factory):
    root = tmp_path_factory.mktemp("chainviews")
    views = {1: synthetic_views(root / "obj_000001", 1), 2: synthetic_views(root / "obj_000002", 2)}
    for oid, v in views.items():   # two meshes (one mesh under two ids is refused); object 1's is 60 x 50 x 20 mm
        box_model(v, (60.0, 50.0, 20.0 + 2 * (oid - 1)))
    return views


@pytest.fixture(scope="module")
def built(two_views, tmp_path_factory):
    """A sound two-object codebook (step 8), copied per test by ``codebook``."""
    return build.main({"step": 8, "threads": 1, "inplane": [0.0]}, two_views, tmp_path_factory.mktemp("chaincb") / "cb",
                      log=io.StringIO())


@pytest.fixture
def codebook(built, tmp_path):
    out = tmp_path / "cb"
    shutil.copytree(built, out)
    return out


@pytest.fixture
def own_views(codebook, two_views, tmp_path):
    """The codebook with views folders of its own (copies, the records pointing at them), to damage."""
    m = mf.read(codebook)
    for oid, v in two_views.items():
        d = shutil.copytree(v, tmp_path / "views" / v.name)
        m["objects"][str(oid)]["views"] = m["objects"][str(oid)]["source"]["path"] = str(d)
    mf.write(codebook, m)
    return codebook


def load(cb) -> dict:
    return json.loads((cb / mf.NAME).read_text())


def craft(cb, m: dict) -> None:
    """Write ``m`` as the manifest, its digest recomputed (a crafted, not a hand-edited, manifest)."""
    m = dict(m)
    m["digest"] = mf.digest(m)
    (cb / mf.NAME).write_text(json.dumps(m))


def verify_lines(cb, capsys, *culprits) -> list[str]:
    """``codebook verify CB``: exit 1, no traceback, lines naming every culprit."""
    code = codebook_cli.main(["verify", str(cb)])
    out, err = capsys.readouterr()
    assert code == 1, (out, err)
    assert "Traceback" not in err and "sound" not in out
    for c in culprits:
        assert str(c) in err, (c, err)
    lines = err.strip().splitlines()
    assert lines and all(line.startswith("codebook verify: ") for line in lines), err
    return lines


def refused(cb, capsys, *culprits, verify: bool = True) -> str:
    """Codebook.open raises one FormatError line naming every culprit; verify lists them too."""
    with pytest.raises(FormatError) as e:
        Codebook.open(cb, verify=verify, log=None)
    msg = str(e.value)
    assert "\n" not in msg
    for c in culprits:
        assert str(c) in msg, (c, msg)
    verify_lines(cb, capsys, *culprits)
    return msg


def test_the_sound_codebook_is_sound(codebook, capsys):
    """The baseline every damage below starts from: open, search restricted to an object, verify."""
    cb = Codebook.open(codebook, log=None)
    assert cb.objects == [1, 2] and cb.ranges == {1: (0, 672), 2: (672, 1344)}
    rng = np.random.default_rng(0)
    q = rng.normal(size=(20, 128)).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for o in (1, 2):
        hits = cb.search(q, k=5, objects=[o])
        lo, hi = cb.ranges[o]
        assert (hits.obj_ids == o).all() and ((hits.entry_ids >= lo) & (hits.entry_ids < hi)).all()
    assert codebook_cli.main(["verify", str(codebook)]) == 0
    assert "is sound" in capsys.readouterr().out
    m = load(codebook)
    assert m["format_version"] == 2 and m["digest"] == mf.digest(m)
    assert m["index"]["shards"] == mf.shards_digest(m["shards"])   # obj_id is inside the digested records
    assert mf.shards_digest([dict(m["shards"][0], obj_id=3), m["shards"][1]]) != m["index"]["shards"]
    for oid, v in m["objects"].items():
        assert set(OBJECT_KEYS) | {"name"} <= set(v) <= set(OBJECT_KEYS) | set(OPTIONAL_OBJECT_KEYS)
        assert len(v["views_sha256"]) == 64 and len(v["model_sha256"]) == 64


# --- numeric fields: text, bool, NaN, negative, huge ------------------------------------------------

FIELDS = [("shards", 0, "obj_id"), ("shards", 0, "entries"), ("shards", 1, "bytes"), ("objects", "1", "diameter"),
          ("objects", "2", "views_used"), ("objects", "1", "entries"), ("index", None, "entries"),
          ("index", None, "bytes"), ("descriptor", None, "feature_dim")]
BAD = [("text", "12"), ("bool", True), ("nan", math.nan), ("negative", -1), ("huge", 10 ** 30)]


def _key(top, sub, name) -> str:
    return {"shards": f"shards[{sub}].{name}", "objects": f"objects.{sub}.{name}"}.get(top, f"{top}.{name}")


@pytest.mark.parametrize("bad", BAD, ids=[b[0] for b in BAD])
@pytest.mark.parametrize("field", FIELDS, ids=[_key(*f) for f in FIELDS])
def test_a_bad_number_in_a_record(codebook, capsys, field, bad):
    m = load(codebook)
    top, sub, name = field
    rec = m[top] if sub is None else m[top][sub]
    rec[name] = bad[1]
    craft(codebook, m)
    msg = refused(codebook, capsys, codebook / mf.NAME, _key(*field) + " = ")
    assert "expected" in msg
    cli_error(capsys, codebook_cli.main, ["info", codebook], "codebook info", codebook / mf.NAME, _key(*field))


@pytest.mark.parametrize("centre", [[math.nan, 0, 0], [0, math.inf, 0], "30,30,30", [30, 30], [True, 0, 0],
                                    [1e300, 0, 0], None])
def test_a_bad_object_centre(codebook, capsys, centre):
    m = load(codebook)
    m["objects"]["2"]["centre"] = centre
    craft(codebook, m)
    refused(codebook, capsys, codebook / mf.NAME, "objects.2.centre")


@pytest.mark.parametrize("key,value", [("shards[0].sha256", "XYZ"), ("shards[1].sha256", "A" * 64),
                                       ("objects.1.model_sha256", 5), ("objects.2.views_sha256", "ab" * 31),
                                       ("index.sha256", None), ("index.shards", 7), ("descriptor.sha256", "")])
def test_a_bad_checksum_field(codebook, capsys, key, value):
    m = load(codebook)
    top, rest = key.split(".", 1)[0], key.split(".")[-1]
    if top.startswith("shards["):
        m["shards"][int(top[7])][rest] = value
    elif top == "objects":
        m["objects"][key.split(".")[1]][rest] = value
    else:
        m[top][rest] = value
    craft(codebook, m)
    refused(codebook, capsys, codebook / mf.NAME, key, "sha256")


@pytest.mark.parametrize("where,key", [("shard", k) for k in ("file", "obj_id", "entries", "bytes", "sha256")]
                         + [("object", k) for k in ("source", "views_sha256", "model_sha256", "centre", "diameter",
                                                    "shards")] + [("index", "shards"), ("top", "index")])
def test_a_missing_key(codebook, capsys, where, key):
    m = load(codebook)
    rec = {"shard": m["shards"][1], "object": m["objects"]["1"], "index": m["index"], "top": m}[where]
    del rec[key]
    craft(codebook, m)
    refused(codebook, capsys, codebook / mf.NAME, f"lacks ['{key}']")


# --- records that disagree ----------------------------------------------------------------------------------

def _dup_record(m):
    m["shards"].insert(1, dict(m["shards"][0]))


def _other_objects_file_twice(m):
    """The issue's case: object 1 also lists object 2's shard, with a second record saying obj_id 1;
    a search restricted to object 1 would return object 2's entries."""
    m["objects"]["1"]["shards"].append("obj_000002.safetensors")
    m["objects"]["1"]["entries"] += m["shards"][1]["entries"]
    m["shards"].insert(1, dict(m["shards"][1], obj_id=1))


def _named_twice(m):
    m["objects"]["2"]["shards"].append("obj_000001.safetensors")


def _object_without_shard(m):
    m["objects"]["2"]["shards"] = []
    m["shards"] = m["shards"][:1]


def _record_other_obj_id(m):
    m["shards"][0]["obj_id"] = 2


def _unnamed_record(m):
    m["shards"].append(dict(m["shards"][1], file="obj_000009.safetensors", obj_id=9))


def _unlisted_shard(m):
    m["objects"]["1"]["shards"].append("obj_000009.safetensors")


def _unsorted(m):
    m["shards"].reverse()


def _entries_disagree(m):
    m["objects"]["1"]["entries"] = 5


def _index_entries(m):
    m["index"]["entries"] += 1


def _index_type(m):
    m["index"]["type"] = "ivf"


def _index_unknown_type(m):
    m["index"]["type"] = m["index"]["params"]["type"] = "annoy"


def _unknown_index_setting(m):
    m["config"]["index"]["kind"] = "flat"


def _index_seed(m):
    m["config"]["index"]["seed"] = "a"


def _feature_dtype(m):
    m["descriptor"]["feature_dtype"] = "float64"


def _features_raw(m):
    m["descriptor"]["features"] = "raw"


def _patch_size(m):
    m["descriptor"]["patch"]["metric_size_mm"] = 0


def _kind(m):
    m["objects"]["1"]["source"]["kind"] = "mesh"


def _objects_list(m):
    m["objects"] = [m["objects"]["1"]]


@pytest.mark.parametrize("damage,words", [
    (_dup_record, "shards[1] repeats the record of shard obj_000001.safetensors"),
    (_other_objects_file_twice, "repeats the record of shard obj_000002.safetensors"),
    (_named_twice, "shard 'obj_000001.safetensors' is named by objects 1 and 2"),
    (_object_without_shard, "objects.2.shards = []"),
    (_record_other_obj_id, "names shard 'obj_000001.safetensors', whose record says obj_id 2"),
    (_unnamed_record, "'obj_000009.safetensors', obj_id 9) is named by no object record"),
    (_unlisted_shard, "objects.1.shards[1] names shard 'obj_000009.safetensors', which the shard list lacks"),
    (_unsorted, "not sorted by obj_id and file"),
    (_entries_disagree, "objects.1.entries = 5, but its shards hold 672"),
    (_index_entries, "index.entries = 1345, but the shards it was built from hold 1344"),
    (_index_type, "index.type 'ivf' differs from index.params.type 'flat'"),
    (_index_unknown_type, "index.type = 'annoy'"),
    (_unknown_index_setting, "config.index holds unknown settings ['kind']"),
    (_index_seed, "config.index.seed = 'a'"),
    (_feature_dtype, "descriptor.feature_dtype = 'float64'"),
    (_features_raw, "descriptor.features = 'raw'"),
    (_patch_size, "descriptor.patch.metric_size_mm = 0"),
    (_kind, "objects.1.source.kind = 'mesh'"),
    (_objects_list, "objects = 'list'"),
], ids=lambda v: v.__name__.strip("_") if callable(v) else None)
def test_records_that_disagree(codebook, capsys, damage, words):
    m = load(codebook)
    damage(m)
    craft(codebook, m)
    refused(codebook, capsys, codebook / mf.NAME, words)


@pytest.mark.parametrize("name", ["../../evil.safetensors", "/etc/evil.safetensors", "sub/obj.safetensors",
                                  ".hidden.safetensors", "obj_000001.exe", "..", ""])
def test_a_shard_file_name_that_is_not_plain(codebook, capsys, name):
    """A path-traversal guard: a record never makes open, remove or merge touch a file outside shards/."""
    m = load(codebook)
    m["shards"][0]["file"] = name
    m["objects"]["1"]["shards"] = [name]
    craft(codebook, m)
    refused(codebook, capsys, codebook / mf.NAME, "shards[0].file", "plain file name")


@pytest.mark.parametrize("name", ["../index.faiss", "/tmp/index.faiss", "index.bin"])
def test_an_index_file_name_that_is_not_plain(codebook, capsys, name):
    m = load(codebook)
    m["index"]["file"] = name
    craft(codebook, m)
    refused(codebook, capsys, codebook / mf.NAME, "index.file")


@pytest.mark.parametrize("key", ["01", "0", "-1", "abc", "99999999999"])
def test_an_object_key_that_is_no_id(codebook, capsys, key):
    m = load(codebook)
    m["objects"][key] = m["objects"].pop("2")
    craft(codebook, m)
    refused(codebook, capsys, codebook / mf.NAME, f"objects key {key!r}")


# --- versions and the manifest's own digest ---------------------------------------------------------------

def test_a_version_1_manifest_says_to_rebuild(codebook, two_views, capsys):
    """... and the advised rebuild works: --overwrite recognises the old codebook as one."""
    m = load(codebook)
    m["format_version"] = 1
    (codebook / mf.NAME).write_text(json.dumps(m))
    msg = refused(codebook, capsys, codebook / mf.NAME, "format version 1", "codebook build --overwrite")
    cli_error(capsys, codebook_cli.main, ["info", codebook], "codebook info", msg)
    build.main({"step": 8, "threads": 1, "inplane": [0.0]}, two_views, codebook, overwrite=True, log=io.StringIO())
    assert mf.read(codebook)["format_version"] == 2 and Codebook.open(codebook, log=None).objects == [1, 2]


@pytest.mark.parametrize("text,version", [(None, 2), ('{"format": "patchvote-codebook", "format_version": 1}', 1),
                                          ('{"format": "other", "format_version": 2}', None), ("[1]", None),
                                          ("{", None), ('{"format": "patchvote-codebook", "format_version": "2"}', None)])
def test_which_manifests_are_recognised_as_codebooks(codebook, text, version):
    """What --overwrite may remove: a codebook's manifest of any version (so a version-1 codebook can be
    rebuilt as its refusal advises), never a foreign or unreadable file."""
    if text is not None:
        (codebook / mf.NAME).write_text(text)
    assert mf.recognised(codebook) == version
    assert mf.recognised(codebook / "shards") is None


@pytest.mark.parametrize("edit", ["diameter", "centre", "views", "no_digest", "digest_junk", "whitespace_only"])
def test_a_hand_edited_manifest_is_refused(codebook, capsys, edit):
    """Valid values, but not what the build wrote: the digest names the file as changed. Reformatting
    alone (indentation) changes nothing the digest covers and is accepted."""
    m = load(codebook)
    if edit == "diameter":
        m["objects"]["1"]["diameter"] *= 1.5
    elif edit == "centre":
        m["objects"]["2"]["centre"][0] += 10
    elif edit == "views":
        m["objects"]["1"]["views"] = m["objects"]["2"]["views"]
    elif edit == "no_digest":
        del m["digest"]
    elif edit == "digest_junk":
        m["digest"] = "0" * 64
    (codebook / mf.NAME).write_text(json.dumps(m, indent=4 if edit == "whitespace_only" else None))
    if edit == "whitespace_only":
        assert Codebook.open(codebook, log=None).objects == [1, 2]
        return
    words = "has no digest" if edit == "no_digest" else "does not match its digest"
    refused(codebook, capsys, codebook / mf.NAME, words, "changed since")


def test_random_manifests_raise_only_the_projects_errors(codebook):
    """A small seeded fuzz of the reader (the long one is helper c's): leaves replaced by random JSON
    values, keys deleted, records duplicated; each crafted manifest reads or raises FormatError."""
    base = load(codebook)
    rng = np.random.default_rng(24)
    values = [None, True, False, 0, -1, 1, 2 ** 31, 2 ** 70, 0.5, -1e308, "", "x", "../x", [], {}, [1, 2, 3],
              {"a": 1}, "0" * 64, "obj_000001.safetensors"]

    def leaves(node, path=()):
        yield path
        if isinstance(node, dict):
            for k, v in node.items():
                yield from leaves(v, path + (k,))
        elif isinstance(node, list):
            for i, v in enumerate(node):
                yield from leaves(v, path + (i,))

    paths = [p for p in leaves(base) if p]
    accepted = 0
    for _ in range(300):
        m = copy.deepcopy(base)
        for _ in range(int(rng.integers(1, 4))):
            p = paths[int(rng.integers(len(paths)))]
            try:
                parent = m
                for k in p[:-1]:
                    parent = parent[k]
                op = rng.integers(3)
                if op == 0:
                    parent[p[-1]] = copy.deepcopy(values[int(rng.integers(len(values)))])
                elif op == 1 and isinstance(parent, dict):
                    del parent[p[-1]]
                elif isinstance(parent, list):
                    parent.append(copy.deepcopy(parent[p[-1]]))
            except (KeyError, IndexError, TypeError):
                continue   # an earlier mutation removed the path
        craft(codebook, m)
        try:
            mf.read(codebook)
            accepted += 1
        except FormatError as exc:
            assert str(codebook / mf.NAME) in str(exc) and "\n" not in str(exc)
    assert accepted < 300


# --- shards: swapped, truncated, crafted ---------------------------------------------------------------------

@pytest.mark.parametrize("verify", [True, False])
def test_swapped_shard_files(codebook, capsys, verify):
    a, b = codebook / "shards" / "obj_000001.safetensors", codebook / "shards" / "obj_000002.safetensors"
    tmp = a.with_name("t")
    a.rename(tmp), b.rename(a), tmp.rename(b)
    words = "checksum" if verify else "holds the entries of object '2', the manifest records object 1"
    with pytest.raises(FormatError, match=None) as e:
        Codebook.open(codebook, verify=verify, log=None)
    assert str(a) in str(e.value) and words in str(e.value)
    verify_lines(codebook, capsys, a, b, "checksum")


def test_records_swapped_consistently_are_caught_by_the_headers(codebook, capsys):
    """A crafted manifest in which object 1's record names object 2's shard file and the reverse
    (sizes equal, every record consistent): the shard headers' obj_id refuses it, even unverified."""
    m = load(codebook)
    s1, s2 = m["shards"]
    s1["file"], s2["file"] = s2["file"], s1["file"]
    s1["sha256"], s2["sha256"] = s2["sha256"], s1["sha256"]
    m["objects"]["1"]["shards"], m["objects"]["2"]["shards"] = ["obj_000002.safetensors"], ["obj_000001.safetensors"]
    m["shards"] = [s1, s2]
    craft(codebook, m)
    for verify in (False, True):
        with pytest.raises(FormatError, match=r"obj_000002.safetensors: holds the entries of object '2', the "
                                              r"manifest records object 1"):
            Codebook.open(codebook, verify=verify, log=None)
    verify_lines(codebook, capsys, "obj_000002.safetensors: holds the entries of object '2'",
                 "obj_000001.safetensors: holds the entries of object '1'")


@pytest.mark.parametrize("verify,words", [(True, "checksum"),
                                          (False, r"\d+ bytes, the manifest records \d+: the shard is truncated")])
def test_a_truncated_shard(codebook, capsys, verify, words):
    p = codebook / "shards" / "obj_000002.safetensors"
    p.write_bytes(p.read_bytes()[:-4])
    with pytest.raises(FormatError, match=words):
        Codebook.open(codebook, verify=verify, log=None)
    verify_lines(codebook, capsys, p, "checksum")


def _rewrite_shard(cb, file, change=None, obj_id=None, rows=None):
    """Rewrite shard ``file`` (its arrays changed by ``change``, another header obj_id, fewer rows)
    with its record's bytes and sha256 updated to match: only the header or the values are wrong."""
    p = cb / "shards" / file
    meta, arrs = read_shard(p)
    arrs = {k: np.array(v) for k, v in arrs.items()}
    if rows is not None:
        arrs = {k: v[:rows] for k, v in arrs.items()}
    if change is not None:
        change(arrs)
    data = shard_bytes(arrs, int(meta["obj_id"]) if obj_id is None else obj_id, json.loads(meta["source"]))
    p.write_bytes(data)
    m = load(cb)
    rec = next(s for s in m["shards"] if s["file"] == file)
    rec["bytes"], rec["sha256"] = len(data), hashlib.sha256(data).hexdigest()
    craft(cb, m)
    return p


@pytest.mark.parametrize("verify", [True, False])
def test_a_shard_whose_header_names_another_object(codebook, capsys, verify):
    p = _rewrite_shard(codebook, "obj_000001.safetensors", obj_id=7)
    refused(codebook, capsys, p, "holds the entries of object '7', the manifest records object 1", verify=verify)


def test_a_shard_with_fewer_entries_than_its_record(codebook, capsys):
    p = _rewrite_shard(codebook, "obj_000002.safetensors", rows=100)
    refused(codebook, capsys, p, "holds 100 entries, the manifest says 672", verify=False)


def _set(name, row, col, value):
    def change(a):
        if a[name].ndim == 1:
            a[name][row] = value
        else:
            a[name][row, col] = value
    change.__name__ = f"{name}_{value}"
    return change


def _quat_scaled(a):
    a["quaternions"][5] *= 2


def _feature_raw(a):
    a["features"][9] *= 3


def _point_behind(a):
    a["points"][2, 2] = -a["points"][2, 2]


@pytest.mark.parametrize("change,words", [
    (_set("features", 3, 7, np.nan), "1 of 672 entries have features not finite (the first: entry 3)"),
    (_feature_raw, "features not of unit norm"),
    (_quat_scaled, "quaternions not finite and unit"),
    (_set("quaternions", 4, 0, np.inf), "quaternions not finite and unit"),
    (_set("offsets", 8, 1, np.nan), "offsets not finite"),
    (_set("points", 8, 0, np.inf), "points not finite or behind the camera"),
    (_point_behind, "points not finite or behind the camera"),
    (_set("view_ids", 0, 0, -3), "view_ids negative"),
    (_set("pixels", 11, 1, -1), "pixels negative"),
    (_set("patch_px", 12, 0, 0.0), "patch_px not finite and > 0"),
    (_set("patch_px", 12, 0, np.nan), "patch_px not finite and > 0"),
], ids=lambda v: v.__name__ if callable(v) else None)
def test_a_shard_value_out_of_range(codebook, capsys, change, words):
    """Checksums that match (the shard was written so), values that do not: verify and a verified open
    refuse it; the cheap open (verify=False) checks only sizes and ids."""
    p = _rewrite_shard(codebook, "obj_000001.safetensors", change)
    refused(codebook, capsys, p, words)
    assert len(Codebook.open(codebook, verify=False, log=None)) == 1344


# --- the index ----------------------------------------------------------------------------------------------

def _write_index(cb, index):
    nbytes, sha = cbindex.save(index, cb / "index.faiss")
    m = load(cb)
    m["index"]["bytes"], m["index"]["sha256"] = nbytes, sha
    craft(cb, m)


@pytest.mark.parametrize("d,n,words", [(64, 1344, "an index of dimension 64, the codebook's features have F = 128"),
                                       (128, 100, "index holds 100 entries, the shards 1344")])
def test_an_index_of_the_wrong_shape(codebook, capsys, d, n, words):
    import faiss
    idx = faiss.IndexFlatIP(d)
    idx.add(np.random.default_rng(0).normal(size=(n, d)).astype(np.float32))
    _write_index(codebook, idx)
    refused(codebook, capsys, codebook / "index.faiss", words)


def test_an_index_file_that_is_no_index_but_matches_its_record(codebook, capsys):
    (codebook / "index.faiss").write_bytes(b"junk" * 10)
    m = load(codebook)
    m["index"]["bytes"], m["index"]["sha256"] = 40, hashlib.sha256(b"junk" * 10).hexdigest()
    craft(codebook, m)
    refused(codebook, capsys, codebook / "index.faiss", "not a faiss index")


def test_an_index_whose_size_differs_from_its_record(codebook, capsys):
    m = load(codebook)
    m["index"]["bytes"] += 8
    craft(codebook, m)
    refused(codebook, capsys, codebook / "index.faiss", "bytes, the manifest records")


def test_a_missing_index_is_rebuilt_in_memory_and_listed(codebook, capsys):
    (codebook / "index.faiss").unlink()
    log = io.StringIO()
    assert len(Codebook.open(codebook, log=log)) == 1344 and "rebuilding it in memory" in log.getvalue()
    verify_lines(codebook, capsys, codebook / "index.faiss", "index file missing")


# --- views and meshes after the build ---------------------------------------------------------------------------

def _detector_refuses(cb, oid, *words):
    from detect.pipeline import Detector, object_model
    with pytest.raises(InputError) as e:
        object_model(Codebook.open(cb, log=None), oid)
    for w in (f"object {oid}: ",) + words:
        assert str(w) in str(e.value), (w, str(e.value))
    with pytest.raises(InputError):
        Detector(cb).model(oid)


def test_views_re_rendered_with_another_mesh(own_views, capsys):
    """The issue's case: views re-rendered in place with another mesh after the build."""
    v = mf.read(own_views)["objects"]["1"]["views"]
    box_model(Path(v), (80.0, 50.0, 20.0))
    p = f"{v}/model.npz"
    verify_lines(own_views, capsys, p, "changed since codebook", "--replace")
    _detector_refuses(own_views, 1, p, "changed since codebook", "codebook build --replace")


def test_a_re_rendered_views_index(own_views, capsys):
    v = Path(mf.read(own_views)["objects"]["2"]["views"])
    idx = json.loads((v / "views.json").read_text())
    idx["views"] = idx["views"][:-1]
    (v / "views.json").write_text(json.dumps(idx))
    lines = verify_lines(own_views, capsys, v / "views.json", "views were re-rendered since the build")
    assert len(lines) == 1


def test_views_moved_away(own_views, capsys, tmp_path):
    v = Path(mf.read(own_views)["objects"]["1"]["views"])
    v.rename(tmp_path / "elsewhere")
    lines = verify_lines(own_views, capsys, v, "views folder is gone")
    assert len(lines) == 1
    _detector_refuses(own_views, 1, "its mesh is not found", v / "model.npz")


def test_a_model_removed_from_the_views(own_views, capsys):
    v = Path(mf.read(own_views)["objects"]["2"]["views"])
    (v / "model.npz").unlink()
    verify_lines(own_views, capsys, "object 2: its mesh is not found", v / "model.npz")
    _detector_refuses(own_views, 2, "its mesh is not found")


def test_a_recorded_diameter_that_is_not_the_meshs(own_views, capsys):
    m = load(own_views)
    m["objects"]["1"]["diameter"] = 100.0
    craft(own_views, m)
    verify_lines(own_views, capsys, "object 1: ", "model.npz has a diameter of 80.62 mm", "records 100.00 mm")
    _detector_refuses(own_views, 1, "has a diameter of 80.62 mm")


def test_a_recorded_centre_that_is_not_the_views(own_views, capsys):
    m = load(own_views)
    m["objects"]["2"]["centre"][1] += 10
    craft(own_views, m)
    verify_lines(own_views, capsys, "views.json: centre [30.0, 30.0, 30.0], the manifest records [30.0, 40.0, 30.0]",
                 "for object 2")


def test_views_without_a_mesh_are_not_sound(tmp_path, capsys):
    """A codebook whose views had no model.npz: searchable, but the detector cannot verify it."""
    v = synthetic_views(tmp_path / "obj_000003", 3)
    cb = build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {3: v}, tmp_path / "cb", log=io.StringIO())
    assert mf.read(cb)["objects"]["3"]["model_sha256"] is None and len(Codebook.open(cb, log=None)) > 0
    verify_lines(cb, capsys, "object 3: ", "built from views without a mesh")
    box_model(v)   # a model.npz that appears after the build is not what the entries were cut from
    verify_lines(cb, capsys, v / "model.npz", "was not there when codebook")
    _detector_refuses(cb, 3, v / "model.npz", "was not there")


def test_the_advised_replace_rebuilds_an_object_whose_mesh_changed(own_views, capsys):
    """The refusals' advice works: with the views' mesh changed, a plain build refuses to skip the
    object (it is not what was built) and ``--replace`` rebuilds it; then verify says sound."""

    from gen.errors import OutputError
    v = Path(mf.read(own_views)["objects"]["1"]["views"])
    box_model(v, (80.0, 50.0, 20.0))
    with pytest.raises(OutputError, match="pass --replace"):
        build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {1: v}, own_views, log=io.StringIO())
    build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {1: v}, own_views, replace=True, log=io.StringIO())
    rec = mf.read(own_views)["objects"]["1"]
    assert rec["model_sha256"] == mf.views_checksums(v)[1] and abs(rec["diameter"] - math.sqrt(9300)) < 1e-3
    assert codebook_cli.main(["verify", str(own_views)]) == 0, capsys.readouterr().err


def test_the_patch_picture_shows_only_the_views_the_entries_were_cut_from(own_views, tmp_path):
    """detect's picture of retrieved patches cuts them again from the views folder the codebook
    recorded; once that folder's views.json is not the one built from (re-rendered), the retrieved
    patches are left out rather than cut from other views (the scene patch alone is shown)."""
    from types import SimpleNamespace

    from PIL import Image

    from detect.pictures import patch_comparison
    from detect.pipeline import Detector
    from gen.formats.viewfile import read_view
    v = Path(mf.read(own_views)["objects"]["1"]["views"])
    idx = json.loads((v / "views.json").read_text())
    view = read_view(v / idx["views"][0]["file"])
    rgb = np.rint(np.clip(view["rgb"], 0, 1) * 255).astype(np.uint8)
    depth, K = view["depth"].astype(np.float32), np.asarray(idx["K"], np.float64)
    z = float(depth[60, 80])
    found = SimpleNamespace(obj_id=1, t=np.array([(80 - K[0, 2]) * z / K[0, 0], (60 - K[1, 2]) * z / K[1, 1], z]))
    info = {"samples": np.array([[80.0, 60.0]])}
    det = Detector(own_views)

    def width(name):
        return Image.open(patch_comparison(tmp_path / name, rgb, depth, K, info, found, det)).size[0]

    tile = width("probe.png")
    assert tile > 0
    idx["views"] = idx["views"][:-1]                    # the views re-rendered in place after the build
    (v / "views.json").write_text(json.dumps(idx))
    alone = width("after.png")
    assert alone < tile and alone * (det.conf["k"] + 1) < tile + 12 * det.conf["k"] + 1, (alone, tile)
