"""Exact re-ranking of an approximate index's candidates with the shards' own features.

The fixed-cell index types (``ivfsq``, ``ivffs``: :mod:`codebook.index`) scan compressed codes, so
their inner products are approximate; the vote threshold and the vote weights need exact ones. Their
``refine`` x k best candidates are therefore scored again with the exact features. Those are read
where they lie, in the memory-mapped shards (:mod:`codebook.entrystore`), so the index holds only
its codes and ids (72 bytes an entry for ``ivffs``) and no second float32 copy of the features
(indices built before kept one, faiss's ``IndexRefineFlat``; they still open and search as before).

The inner products are computed in float32 by a compiled kernel, one query-candidate pair at a
time, split over the threads faiss is allowed (``faiss.omp_get_max_threads``); they equal numpy's
``q @ x`` to float32 round-off (the summation order differs), so entries exactly as near as each
other may come in another order than faiss's own re-ranking gives.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from .entrystore import Entries

EMPTY = np.float32(-np.finfo(np.float32).max)   # faiss's inner product of an empty slot (id -1)
SPLIT_ROWS = 16_384                             # pairs below this are scored on one thread


@numba.njit(cache=True, nogil=True, fastmath=True)
def _dots(feats, rows, qrows, q, out, at):
    """out[at[i]] = <feats[rows[i]], q[qrows[i]]> for every i: feats (n, F) float32, q (Q, F) float32."""
    F = q.shape[1]
    for i in range(len(rows)):
        r, j = rows[i], qrows[i]
        acc = np.float32(0.0)
        for f in range(F):
            acc += feats[r, f] * q[j, f]
        out[at[i]] = acc


def inner_products(entries: Entries, q: np.ndarray, ids: np.ndarray, threads: int = 1) -> np.ndarray:
    """(Q, n) float32: the exact inner product of query q[i] (Q, F) float32 with entry ids[i, j]
    (Q, n) int64, :data:`EMPTY` where ids[i, j] < 0."""
    Q, n = ids.shape
    ok = ids >= 0
    out = np.full(Q * n, EMPTY, np.float32)
    qrows_all = np.repeat(np.arange(Q, dtype=np.int64), n)
    where = np.flatnonzero(ok.ravel())
    jobs = []
    for p, at, local in entries.groups(ids.ravel()[where]):
        pos = where[at]
        feats = entries.parts[p]["features"]
        if feats.dtype != np.float32:   # float16 shards: gathered and widened, scored by numpy
            x = np.asarray(feats[local], np.float32)
            out[pos] = np.einsum("if,if->i", x, q[qrows_all[pos]])
            continue
        feats = np.asarray(feats)   # the memory map as a plain array view: no copy
        pieces = max(1, min(int(threads), len(pos) // SPLIT_ROWS))
        for part in np.array_split(np.arange(len(pos)), pieces):
            jobs.append((feats, np.ascontiguousarray(local[part]), np.ascontiguousarray(qrows_all[pos[part]]),
                         np.ascontiguousarray(pos[part])))
    if len(jobs) > 1 and threads > 1:
        with ThreadPoolExecutor(min(int(threads), len(jobs))) as pool:
            list(pool.map(lambda j: _dots(j[0], j[1], j[2], q, out, j[3]), jobs))
    else:
        for j in jobs:
            _dots(j[0], j[1], j[2], q, out, j[3])
    return out.reshape(Q, n)


class Reranked:
    """An inverted-list faiss index ``base`` whose ``k_factor`` x k best candidates are re-ranked
    exactly with ``entries``' features: ``search(q, k, params=None) -> (ip, ids)`` as faiss's
    (Q, k) float32 inner products, nearest first, and (Q, k) int64 ids, -1 and :data:`EMPTY` padded."""

    def __init__(self, base, entries: Entries, k_factor: float):
        self.base, self.entries, self.k_factor = base, entries, float(k_factor)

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
        ip = inner_products(self.entries, q, ids, faiss.omp_get_max_threads())
        order = np.argsort(-ip, axis=1, kind="stable")[:, :k]
        return np.take_along_axis(ip, order, 1), np.take_along_axis(ids, order, 1)
