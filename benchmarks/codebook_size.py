"""Codebook build, size and search figures.

    .venv/bin/python -m benchmarks.codebook_size [--data out/data] [--work benchmarks/out/codebook]
                                                 [--parts build search retrieval] [--no-ray]
                                                 [--steps 4 6 8 12 16] [--queries 5000] [--reuse]

Objects: the 8 LM-O meshes (``../shared/data/lmo/models``) and the 6 of
``../shared/data/lm_extra_models``. Queries: patches of the generated test scenes 90-91
(``scripts/make_training_data.sh``; sensor model on, never seen in training), encoded with the
shipped CAE-128's unit features.

1. ``build``: ``codebook build --models`` (views rendered through the launcher, 162 views each)
   with the local executor and 1 worker, then from those views (encoding alone) with 1 and 2
   local workers and with Ray (a local instance started by the build); per object: render, cut,
   encode. Size: entries and bytes per object; bytes per entry for float32 and float16 features.
2. ``search``: 5,000 queries (grid patches of whole scene frames), k = 3, against codebooks of 1,
   8 and 14 objects: the exact index and approximate ones (build time; the index's own search
   time, best of 15 rounds in which the three sizes are timed in turn, so that a drift of the
   machine's speed stays out of their ratio; recall@3 against exact as the share of the exact ids
   found and as ann-benchmarks' distance recall); the two fixed-cell types' defaults against the
   targets (growth from 1 to 14 objects, recall, a frame's 4,500 queries against 8 objects); the
   per-object search (``objects=``).
3. ``retrieval``: retrieval success through the API (``benchmarks/retrieval.py``'s criterion: a
   neighbour within 10 mm of the same surface point, seen from within 30 degrees), per object
   (``objects=``, the LineMOD protocol) and across all 8 objects, for float32 and float16
   features and patch-centre steps ``--steps`` (codebook size against retrieval); each codebook
   built afresh unless ``--reuse``.

With ``build`` among the parts and without ``--reuse`` the work folder is cleared first, so every
build is timed from scratch; without ``build`` the codebooks of an earlier run are used (the 1-
and 8-object ones are copies of ``cb14`` made when missing).
"""
from __future__ import annotations

import argparse
import io
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._machine import describe  # noqa: E402
from benchmarks._timing import best_time, interleaved_best  # noqa: E402
from benchmarks.retrieval import ANGLE_DEG, DIST_MM, hits, scene_side  # noqa: E402
from codebook import build, maintain  # noqa: E402
from codebook import index as cbindex  # noqa: E402
from codebook.descriptors import load_descriptor  # noqa: E402
from codebook.patches import extract_patches, grid_centres  # noqa: E402
from codebook.search import Codebook  # noqa: E402
from codebook.shard import bytes_per_entry  # noqa: E402
from codebook.votes import matrix_from_quat  # noqa: E402
from gen.formats.bopscene import BopScene  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
LMO = (1, 5, 6, 8, 9, 10, 11, 12)
EXTRA = (2, 4, 7, 13, 14, 15)
CANDIDATES = [  # approximate indices tried (type + parameters, codebook.index)
    {"type": "ivf", "nprobe": 8}, {"type": "ivf", "nprobe": 16}, {"type": "ivf", "nprobe": 32},
    {"type": "hnsw", "M": 32, "ef_search": 32}, {"type": "hnsw", "M": 32, "ef_search": 64},
    {"type": "hnsw", "M": 32, "ef_search": 128},
    {"type": "ivfpq", "nprobe": 32, "pq_m": 32, "pq_bits": 8},
    {"type": "ivfsq", "cell_size": 300, "nprobe": 8}, {"type": "ivfsq"},   # the defaults: 300 a cell, nprobe 12
    {"type": "ivfsq", "cell_size": 300, "nprobe": 16},
    {"type": "ivfsq", "cell_size": 300, "nprobe": 32}, {"type": "ivfsq", "cell_size": 100, "nprobe": 32},
    {"type": "ivffs"}, {"type": "ivffs", "nprobe": 16},   # defaults: 300 a cell, nprobe 12, PQ128x4fs, x8
]


