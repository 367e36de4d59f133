"""The faiss index over all of a codebook's features: building, saving, loading.

Metric: inner product on unit features (``METRIC_INNER_PRODUCT``). For unit vectors the
squared Euclidean distance is ``2 - 2 * <a, b>``, so inner product and L2 rank neighbours the
same; inner product needs no norms, and every faiss index type below supports it. Searches
report the Euclidean distance ``sqrt(max(0, 2 - 2 <a, b>))`` in [0, 2], the distance the vote
threshold tau and the weight exp(-d) are defined on.

Types (``conf["type"]``) and their parameters (``DEFAULTS``):

* ``flat``: exact (``IndexFlatIP``), the default;
* ``ivf``: inverted lists (``IndexIVFFlat``), ``nlist`` cells (None = 4 sqrt(N)), ``nprobe`` searched;
* ``hnsw``: a graph (``IndexHNSWFlat``), ``M`` links, ``ef_construction``, ``ef_search``;
* ``ivfpq``: inverted lists with product-quantised codes (``IndexIVFPQ``), ``nlist``, ``nprobe``,
  ``pq_m`` sub-quantisers of ``pq_bits`` bits;
* ``ivfsq``: inverted lists of cells of a fixed size holding 8-bit scalar-quantised codes, whose
  ``refine`` x k best candidates are re-ranked by their exact inner products
  (``IndexRefineFlat`` over ``IndexIVFScalarQuantizer``): ``cell_size`` entries a cell (nlist =
  N / cell_size unless ``nlist`` is given), ``nprobe``, ``refine``. With cells of a fixed size
  and a fixed nprobe a query scans about nprobe x cell_size codes however large the codebook is,
  so the search time grows with the codebook mostly through the coarse quantizer (N / cell_size
  centroids); the codes are a quarter of the features' bytes, and the re-ranking makes the
  distances returned exact. The re-ranking reads the features from the memory-mapped shards
  (:mod:`codebook.rerank`): the index file holds the codes and ids only (before, it held a second
  float32 copy of the features; such files still load and re-rank with their copy);
* ``ivffs``: the same cells of a fixed size holding 4-bit product-quantised codes scanned with
  faiss's SIMD "fast scan" (``IndexIVFPQFastScan``, ``pq_m`` sub-quantisers of 4 bits: 64 bytes an
  entry for the default 128), re-ranked exactly like ``ivfsq`` (``refine`` default 8). Half the
  code bytes of ``ivfsq``, so its time grows least with the codebook; a little lower recall. The
  recommended approximate index (benchmarks/report/codebook.md).

* ``auto`` (the default): ``flat`` for a codebook of at most :data:`AUTO_FLAT_MAX` entries,
  ``ivffs`` above: exact where exact search is cheap, the fixed-cell index where it is not (a
  frame's 4,500 queries take about 45 ms against 5,947 entries either way, and exact search grows
  with the entries: about 150 ms at 20,000, 800 ms at 103,650; benchmarks/report/codebook.md).
  Resolved when the index is built: the manifest's index record holds the type built.

Where the fixed-cell types re-rank (``rerank``): ``shards`` (the default) reads the exact features
from the memory-mapped shards (:mod:`codebook.rerank`; about 72 bytes an entry in memory for
``ivffs``); ``copy`` keeps a float32 copy of them in the index (faiss's ``IndexRefineFlat``, 512
bytes an entry more), which re-ranks a little faster (8 LM-O objects: the detector's search and
voting 23-28 ms a frame against 31-36 from the shards, benchmarks/report/scale.md).

The coarse quantizer (``quantizer``): ``flat`` (exact search of the centroids), ``hnsw`` (a graph
of them, ``IndexHNSWFlat`` with ``M`` links and ``ef_construction``, searched with efSearch =
max(``ef_search``, 2 ``nprobe``)), or ``auto`` (the default): ``hnsw`` above
:data:`HNSW_QUANTIZER_FROM` cells. With exact centroids both the search of a query's cells and the
k-means training grow with the cells (training with their square); the graph makes both grow
about with their logarithm, for codebooks of hundreds of objects.

The inverted-list types train their coarse k-means on a random sample of at most ``nlist`` x
``train_per_cell`` entries (faiss's ``max_points_per_centroid``; faiss's own default is 256; 64 trains
4.6x faster on 1.34 M entries, and P / R on the eval split and the ``occlusion`` set moved by less
than 0.01: benchmarks/report/speed.md).

``nprobe``, ``refine`` and ``pq_m`` None mean the type's own default (:data:`TYPE_DEFAULTS`, else
:data:`FALLBACK`); a build's manifest keeps the configuration as given and records the resolved
values with its index. ``ivffs`` ignores ``pq_bits`` (fast scan is 4-bit). "Cells of a fixed
size" means nlist = N / cell_size: k-means cells hold that many entries on average, not exactly.

An index file is faiss's own binary serialisation (no code runs on load); the manifest
records its sha256 and the digest of the shards it was built from.
"""
from __future__ import annotations

