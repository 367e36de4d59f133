"""Codebook shards: one object's (feature, local 6D vote) entries in one safetensors file.

A shard never runs code on load: it is a safetensors file (an 8-byte header length, a JSON
header, raw little-endian arrays), read here by memory-mapping the arrays named in the header
(no copy; pages are read when a search touches them). Its sha256 is recorded in the manifest
(:mod:`codebook.manifest`) and checked before a shard is trusted.

Arrays of a shard of N entries (conventions of ``gen/conventions.py``: mm, OpenCV camera of the
rendered *view*, ``x_cam = R @ x_model + t``):

* ``features`` (N, F) float32 (or float16): the descriptor's unit features of the patches;
* ``offsets`` (N, 3) float32, mm: object centroid minus the patch's 3D centre (local vote);
* ``quaternions`` (N, 4) float32: the view rotation R (model -> view camera), unit (w, x, y, z), w >= 0;
* ``points`` (N, 3) float32, mm: the patch's 3D centre in the view camera (its ray is
  ``points / |points|``, which the detector needs to correct a vote for the viewing ray);
* ``view_ids`` (N,) int32: the view (``views.json`` id) the patch was cut from;
* ``pixels`` (N, 2) int32: the patch centre (u, v) in that view, pixels;
* ``patch_px`` (N,) float32: the patch's side in that view, pixels (m / z * fx).

The header's metadata (strings): ``format`` = ``patchvote-codebook-shard``, ``format_version``,
``obj_id``, and the JSON ``source`` (views folder, views used).
"""
from __future__ import annotations

import hashlib
import json
import math
import struct
from pathlib import Path

import numpy as np

from gen.errors import FormatError
from gen.formats.fileio import atomic_write_bytes, sha256_file
from gen.formats.jsonfile import parse_json

FORMAT = "patchvote-codebook-shard"
FORMAT_VERSION = 1
ARRAYS = {  # name -> (trailing shape, allowed dtypes); F is checked against the manifest
    "features": ((None,), ("float32", "float16")),
    "offsets": ((3,), ("float32",)),
    "quaternions": ((4,), ("float32",)),
    "points": ((3,), ("float32",)),
    "view_ids": ((), ("int32",)),
    "pixels": ((2,), ("int32",)),
    "patch_px": ((), ("float32",)),
}
_ST_DTYPES = {"float32": "F32", "float16": "F16", "int32": "I32"}
_NP_DTYPES = {v: k for k, v in _ST_DTYPES.items()}


def bytes_per_entry(feature_dim: int, feature_dtype: str = "float32") -> int:
    """Bytes one entry takes in a shard (all arrays, header excluded)."""
    return int(feature_dim * np.dtype(feature_dtype).itemsize + (3 + 4 + 3) * 4 + 4 + 2 * 4 + 4)


def _check(arrays: dict, where: str) -> int:
    missing = sorted(set(ARRAYS) - set(arrays))
    extra = sorted(set(arrays) - set(ARRAYS))
    if missing or extra:
        raise FormatError(f"{where}: shard arrays missing {missing}, unexpected {extra}; expected {sorted(ARRAYS)}")
    n = arrays["features"].shape[0] if arrays["features"].ndim else 0   # a 0-d features fails its shape below
    for name, (tail, dtypes) in ARRAYS.items():
        a = arrays[name]
        if a.dtype.name not in dtypes:
            raise FormatError(f"{where}: array {name!r} is {a.dtype}, expected one of {dtypes}")
        shape_ok = a.ndim == 1 + len(tail) and a.shape[0] == n and all(
            t is None or t == s for t, s in zip(tail, a.shape[1:]))
        if not shape_ok:
            want = "(N" + "".join(f", {t if t else 'F'}" for t in tail) + ")"
            raise FormatError(f"{where}: array {name!r} has shape {a.shape}, expected {want} with N = {n}")
    return n


