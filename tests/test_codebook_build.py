"""codebook build / info / verify / merge / remove and the search API, on the built-in objects."""
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from codebook import build, maintain
from codebook import manifest as mf
from codebook.search import Codebook
from codebook.votes import matrix_from_quat
from gen.errors import ConfError, FormatError, InputError, OutputError
from gen.rotations import angle_deg

REPO = Path(__file__).resolve().parents[1]
SMALL = {"level": 0, "width": 320, "height": 240}


@pytest.fixture(scope="module")
def views(tmp_path_factory, any_blender):
    """Views of the three built-in objects (ids 1-3), level 0 (12 views), 320x240."""
    from gen import presets, procedural
    from gen import views as gviews
    root = tmp_path_factory.mktemp("views")
    conf = presets.resolve("default", **SMALL)
    return {i + 1: gviews.main(conf, procedural.make(n), root / f"obj_{i + 1:06d}", log=io.StringIO(), obj_id=i + 1)
            for i, n in enumerate(procedural.BUILTIN)}


def _build(views, out, **conf):
    """A codebook of ``views`` at step 4, plain (in-plane angles [0]) unless conf says otherwise."""
    return build.main(dict({"step": 4, "threads": 1, "inplane": [0.0]}, **conf), views, out, log=io.StringIO())


def test_votes_recover_each_views_centroid_and_rotation(views, tmp_path):
    cb = Codebook.open(_build({1: views[1], 2: views[2]}, tmp_path / "cb"))
    for oid in (1, 2):
        index = json.loads((views[oid] / "views.json").read_text())
        lo, hi = cb.ranges[oid]
        a = {k: np.asarray(v[lo:hi], np.float64) for k, v in cb.arrays.items()}
        for v in index["views"]:
            sel = a["view_ids"] == v["id"]
            R, t = np.reshape(v["R"], (3, 3)), np.asarray(v["t"])
            centroid = R @ np.asarray(index["centre"]) + t
            assert sel.sum() > 0
            err = np.linalg.norm(a["points"][sel] + a["offsets"][sel] - centroid, axis=1)
            assert err.max() < 0.1, (oid, v["id"], err.max())
            Rq = matrix_from_quat(a["quaternions"][sel])
            ang = angle_deg(Rq, R)
            assert ang.max() < 0.01
            # the stored patch size is m / z * fx of the centre pixel
            assert np.allclose(a["patch_px"][sel], 50.0 * index["K"][0][0] / a["points"][sel, 2], rtol=1e-5)


def test_sharded_search_equals_exact_search_and_objects_restricts_it(views, tmp_path):
    import faiss
    out = _build(views, tmp_path / "cb", shard_entries=400)
    m = mf.read(out)
    assert len(m["shards"]) >= 4 and all(s["entries"] <= 400 for s in m["shards"])
    cb = Codebook.open(out)
    feats = np.asarray(cb.arrays["features"], np.float32)
    rng = np.random.default_rng(0)
    q = feats[rng.choice(len(feats), 300, replace=False)] + rng.normal(0, 0.05, (300, feats.shape[1])).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    ref = faiss.IndexFlatIP(feats.shape[1])
    ref.add(feats)
    ip, ids = ref.search(q, 3)
    h = cb.search(q, k=3)
    assert np.array_equal(h.entry_ids, ids)
    assert np.allclose(h.distances, np.sqrt(np.maximum(0, 2 - 2 * ip)), atol=1e-6)
    assert np.array_equal(h.obj_ids, cb.arrays["obj_ids"][ids])
    assert np.array_equal(h.offsets, np.asarray(cb.arrays["offsets"])[ids])
    lo, hi = cb.ranges[2]
    one = faiss.IndexFlatIP(feats.shape[1])
    one.add(feats[lo:hi])
    ip2, ids2 = one.search(q, 3)
    h2 = cb.search(q, k=3, objects=[2])
    assert np.array_equal(h2.entry_ids, ids2 + lo) and (h2.obj_ids == 2).all()
    assert np.allclose(h2.distances, np.sqrt(np.maximum(0, 2 - 2 * ip2)), atol=1e-6)
    with pytest.raises(InputError, match=r"features: expected shape \(None, 128\)|features"):
        cb.search(q[:, :64], k=3)
    with pytest.raises(InputError, match=r"objects \[7\] are not in codebook"):
        cb.search(q, k=3, objects=[7])