import math

import numpy as np

from gen.errors import ConfError, FormatError
from gen.formats.fileio import atomic_write_bytes

TYPES = ("flat", "ivf", "hnsw", "ivfpq", "ivfsq", "ivffs")
CONF_TYPES = ("auto",) + TYPES    # what a build configuration may name
AUTO_FLAT_MAX = 20_000            # entries: 'auto' builds 'flat' up to this many, 'ivffs' above
DEFAULTS = {"type": "auto", "nlist": None, "nprobe": None, "M": 32, "ef_construction": 40, "ef_search": 64,
            "pq_m": None, "pq_bits": 8, "cell_size": 300, "refine": None, "seed": 1234, "train_per_cell": 64,
            "quantizer": "auto", "rerank": "shards"}
RERANKS = ("shards", "copy")   # fixed-cell types: re-rank from the memory-mapped shards, or from a copy in the index
QUANTIZERS = ("auto", "flat", "hnsw")
# cells above which 'auto' makes the coarse quantizer a graph (IndexHNSWFlat) instead of exact (IndexFlatIP):
# 16,384 cells of 300 entries are 4.9 M entries, about 30 LM-O-sized objects; below it exact search of the
# centroids is cheap (8 objects, 4,483 cells: no faster with a graph, benchmarks/report/speed.md)
HNSW_QUANTIZER_FROM = 16_384
# what the configuration leaves None, per type; ivfsq's and ivffs's: benchmarks/report/codebook.md
TYPE_DEFAULTS = {"nprobe": {"ivfsq": 12, "ivffs": 12}, "refine": {"ivffs": 8}, "pq_m": {"ivffs": 128}}
FALLBACK = {"nprobe": 32, "refine": 3, "pq_m": 16}
FIXED_CELLS = ("ivfsq", "ivffs")   # types whose nlist comes from cell_size
IVF_TYPES = ("ivf", "ivfpq") + FIXED_CELLS   # types with inverted lists and a coarse quantizer