def models() -> dict:
    out = {i: SHARED / "lmo" / "models" / f"obj_{i:06d}.ply" for i in LMO}
    out.update({i: SHARED / "lm_extra_models" / f"obj_{i:06d}.ply" for i in EXTRA})
    missing = [str(p) for p in out.values() if not p.is_file()]
    if missing:
        sys.exit(f"codebook benchmark: missing meshes {missing}; it needs ../shared/data")
    return out


def timed_build(conf: dict, inputs: dict, out: Path) -> dict:
    t0 = time.perf_counter()
    build.main(conf, inputs, out, log=io.StringIO())
    wall = time.perf_counter() - t0
    log = json.loads((out / "build_log.json").read_text())
    return {"wall": wall, "objects": {int(o["obj_id"]): o for o in log["objects"]}, "workers": log["workers"],
            "threads": log["threads"]}


def label(conf: dict) -> str:
    conf = cbindex.check_conf(conf)
    if conf["type"] == "flat":
        return "exact (flat, inner product)"
    if conf["type"] == "ivf":
        return f"IVF, nprobe {conf['nprobe']}"
    if conf["type"] == "hnsw":
        return f"HNSW{conf['M']}, efSearch {conf['ef_search']}"
    if conf["type"] in ("ivfsq", "ivffs"):
        codes = "SQ8" if conf["type"] == "ivfsq" else f"PQ{conf['pq_m']}x4fs"
        return f"IVF-{codes} ({conf['cell_size']}/cell), nprobe {conf['nprobe']}, x{conf['refine']}"
    return f"IVF-PQ{conf['pq_m']}x{conf['pq_bits']}, nprobe {conf['nprobe']}"


def frame_queries(scenes: Path, model, n: int, step: int = 8, seed: int = 0, frames: int | None = None) -> np.ndarray:
    """(n, F) unit features of grid patches over whole frames of the BOP scene folders in ``scenes``
    (every patch with depth, objects and background alike; the first ``frames`` frames, None: all),
    drawn at random with a fixed seed."""
    feats = []
    for s in sorted(p for p in scenes.iterdir() if (p / "scene_camera.json").is_file()):
        sc = BopScene(s)
        for im in sc.image_ids():
            if frames is not None and len(feats) == frames:
                break
            f = sc.frame(im)
            p, _ = extract_patches(f["rgb"], f["depth"], f["K"], grid_centres(f["depth"], step))
            feats.append(model.encode(p, unit=True))
    q = np.concatenate(feats)
    return np.ascontiguousarray(q[np.random.default_rng(seed).permutation(len(q))[:n]], np.float32)


def entry_geometry(cb: Codebook) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) model-frame surface point of every entry (mm) and (N, 3) unit direction from the model
    origin to its view's camera, from the stored votes: X = c - R^T o, camera = c - R^T (p + o)."""
    a = cb.arrays
    R = matrix_from_quat(a["quaternions"])
    centre = np.zeros((len(cb), 3))
    for o, (lo, hi) in cb.ranges.items():
        centre[lo:hi] = cb.manifest["objects"][str(o)]["centre"]
    off, pts = np.asarray(a["offsets"], np.float64), np.asarray(a["points"], np.float64)
    X = centre - np.einsum("nji,nj->ni", R, off)
    cam = centre - np.einsum("nji,nj->ni", R, pts + off)
    return X, cam / np.linalg.norm(cam, axis=1, keepdims=True)