def test_approximate_indices_are_built_saved_and_found_again(views, tmp_path):
    for typ, extra in (("ivf", {"nlist": 8, "nprobe": 8}), ("hnsw", {}), ("ivfpq", {"nlist": 8, "pq_m": 16}),
                       ("ivfsq", {"cell_size": 50}), ("ivffs", {"cell_size": 50})):
        out = _build({1: views[1]}, tmp_path / typ, index=dict({"type": typ}, **extra))
        m = mf.read(out)
        assert m["index"]["type"] == typ and (out / "index.faiss").is_file()
        cb = Codebook.open(out)
        f = np.asarray(cb.arrays["features"][:50], np.float32)
        h = cb.search(f, k=1)
        assert (h.entry_ids[:, 0] == np.arange(50)).mean() > (0.8 if typ != "ivfpq" else 0.3)
        assert maintain.verify(out) == []
        if typ in ("ivfsq", "ivffs"):
            # nprobe left out: kept so in the configuration, the type's own default recorded with the index
            assert m["index"]["params"]["nprobe"] == 12 and m["config"]["index"]["nprobe"] is None
            assert m["index"]["params"]["refine"] == (3 if typ == "ivfsq" else 8)
            # built again unchanged: the stored index is kept, not rebuilt
            before = (out / "index.faiss").stat().st_mtime_ns
            _build({1: views[1]}, out, index=dict({"type": typ}, **extra))
            assert (out / "index.faiss").stat().st_mtime_ns == before and mf.read(out)["index"] == m["index"]
            import faiss

            from codebook.rerank import Reranked
            # the stored index holds its codes and ids only, and re-ranks from the shards: the file is smaller
            # than the features it indexes (an IndexRefineFlat kept a float32 copy of them)
            assert isinstance(cb.index, Reranked) and m["index"]["rerank"] == "shards"
            assert m["index"]["bytes"] < len(cb) * cb.feature_dim * 4 / 2
            ivf = faiss.extract_index_ivf(cb.index.base)
            assert ivf.nlist == max(1, round(len(cb) / 50)) and ivf.nprobe == 12
            # the candidates are re-ranked exactly: returned distances are the true distances
            q = np.asarray(cb.arrays["features"][100:160], np.float32)
            hq = cb.search(q, k=3)
            x = np.asarray(cb.arrays["features"], np.float32)[hq.entry_ids]
            # compared as inner products: sqrt turns a round-off of 1e-7 near distance 0 into 3e-4
            np.testing.assert_allclose(1 - hq.distances ** 2 / 2, np.einsum("qf,qkf->qk", q, x), atol=1e-5)
    for bad in ({"cell_size": 0}, {"refine": 1.5}, {"nprobe": True}):
        with pytest.raises(ConfError, match=next(iter(bad))):
            _build({1: views[1]}, tmp_path / "bad", index=dict({"type": "ivfsq"}, **bad))


