"""Retrieval quality of the descriptors, the figure that matters downstream.

    python benchmarks/retrieval.py [--weights out/weights] [--data out/data] [--view-step 8]
        [--scenes DATASET_OR_SCENE] [--views VIEWS_DIR] [--dims 128 ...] [--model NAME=WEIGHTS ...]

``--per-object``: the k=1 rate of each object too. ``--scenes``: the query scenes, any BOP dataset or scene with depth, masks and object coordinates
(``xyz/``: generated scenes, and the semi-real ones of ``gen semireal``); default
``<data>/test/test`` (generated scenes 90-91). ``--views``: the codebook side's view folders
(``obj_<id:06d>``, any view plan, e.g. with in-plane rotations; default ``<data>/views``). ``--dims``: only these feature sizes. ``--model NAME=WEIGHTS``: also measure this weights file
(repeatable; ``default`` for the shipped CAE-128), printed as a row of its own.

For patches of generated test scenes (sensor model on, scenes 90-91 that the training never saw)
centred on an annotated object, search the patches of that object's rendered views
(out/data/views/obj_*, 162 views, clean) exactly (faiss IndexFlatL2, k = 1 and 3) and count how
often a neighbour lies within 10 mm of the same surface point (object coordinates) and was seen
from within 30 degrees of the same viewpoint (direction from the model origin to the camera, in the
model frame). Prints the rates for PCA, AE and CAE at F = 32 .. 256 over the 8 LM-O meshes, and
the rate of a random neighbour (chance), twice: with the raw features (the paper's L2 matching)
and with ``encode(..., unit=True)`` features: centred on the mean feature of the model's
training pool (stored in its weights) and scaled to unit length, a normalisation the codebook may
adopt; it changes the ranking, so both are shown.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._descriptors import ARCHS, DATA, DIMS, WEIGHTS, available  # noqa: E402
from benchmarks._machine import describe  # noqa: E402
from codebook.descriptors import load_descriptor  # noqa: E402
from codebook.patches import extract_patches, foreground_centres, grid_centres  # noqa: E402
from gen.formats.bopscene import BopScene, find_scenes  # noqa: E402
from gen.formats.bopwrite import read_xyz  # noqa: E402
from gen.errors import PatchvoteError  # noqa: E402
from gen.formats.viewfile import read_view, read_views_index  # noqa: E402

DIST_MM, ANGLE_DEG = 10.0, 30.0


def view_side(folder: Path, step: int, index: dict | None = None):
    """Codebook side: patches (N, 4, 32, 32), xyz (N, 3) mm, directions (N, 3) of one object's views
    (``index``: its views.json as read by ``read_views_index``, read here when None)."""
    index = read_views_index(folder) if index is None else index
    K = np.asarray(index["K"])
    P, X, D = [], [], []
    for v in index["views"]:
        r = read_view(folder / v["file"])
        c = foreground_centres(r["mask"], step)
        p, kept = extract_patches(r["rgb"], r["depth"], K, c)
        c = c[kept]
        R, t = np.asarray(v["R"]).reshape(3, 3), np.asarray(v["t"])
        d = -R.T @ t
        P.append(p)
        X.append(r["xyz"][c[:, 1], c[:, 0]])
        D.append(np.repeat((d / np.linalg.norm(d))[None], len(c), 0))
    return np.concatenate(P), np.concatenate(X), np.concatenate(D)


def scene_side(scene: Path, step: int, images=None) -> dict:
    """Queries per object id: patches, xyz (GT surface point, mm), directions (model frame), of
    the scene's frames (``images``: only these ids)."""
    sc = BopScene(scene)
    out: dict = {}
    for im, lst in sc.gt.items():
        if images is not None and im not in images:
            continue
        f = sc.frame(im)
        rgb, depth = f["rgb"], f["depth"]
        xyz, inst = read_xyz(scene / "xyz" / f"{im:06d}.exr")
        c = grid_centres(depth, step)
        p, kept = extract_patches(rgb, depth, f["K"], c)
        c = c[kept]
        lab = inst[c[:, 1], c[:, 0]].astype(int)
        for j, e in enumerate(lst):
            m = (lab == j + 1) & np.isfinite(xyz[c[:, 1], c[:, 0]]).all(1)
            if not m.any():
                continue
            d = -e["R"].T @ e["t"]
            o = out.setdefault(e["obj_id"], {"P": [], "X": [], "D": []})
            o["P"].append(p[m])
            o["X"].append(xyz[c[m, 1], c[m, 0]])
            o["D"].append(np.repeat((d / np.linalg.norm(d))[None], int(m.sum()), 0))
    return {k: {kk: np.concatenate(vv) for kk, vv in v.items()} for k, v in out.items()}


NORMS = {"raw": "raw (L2 distance of the encoder's output, as the paper matches)",
         "unit": "encode(..., unit=True): centred on the training pool's mean feature, unit length "
                 "(L2 = cosine distance)"}


def hits(qX, qD, cX, cD, idx) -> np.ndarray:
    """(Nq, k) bool: neighbour within DIST_MM of the surface point and ANGLE_DEG of the viewpoint."""
    near = np.linalg.norm(cX[idx] - qX[:, None], axis=2) < DIST_MM
    ang = np.degrees(np.arccos(np.clip((cD[idx] * qD[:, None]).sum(2), -1, 1))) < ANGLE_DEG
    return near & ang


