"""Onboarding from meshes (``codebook build --models``): the next object rendered while this one is
cut and encoded (:class:`codebook.executors.RenderAhead`), the entries streamed to the encoder
(:class:`codebook.entries._Encoder`), the index built once. What a user relies on: the views are
those ``gen render-views`` makes of the same mesh, the entries those a build from those views
makes, and a failure stops the build at its object with the objects before it kept."""
import io
import json
import os
import threading

import numpy as np
import pytest

from codebook import build, executors
from codebook import manifest as mf
from codebook.search import Codebook
from gen.errors import RenderError

from _halfsteps import half_steps

SMALL = {"level": 0, "width": 320, "height": 240}   # 24 views (two distances) at 320x240
CONF = {"inputs": "models", "render": SMALL, "step": 4, "workers": 1, "threads": 1, "inplane": [0.0]}


@pytest.fixture(scope="module")
def meshes(tmp_path_factory, any_blender):
    """The three built-in objects as PLY files (ids 1, 2, 3)."""
    from gen import procedural
    from gen.models import save_ply
    root = tmp_path_factory.mktemp("meshes")
    return {i: save_ply(procedural.make(n), root / f"obj_{i:06d}.ply") for i, n in ((1, "block"), (2, "can"), (3, "lamp"))}


def _threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name == "patchvote-render-ahead"]


def test_a_models_build_gives_the_views_of_gen_render_views_and_the_entries_of_a_views_build(meshes, tmp_path,
                                                                                           monkeypatch):
    from gen import presets
    from gen import views as gviews
    from gen.formats.viewfile import read_view
    meshes = {k: meshes[k] for k in (1, 2)}
    real, where = executors.render_model, {}

    def noted(task, tmp):
        where[task["obj_id"]] = threading.current_thread().name
        return real(task, tmp)

    monkeypatch.setattr(executors, "render_model", noted)
    cb = build.main(CONF, meshes, tmp_path / "cb", log=io.StringIO())
    assert not _threads() and where == {1: "patchvote-render-ahead", 2: "patchvote-render-ahead"}
    log = json.loads((cb / "build_log.json").read_text())
    assert [o["obj_id"] for o in log["objects"]] == [1, 2]
    assert all(o["render"] > 0 and o["wait_render"] >= 0 for o in log["objects"])   # timed
    conf = presets.resolve("codebook", **SMALL)
    own = {}
    for oid, mesh in meshes.items():
        want = gviews.main(conf, mesh, tmp_path / "rv" / f"obj_{oid:06d}", log=io.StringIO(), obj_id=oid)
        got = cb / "views" / f"obj_{oid:06d}"
        a, b = (json.loads((d / "views.json").read_text()) for d in (want, got))
        assert [(v["id"], v["R"], v["t"]) for v in a["views"]] == [(v["id"], v["R"], v["t"]) for v in b["views"]]
        assert a["K"] == b["K"] and a["config"] == b["config"]
        for v in a["views"]:
            x, y = read_view(want / v["file"]), read_view(got / v["file"])
            for k in ("depth", "xyz", "mask"):   # geometry bit for bit
                assert np.array_equal(x[k], y[k], equal_nan=k == "xyz"), (oid, v["id"], k)
            # colour: two renders may differ by a half-float step (docs/views.md)
            assert half_steps(x["rgb"], y["rgb"]).max() <= 1, (oid, v["id"])
        own[oid] = got
    # the same views (the build's own) built as views folders: the same entries, bit for bit
    again = build.main(dict(CONF, inputs="views"), own, tmp_path / "cbv", log=io.StringIO())
    x, y = Codebook.open(cb), Codebook.open(again)
    for k in ("features", "offsets", "quaternions", "points", "view_ids", "pixels", "patch_px", "obj_ids"):
        assert np.array_equal(np.asarray(x.arrays[k]), np.asarray(y.arrays[k])), k
    assert mf.read(cb)["index"]["sha256"] == mf.read(again)["index"]["sha256"]
    # two worker processes of one thread each (the default on 2 cores): the same shards and index
    pool = build.main(dict(CONF, inputs="views", workers=2), own, tmp_path / "cbp", log=io.StringIO())
    a, b = mf.read(again), mf.read(pool)
    assert [s["sha256"] for s in a["shards"]] == [s["sha256"] for s in b["shards"]]
    assert a["index"]["sha256"] == b["index"]["sha256"]
    assert json.loads((pool / "build_log.json").read_text())["workers"] == 2