def test_an_index_holding_its_own_feature_copy_still_serves_and_a_build_slims_it(views, tmp_path):
    """A fixed-cell index written before re-ranking read the shards (faiss's IndexRefineFlat, its own
    float32 copy of the features) opens and finds what the slim one finds; the next build rewrites it
    without the copy, smaller by about the features' bytes."""
    import faiss

    from codebook import index as cbindex
    from codebook.build_index import shard_features
    from codebook.rerank import Reranked
    conf = {"type": "ivffs", "cell_size": 50}
    out = _build({1: views[1], 2: views[2]}, tmp_path / "cb", index=conf)
    slim = Codebook.open(out)
    q = np.asarray(slim.arrays["features"][::7], np.float32)
    want = slim.search(q, k=3)
    m = mf.read(out)
    rec = m["index"]
    old = cbindex.build(shard_features(out, m), rec["params"])            # as builds before wrote it
    assert isinstance(old, faiss.IndexRefineFlat)
    rec["bytes"], rec["sha256"] = cbindex.save(old, out / rec["file"])
    del rec["rerank"]
    mf.write(out, m)
    fat = Codebook.open(out)
    assert isinstance(fat.index, faiss.IndexRefine)
    got = fat.search(q, k=3)
    # the same neighbours at the same distances; entries as near as each other (patches of flat, evenly
    # coloured faces) may come in either order, float32 sums differing in their order
    np.testing.assert_allclose(1 - got.distances ** 2 / 2, 1 - want.distances ** 2 / 2, atol=1e-6)   # as products
    differ = got.entry_ids != want.entry_ids
    assert differ.mean() < 0.1
    x = np.asarray(slim.arrays["features"], np.float32)
    ip_got = np.einsum("qf,qkf->qk", q, x[got.entry_ids])
    np.testing.assert_allclose(ip_got[differ], np.einsum("qf,qkf->qk", q, x[want.entry_ids])[differ], atol=1e-6)
    _build({1: views[1], 2: views[2]}, out, index=conf)
    again = mf.read(out)["index"]
    assert again["rerank"] == "shards" and again["bytes"] < rec["bytes"] - 0.9 * len(slim) * slim.feature_dim * 4
    assert isinstance(Codebook.open(out).index, Reranked)
    # rerank 'copy' asks for the copy: the same neighbours, the index bigger by the features' bytes
    _build({1: views[1], 2: views[2]}, out, index=dict(conf, rerank="copy"))
    copy = mf.read(out)["index"]
    assert copy["rerank"] == "copy" and copy["bytes"] > again["bytes"] + 0.9 * len(slim) * slim.feature_dim * 4
    cc = Codebook.open(out)
    assert isinstance(cc.index, faiss.IndexRefine)
    np.testing.assert_allclose(1 - cc.search(q, k=3).distances ** 2 / 2, 1 - want.distances ** 2 / 2, atol=1e-6)
    with pytest.raises(ConfError, match="rerank='ram'"):
        _build({1: views[1]}, tmp_path / "bad", index=dict(conf, rerank="ram"))


def test_the_auto_index_is_exact_for_a_small_codebook_and_fixed_cell_for_a_large_one(views, tmp_path, monkeypatch):
    """index 'auto' (the default): flat up to AUTO_FLAT_MAX entries, ivffs above; the configuration
    keeps 'auto', the index record the type built; a rebuild with the same settings keeps the index."""
    from codebook import index as cbindex
    assert cbindex.resolved({"type": "auto"}, cbindex.AUTO_FLAT_MAX)["type"] == "flat"
    big = cbindex.resolved({"type": "auto"}, cbindex.AUTO_FLAT_MAX + 1)
    assert big["type"] == "ivffs" and big["nprobe"] == 12 and big["refine"] == 8
    small = _build({1: views[1]}, tmp_path / "small")
    m = mf.read(small)
    assert m["config"]["index"]["type"] == "auto" and m["index"]["type"] == "flat" and maintain.verify(small) == []
    n = m["index"]["entries"]
    monkeypatch.setattr(cbindex, "AUTO_FLAT_MAX", n - 1)   # the same codebook, now 'large'
    large = _build({1: views[1]}, tmp_path / "large", index={"type": "auto", "cell_size": 50})
    ml = mf.read(large)
    assert ml["index"]["type"] == "ivffs" and ml["index"]["params"]["type"] == "ivffs"
    assert maintain.verify(large) == []
    before = (large / "index.faiss").stat().st_mtime_ns
    _build({1: views[1]}, large, index={"type": "auto", "cell_size": 50})
    assert (large / "index.faiss").stat().st_mtime_ns == before
    with pytest.raises(ConfError, match="unknown; expected one of .*'auto'"):
        _build({1: views[1]}, tmp_path / "bad", index={"type": "exact"})


