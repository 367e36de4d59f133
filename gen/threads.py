"""Work split over a few threads: the compiled kernels (:mod:`gen.zbuffer`, :mod:`detect.icp_steps`)
release the GIL, so a frame's hypotheses drawn or aligned in two halves take both cores of a
2-core machine while torch and faiss, which have their own threads, wait. The split never changes
a result: each part is independent (an image, a hypothesis) and the parts are joined in order."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np


def split(weights, parts: int) -> list[tuple[int, int]]:
    """Contiguous ranges [(start, end), ...] of the items of ``weights`` (n,) float >= 0 (the work
    of each), at most ``parts`` of them and none empty, each about an equal share of the total.
    n = 0 gives []."""
    w = np.asarray(weights, np.float64)
    n = len(w)
    parts = max(1, min(int(parts), n))
    if n == 0:
        return []
    cut = np.searchsorted(np.cumsum(w), w.sum() * np.arange(1, parts) / parts, side="right")
    edges = np.unique(np.clip(np.r_[0, cut, n], 0, n))
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def run(fn, ranges: list[tuple[int, int]]) -> list:
    """[fn(start, end) for each range], the ranges on threads of their own where there are several."""
    if len(ranges) <= 1:
        return [fn(a, b) for a, b in ranges]
    with ThreadPoolExecutor(max_workers=len(ranges)) as pool:
        return list(pool.map(lambda r: fn(*r), ranges))
