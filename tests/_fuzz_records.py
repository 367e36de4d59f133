"""Fuzz targets of the JSON, table and codebook readers: views.json, the BOP JSON files, codebook
shards, the faiss index, the codebook manifest, results.csv and the frame records; each with its
seeds (files the project's writers make, or hand-written to the documented structure), its edits
and the check of a file that reads. See ``tests/_fuzz.py``."""
from __future__ import annotations

import hashlib
import json
import math
import struct
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

from _fuzz import _POS, BYTE_EDIT, JSON_EDIT, Target, apply_bytes, apply_json, bytes_target, dumps, json_target, tetra


def views_index_seeds() -> list:
    from gen import presets, viewplan

    v, f, _ = tetra()
    conf = presets.resolve(level=0, width=160, height=120, K=presets.K_from_flags([200, 200, 79.5, 59.5]))
    p = json.loads(json.dumps(dict(viewplan.plan(conf, {"vertices": v, "faces": f, "colors": None}), complete=True)))
    p["views"] = p["views"][:3]   # a short list keeps the edits on the keys
    return [p]


def views_index_target() -> Target:
    from gen.formats.viewfile import read_views_index

    def check(p, path):
        assert isinstance(p, dict) and isinstance(p["views"], list)
        assert isinstance(p["width"], int) and isinstance(p["height"], int)
        for v in p["views"]:
            assert isinstance(v["id"], int) and isinstance(v["file"], str)
    return json_target(name="views_json", seeds=views_index_seeds, read=read_views_index, check=check,
                       filename="views.json", folder=True, ci_examples=600)


# BOP JSON: one target per reader of gen/formats/bop.py
R0 = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
K0 = [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0]
BOP_SEEDS = {
    "camera": lambda: [{"cx": 325.2611, "cy": 242.04899, "depth_scale": 1.0, "fx": 572.4114, "fy": 573.57043,
                        "height": 480, "width": 640}],
    "scene_camera": lambda: [{"0": {"cam_K": K0, "depth_scale": 1.0}, "3": {"cam_K": K0, "depth_scale": 0.1,
                                                                            "cam_R_w2c": R0, "cam_t_w2c": [0, 0, 500]}}],
    "scene_gt": lambda: [{"0": [{"obj_id": 1, "cam_R_m2c": R0, "cam_t_m2c": [10.0, -5.0, 700.0]},
                                {"obj_id": 5, "cam_R_m2c": [0, -1, 0, 1, 0, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 800]}]}],
    "scene_gt_info": lambda: [{"0": [{"bbox_obj": [10, 20, 30, 40], "bbox_visib": [12, 20, 28, 40],
                                      "px_count_all": 900, "px_count_valid": 880, "px_count_visib": 850,
                                      "visib_fract": 0.94}]}],
    "models_info": lambda: [{"1": {"diameter": 102.1, "min_x": -37.9, "min_y": -38.7, "min_z": -45.9,
                                   "size_x": 75.9, "size_y": 77.6, "size_z": 91.7,
                                   "symmetries_discrete": [R0[:3] + [0] + R0[3:6] + [0] + R0[6:] + [0, 0, 0, 0, 1]]}}],
}


def bop_target(kind: str) -> Target:
    from gen.formats import bop

    read = getattr(bop, f"read_{kind}")

    def check(res, path):
        assert isinstance(res, dict)
        if kind == "camera":
            assert res["K"].shape == (3, 3) and res["width"] > 0 and res["height"] > 0
            assert math.isfinite(res["depth_scale"])
            return
        for k, v in res.items():
            assert isinstance(k, int)
            if kind == "scene_camera":
                assert v["K"].shape == (3, 3) and np.isfinite(v["K"]).all() and math.isfinite(v["depth_scale"])
                assert "R_w2c" not in v or (v["R_w2c"].shape == (3, 3) and v["t_w2c"].shape == (3,))
            elif kind == "scene_gt":
                for g in v:
                    assert isinstance(g["obj_id"], int) and g["R"].shape == (3, 3) and g["t"].shape == (3,)
                    assert np.isfinite(g["t"]).all()
            elif kind == "scene_gt_info":
                assert isinstance(v, list) and all(isinstance(g, dict) for g in v)
            else:
                assert isinstance(v, dict) and math.isfinite(v["diameter"]) and v["diameter"] > 0
    return json_target(name=f"bop_{kind}", seeds=BOP_SEEDS[kind], read=read, check=check,
                       filename=f"{kind}.json", ci_examples=600)


# codebook files
F_DIM = 8