def recall_at_3(cb: Codebook, q: np.ndarray, got, exact) -> tuple[float, float]:
    """recall@3 of ``got`` against ``exact`` (Hits of queries q (Q, F)): the share of the exact
    three ids found, and ann-benchmarks' distance recall (a returned entry counts when its true
    distance is within 1e-3 of the exact third neighbour's, so equally near entries count)."""
    ids = np.mean([len(set(g) & set(e)) / 3 for g, e in zip(got.entry_ids, exact.entry_ids)])
    x = np.asarray(cb.arrays["features"], np.float32)[np.where(got.entry_ids >= 0, got.entry_ids, 0)]
    d = cbindex.unit_distance(np.einsum("qf,qkf->qk", q, x))
    d[got.entry_ids < 0] = np.inf
    return float(ids), float(np.mean(d <= exact.distances[:, 2:3] + 1e-3))


def retrieval(cb: Codebook, queries: dict, model) -> dict:
    """Success rates (k=1, k=3) per object (``objects=``) and across all objects (joint index)."""
    X, D = entry_geometry(cb)
    n = 0
    own, joint = np.zeros(2), np.zeros(2)
    for oid, q in sorted(queries.items()):
        if oid not in cb.ranges:
            continue
        f = model.encode(q["P"], unit=True)
        for acc, objs in ((own, [oid]), (joint, None)):
            h = cb.search(f, 3, objects=objs)
            right = (h.obj_ids == oid) & hits(q["X"], q["D"], X, D, np.where(h.entry_ids >= 0, h.entry_ids, 0))
            acc += [right[:, :1].any(1).sum(), right.any(1).sum()]
        n += len(f)
    return {"queries": n, "own": 100 * own / n, "joint": 100 * joint / n}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(ROOT / "out" / "data"))
    ap.add_argument("--work", default=str(ROOT / "benchmarks" / "out" / "codebook"))
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--reuse", action="store_true", help="keep what an earlier run built (timings are then its)")
    ap.add_argument("--steps", type=int, nargs="+", default=[4, 6, 8, 12, 16])
    ap.add_argument("--queries", type=int, default=5000)
    ap.add_argument("--parts", nargs="+", choices=["build", "search", "retrieval"], default=["build", "search", "retrieval"],
                    help="which parts to run; without build the codebooks of an earlier run are used")
    a = ap.parse_args()
    import faiss
    import torch
    torch.set_num_threads(2)
    faiss.omp_set_num_threads(2)
    data, work = Path(a.data), Path(a.work)
    if not (data / "test" / "test").is_dir():
        sys.exit(f"codebook benchmark: no test scenes in {data / 'test' / 'test'}; run scripts/make_training_data.sh")
    if work.exists() and not a.reuse and "build" in a.parts:
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    print(f"machine: {describe()}")
    mesh = models()

    views = {i: work / "cb14" / "views" / f"obj_{i:06d}" for i in mesh}
    if "build" not in a.parts and not (work / "cb14" / "manifest.json").is_file():
        sys.exit(f"codebook benchmark: no codebook {work / 'cb14'}; run with --parts build first")
    if "build" in a.parts:   # 1. build times -------------------------------------------------------------
        print("\n## build (14 objects, 162 views each, step 8, CAE-128 unit features, flat index)")
        runs = {"render + encode, local, 1 worker x 2 threads": ({"inputs": "models", "workers": 1}, mesh, work / "cb14")}
        b = {}
        b["models"] = timed_build(*runs["render + encode, local, 1 worker x 2 threads"])
        b["w1"] = timed_build({"workers": 1}, views, work / "cb14_w1")
        b["w2"] = timed_build({"workers": 2}, views, work / "cb14_w2")
        if not a.no_ray:
            b["ray"] = timed_build({"executor": "ray"}, views, work / "cb14_ray")
        print(f"{'obj':>4s} {'views':>5s} {'entries':>8s} {'MB':>6s} | render+encode (1 worker): {'render':>6s} "
              f"{'cut':>5s} {'enc':>5s} {'total':>6s} | encode only: {'1 w':>5s} {'2 w':>5s}" + ("" if a.no_ray else f" {'ray':>5s}"))
        m = json.loads((work / "cb14" / "manifest.json").read_text())
        per_bytes = {int(o): sum(s["bytes"] for s in m["shards"] if int(s["obj_id"]) == int(o)) for o in m["objects"]}
        for oid in sorted(mesh):
            r = b["models"]["objects"][oid]
            row = (f"{oid:4d} {r['views']:5d} {r['entries']:8d} {per_bytes[oid] / 1e6:6.2f} | {'':26s}{r['render']:6.1f} "
                   f"{r['read_cut']:5.1f} {r['encode']:5.1f} {r['total']:6.1f} | {'':13s}"
                   f"{b['w1']['objects'][oid]['total']:5.1f} {b['w2']['objects'][oid]['total']:5.1f}")
            if "ray" in b:
                row += f" {b['ray']['objects'][oid]['total']:5.1f}"
            print(row)
        print("wall time of the whole build: " + ", ".join(
            f"{k} {v['wall']:.1f} s" for k, v in (("render + encode, 1 worker", b["models"]), ("encode only, 1 worker", b["w1"]),
                                                   ("2 workers", b["w2"]), ("Ray", b.get("ray"))) if v))
        total_entries = sum(o["entries"] for o in m["objects"].values())
        print(f"entries: {total_entries} in 14 objects; shards {sum(per_bytes.values()) / 1e6:.1f} MB; bytes/entry "
              f"{bytes_per_entry(128)} (float32 features), {bytes_per_entry(128, 'float16')} (float16)")

    # codebooks of 1, 8 and 14 objects ----------------------------------------------------------------
    books = {14: work / "cb14"}
    for n, keep in ((8, LMO), (1, (1,))):
        dst = work / f"cb{n}"
        if not dst.exists():
            shutil.copytree(work / "cb14", dst, ignore=shutil.ignore_patterns("views"))
            maintain.remove(dst, [o for o in mesh if o not in keep], log=io.StringIO())
        books[n] = dst

    # 3. search -----------------------------------------------------------------------------------------
    model = load_descriptor()
    q = frame_queries(data / "test" / "test", model, a.queries)
    if "search" in a.parts:
        search_part(q, books)
    if "retrieval" in a.parts:
        retrieval_part(a, data, work, model, views, q)