def test_an_index_recorded_before_the_quantizer_setting_is_kept_by_a_build(views, tmp_path):
    """An inverted-list index whose record has no 'quantizer' (built before the setting: exact centroids)
    is current for a build with the default settings below the graph's threshold: not rebuilt."""
    out = _build({1: views[1]}, tmp_path / "cb", index={"type": "ivf", "nlist": 8, "nprobe": 8})
    m = mf.read(out)
    assert m["index"]["params"]["quantizer"] == "flat"
    del m["index"]["params"]["quantizer"]
    mf.write(out, m)
    before = (out / "index.faiss").stat().st_mtime_ns
    _build({1: views[1]}, out, index={"type": "ivf", "nlist": 8, "nprobe": 8})
    assert (out / "index.faiss").stat().st_mtime_ns == before


def test_a_graph_coarse_quantizer_above_its_threshold_finds_what_the_exact_one_finds(views, tmp_path, monkeypatch):
    """quantizer 'auto': exact centroids up to HNSW_QUANTIZER_FROM cells, a graph (IndexHNSWFlat) above;
    'hnsw' and 'flat' as asked. The graph's codebook passes verify, serves named-object searches, and
    finds the exact nearest entry for as many queries as the exact quantizer's (within 2 %)."""
    import faiss

    from codebook import index as cbindex
    conf = {"type": "ivffs", "cell_size": 40}
    flat = Codebook.open(_build({1: views[1], 2: views[2]}, tmp_path / "flat", index=conf))
    nlist = faiss.extract_index_ivf(flat.index.base).nlist
    assert cbindex.quantizer_kind({"quantizer": "auto"}, cbindex.HNSW_QUANTIZER_FROM) == "flat"
    assert cbindex.quantizer_kind({"quantizer": "auto"}, cbindex.HNSW_QUANTIZER_FROM + 1) == "hnsw"
    monkeypatch.setattr(cbindex, "HNSW_QUANTIZER_FROM", nlist - 1)    # the same codebook, now 'large'
    out = _build({1: views[1], 2: views[2]}, tmp_path / "graph", index=conf)
    graph = Codebook.open(out)
    gq = faiss.downcast_index(faiss.extract_index_ivf(graph.index.base).quantizer)
    assert isinstance(gq, faiss.IndexHNSWFlat) and gq.hnsw.efSearch >= 2 * 12
    assert isinstance(faiss.downcast_index(faiss.extract_index_ivf(flat.index.base).quantizer), faiss.IndexFlatIP)
    assert maintain.verify(out) == []
    x = np.asarray(graph.arrays["features"], np.float32)
    q = x[::5] + np.random.default_rng(0).normal(0, 0.03, x[::5].shape).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    exact = np.argmax(q @ x.T, axis=1)
    hit = {name: float(np.mean(cb.search(q, 1).entry_ids[:, 0] == exact)) for name, cb in (("flat", flat), ("graph", graph))}
    assert hit["graph"] >= hit["flat"] - 0.02 and hit["flat"] > 0.8, hit
    named = graph.search(q[:20], 3, objects=[2])
    assert set(named.obj_ids.ravel()) == {2}
    with pytest.raises(ConfError, match="quantizer='graph'"):
        _build({1: views[1]}, tmp_path / "bad", index={"type": "ivffs", "quantizer": "graph"})