def check_conf(conf: dict, feature_dim: int | None = None) -> dict:
    """The index configuration, DEFAULTS filled in and every None resolved to the type's default
    (:data:`TYPE_DEFAULTS`, else :data:`FALLBACK`), its values checked (ConfError naming the key);
    with ``feature_dim`` also that the PQ sub-quantisers (``ivfpq``, ``ivffs``) divide it."""
    c = dict(DEFAULTS, **conf)
    if c["type"] == "auto":   # checked as the type it may become that has the most settings; kept 'auto'
        check_conf(dict(c, type="ivffs"), feature_dim)
        return c
    if c["type"] not in TYPES:
        raise ConfError(f"index type {c['type']!r} is unknown; expected one of {list(CONF_TYPES)}")
    for k, per in TYPE_DEFAULTS.items():
        if c[k] is None:
            c[k] = per.get(c["type"], FALLBACK[k])
    if isinstance(c["train_per_cell"], bool) or not isinstance(c["train_per_cell"], int) or c["train_per_cell"] < 39:
        raise ConfError(f"index setting train_per_cell={c['train_per_cell']!r}: expected an integer >= 39 (faiss's "
                        f"k-means wants at least 39 training entries a cell)")
    for k in ("nprobe", "M", "ef_construction", "ef_search", "pq_m", "pq_bits", "cell_size", "refine"):
        if not _positive_int(c[k]):
            raise ConfError(f"index setting {k}={c[k]!r}: expected a positive integer")
    if c["rerank"] not in RERANKS:
        raise ConfError(f"index setting rerank={c['rerank']!r}: expected one of {list(RERANKS)}")
    if c["quantizer"] not in QUANTIZERS:
        raise ConfError(f"index setting quantizer={c['quantizer']!r}: expected one of {list(QUANTIZERS)}")
    if c["nlist"] is not None and not _positive_int(c["nlist"]):
        raise ConfError(f"index setting nlist={c['nlist']!r}: expected a positive integer or null (automatic)")
    if c["type"] in ("ivfpq", "ivffs") and feature_dim is not None and feature_dim % c["pq_m"]:
        raise ConfError(f"index setting pq_m={c['pq_m']}: must divide the feature dimension {feature_dim}")
    return c


def resolved(conf: dict, entries: int, feature_dim: int | None = None) -> dict:
    """:func:`check_conf` of ``conf`` with ``auto`` made the type it builds for a codebook of
    ``entries`` entries, and (inverted-list types) the coarse quantizer it builds (module docstring)."""
    c = dict(DEFAULTS, **conf)
    if c["type"] == "auto":
        c["type"] = "flat" if int(entries) <= AUTO_FLAT_MAX else "ivffs"
    c = check_conf(c, feature_dim)
    if c["type"] in IVF_TYPES:   # 'auto' made the quantizer it builds, so the index record says which
        c["quantizer"] = quantizer_kind(c, nlist_for(int(entries), c))
    return c


def _positive_int(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, int) and v >= 1


def quantizer_kind(conf: dict, nlist: int) -> str:
    """'flat' or 'hnsw': the coarse quantizer an inverted-list index of ``nlist`` cells gets."""
    q = conf.get("quantizer", "auto")
    return ("hnsw" if nlist > HNSW_QUANTIZER_FROM else "flat") if q == "auto" else q


def quantizer_ef(conf: dict) -> int:
    """efSearch of a graph quantizer: ``ef_search``, and at least twice the cells a query asks for
    (``nprobe``), so that the graph looks at more centroids than it must return."""
    return max(int(conf["ef_search"]), 2 * int(conf["nprobe"]))