def search_part(q: np.ndarray, books: dict) -> None:
    """Exact and approximate indices over the codebooks ``books`` {1, 8, 14: folder}, queries q (Q, F)."""
    print(f"\n## search: {len(q)} queries (grid patches of the 16 test-scene frames), k = 3, 2 threads; times "
          f"best of 15 rounds taken in turn over the sizes; recall@3: ids / ann-benchmarks' distance recall")
    print(f"{'index':40s} " + " ".join(f"{f'{n} obj: build':>13s} {'ms':>7s} {'recall@3':>13s}" for n in (1, 8, 14)))
    opened = {n: Codebook.open(p, log=None) for n, p in books.items()}
    exact = {n: cb.search(q, 3) for n, cb in opened.items()}
    flat = {n: cb.index for n, cb in opened.items()}
    rows = {}
    for conf in [{"type": "flat"}] + CANDIDATES:
        conf = cbindex.check_conf(conf, 128)
        built, row = {}, {}
        for n, cb in opened.items():
            t0 = time.perf_counter()
            built[n] = cbindex.build(np.asarray(cb.arrays["features"], np.float32), conf) if conf["type"] != "flat" \
                else flat[n]
            row[n] = [time.perf_counter() - t0]
        times = interleaved_best({n: (lambda ix=ix: ix.search(q, 3)) for n, ix in built.items()})
        for n, cb in opened.items():
            cb.index = built[n]
            got = cb.search(q, 3)
            cb.index = flat[n]
            row[n] += [1000 * times[n], *recall_at_3(cb, q, got, exact[n])]
        rows[label(conf)] = (conf, row, built[8])
        print(f"{label(conf):40s} " + " ".join(f"{row[n][0]:11.1f} s {row[n][1]:7.1f} {row[n][2]:6.3f} / {row[n][3]:.3f}"
                                                for n in (1, 8, 14)), flush=True)
    fastest = min(((r[14][1], k) for k, (c, r, _) in rows.items() if c["type"] != "flat" and r[14][2] >= 0.95),
                  default=None)
    print(f"fastest at recall@3 >= 0.95 with 14 objects: {fastest[1] if fastest else 'none'}")
    for typ in ("ivfsq", "ivffs"):
        rec = label(dict(cbindex.DEFAULTS, type=typ))
        conf, r, ix8 = rows[rec]
        t45 = best_time(lambda: ix8.search(q[:4500], 3), 7)
        print(f"{rec} (codebook build --index {typ}): query time x{r[14][1] / r[1][1]:.2f} from 1 to 14 objects "
              f"(target < 1.5) at recall@3 {r[14][2]:.3f} with 14 (target >= 0.95); 4,500 queries against 8 "
              f"objects {1000 * t45:.1f} ms (target < 100)")
    del rows
    cb14 = opened[14]
    per = {}
    for oid in sorted(cb14.ranges):
        cb14.search(q[:10], 3, objects=[oid])   # builds the object's exact index once
        per[oid] = 1000 * best_time(lambda: cb14.search(q, 3, objects=[oid]))
    print(f"per-object search (objects=[id], exact over that object's entries, 14-object codebook), ms per "
          f"{len(q)} queries: " + ", ".join(f"{o}: {t:.0f}" for o, t in per.items()))



