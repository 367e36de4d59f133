"""A codebook's entries where they lie: the shards' memory-mapped arrays, never concatenated.

An opened codebook reads nothing of its shards into memory: each shard's arrays stay memory-mapped
(:func:`codebook.shard.read_shard`), and an entry is found by its row over all shards in manifest
order (``starts[s] <= row < starts[s + 1]`` is shard ``s``). Gathering a search's hits reads only
their rows' pages; the operating system keeps the pages it read in its file cache and drops them
when memory is short, so the resident memory an entry costs is the index's, not the shards'
(``benchmarks/scale.py`` measures both).

Columns (names, shapes and units of :mod:`codebook.shard`, plus ``obj_ids`` (N,) int32, the
entry's object, which no shard stores: it is the shard's) are :class:`Column` objects: indexed
with integer arrays or slices they return numpy arrays; ``np.asarray(column)`` concatenates the
whole column (a copy; what a benchmark or a test over a small codebook may want, never the
detector).
"""
from __future__ import annotations

import numpy as np

from gen.errors import FormatError

SHARD_COLUMNS = ("features", "offsets", "quaternions", "points", "view_ids", "pixels", "patch_px")


class Entries:
    """The entries of S shards in manifest order. parts: S dicts {name: (n_s, ...) array} (the
    shards' memory-mapped arrays, :data:`SHARD_COLUMNS`); obj_ids: S ints, the object of each."""

    def __init__(self, parts: list[dict], obj_ids: list[int], feature_dim: int):
        self.parts = parts
        self.part_obj = np.asarray(obj_ids, np.int32).reshape(-1)
        sizes = [len(p["features"]) for p in parts]
        self.starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)   # (S + 1,) int64 rows
        self.feature_dim = int(feature_dim)
        self.ranges: dict[int, tuple[int, int]] = {}   # obj_id -> (first row, end): each object one run
        for s, o in enumerate(self.part_obj.tolist()):
            lo, hi = int(self.starts[s]), int(self.starts[s + 1])
            if hi == lo:   # an empty part: no entries, no range
                continue
            if o in self.ranges:
                if self.ranges[o][1] != lo:
                    raise FormatError(f"the entries of object {o} are not contiguous (its shards are not listed "
                                      f"together); rebuild the codebook")
                lo = self.ranges[o][0]
            self.ranges[o] = (lo, hi)

    @classmethod
    def from_arrays(cls, arrays: dict, feature_dim: int | None = None) -> "Entries":
        """Entries over whole arrays {name: (N, ...)} with an ``obj_ids`` (N,) column: each run of
        one object becomes a part (views, no copy)."""
        obj = np.asarray(arrays["obj_ids"], np.int32)
        cuts = [0] + [int(i) for i in np.flatnonzero(obj[1:] != obj[:-1]) + 1] + [len(obj)]
        parts = [{k: arrays[k][a:b] for k in SHARD_COLUMNS} for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
        objs = [int(obj[a]) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
        F = feature_dim if feature_dim is not None else np.shape(arrays["features"])[1]
        if not parts:   # an empty codebook keeps one empty part: its columns keep their shapes and dtypes
            parts, objs = [{k: arrays[k][:0] for k in SHARD_COLUMNS}], [0]
        return cls(parts, objs, F)

    def __len__(self) -> int:
        return int(self.starts[-1])

    def keys(self):
        return SHARD_COLUMNS + ("obj_ids",)

    def items(self):
        return [(k, self[k]) for k in self.keys()]

    def __getitem__(self, name: str) -> "Column":
        if name not in self.keys():
            raise KeyError(name)
        return Column(self, name)

    def part_of(self, rows: np.ndarray) -> np.ndarray:
        """(...) int64: the part holding each row of ``rows`` (valid rows 0..N-1)."""
        return np.searchsorted(self.starts, rows, side="right") - 1

    def groups(self, rows: np.ndarray):
        """(part s, positions into rows.ravel(), rows within part s) for every part some of ``rows``
        (any shape, valid rows) fall in."""
        flat = np.asarray(rows, np.int64).ravel()
        s = self.part_of(flat)
        if len(self.parts) == 1:
            yield 0, slice(None), flat
            return
        order = np.argsort(s, kind="stable")
        bounds = np.searchsorted(s[order], np.arange(len(self.parts) + 1))
        for p in np.flatnonzero(bounds[1:] > bounds[:-1]):
            at = order[bounds[p]:bounds[p + 1]]
            yield int(p), at, flat[at] - self.starts[p]

    def take(self, name: str, rows) -> np.ndarray:
        """Column ``name`` at ``rows`` (any shape, valid rows): rows.shape + the column's tail."""
        return self.gather((name,), rows)[name]

    def gather(self, names, rows) -> dict:
        """{name: column ``name`` at ``rows``} for each of ``names``, the rows grouped by part once."""
        rows = np.asarray(rows, np.int64)
        out = {}
        cols = [n for n in names if n != "obj_ids"]
        for n in cols:
            first = self.parts[0][n]
            out[n] = np.empty((rows.size,) + first.shape[1:], first.dtype)
        if cols:
            for p, at, local in self.groups(rows):
                for n in cols:
                    out[n][at] = self.parts[p][n][local]
        for n in cols:
            out[n] = out[n].reshape(rows.shape + out[n].shape[1:])
        if "obj_ids" in names:
            out["obj_ids"] = self.part_obj[self.part_of(rows)]
        return out

    def whole(self, name: str, rest: tuple = ()) -> np.ndarray:
        """Column ``name`` over all entries (a copy), each part indexed by ``rest`` beyond its rows."""
        if name == "obj_ids":
            out = np.repeat(self.part_obj, np.diff(self.starts)).astype(np.int32)
            return out[(slice(None),) + rest] if rest else out
        got = [np.asarray(p[name][(slice(None),) + rest]) for p in self.parts]
        return np.concatenate(got) if len(got) > 1 else np.array(got[0])


class Column:
    """One column of :class:`Entries` (module docstring): ``column[rows]`` with an integer array,
    ``column[a:b]`` a slice of rows, ``column[rows, j]`` further indices on the column's own axes,
    ``np.asarray(column)``."""

    def __init__(self, entries: Entries, name: str):
        self.entries, self.name = entries, name

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def shape(self) -> tuple:
        if self.name == "obj_ids":
            return (len(self.entries),)
        return (len(self.entries),) + tuple(self.entries.parts[0][self.name].shape[1:])

    @property
    def dtype(self):
        return np.dtype(np.int32) if self.name == "obj_ids" else self.entries.parts[0][self.name].dtype

    def __array__(self, dtype=None, copy=None):
        a = self.entries.whole(self.name)
        return a if dtype is None else a.astype(dtype, copy=False)

    __hash__ = None

    def __eq__(self, other):   # elementwise, as an array's (a whole-column copy)
        return np.asarray(self) == other

    def __ne__(self, other):
        return np.asarray(self) != other

    def __getitem__(self, key):
        rows, rest = (key[0], key[1:]) if isinstance(key, tuple) else (key, ())
        e = self.entries
        if isinstance(rows, slice):
            lo, hi, step = rows.indices(len(e))
            if step != 1:
                return np.asarray(self)[key]
            return self._span(lo, max(lo, hi), rest)
        r = np.asarray(rows)
        if r.dtype.kind in "iu" and (r.size == 0 or (r.min() >= -len(e) and r.max() < len(e))):
            got = e.take(self.name, np.where(r < 0, r + len(e), r))
            return got[(slice(None),) * r.ndim + rest] if rest else got
        return np.asarray(self)[key]   # masks, out-of-range rows: numpy's own rules and errors

    def _span(self, lo: int, hi: int, rest: tuple) -> np.ndarray:
        e = self.entries
        if self.name == "obj_ids":
            return e.whole("obj_ids")[lo:hi]
        got = []
        for p in range(len(e.parts)):
            a, b = max(lo, int(e.starts[p])), min(hi, int(e.starts[p + 1]))
            if b > a or (not got and p == len(e.parts) - 1):
                got.append(np.asarray(e.parts[p][self.name][(slice(a - int(e.starts[p]), max(a, b) - int(e.starts[p])),)
                                                             + rest]))
        return np.concatenate(got) if len(got) > 1 else np.array(got[0])