def test_an_approximate_index_searched_for_named_objects_returns_only_theirs(views, tmp_path):
    """objects=[...] through an inverted-list index: only those objects' entries come back (one, two,
    or all objects named), and the nearest found is the exact nearest of the named objects' entries
    (within 1e-5 in inner product: equal features tie) for >= 90 % of the queries."""
    out = _build({1: views[1], 2: views[2], 3: views[3]}, tmp_path / "fs", index={"type": "ivffs", "cell_size": 50})
    cb = Codebook.open(out)
    obj = np.asarray(cb.arrays["obj_ids"])
    for named in ([2], [1, 3]):
        lo, hi = cb.ranges[named[0]]
        rows = np.arange(lo, hi, max(1, (hi - lo) // 60))
        h = cb.search(np.asarray(cb.arrays["features"][rows], np.float32), k=3, objects=named)
        got = h.entry_ids[h.entry_ids >= 0]
        assert set(obj[got].tolist()) <= set(named) and len(got) == 3 * len(rows)
        q = np.asarray(cb.arrays["features"][rows], np.float32)
        mine = np.flatnonzero(np.isin(obj, named))
        exact = (q @ np.asarray(cb.arrays["features"][mine], np.float32).T).max(1)   # as inner products:
        assert (1 - h.distances[:, 0] ** 2 / 2 >= exact - 1e-5).mean() >= 0.9       # sqrt magnifies round-off
    every = cb.search(np.asarray(cb.arrays["features"][:20], np.float32), k=2, objects=[1, 2, 3])
    np.testing.assert_array_equal(every.entry_ids, cb.search(np.asarray(cb.arrays["features"][:20], np.float32),
                                                             k=2).entry_ids)


def test_adding_objects_leaves_the_others_and_replace_is_needed_for_other_views(views, tmp_path):
    out = _build({1: views[1]}, tmp_path / "cb")
    first = mf.read(out)["shards"][0]
    _build({2: views[2]}, out)
    m = mf.read(out)
    assert sorted(m["objects"]) == ["1", "2"] and m["shards"][0] == first
    log = io.StringIO()
    build.main({"step": 4, "threads": 1, "inplane": [0.0]}, {1: views[1]}, out, log=log)   # the same views: skipped
    assert "already in" in log.getvalue()
    import shutil
    other = tmp_path / "other"   # object 3's views, their recorded id taken away, to be built as object 1
    shutil.copytree(views[3], other)
    info = json.loads((other / "model_info.json").read_text())
    del info["obj_id"]
    (other / "model_info.json").write_text(json.dumps(info))
    with pytest.raises(InputError, match="records object 3"):
        _build({1: views[3]}, out)
    with pytest.raises(OutputError, match="object 1 is already in .* pass --replace"):
        _build({1: other}, out)
    build.main({"step": 4, "threads": 1, "inplane": [0.0]}, {1: other}, out, replace=True, log=io.StringIO())
    assert mf.read(out)["objects"]["1"]["source"]["path"] == str(other.resolve())
    with pytest.raises(OutputError, match=r"another descriptor or patch settings \(step: 4 vs 8\)"):
        build.main({"step": 8, "inplane": [0.0]}, {3: views[3]}, out, log=io.StringIO())


def test_merge_remove_and_verify(views, tmp_path):
    a = _build({1: views[1]}, tmp_path / "a")
    b = _build({2: views[2], 3: views[3]}, tmp_path / "b")
    ab = maintain.merge([a, b], tmp_path / "ab", log=io.StringIO())
    cb = Codebook.open(ab)
    assert cb.objects == [1, 2, 3] and maintain.verify(ab) == []
    with pytest.raises(InputError, match=r"objects \['1'\] are also in another"):
        maintain.merge([a, ab], tmp_path / "x", log=io.StringIO())
    c = _build({1: views[1]}, tmp_path / "c", step=8)
    with pytest.raises(InputError, match=r"/a and .*/c differ \(step: 4 vs 8\)"):
        maintain.merge([a, c], tmp_path / "y", log=io.StringIO())
    maintain.remove(ab, [2], log=io.StringIO())
    assert Codebook.open(ab).objects == [1, 3] and not list((ab / "shards").glob("obj_000002*"))
    assert maintain.verify(ab) == []
    shard = ab / "shards" / "obj_000003.safetensors"
    shard.write_bytes(shard.read_bytes()[:-100])
    problems = maintain.verify(ab)
    assert len(problems) == 1 and "obj_000003.safetensors: checksum" in problems[0]
    with pytest.raises(FormatError, match="obj_000003.safetensors: checksum"):
        Codebook.open(ab)


def test_a_killed_build_resumes_to_the_same_checksums(views, tmp_path):
    """Also: a second build into a folder being built is refused, naming the other writer; the
    lock the killed build leaves does not block the rerun; temp files of writes the kill cut short
    are not carried into the finished codebook."""
    args = [sys.executable, "-m", "codebook.cli", "build", "--views"] + [str(views[i]) for i in (1, 2, 3)] + [
        "--step", "2", "--threads", "1", "--inplane", "0"]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    subprocess.run(args + ["--out", str(tmp_path / "whole")], check=True, env=env, capture_output=True)
    p = subprocess.Popen(args + ["--out", str(tmp_path / "killed")], env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    man = tmp_path / ".killed.staging" / "manifest.json"   # built in the staging folder, swapped in at the end
    t0 = time.time()
    while time.time() - t0 < 120:
        if man.exists() and json.loads(man.read_text())["shards"]:
            break
        time.sleep(0.02)
    with pytest.raises(OutputError, match=rf"another writer is at work \(process {p.pid} .*codebook build"):
        _build({1: views[1]}, tmp_path / "killed", step=2)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert (tmp_path / "killed.lock").exists() and not (tmp_path / "killed").exists()
    assert len(json.loads(man.read_text())["shards"]) < 3, "the build finished before it could be killed"
    for tmp in ("shards/.tmp-k1obj_000003.safetensors", ".tmp-k2index.faiss"):   # a kill inside an atomic write
        (man.parent / tmp).write_bytes(b"half written")
    subprocess.run(args + ["--out", str(tmp_path / "killed")], check=True, env=env, capture_output=True)
    a, b = mf.read(tmp_path / "whole"), mf.read(tmp_path / "killed")
    assert [s["sha256"] for s in a["shards"]] == [s["sha256"] for s in b["shards"]]
    assert a["index"]["sha256"] == b["index"]["sha256"]
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert not [p.name for p in (tmp_path / "killed").rglob(".tmp*")]   # the killed writes' temp files swept
    assert not (tmp_path / "killed.lock").exists() and not (tmp_path / ".killed.staging").exists()


def test_bad_inputs_are_named(views, tmp_path):
    import shutil
    bad = tmp_path / "incomplete"
    shutil.copytree(views[1], bad)
    idx = json.loads((bad / "views.json").read_text())
    (bad / "views.json").write_text(json.dumps(dict(idx, complete=False)))
    with pytest.raises(FormatError, match=r"incomplete/views.json: the render is incomplete"):
        _build({1: bad}, tmp_path / "cb")
    (bad / "views.json").write_text(json.dumps(idx))
    (bad / idx["views"][3]["file"]).write_bytes(b"\x76\x2f\x31\x01 truncated")
    with pytest.raises(FormatError, match=r"incomplete/000003.exr"):
        _build({1: bad}, tmp_path / "cb2")
    assert not (tmp_path / "cb2" / "manifest.json").exists() or not mf.read(tmp_path / "cb2")["shards"]
    with pytest.raises(ConfError, match="step=0"):
        _build({1: views[1]}, tmp_path / "cb3", step=0)
    with pytest.raises(ConfError, match="unknown build setting 'stp'"):
        _build({1: views[1]}, tmp_path / "cb3", stp=3)
    out = _build({1: views[1]}, tmp_path / "cb4")
    m = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").write_text(json.dumps(dict(m, format_version=99)))
    with pytest.raises(FormatError, match="codebook format version 99"):
        Codebook.open(out)


def test_cli_build_info_verify_and_errors(views, tmp_path, capsys):
    from codebook.cli import main
    out = tmp_path / "cb"
    assert main(["build", "--views", str(views[1]), str(views[2]), "--out", str(out), "--step", "4",
                 "--threads", "1"]) == 0
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert sorted(info["objects"]) == ["1", "2"] and info["bytes_per_entry"] == 568
    assert main(["verify", str(out)]) == 0
    (out / "index.faiss").write_bytes(b"junk")
    assert main(["verify", str(out)]) == 1
    assert "index.faiss: checksum" in capsys.readouterr().err
    assert main(["build", "--views", str(views[1]), "--out", str(tmp_path / "x"), "--set", "step=-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("codebook build: error: step=-1")
    assert main(["build", "--views", str(views[1]), str(views[2]), "--ids", "4", "--out", str(tmp_path / "x")]) == 2
    assert "2 inputs but 1 ids" in capsys.readouterr().err


@pytest.mark.slow
def test_ray_builds_the_same_codebook_as_the_local_executor(views, tmp_path, ray_available):
    from gen.models import save_ply
    from gen import procedural
    local = _build({1: views[1], 2: views[2]}, tmp_path / "local")
    ray = _build({1: views[1], 2: views[2]}, tmp_path / "ray", executor="ray")
    a, b = mf.read(local), mf.read(ray)
    assert [s["sha256"] for s in a["shards"]] == [s["sha256"] for s in b["shards"]]   # features bit-identical
    assert a["index"]["sha256"] == b["index"]["sha256"]
    # from a mesh: the Ray worker renders in a folder of its own and only the arrays come back
    mesh = save_ply(procedural.make("block"), tmp_path / "obj_000001.ply")
    conf = {"inputs": "models", "render": SMALL}
    m_local = _build({1: mesh}, tmp_path / "m_local", **conf)
    m_ray = _build({1: mesh}, tmp_path / "m_ray", executor="ray", **conf)
    assert (m_local / "views" / "obj_000001" / "views.json").is_file() and not (m_ray / "views").exists()
    x, y = Codebook.open(m_local), Codebook.open(m_ray)
    for k in ("offsets", "quaternions", "points", "view_ids", "pixels", "patch_px"):
        assert np.array_equal(x.arrays[k], y.arrays[k]), k
    # the colour of two renders may differ by a half-float step (see docs/views.md), so the features by a little
    assert np.abs(np.asarray(x.arrays["features"]) - np.asarray(y.arrays["features"])).max() < 0.05


def test_detector_on_cuda_is_refused_without_a_gpu_and_encodes_like_the_cpu_with_one(views, tmp_path, monkeypatch):
    """--device cuda: without a GPU a clear error naming the device; with one (never here, no GPU is
    lent to CI) the GPU's features agree with the CPU's."""
    import torch
    from detect.pipeline import Detector
    cb = Codebook.open(_build({1: views[1]}, tmp_path / "cb"), log=None)
    patches = np.random.default_rng(0).random((64, 4, 32, 32), np.float32)
    if torch.cuda.is_available():
        gpu = Detector(cb, conf={"device": "cuda"}).descriptor.encode(patches, unit=True)
        cpu = Detector(cb).descriptor.encode(patches, unit=True)
        np.testing.assert_allclose(gpu, cpu, atol=1e-4)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(InputError, match="device 'cuda'.*no CUDA GPU"):
        Detector(cb, conf={"device": "cuda"})
    with pytest.raises(ConfError, match="device='tpu': expected one of 'cpu', 'cuda'"):
        Detector(cb, conf={"device": "tpu"})


def test_inplane_angles_turn_each_entry_and_verify_checks_the_plan(views, tmp_path):
    """--inplane 0 30: twice the entries; the angle-0 ones are the plain codebook's bit for bit; each
    30-degree entry votes for the view's centroid and rotation turned by Rz(30) about the optical
    axis (0.1 mm, 0.01 degree); verify accepts the plan and names a shard whose entries do not
    follow the manifest's plan."""
    from codebook.patches import rz
    from codebook.search import Codebook
    plain = Codebook.open(_build({1: views[1]}, tmp_path / "plain"))
    out = _build({1: views[1]}, tmp_path / "ip", inplane=[0, 30])
    cb = Codebook.open(out)
    assert cb.manifest["config"]["inplane"] == [0.0, 30.0]
    a = {k: np.asarray(v, np.float64) for k, v in cb.arrays.items()}
    p = {k: np.asarray(v, np.float64) for k, v in plain.arrays.items()}
    assert len(a["features"]) == 2 * len(p["features"])
    index = json.loads((views[1] / "views.json").read_text())
    for v in index["views"]:
        sel, psel = np.flatnonzero(a["view_ids"] == v["id"]), np.flatnonzero(p["view_ids"] == v["id"])
        n = len(psel)
        assert len(sel) == 2 * n and n > 0
        first, second = sel[:n], sel[n:]
        assert np.array_equal(a["features"][first], p["features"][psel])
        R, t = np.reshape(v["R"], (3, 3)), np.asarray(v["t"])
        centroid = rz(30) @ (R @ np.asarray(index["centre"]) + t)
        err = np.linalg.norm(a["points"][second] + a["offsets"][second] - centroid, axis=1)
        assert err.max() < 0.1, err.max()
        assert angle_deg(matrix_from_quat(a["quaternions"][second]), rz(30) @ R).max() < 0.01
        assert np.array_equal(a["pixels"][second], a["pixels"][first])
        # a turned patch is another patch: its features differ from the plain ones
        assert np.abs(a["features"][second] - a["features"][first]).max() > 0.1
    assert maintain.verify(out) == []
    m = mf.read(out)
    m["config"]["inplane"] = [0.0, 45.0]
    mf.write(out, m)
    problems = maintain.verify(out)
    assert len(problems) == 1, problems
    assert ("obj_000001.safetensors" in problems[0] and "plan [0.0, 45.0]" in problems[0]
            and "angles [30.0]" in problems[0]), problems[0]
    # another plan is another codebook: extending, merging it with a plain one is refused
    with pytest.raises(OutputError, match=r"inplane: \[0.0, 45.0\] vs \[0.0\]"):
        build.main({"step": 4, "threads": 1, "inplane": [0.0]}, {2: views[2]}, out, log=io.StringIO())
    with pytest.raises(InputError, match=r"inplane: \[0.0\] vs \[0.0, 45.0\]"):
        maintain.merge([tmp_path / "plain", out], tmp_path / "m", log=io.StringIO())
    for bad in ([], [0, 0], [0, "30"], [float("nan")], [200]):
        with pytest.raises(ConfError, match="inplane="):
            build.resolve({"inplane": bad})


def test_distinct_search_keeps_one_entry_per_view_patch(views, tmp_path):
    """search(distinct=m) on an in-plane codebook: per query the first k entries of distinct view
    patches (object, view, pixel) among the k * m nearest, nearest first, exactly as a brute-force
    scan says; the nearest entry is always the plain search's; distinct=1 is the plain search;
    distinct=0 is refused by name."""
    cb = Codebook.open(_build({1: views[1]}, tmp_path / "ip", inplane=[0, 10, 20], index={"type": "flat"}))
    F = np.asarray(cb.arrays["features"], np.float32)
    key = np.concatenate([np.asarray(cb.arrays["view_ids"])[:, None], np.asarray(cb.arrays["pixels"])], 1)
    rows = np.random.default_rng(3).choice(len(F), 40, replace=False)
    q = F[rows] + np.random.default_rng(4).normal(0, 0.02, (40, F.shape[1])).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    k, m = 3, 3
    plain = cb.search(q, k=k * m)
    assert np.array_equal(cb.search(q, k=k, distinct=1).entry_ids, plain.entry_ids[:, :k])
    got = cb.search(q, k=k, distinct=m)
    siblings = 0
    for i in range(len(q)):
        want, seen = [], set()
        for e in plain.entry_ids[i]:              # the k * m nearest, nearest first
            if tuple(key[e]) not in seen:
                seen.add(tuple(key[e]))
                want.append(e)
        siblings += len(want) < k * m
        assert got.entry_ids[i].tolist() == want[:k]
        assert len({tuple(key[e]) for e in got.entry_ids[i]}) == k
    assert siblings > 20                          # turned copies of one patch are near: the case is real
    assert np.all(np.diff(got.distances, axis=1) >= 0)
    np.testing.assert_array_equal(got.entry_ids[:, 0], plain.entry_ids[:, 0])
    with pytest.raises(InputError, match="distinct=0: expected a whole number >= 1"):
        cb.search(q, k=k, distinct=0)
    from detect import Detector
    with pytest.raises(ConfError, match="distinct"):
        Detector(cb, conf={"distinct": 0})