def retrieval_part(a, data: Path, work: Path, model, views: dict, q: np.ndarray) -> None:
    """4. Retrieval success through the API: float32 / float16 features, patch-centre steps."""
    queries: dict = {}
    for s in sorted((data / "test" / "test").iterdir()):
        for oid, qq in scene_side(s, 8).items():
            o = queries.setdefault(oid, {"P": [], "X": [], "D": []})
            for k in qq:
                o[k].append(qq[k])
    queries = {k: {kk: np.concatenate(vv) for kk, vv in v.items()} for k, v in queries.items()}
    lmo_views = {i: views[i] for i in LMO}
    print(f"\n## retrieval success through Codebook.search (8 LM-O objects; success = right object, within "
          f"{DIST_MM:g} mm and {ANGLE_DEG:g} deg), k=1 / k=3")
    print(f"{'codebook':32s} {'entries':>8s} {'MB':>7s} {'build s':>8s} {'own object (objects=)':>22s} "
          f"{'all 8 objects (joint)':>22s} {'exact ms/4500 q':>16s}")
    variants = [(f"step {s}, float32", {"step": s}) for s in a.steps] + [
        ("step 8, float16", {"step": 8, "feature_dtype": "float16"})]
    for name, conf in variants:
        out = work / f"cb8_{name.replace(', ', '_').replace(' ', '')}"
        if out.exists() and not a.reuse:
            shutil.rmtree(out)   # built afresh, so that its build time is a build's
        t0 = time.perf_counter()
        build.main(dict(conf, workers=2), lmo_views, out, log=io.StringIO())
        t_build = time.perf_counter() - t0
        cb = Codebook.open(out, log=None)
        r = retrieval(cb, queries, model)
        t45 = best_time(lambda: cb.search(q[:4500], 3))
        mb = sum(s["bytes"] for s in cb.manifest["shards"]) / 1e6
        print(f"{name:32s} {len(cb):8d} {mb:7.1f} {t_build:8.1f} {r['own'][0]:13.1f} / {r['own'][1]:4.1f} % "
              f"{r['joint'][0]:13.1f} / {r['joint'][1]:4.1f} % {1000 * t45:16.0f}")
    print(f"({r['queries']} scene patches on the 8 objects; compare the own-object column with benchmarks/retrieval.py "
          f"--scenes {data / 'test' / 'test'} for the same weights: each object's own views, step 8, unit features)")


if __name__ == "__main__":
    main()
