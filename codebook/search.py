"""Opening a codebook and searching it: the API the detector uses.

    cb = Codebook.open("out/codebook")
    hits = cb.search(features, k=3)               # (Q, F) float32 unit features -> Hits
    hits = cb.search(features, k=3, objects=[5])  # only object 5's entries (LineMOD protocol)
    hits = cb.search(features, k=3, distinct=3)   # k neighbours cut from k different view patches

Opening checks the manifest (its structure, ranges and own digest), every shard's size, header
object id and entry count against its record, and (``verify=True``, the default) every shard's
sha256 and values: a corrupt, truncated, swapped or foreign shard is named and never searched.
The index's checksum, dimension, size and shard digest are checked; an index built from other
shard records is rebuilt in memory (and ``codebook build`` rewrites it). Searching all objects uses
the joint index (exact or approximate, :mod:`codebook.index`); ``objects=`` searches exactly
in those objects' entries alone, without scanning the others.

A codebook with in-plane angles holds every view patch several times, turned (``codebook.entries``);
a scene patch's nearest entries are then often one view patch at neighbouring angles, whose votes
differ by the angle step and split one pose mode into several. ``distinct=m`` searches the
``k * m`` nearest entries and keeps the first ``k`` of distinct view patches (object, view and
pixel): an entry whose view patch a nearer entry already gave is dropped.

Conventions: distances are Euclidean distances of unit features, in [0, 2]; votes are in the
codebook view's camera frame, mm (see :mod:`codebook.shard`).
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gen.conventions import check_shape
from gen.errors import FormatError, InputError

from . import index as cbindex
from . import manifest as mf
from . import memory
from .entrystore import Entries
from .rerank import Reranked

UNIT_TOLERANCE = 1e-3  # a query's norm may differ from 1 by this much (float32 round-off, float16 features)


class Hits(NamedTuple):
    """Neighbours of Q query features, k each, nearest first; where fewer than k entries exist,
    entry_ids are -1, distances inf and the other fields zero.

    distances: (Q, k) float32, Euclidean distance of unit features, [0, 2].
    obj_ids: (Q, k) int32. entry_ids: (Q, k) int64 (rows over all shards, manifest order).
    offsets: (Q, k, 3) float32 mm, quaternions: (Q, k, 4) float32 (w, x, y, z), points: (Q, k, 3)
    float32 mm: the entries' local votes and patch centres, view camera frame.
    """
    distances: np.ndarray
    obj_ids: np.ndarray
    entry_ids: np.ndarray
    offsets: np.ndarray
    quaternions: np.ndarray
    points: np.ndarray


class Codebook:
    """A codebook folder opened for searching (see the module docstring)."""

    def __init__(self, folder: Path, manifest: dict, arrays, index, log=None):
        self.folder = folder
        self.manifest = manifest
        # name -> column over all shards, manifest order (codebook.entrystore): the shards' memory maps, or a
        # dict of whole arrays with an obj_ids column
        self.arrays = arrays if isinstance(arrays, Entries) else Entries.from_arrays(
            arrays, int(manifest["descriptor"]["feature_dim"]))
        try:
            self.ranges = self.arrays.ranges   # obj_id -> (first entry, end): each object's entries one run of rows
        except FormatError as exc:
            raise FormatError(f"{folder / mf.NAME}: {exc}") from None
        self.index = index
        self.log = log
        self._per_object: dict = {}

    @property
    def feature_dim(self) -> int:
        return int(self.manifest["descriptor"]["feature_dim"])

    @property
    def objects(self) -> list[int]:
        return sorted(int(k) for k in self.manifest["objects"])

    def __len__(self) -> int:
        return int(len(self.arrays["obj_ids"]))

    @classmethod
    def open(cls, folder, verify: bool = True, log=sys.stderr) -> "Codebook":
        """Open ``folder``. Always checks the chain of records cheaply: the manifest
        (:func:`codebook.manifest.read`: structure, ranges, records that agree, its own digest),
        each shard's size, header obj_id, entry count, F and dtype against its record, and the
        index's size, dimension and entry count. verify (the default) also checks every shard's
        sha256 and values (:func:`codebook.verify.shard_values`). FormatError naming the file at
        the first problem: one object's entries are never served as another's."""
        from .verify import check_shard, index_problems, load_index, stored_index

        folder = Path(folder)
        m = mf.read(folder)
        F = int(m["descriptor"]["feature_dim"])
        parts = [check_shard(folder, m, s, sha=verify, values=verify) for s in m["shards"]]
        entries = Entries(parts, [int(s["obj_id"]) for s in m["shards"]], F) if parts else Entries.from_arrays(
            dict(_empty_arrays(F), obj_ids=np.zeros(0, np.int32)), F)
        rec = stored_index(folder, m)
        conf = dict(cbindex.DEFAULTS, **m["config"]["index"])
        memory.check_fits(f"codebook {folder}", memory.open_bytes(folder, m),
                          "open it on a machine with more memory, or build it with a smaller index (its index "
                          "settings: docs/codebook.md)")
        if rec is not None:
            index = load_index(folder, rec)
            problems = index_problems(folder / rec["file"], index, F, len(entries))
            if problems:
                raise FormatError(problems[0])
            conf = dict(conf, **rec["params"])
        else:
            if log is not None and len(entries):   # an empty codebook has nothing to index
                print(f"codebook: {folder}: the index does not match the shards; rebuilding it in memory "
                      f"(run 'codebook build' on the folder to store it)", file=log)
            conf = cbindex.resolved(conf, len(entries), F)
            index = cbindex.build(np.asarray(entries["features"], np.float32), conf,
                                  refine_copy=conf["rerank"] == "copy")
        return cls(folder, m, entries, with_reranking(index, entries, conf), log)

    def search(self, features, k: int = 3, objects=None, distinct: int = 1) -> Hits:
        """The k nearest entries of each query. features: (Q, F) float32 unit features (as
        ``encode(..., unit=True)`` gives). objects: None (all objects, the joint index) or a list of
        object ids: a search over those objects' entries only, exact where the joint index is exact
        (or not an inverted-list index), else through the joint index restricted to their entries
        (faiss ID selectors: the index's own cells, nprobe and re-ranking; recall@3 against exact
        0.945-0.987 per object on the in-plane LM-O codebook, about 10x faster). distinct: 1 (every
        entry), or m > 1: the first k entries of distinct view patches among the k * m nearest (module
        docstring); fewer than k are padded as Hits says. Returns :class:`Hits`."""
        q = np.ascontiguousarray(check_shape("features", features, (None, self.feature_dim), np.float32))
        norms = np.linalg.norm(q, axis=1)
        bad = ~(np.abs(norms - 1) <= UNIT_TOLERANCE)   # NaN rows too
        if bad.any():
            finite = norms[bad & np.isfinite(norms)]
            seen = f"norms {finite.min():.4g} to {finite.max():.4g}" if len(finite) else "all NaN or infinite"
            raise InputError(f"features: {int(bad.sum())} of {len(q)} rows are not unit vectors ({seen}); the "
                             f"codebook holds unit features: encode with descriptor.encode(patches, unit=True)")
        if not isinstance(k, (int, np.integer)) or k < 1:
            raise InputError(f"k={k!r}: expected a positive number of neighbours")
        if isinstance(distinct, bool) or not isinstance(distinct, (int, np.integer)) or distinct < 1:
            raise InputError(f"distinct={distinct!r}: expected a whole number >= 1 (1: every entry; m: the first k "
                             f"distinct view patches among the k * m nearest)")
        n = int(k) * int(distinct)
        if objects is None:
            ip, ids = self.index.search(q, n)
        else:
            ip, ids = self._search_objects(q, n, objects)
        if distinct > 1:
            ip, ids = self._distinct(ip, ids, int(k))
        return self._hits(ip, ids)

    def _distinct(self, ip: np.ndarray, ids: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(Q, k) of (Q, n) neighbours (nearest first): per row the first k entries whose view patch
        (object, view id, pixel) no nearer entry of the row has; the rest padded (-1, -FLT_MAX)."""
        ok = ids >= 0
        safe = np.where(ok, ids, 0)
        a = self.arrays
        g = a.gather(("obj_ids", "view_ids", "pixels"), safe)
        obj, view, px = g["obj_ids"], g["view_ids"], g["pixels"]
        dup = ~ok
        for j in range(1, ids.shape[1]):
            same = ((obj[:, :j] == obj[:, j:j + 1]) & (view[:, :j] == view[:, j:j + 1])
                    & (px[:, :j] == px[:, j:j + 1]).all(-1) & ok[:, :j])
            dup[:, j] |= same.any(1)
        order = np.argsort(dup, axis=1, kind="stable")[:, :k]     # kept ones first, nearest first
        keep = ~np.take_along_axis(dup, order, 1)
        ip = np.where(keep, np.take_along_axis(ip, order, 1), np.float32(-np.finfo(np.float32).max))
        return ip.astype(np.float32), np.where(keep, np.take_along_axis(ids, order, 1), -1)

    def check_objects(self, objects, name: str = "objects") -> list[int]:
        """The sorted distinct ids of ``objects`` (iterable of int); InputError, the ids called
        ``name``, when some are not in this codebook."""
        objs = sorted({int(o) for o in objects})
        unknown = [o for o in objs if o not in self.ranges]
        if unknown:
            raise InputError(f"{name} {unknown} are not in codebook {self.folder} (it holds {self.objects})")
        return objs

    def _search_objects(self, q: np.ndarray, k: int, objects) -> tuple[np.ndarray, np.ndarray]:
        import faiss

        objs = self.check_objects(objects)
        if objs == self.objects:
            return self.index.search(q, k)
        ivf = faiss.try_extract_index_ivf(self.index.base if isinstance(self.index, Reranked) else self.index)
        if ivf is not None:
            return self._search_selected(q, k, objs, ivf)
        ips, idss = [], []
        for o in objs:
            lo, hi = self.ranges[o]
            if o not in self._per_object:
                idx = faiss.IndexFlatIP(self.feature_dim)
                idx.add(np.ascontiguousarray(self.arrays["features"][lo:hi], np.float32))
                self._per_object[o] = idx
            ip, ids = self._per_object[o].search(q, k)
            ips.append(ip)
            idss.append(np.where(ids >= 0, ids + lo, -1))
        if len(objs) == 1:
            return ips[0], idss[0]
        ip, ids = np.concatenate(ips, 1), np.concatenate(idss, 1)
        order = np.argsort(-ip, axis=1, kind="stable")[:, :k]
        return np.take_along_axis(ip, order, 1), np.take_along_axis(ids, order, 1)

    def _search_selected(self, q: np.ndarray, k: int, objs: list, ivf) -> tuple[np.ndarray, np.ndarray]:
        """The joint inverted-list index searched for the entries of ``objs`` only (one ID selector,
        the union of their entry ranges), with the index's own nprobe and re-ranking factor."""
        import faiss

        ranges = [faiss.IDSelectorRange(*self.ranges[o]) for o in objs]
        unions = [ranges[0]]          # every selector is kept referenced until the search is done
        for r in ranges[1:]:
            unions.append(faiss.IDSelectorOr(unions[-1], r))
        base = faiss.SearchParametersIVF(sel=unions[-1], nprobe=int(ivf.nprobe))
        if isinstance(self.index, Reranked):
            params = base
        elif isinstance(self.index, faiss.IndexRefine):
            params = faiss.IndexRefineSearchParameters(k_factor=float(self.index.k_factor), base_index_params=base)
        else:
            params = base
        return self.index.search(q, k, params=params)

    def _hits(self, ip: np.ndarray, ids: np.ndarray) -> Hits:
        ok = ids >= 0
        safe = np.where(ok, ids, 0)
        a = self.arrays
        if len(self) == 0:
            z = np.zeros(ids.shape, np.float32)
            return Hits(np.full(ids.shape, np.inf, np.float32), z.astype(np.int32), np.full(ids.shape, -1, np.int64),
                        np.zeros(ids.shape + (3,), np.float32), np.zeros(ids.shape + (4,), np.float32),
                        np.zeros(ids.shape + (3,), np.float32))
        # a slot faiss left empty (id -1, e.g. a restricted search with fewer than k entries in its
        # cells) holds -FLT_MAX: infinite distance, without the overflow of the formula
        dist = np.where(ok, cbindex.unit_distance(np.where(ok, ip, 0.0)), np.inf).astype(np.float32)

        got = a.gather(("obj_ids", "offsets", "quaternions", "points"), safe)

        def take(name, fill_shape=()):
            v = got[name]
            return np.where(ok.reshape(ok.shape + (1,) * len(fill_shape)), v, 0).astype(v.dtype)

        return Hits(dist, take("obj_ids"), np.where(ok, ids, -1).astype(np.int64),
                    take("offsets", (3,)), take("quaternions", (4,)), take("points", (3,)))

    def entry(self, entry_id: int) -> dict:
        """Everything stored for one entry (object id, view id, pixel, patch size, vote), e.g. to
        show the retrieved synthetic patch in a picture."""
        i = int(entry_id)
        if not 0 <= i < len(self):
            raise InputError(f"entry {entry_id} is not in codebook {self.folder} (0..{len(self) - 1})")
        a = self.arrays
        obj = int(a["obj_ids"][i])
        return {"entry_id": i, "obj_id": obj, "views": self.manifest["objects"][str(obj)]["views"],
                "view_id": int(a["view_ids"][i]), "pixel": a["pixels"][i].tolist(),
                "patch_px": float(a["patch_px"][i]), "offset": a["offsets"][i].tolist(),
                "quaternion": a["quaternions"][i].tolist(), "point": a["points"][i].tolist()}


def with_reranking(index, entries: Entries, conf: dict):
    """``index`` as a codebook searches it: a fixed-cell index stored without its own copy of the features
    (``codebook.index.build(..., refine_copy=False)``) wrapped to re-rank its candidates from ``entries``'
    shards (:class:`codebook.rerank.Reranked`, ``conf``'s ``refine`` factor); any other index as it is."""
    import faiss

    c = cbindex.check_conf(conf)
    if c["type"] in cbindex.FIXED_CELLS and not isinstance(index, faiss.IndexRefine) and index.ntotal:
        return Reranked(index, entries, c["refine"])
    return index


def _empty_arrays(F: int) -> dict:
    return {"features": np.zeros((0, F), np.float32), "offsets": np.zeros((0, 3), np.float32),
            "quaternions": np.zeros((0, 4), np.float32), "points": np.zeros((0, 3), np.float32),
            "view_ids": np.zeros(0, np.int32), "pixels": np.zeros((0, 2), np.int32),
            "patch_px": np.zeros(0, np.float32)}