def nlist_for(n: int, conf: dict) -> int:
    """Cells of an IVF index over n entries: conf's ``nlist``, or 4 sqrt(n) (``ivfsq``, ``ivffs``: n /
    ``cell_size``), at most n / 39 (faiss wants >= 39 training points a cell), at least 1."""
    if conf["nlist"]:
        want = conf["nlist"]
    elif conf["type"] in FIXED_CELLS:
        want = int(round(n / conf["cell_size"]))
    else:
        want = int(round(4 * math.sqrt(max(n, 1))))
    return max(1, min(want, n // 39 if n >= 39 else 1))


def build(features: np.ndarray, conf: dict, refine_copy: bool = True):
    """A faiss index over ``features`` (N, F) float32 unit rows, entry ids 0..N-1. For the
    fixed-cell types, ``refine_copy`` wraps it in faiss's ``IndexRefineFlat`` (which keeps its own
    float32 copy of the features to re-rank with); False returns the inverted-list index alone, to
    be re-ranked from the shards (:class:`codebook.rerank.Reranked`, what a codebook stores)."""
    import faiss

    x = np.ascontiguousarray(features, np.float32)
    n, d = x.shape
    c = resolved(conf, n, d)
    ip = faiss.METRIC_INNER_PRODUCT
    if c["type"] == "flat" or n == 0:
        index = faiss.IndexFlatIP(d)
    elif c["type"] == "hnsw":
        index = faiss.IndexHNSWFlat(d, c["M"], ip)
        index.hnsw.efConstruction = c["ef_construction"]
    else:
        nlist = nlist_for(n, c)
        graph = quantizer_kind(c, nlist) == "hnsw"
        if graph:   # centroids found through a graph; k-means assigns through one too (nlist x sample, not nlist^2)
            quantizer = faiss.IndexHNSWFlat(d, c["M"], ip)
            quantizer.hnsw.efConstruction = c["ef_construction"]
            quantizer.hnsw.efSearch = quantizer_ef(c)
        else:
            quantizer = faiss.IndexFlatIP(d)
        if c["type"] == "ivf":
            index = faiss.IndexIVFFlat(quantizer, d, nlist, ip)
        elif c["type"] == "ivfsq":
            index = faiss.IndexIVFScalarQuantizer(quantizer, d, nlist, faiss.ScalarQuantizer.QT_8bit, ip)
        elif c["type"] == "ivffs":
            index = faiss.IndexIVFPQFastScan(quantizer, d, nlist, c["pq_m"], 4, ip)
        else:
            index = faiss.IndexIVFPQ(quantizer, d, nlist, c["pq_m"], c["pq_bits"], ip)
        index.cp.seed = c["seed"]
        index.cp.max_points_per_centroid = c["train_per_cell"]   # the k-means sample: nlist x this entries
        index.train(x)   # faiss's Python wrapper keeps the quantizer alive with the index
        if c["type"] in FIXED_CELLS and refine_copy:
            index = faiss.IndexRefineFlat(index)   # the wrapper keeps the base index alive too
    if n:
        index.add(x)
    set_search_params(index, c)
    return index


def set_search_params(index, conf: dict) -> None:
    """Apply the search-time parameters (nprobe, ef_search, refine) of ``conf`` to a built or loaded index."""
    import faiss

    c = check_conf(conf)
    ivf = faiss.try_extract_index_ivf(index)
    if ivf is not None:
        ivf.nprobe = int(c["nprobe"])
        q = faiss.downcast_index(ivf.quantizer)
        if hasattr(q, "hnsw"):
            q.hnsw.efSearch = quantizer_ef(c)
    if hasattr(index, "hnsw"):
        index.hnsw.efSearch = int(c["ef_search"])
    if isinstance(index, faiss.IndexRefine):
        index.k_factor = float(c["refine"])


def save(index, path) -> tuple[int, str]:
    """Write the index atomically; returns (bytes, sha256)."""
    import hashlib

    import faiss

    data = faiss.serialize_index(index).tobytes()
    atomic_write_bytes(path, data)
    return len(data), hashlib.sha256(data).hexdigest()


def load(path, sha256: str, conf: dict):
    """Read an index file whose bytes must have checksum ``sha256`` (FormatError otherwise)."""
    import hashlib

    import faiss

    data = open(path, "rb").read()
    got = hashlib.sha256(data).hexdigest()
    if got != sha256:
        raise FormatError(f"{path}: checksum {got[:12]}... differs from the manifest's {sha256[:12]}...; "
                          f"rebuild the index with 'codebook build' on the same folder")
    try:   # faiss raises RuntimeError for a file it cannot parse, MemoryError when a size in it is huge
        index = faiss.deserialize_index(np.frombuffer(data, np.uint8))
    except (RuntimeError, MemoryError) as exc:
        raise FormatError(f"{path}: not a faiss index faiss can read ({str(exc).splitlines()[0][:200]}); rebuild "
                          f"the index with 'codebook build' on the same folder") from None
    set_search_params(index, conf)
    return index


def unit_distance(ip: np.ndarray) -> np.ndarray:
    """Euclidean distance of unit vectors from their inner product: sqrt(max(0, 2 - 2 ip)), float32."""
    return np.sqrt(np.maximum(0.0, 2.0 - 2.0 * np.asarray(ip, np.float32))).astype(np.float32)
