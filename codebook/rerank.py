"""Exact re-ranking of an approximate index's candidates with the shards' own features.

The fixed-cell index types (``ivfsq``, ``ivffs``: :mod:`codebook.index`) scan compressed codes, so
their inner products are approximate; the vote threshold and the vote weights need exact ones. Their
``refine`` x k best candidates are therefore scored again with the exact features. Those are read
where they lie, in the memory-mapped shards (:mod:`codebook.entrystore`), so the index holds only
its codes and ids (72 bytes an entry for ``ivffs``) and no second float32 copy of the features
(indices built before kept one, faiss's ``IndexRefineFlat``; they still open and search as before).

The inner products are computed in float32 by a compiled kernel (:func:`_rerank_rows`; float16
shards by numpy), the queries split over the threads faiss is allowed (``faiss.omp_get_max_threads``);
they equal numpy's ``q @ x`` to float32 round-off (the summation order differs), so entries exactly
as near as each other may come in another order than faiss's own re-ranking gives. Reading rows of
memory-mapped files costs more than of the index's own copy (small pages): on the 8 LM-O objects a
frame's search took 25.9 ms against 22.7 (``benchmarks/report/scale.md``).
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from .entrystore import Entries

EMPTY = np.float32(-np.finfo(np.float32).max)   # faiss's inner product of an empty slot (id -1)


def inner_products(entries: Entries, q: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(Q, n) float32: the exact inner product of query q[i] (Q, F) float32 with entry ids[i, j]
    (Q, n) int64, :data:`EMPTY` where ids[i, j] < 0: the rows gathered part by part, widened to
    float32 and scored by numpy (the path of float16 shards, which the compiled kernel cannot read)."""
    Q, n = ids.shape
    out = np.full(Q * n, EMPTY, np.float32)
    qrows = np.repeat(np.arange(Q, dtype=np.int64), n)
    where = np.flatnonzero(ids.ravel() >= 0)
    for p, at, local in entries.groups(ids.ravel()[where]):
        pos = where[at]
        x = np.asarray(entries.parts[p]["features"][local], np.float32)
        out[pos] = np.einsum("if,if->i", x, q[qrows[pos]])
    return out.reshape(Q, n)


@numba.njit(cache=True, nogil=True, fastmath=True)
def _rerank_rows(parts, starts, q, ids, k, out_ip, out_ids, lo, hi):
    """For query rows lo..hi-1: the exact inner products of q[i] (F,) with its candidates ids[i]
    (n,) int64 (-1: none), read from ``parts`` (a typed list of (n_s, F) float32 arrays, part s
    holding rows starts[s]..starts[s + 1] - 1), and the k largest of them, largest first (of equal
    ones, the earlier candidate first), into out_ip[i] / out_ids[i] (EMPTY / -1 where fewer).
    The candidates are sorted by part first (a counting sort), so each part is fetched from the
    list once, not once a candidate."""
    n, F, S = ids.shape[1], q.shape[1], len(parts)
    m = (hi - lo) * n
    ip = np.full(m, EMPTY, np.float32)
    part = np.empty(m, np.int64)
    count = np.zeros(S + 1, np.int64)
    for c in range(m):
        r = ids[lo + c // n, c % n]
        if r < 0:
            part[c] = -1
            continue
        a, b = 0, S             # the part holding row r: starts[a] <= r < starts[a + 1]
        while b - a > 1:
            h = (a + b) // 2
            if starts[h] <= r:
                a = h
            else:
                b = h
        part[c] = a
        count[a + 1] += 1
    for s in range(S):
        count[s + 1] += count[s]
    order = np.empty(count[S], np.int64)
    fill = count[:S].copy()
    for c in range(m):
        if part[c] >= 0:
            order[fill[part[c]]] = c
            fill[part[c]] += 1
    for s in range(S):
        if count[s + 1] == count[s]:
            continue
        x = parts[s]
        first = starts[s]
        for o in range(count[s], count[s + 1]):
            c = order[o]
            i = lo + c // n
            row = ids[i, c % n] - first
            acc = np.float32(0.0)
            for f in range(F):
                acc += x[row, f] * q[i, f]
            ip[c] = acc
    for i in range(hi - lo):
        for t in range(k):
            best = -1
            for j in range(n):
                v = ip[i * n + j]
                if v > EMPTY and (best < 0 or v > ip[i * n + best]):
                    best = j
            if best < 0:
                out_ip[lo + i, t] = EMPTY
                out_ids[lo + i, t] = -1
            else:
                out_ip[lo + i, t] = ip[i * n + best]
                out_ids[lo + i, t] = ids[lo + i, best]
                ip[i * n + best] = EMPTY


class Reranked:
    """An inverted-list faiss index ``base`` whose ``k_factor`` x k best candidates are re-ranked
    exactly with ``entries``' features: ``search(q, k, params=None) -> (ip, ids)`` as faiss's
    (Q, k) float32 inner products, nearest first, and (Q, k) int64 ids, -1 and :data:`EMPTY` padded."""

    def __init__(self, base, entries: Entries, k_factor: float):
        self.base, self.entries, self.k_factor = base, entries, float(k_factor)
        self._parts = None   # the parts' features as a numba typed list, made at the first search

    @property
    def ntotal(self) -> int:
        return int(self.base.ntotal)

    @property
    def d(self) -> int:
        return int(self.base.d)

    def search(self, q: np.ndarray, k: int, params=None) -> tuple[np.ndarray, np.ndarray]:
        import faiss

        n = max(int(k), int(k * self.k_factor))
        _, ids = self.base.search(q, n, params=params) if params is not None else self.base.search(q, n)
        threads = faiss.omp_get_max_threads()
        feats = [p["features"] for p in self.entries.parts]
        if any(f.dtype != np.float32 for f in feats):   # float16 shards: numpy's path (numba has no float16)
            ip = inner_products(self.entries, q, ids)
            order = np.argsort(-ip, axis=1, kind="stable")[:, :k]
            return np.take_along_axis(ip, order, 1), np.take_along_axis(ids, order, 1)
        if self._parts is None:
            from numba.typed import List

            self._parts = List([np.asarray(f) for f in feats])
        q = np.ascontiguousarray(q, np.float32)
        ids = np.ascontiguousarray(ids, np.int64)
        out_ip = np.empty((len(q), int(k)), np.float32)
        out_ids = np.empty((len(q), int(k)), np.int64)
        cuts = np.linspace(0, len(q), max(1, min(int(threads), len(q) // 256)) + 1).astype(np.int64)
        run = lambda a, b: _rerank_rows(self._parts, self.entries.starts, q, ids, int(k), out_ip, out_ids, a, b)  # noqa: E731
        if len(cuts) > 2:
            with ThreadPoolExecutor(len(cuts) - 1) as pool:
                list(pool.map(run, cuts[:-1], cuts[1:]))
        else:
            run(0, len(q))
        return out_ip, out_ids
