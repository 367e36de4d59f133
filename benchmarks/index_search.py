"""Codebook search across all objects: speed and quality of exact and approximate faiss indices.

    .venv/bin/python -m benchmarks.index_search [--weights codebook/weights/cae128.safetensors] [--data out/data]

A planning figure for the codebook and the detector: the view patches of the 8 LM-O objects
(out/data/views, 162 views each, step 8) are encoded with ``encode(..., unit=True)`` into one
index across all objects, as the detector will search it; the queries are the scene patches of
scenes 90-91 (sensor model on, never seen in training) centred on an annotated object, as in
``benchmarks/retrieval.py``. For each index the benchmark prints its build time, the search time
for 4,500 queries (about one 640x480 frame at step 8), k = 3, and how often a neighbour (k = 1 /
k = 3) is of the right object, and of the right object within 10 mm of the same surface point and
30 degrees of the same viewpoint; for approximate indices also the share of queries whose first
neighbour is the exact one (recall@1). With unit features, L2 order = inner-product order. Exact
search is timed twice: faiss's flat index and one torch matmul + topk per block of queries.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._descriptors import DATA  # noqa: E402
from benchmarks._machine import describe  # noqa: E402
from benchmarks.retrieval import hits, scene_side, view_side  # noqa: E402
from codebook.descriptors import load_descriptor  # noqa: E402

FRAME_QUERIES = 4_500


def indices(dim: int, n: int) -> list:
    """(name, factory) of the indices to compare: exact, HNSW, IVF (nlist ~ 4 sqrt(n))."""
    import faiss
    nlist = int(4 * np.sqrt(n))

    def hnsw(ef):
        def make():
            ix = faiss.IndexHNSWFlat(dim, 32, faiss.METRIC_INNER_PRODUCT)
            ix.hnsw.efSearch = ef
            return ix
        return make

    def ivf(nprobe):
        def make():
            ix = faiss.IndexIVFFlat(faiss.IndexFlatIP(dim), dim, nlist, faiss.METRIC_INNER_PRODUCT)
            ix.nprobe = nprobe
            return ix
        return make

    return [("exact (IndexFlatIP)", lambda: faiss.IndexFlatIP(dim)),
            ("exact (torch mm + topk)", TorchExact),
            ("HNSW32, efSearch 32", hnsw(32)), ("HNSW32, efSearch 128", hnsw(128)),
            (f"IVF{nlist}, nprobe 8", ivf(8)), (f"IVF{nlist}, nprobe 32", ivf(32))]


class TorchExact:
    """Exact inner-product search as one float32 matmul and topk per block of queries: the
    baseline to beat for faiss's flat index (same results up to ties)."""
    is_trained = True

    def __init__(self, block: int = 1024):
        self.block, self.base = block, None

    def add(self, x):
        self.base = torch.from_numpy(np.ascontiguousarray(x, np.float32))

    def search(self, q, k):
        out = [torch.topk(torch.from_numpy(q[i:i + self.block]) @ self.base.T, k, dim=1)
               for i in range(0, len(q), self.block)]
        return (torch.cat([o.values for o in out]).numpy(), torch.cat([o.indices for o in out]).numpy())


def main():
    import faiss

    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default=None, help="descriptor weights (default: the shipped CAE-128)")
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    faiss.omp_set_num_threads(a.threads)
    data = Path(a.data)
    model = load_descriptor(a.weights)
    t0 = time.time()
    cF, cX, cD, cO = [], [], [], []
    for folder in sorted((data / "views").glob("obj_*")):
        P, X, D = view_side(folder, 8)
        cF.append(model.encode(P, unit=True))
        cX.append(X)
        cD.append(D)
        cO.append(np.full(len(P), int(folder.name[4:])))
    cF, cX, cD, cO = (np.concatenate(v) for v in (cF, cX, cD, cO))
    qF, qX, qD, qO = [], [], [], []
    for s in sorted((data / "test" / "test").iterdir()):
        for oid, q in scene_side(s, 8).items():
            qF.append(model.encode(q["P"], unit=True))
            qX.append(q["X"])
            qD.append(q["D"])
            qO.append(np.full(len(q["P"]), oid))
    qF, qX, qD, qO = (np.concatenate(v) for v in (qF, qX, qD, qO))
    print(f"machine: {describe()}; faiss {faiss.__version__}, {a.threads} threads")
    print(f"codebook: {len(cF)} view patches of {len(np.unique(cO))} objects, F = {cF.shape[1]} "
          f"(unit features); queries: {len(qF)} scene patches; encoding {time.time() - t0:.0f} s")
    print(f"{'index':<24}{'build s':>8}{'ms/4,500 q':>12}{'right object k=1/3':>20}"
          f"{'right surface k=1/3':>21}{'recall@1':>10}")
    exact = None
    for name, make in indices(cF.shape[1], len(cF)):
        ix = make()
        t = time.perf_counter()
        if not ix.is_trained:
            ix.train(cF)
        ix.add(cF)
        build = time.perf_counter() - t
        ix.search(qF[:100], 3)  # warm
        best = float("inf")
        for _ in range(3):
            t = time.perf_counter()
            _, idx = ix.search(qF, 3)
            best = min(best, time.perf_counter() - t)
        ok_obj = cO[idx] == qO[:, None]
        ok = hits(qX, qD, cX, cD, idx) & ok_obj
        exact = idx[:, 0] if exact is None else exact
        rec = 100 * np.mean(idx[:, 0] == exact)
        print(f"{name:<24}{build:>8.2f}{1e3 * best * FRAME_QUERIES / len(qF):>12.1f}"
              f"{100 * ok_obj[:, 0].mean():>11.1f} /{100 * ok_obj.any(1).mean():5.1f}%"
              f"{100 * ok[:, 0].mean():>12.1f} /{100 * ok.any(1).mean():5.1f}%{rec:>9.1f}%")


if __name__ == "__main__":
    main()