def test_a_failed_render_stops_the_build_at_its_object_and_the_rerun_keeps_the_ones_before(meshes, tmp_path,
                                                                                          monkeypatch):
    real = executors.render_model
    rendered = []

    def fails_for_2(task, tmp):
        if task["obj_id"] == 2:
            raise RenderError("object 2: a test's failed render")
        rendered.append(task["obj_id"])
        return real(task, tmp)

    meshes = {k: meshes[k] for k in (1, 2)}
    monkeypatch.setattr(executors, "render_model", fails_for_2)
    with pytest.raises(RenderError, match="object 2: a test's failed render"):
        build.main(CONF, meshes, tmp_path / "cb", log=io.StringIO())
    assert not _threads() and rendered == [1]
    staged = mf.read(tmp_path / ".cb.staging")   # object 1 built and kept for the rerun
    assert sorted(staged["objects"]) == ["1"] and not (tmp_path / "cb").exists()
    monkeypatch.setattr(executors, "render_model", real)
    out = io.StringIO()
    cb = build.main(CONF, meshes, tmp_path / "cb", log=out)
    assert sorted(mf.read(cb)["objects"]) == ["1", "2"]
    assert "[1/1] object 2" in out.getvalue()   # only object 2 built again


def test_a_failed_cut_stops_the_render_ahead_and_leaves_no_thread(meshes, tmp_path, monkeypatch):
    """Three objects: the cut of the first fails while the second renders; the third is never
    rendered, and no thread is left."""
    from codebook import entries
    started = threading.Event()
    real, rendered = executors.render_model, []

    def slow(task, tmp):
        started.set()
        rendered.append(task["obj_id"])
        return real(task, tmp)

    def broken(*a, **k):
        raise ValueError("a test's broken cut")

    monkeypatch.setattr(executors, "render_model", slow)
    monkeypatch.setattr(entries, "cut_object", broken)
    with pytest.raises(ValueError, match="a test's broken cut"):
        build.main(CONF, meshes, tmp_path / "cb", log=io.StringIO())
    assert started.is_set() and not _threads() and rendered == [1, 2]
    assert not (tmp_path / "cb").exists()


def test_streamed_encoding_gives_the_features_of_encoding_all_patches_at_once():
    """Patches arriving in pieces of any size (none, one, a batch less one, several batches) are
    encoded in the same batches as all of them at once: the same features, bit for bit."""
    from codebook.descriptors import load_descriptor
    from codebook.entries import ENCODE_BATCH, _Encoder
    d = load_descriptor()
    rng = np.random.default_rng(3)
    sizes = [0, 1, ENCODE_BATCH - 1, 300, 2 * ENCODE_BATCH + 5, 3, 0, ENCODE_BATCH, 4000, 77]   # 5,409 in all
    x = rng.uniform(-1, 1, (sum(sizes), 4, 32, 32)).astype(np.float32)
    enc = _Encoder(d)
    at = 0
    for n in sizes:
        enc.add(x[at:at + n])
        at += n
        assert enc.n < ENCODE_BATCH   # never more than a batch waiting
    got = enc.finish()
    assert got.shape == (len(x), d.feature_dim) and got.dtype == np.float32
    assert np.array_equal(got, d.encode(x, batch_size=ENCODE_BATCH, unit=True))
    # what the build encoded before the stream: chunks of 4,096 patches, each in batches of 256
    chunks = np.concatenate([d.encode(x[i:i + 4096], batch_size=256, unit=True) for i in range(0, len(x), 4096)])
    assert np.array_equal(got, chunks)
    assert _Encoder(d).finish().shape == (0, d.feature_dim)


def test_default_workers_and_threads_do_not_change_with_the_objects_left(monkeypatch):
    """workers 0: one per core, at most 4, then at most one an object; the torch threads (on which
    features depend) are the same whether 8 objects are left to build or 1."""
    for cores, many, one in ((1, (1, 1), (1, 1)), (2, (2, 1), (1, 1)), (3, (3, 1), (1, 1)), (16, (4, 4), (1, 4))):
        monkeypatch.setattr(os, "cpu_count", lambda: cores)
        assert executors.check("local", 0, 0, 8) == many, cores
        assert executors.check("local", 0, 0, 1) == one, cores
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    assert executors.check("local", 0, 2, 8) == (4, 2) and executors.check("local", 3, 0, 1) == (3, 2)