def shard_bytes(arrays: dict, obj_id: int, source: dict) -> bytes:
    """The safetensors bytes of a shard (arrays as in the module docstring), deterministic:
    the same arrays give the same bytes."""
    n = _check({k: np.asarray(v) for k, v in arrays.items()}, f"shard of object {obj_id}")
    header: dict = {"__metadata__": {"format": FORMAT, "format_version": str(FORMAT_VERSION),
                                     "obj_id": str(int(obj_id)), "entries": str(n),
                                     "source": json.dumps(source, sort_keys=True)}}
    blobs, pos = [], 0
    for name in sorted(ARRAYS):
        a = np.ascontiguousarray(arrays[name])
        a = a.astype(a.dtype.newbyteorder("<"), copy=False)
        b = a.tobytes()
        header[name] = {"dtype": _ST_DTYPES[a.dtype.name], "shape": list(a.shape), "data_offsets": [pos, pos + len(b)]}
        blobs.append(b)
        pos += len(b)
    text = json.dumps(header, separators=(",", ":"), sort_keys=True).encode()
    text += b" " * (-len(text) % 8)  # align the data to 8 bytes
    return struct.pack("<Q", len(text)) + text + b"".join(blobs)


def write_shard(path, arrays: dict, obj_id: int, source: dict) -> dict:
    """Write a shard atomically; returns its manifest record {file, obj_id, entries, bytes, sha256}."""
    data = shard_bytes(arrays, obj_id, source)
    atomic_write_bytes(path, data)
    return {"file": Path(path).name, "obj_id": int(obj_id), "entries": int(len(arrays["features"])),
            "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def read_shard(path, sha256: str | None = None) -> tuple[dict, dict]:
    """Memory-map a shard. Returns (metadata dict of strings, {name: read-only array}).

    sha256: when given, the file's checksum must match (the manifest's record); a mismatch,
    a truncated file or a foreign header raises FormatError naming the shard.
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: shard missing; run 'codebook verify' and rebuild the object")
    if sha256 is not None:
        got = sha256_file(path)
        if got != sha256:
            raise FormatError(f"{path}: checksum {got[:12]}... differs from the manifest's {sha256[:12]}...; "
                              f"the shard is corrupt or was replaced: rebuild it (codebook build --replace)")
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(8)
        if len(head) < 8:
            raise FormatError(f"{path}: truncated shard ({size} bytes)")
        (hlen,) = struct.unpack("<Q", head)
        if hlen > min(size - 8, 1 << 24):
            raise FormatError(f"{path}: header length {hlen} does not fit a {size}-byte file; not a shard")
        try:
            header = parse_json(fh.read(hlen))
        except ValueError as exc:
            raise FormatError(f"{path}: header is not JSON ({str(exc)[:200]}); not a codebook shard") from None
    meta = header.pop("__metadata__", None) if isinstance(header, dict) else None
    fmt = meta.get("format") if isinstance(meta, dict) else None
    if fmt != FORMAT:
        raise FormatError(f"{path}: not a codebook shard (format {fmt!r}, expected {FORMAT!r})")
    if meta.get("format_version") != str(FORMAT_VERSION):
        raise FormatError(f"{path}: shard format version {meta.get('format_version')!r}; this patchvote reads "
                          f"version {FORMAT_VERSION}: rebuild the codebook")
    arrays = {}
    for name, rec in header.items():
        try:
            dtype = np.dtype(_NP_DTYPES[rec["dtype"]]).newbyteorder("<")
            shape, (a, b) = tuple(rec["shape"]), rec["data_offsets"]
            if not all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 1 << 40 for x in (*shape, a, b)):
                raise ValueError("shape and data_offsets must be integers in 0..2^40")
        except (KeyError, TypeError, ValueError) as exc:
            raise FormatError(f"{path}: malformed header entry {name!r}: {str(rec)[:200]} ({exc})") from None
        if b - a != math.prod(shape) * dtype.itemsize or 8 + hlen + b > size:
            raise FormatError(f"{path}: array {name!r} ({shape}) does not fit the file ({size} bytes): truncated")
        if math.prod(shape) == 0:
            arrays[name] = np.zeros(shape, dtype)
        else:
            arrays[name] = np.memmap(path, dtype=dtype, mode="r", offset=8 + hlen + a, shape=shape)
    _check(arrays, str(path))
    return meta, arrays


def split_points(view_ids, most: int) -> list[int]:
    """Row boundaries [0, ..., N] cutting an object's entries into shards of at most ``most``
    entries, at view boundaries (a view larger than ``most`` is cut inside)."""
    v = np.asarray(view_ids)
    starts = [0] + [int(i) for i in np.flatnonzero(v[1:] != v[:-1]) + 1] + [len(v)]
    cuts = [0]
    for a, b in zip(starts[:-1], starts[1:]):
        while b - cuts[-1] > most:
            cuts.append(a if a > cuts[-1] else cuts[-1] + most)
            a = cuts[-1]
    if cuts[-1] != len(v) or len(cuts) == 1:
        cuts.append(len(v))
    return cuts