def main():
    import faiss

    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default=str(WEIGHTS))
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--view-step", type=int, default=8)
    ap.add_argument("--scene-step", type=int, default=8)
    ap.add_argument("--scenes", help="BOP dataset or scene folder of the queries (default <data>/test/test)")
    ap.add_argument("--views", help="folder of the obj_<id:06d> view folders (default <data>/views)")
    ap.add_argument("--dims", type=int, nargs="+", default=list(DIMS), help="feature sizes to measure")
    ap.add_argument("--model", action="append", default=[], metavar="NAME=WEIGHTS",
                    help="also measure this weights file ('default' = the shipped CAE-128); repeatable")
    ap.add_argument("--per-object", action="store_true", help="also the k=1 rate of each object (unit features)")
    a = ap.parse_args()
    torch.set_num_threads(2)
    faiss.omp_set_num_threads(2)
    data = Path(a.data)
    models = {k: load_descriptor(p) for k, p in available(Path(a.weights)).items() if k[1] in a.dims}
    for spec in a.model:
        name, sep, path = spec.partition("=")
        if not sep or not name:
            ap.error(f"--model {spec!r}: expected NAME=WEIGHTS, e.g. mine=out/cae128/descriptor.safetensors")
        m = load_descriptor(None if path == "default" else path)
        models[(name, m.feature_dim)] = m
    extra = sorted({k[0] for k in models if k[0] not in ARCHS})
    t0 = time.time()
    queries: dict = {}
    scenes = find_scenes(a.scenes or data / "test" / "test")
    if not scenes:
        sys.exit(f"benchmarks/retrieval.py: no BOP scene at or below {a.scenes or data / 'test' / 'test'}")
    for s in scenes:
        for oid, q in scene_side(s, a.scene_step).items():
            o = queries.setdefault(oid, {"P": [], "X": [], "D": []})
            for k in q:
                o[k].append(q[k])
    queries = {k: {kk: np.concatenate(vv) for kk, vv in v.items()} for k, v in queries.items()}
    counts = {(key, norm): np.zeros(2) for key in models for norm in NORMS}
    per: dict = {}  # (key, norm) -> {obj_id: (k=1 hits, queries)}
    chance, total, books, nviews = 0.0, 0, 0, set()
    views = Path(a.views) if a.views else data / "views"
    rng = np.random.default_rng(0)
    for oid, q in sorted(queries.items()):
        vi = read_views_index(views / f"obj_{oid:06d}")
        cP, cX, cD = view_side(views / f"obj_{oid:06d}", a.view_step, vi)
        nviews.add(len(vi["views"]))
        books += len(cP)
        total += len(q["P"])
        chance += hits(q["X"], q["D"], cX, cD, rng.integers(0, len(cP), (len(q["P"]), 1))).any(1).sum()
        for key, model in models.items():
            fc, fq = model.encode(cP), model.encode(q["P"])
            for norm in NORMS:
                index = faiss.IndexFlatL2(key[1])
                index.add(fc if norm == "raw" else model.normalise(fc))
                _, idx = index.search(fq if norm == "raw" else model.normalise(fq), 3)
                h = hits(q["X"], q["D"], cX, cD, idx)
                counts[(key, norm)] += [h[:, :1].any(1).sum(), h.any(1).sum()]
                per.setdefault((key, norm), {})[oid] = (int(h[:, :1].any(1).sum()), len(h))
        del cP
    print(f"machine: {describe()}")
    print(f"queries: {total} scene patches on {len(queries)} objects (scenes {[str(s) for s in scenes]}, "
          f"sensor model on); codebook: {books} view patches ({'/'.join(map(str, sorted(nviews)))} views/object "
          f"in {views}, step {a.view_step}); {time.time() - t0:.0f} s")
    print(f"success = a neighbour within {DIST_MM:g} mm of the same surface point, seen from within {ANGLE_DEG:g} deg; "
          f"chance (random neighbour) {100 * chance / total:.2f} %")
    for norm in NORMS:
        print(f"\nfeatures: {NORMS[norm]}")
        print(f"{'k=1 / k=3':10s}" + "".join(f"{'F=' + str(f):>16s}" for f in a.dims))
        for arch in ARCHS + tuple(extra):
            if arch in extra and not any(k[0] == arch and k[1] in a.dims for k in models):
                continue
            row = f"{arch.upper() if arch in ARCHS else arch:10s}"
            for f in a.dims:
                c = counts.get(((arch, f), norm))
                row += f"{'-':>16s}" if c is None else f"{100 * c[0] / total:>8.1f} /{100 * c[1] / total:5.1f}%"
            print(row)
    if a.per_object:
        print("\nk=1 per object, unit features (queries in brackets)")
        for key in sorted({k for k, n in per if n == "unit"}):
            row = per[(key, "unit")]
            print(f"{key[0]}-{key[1]:<6d}" + "  ".join(f"{o}: {100 * h / max(n, 1):.1f} ({n})" for o, (h, n) in sorted(row.items())))


if __name__ == "__main__":
    try:
        main()
    except PatchvoteError as exc:   # a missing or malformed input: one line naming it, not a traceback
        sys.exit(f"retrieval: {exc}")