def shard_arrays(n: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    feats = rng.normal(size=(n, F_DIM)).astype(np.float32)
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    q = rng.normal(size=(n, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return {"features": feats, "offsets": rng.normal(size=(n, 3)).astype(np.float32), "quaternions": q,
            "points": (rng.uniform(-50, 50, (n, 3)) + [0, 0, 600]).astype(np.float32),
            "view_ids": rng.integers(0, 10, n).astype(np.int32), "pixels": rng.integers(0, 100, (n, 2)).astype(np.int32),
            "patch_px": rng.uniform(20, 40, n).astype(np.float32)}


def shard_seeds() -> list[bytes]:
    from codebook.shard import shard_bytes

    src = {"views": "/data/views/obj_000001", "views_used": 3}
    return [shard_bytes(shard_arrays(5), 1, src), shard_bytes(shard_arrays(0), 2, src)]


def _split_safetensors(b: bytes):
    (n,) = struct.unpack_from("<Q", b)
    return json.loads(b[8:8 + n]), b[8 + n:]


def shard_target() -> Target:
    """Shards: edits of the safetensors header as JSON (dtypes, shapes, offsets, metadata), the
    file re-packed with its new header length, then byte edits of the whole file."""
    from codebook.shard import ARRAYS, read_shard

    edits = st.tuples(st.lists(JSON_EDIT, max_size=3), st.lists(BYTE_EDIT, max_size=2))

    def make(seed, e):
        header, data = _split_safetensors(seed)
        text = dumps(apply_json(header, e[0]))
        return apply_bytes(struct.pack("<Q", len(text)) + text + data, e[1])

    def check(res, path):
        meta, arrays = res
        assert isinstance(meta, dict) and set(arrays) == set(ARRAYS)
        n = len(arrays["features"])
        for name, (tail, dtypes) in ARRAYS.items():
            a = arrays[name]
            assert a.dtype.name in dtypes and a.shape[0] == n and a.ndim == 1 + len(tail), (name, a.shape)
            np.asarray(a).sum()   # every byte of the array lies in the file
    return Target("shard", shard_seeds, read_shard, check, "obj_000001.safetensors", edits=edits, make=make,
                  ci_examples=800)


INDEX_CONFS = [{"type": "flat"}, {"type": "ivf", "nlist": 2}, {"type": "hnsw", "M": 4}]


def index_seeds() -> list[bytes]:
    from codebook import index as cbindex

    feats = np.concatenate([shard_arrays(60, s)["features"] for s in (1, 2)])
    out = []
    with tempfile.TemporaryDirectory() as d:
        for i, conf in enumerate(INDEX_CONFS):
            cbindex.save(cbindex.build(feats, conf), Path(d) / f"{i}.faiss")
            out.append((Path(d) / f"{i}.faiss").read_bytes())
    return out


def index_target() -> Target:
    """The faiss index file, read with the checksum of the edited bytes (as a manifest forged to
    match would give it), so the edits reach faiss's deserialiser."""
    from codebook import index as cbindex

    def read(path):
        data = Path(path).read_bytes()
        return cbindex.load(path, hashlib.sha256(data).hexdigest(), {"type": "flat"})

    def check(index, path):
        assert index.d >= 1 and index.ntotal >= 0
    return bytes_target(name="index", seeds=index_seeds, read=read, check=check, filename="index.faiss",
                        ci_examples=600)


def _finite_number(x) -> bool:
    try:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
    except OverflowError:
        return False


def manifest_seeds() -> list:
    """A format-2 manifest of two objects as ``codebook build`` writes it (records made by
    :func:`codebook.manifest.object_record`, the digest by :func:`codebook.manifest.digest`); no
    shard files are needed, since ``manifest.read`` checks the manifest alone."""
    from codebook import build
    from codebook import manifest as mf
    from codebook.descriptors import descriptor_record

    desc = dict(descriptor_record(None), feature_dtype="float32")
    m = mf.empty(desc, build.resolve({}))
    for o in (1, 5):
        name = f"obj_{o:06d}.safetensors"
        m["shards"].append({"file": name, "obj_id": o, "entries": 120, "bytes": 68_000 + o,
                            "sha256": hashlib.sha256(bytes([o])).hexdigest()})
        rec = mf.object_record({"kind": "views", "path": f"/data/views/obj_{o:06d}",
                                "sha256": hashlib.sha256(b"views" + bytes([o])).hexdigest()},
                               "", [0.5, -1.0, 2.0], 102.0 + o, 3, 120, [name])
        rec.update(views=f"/data/views/obj_{o:06d}", views_sha256=rec["source"]["sha256"],
                   model_sha256=hashlib.sha256(b"model" + bytes([o])).hexdigest())
        m["objects"][str(o)] = rec
    m["index"] = {"type": "flat", "params": build.cbindex.resolved(m["config"]["index"], 240), "file": "index.faiss",
                  "bytes": 123_000, "sha256": "0" * 64, "shards": mf.shards_digest(m["shards"]), "entries": 240}
    m["digest"] = mf.digest(m)
    with tempfile.TemporaryDirectory() as d:   # the seed is a manifest the reader takes
        (Path(d) / mf.NAME).write_text(json.dumps(m))
        mf.read(d)
    return [m]


def manifest_target() -> Target:
    from codebook import manifest

    def count(x) -> bool:
        return isinstance(x, int) and not isinstance(x, bool) and x >= 0

    def check(m, path):
        """What a caller of manifest.read relies on (every value finite, in range)."""
        assert isinstance(m, dict) and isinstance(m["objects"], dict) and isinstance(m["shards"], list)
        for s in m["shards"]:
            assert isinstance(s["file"], str) and isinstance(s["sha256"], str), s
            assert count(s["obj_id"]) and count(s["entries"]) and count(s["bytes"]), s
        for oid, o in m["objects"].items():
            assert isinstance(o, dict), (oid, o)
            assert len(o["centre"]) == 3 and all(_finite_number(x) for x in o["centre"]), (oid, o["centre"])
            assert _finite_number(o["diameter"]) and o["diameter"] > 0, (oid, o["diameter"])

    def make(doc, e):
        """The structure edits, then (when ``e[2]``) the digest made to agree, as a crafted rather
        than a hand-edited manifest (else every edit stops at the digest), then the byte edits."""
        d = apply_json(doc, e[0])
        if e[2] and isinstance(d, dict):
            d["digest"] = manifest.digest(d)
        return apply_bytes(dumps(d), e[1])

    edits = st.tuples(st.lists(JSON_EDIT, max_size=4), st.lists(BYTE_EDIT, max_size=2), st.booleans())
    return Target("manifest", manifest_seeds, manifest.read, check, "manifest.json", edits=edits, make=make,
                  folder=True, ci_examples=600)


def results_seeds() -> list[bytes]:
    from detect.eval import write_results

    rows = [{"scene_id": 2, "im_id": i, "obj_id": o, "score": 0.5 + 0.1 * i, "R": np.eye(3),
             "t": [1.0 * i, -2.0, 700.0], "time": 0.25} for i in range(3) for o in (1, 5)]
    with tempfile.TemporaryDirectory() as d:
        write_results(Path(d) / "r.csv", rows)
        return [(Path(d) / "r.csv").read_bytes()]


def results_target() -> Target:
    from detect.eval import read_results

    def check(rows, path):
        for r in rows:
            assert r["R"].shape == (3, 3) and r["t"].shape == (3,)
            assert all(isinstance(r[k], int) for k in ("scene_id", "im_id", "obj_id"))
            assert math.isfinite(r["score"]) and np.isfinite(r["t"]).all()
    field_tokens = st.tuples(st.just("insert"), _POS, st.sampled_from([b",", b"\n", b"nan", b"inf", b"-1", b"1e400",
                                                                       b'"', b" ", b"\x00", b"\xff", b"9" * 30]))
    edits = st.lists(st.one_of(BYTE_EDIT, field_tokens), min_size=1, max_size=4)
    return Target("results_csv", results_seeds, read_results, check, "results.csv", edits=edits,
                  make=lambda s, e: apply_bytes(s, e), ci_examples=800)


def frame_seeds() -> list:
    """Frame records as ``detect.run.run_frames`` writes ``frames/<split>/<scene>_<image>.json``:
    a detected frame and a missing one."""
    det = {"obj_id": 1, "score": 0.81, "support": 34, "visible": 0.7, "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
           "t": [10.0, -4.0, 650.0]}
    files = {k: {"size": 1000 + i, "mtime_ns": 1_700_000_000_000_000_000, "sha256": hashlib.sha256(k.encode()).hexdigest()}
             for i, k in enumerate(("rgb", "depth"))}
    return [{"split": "test", "scene_id": 2, "im_id": 7, "status": "detected", "objects": [1, 5], "files": files,
             "seconds": 1.25, "timings_ms": {"sampling": 3.0, "search": 20.5, "voting": 4.0, "verification": 30.0},
             "samples": 400, "votes": 1200, "modes": 12, "matches": 3,
             "hypotheses": [{"obj_id": 1, "votes": 30.5, "R": det["R"], "t": det["t"], "scores": {"depth": 0.8}}],
             "detections": [det, dict(det, obj_id=5, score=0.4)]},
            {"split": "test", "scene_id": 2, "im_id": 8, "objects": None, "status": "missing",
             "reason": "rgb/000008.png: missing", "files": None, "detections": []}]


def read_frame_record(path):
    """``detect.run.read_frame_record`` (the frame JSON reader), or an
    AttributeError saying that it does not exist yet."""
    import detect.run

    fn = getattr(detect.run, "read_frame_record", None)
    if fn is None:
        raise AttributeError("detect.run.read_frame_record does not exist: the frame JSON reader "
                             "is not on this branch yet")
    return fn(path)


def frame_target() -> Target:
    def check(rec, path):
        """What rebuilding results.csv and eval rely on (detect.runfolder.read_frame_record)."""
        assert isinstance(rec, dict) and rec["status"] in ("detected", "missing", "unreadable")
        assert all(isinstance(rec[k], int) and rec[k] >= 0 for k in ("scene_id", "im_id"))
        for d in rec["detections"]:
            assert isinstance(d["obj_id"], int) and math.isfinite(d["score"])
            assert np.isfinite(np.asarray(d["R"], float)).all() and np.asarray(d["t"], float).shape == (3,)
    return json_target(name="frame_json", seeds=frame_seeds, read=read_frame_record, check=check,
                       filename="000002_000007.json", ci_examples=600)
