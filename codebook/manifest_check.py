"""The structure check of a codebook manifest (:mod:`codebook.manifest`): every key, type and range,
and that the records agree with each other. Pure: a parsed JSON value in, FormatError out.

Each refusal is one line ``<file>: <key path> = <value>: expected <what>; <what to do>``, the key
path written as ``objects.5.diameter`` or ``shards[2].entries``. Ranges: object ids 1 .. 2^31 - 1
(the entries' int32 ids); entries 0 .. 2^40; bytes 1 .. 2^62; feature_dim 1 .. 65536; a centre
of 3 finite numbers within 10^6 mm; a diameter finite, > 0 and at most 10^6 mm; sha256 values
64 lowercase hex digits; shard and index file names plain (no folder part, no leading dot).
"""
from __future__ import annotations

import hashlib
import json
import math
import re

from gen.errors import ConfError, FormatError
from gen.formats.jsonfile import finite_number

MAX_ID = 2 ** 31 - 1
MAX_ENTRIES = 2 ** 40
MAX_BYTES = 2 ** 62
MAX_F = 65536
MAX_MM = 1e6
_HEX = re.compile(r"[0-9a-f]{64}")
_PLAIN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,199}")
_ID_KEY = re.compile(r"[1-9][0-9]{0,9}")
SHARD_KEYS = ("file", "obj_id", "entries", "bytes", "sha256")
OBJECT_KEYS = ("source", "views", "views_sha256", "model_sha256", "centre", "diameter", "views_used", "entries",
               "shards")
OPTIONAL_OBJECT_KEYS = ("name", "obj_id_from", "mesh_sha256")   # recorded by builds since they were added
INDEX_KEYS = ("type", "params", "file", "bytes", "sha256", "shards", "entries")
FIX = "the manifest is damaged or was edited: rebuild the codebook (codebook build --overwrite)"


class _Where:
    """Names the file in every refusal, and ends it with what to do."""

    def __init__(self, path: str, fix: str):
        self.path, self.fix = path, fix

    def fail(self, key: str, value, expected: str):
        shown = repr(value)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        raise FormatError(f"{self.path}: {key} = {shown}: expected {expected}; {self.fix}")

    def fact(self, what: str):
        raise FormatError(f"{self.path}: {what}; {self.fix}")

    def dict_(self, v, key: str, keys=()) -> dict:
        if not isinstance(v, dict):
            self.fail(key, v, "a JSON object" + (f" with {', '.join(keys)}" if keys else ""))
        missing = [k for k in keys if k not in v]
        if missing:
            self.fact(f"{key} lacks {missing} (it must hold {', '.join(keys)})")
        return v

    def int_(self, v, key: str, lo: int, hi: int) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            self.fail(key, v, f"an integer in {lo}..{hi}")
        return v

    def num(self, v, key: str, lo: float, hi: float, lo_open: bool = False) -> float:
        ok = finite_number(v) and lo <= v <= hi   # (an int too large for a float64 is not finite)
        if not ok or (lo_open and v <= lo):
            self.fail(key, v, f"a finite number {'>' if lo_open else '>='} {lo:g} and <= {hi:g}")
        return float(v)

    def str_(self, v, key: str, pattern=None, what: str = "a string", none: bool = False):
        if none and v is None:
            return None
        if not isinstance(v, str) or (pattern is not None and not pattern.fullmatch(v)):
            self.fail(key, v, what + (" or null" if none else ""))
        return v

    def sha(self, v, key: str, none: bool = False):
        return self.str_(v, key, _HEX, "a sha256 (64 lowercase hex digits)", none)

    def plain(self, v, key: str, suffix: str):
        if not isinstance(v, str) or not _PLAIN.fullmatch(v) or not v.endswith(suffix):
            self.fail(key, v, f"a plain file name (no folder part, no leading dot) ending in {suffix}")
        return v


def check(m: dict, path: str, fix: str = FIX) -> None:
    """Check a parsed manifest ``m`` (read from ``path``) whole; FormatError at the first fault,
    its line ending in ``fix``."""
    w = _Where(path, fix)
    w.dict_(m, "the manifest", ("descriptor", "config", "objects", "shards", "index"))
    F = _descriptor(w, m["descriptor"])
    _config(w, m["config"], F)
    shards = m["shards"]
    if not isinstance(shards, list):
        w.fail("shards", type(shards).__name__, "a JSON list of shard records")
    by_file: dict = {}
    for i, s in enumerate(shards):
        k = f"shards[{i}]"
        w.dict_(s, k, SHARD_KEYS)
        w.plain(s["file"], f"{k}.file", ".safetensors")
        w.int_(s["obj_id"], f"{k}.obj_id", 1, MAX_ID)
        w.int_(s["entries"], f"{k}.entries", 0, MAX_ENTRIES)
        w.int_(s["bytes"], f"{k}.bytes", 1, MAX_BYTES)
        w.sha(s["sha256"], f"{k}.sha256")
        if s["file"] in by_file:
            w.fact(f"{k} repeats the record of shard {s['file']} (shards[{by_file[s['file']]}]); each shard is "
                   f"listed once")
        by_file[s["file"]] = i
    order = [(s["obj_id"], s["file"]) for s in shards]
    if order != sorted(order):
        w.fact("the shard records are not sorted by obj_id and file, as 'codebook build' writes them (entry ids "
               "run over the shards in this order)")
    objects = m["objects"]
    if not isinstance(objects, dict):
        w.fail("objects", type(objects).__name__, "a JSON object {obj_id: record}")
    named: dict = {}
    for oid, o in objects.items():
        k = f"objects.{oid}"
        if not _ID_KEY.fullmatch(oid) or int(oid) > MAX_ID:
            w.fail(f"objects key {oid!r}", oid, f"an object id: a positive integer up to {MAX_ID}, no leading zero")
        _object(w, o, k)
        total = 0
        for j, f in enumerate(o["shards"]):
            if f not in by_file:
                w.fact(f"{k}.shards[{j}] names shard {f!r}, which the shard list lacks")
            if f in named:
                w.fact(f"shard {f!r} is named by objects {named[f]} and {oid}; each shard holds one object's entries")
            named[f] = oid
            s = shards[by_file[f]]
            if s["obj_id"] != int(oid):
                w.fact(f"{k}.shards[{j}] names shard {f!r}, whose record says obj_id {s['obj_id']}")
            total += s["entries"]
        if total != o["entries"]:
            w.fact(f"{k}.entries = {o['entries']}, but its shards hold {total}")
    for f, i in by_file.items():
        if f not in named:
            w.fact(f"shards[{i}] ({f!r}, obj_id {shards[i]['obj_id']}) is named by no object record")
    _index(w, m["index"], F)
    rec = m["index"]
    total = sum(s["entries"] for s in shards)
    if rec is not None and rec["shards"] == shards_digest(shards) and rec["entries"] != total:
        w.fact(f"index.entries = {rec['entries']}, but the shards it was built from hold {total} entries")


def shards_digest(shards: list[dict]) -> str:
    """A digest of the shard records (files, object ids, entries, bytes, checksums), in manifest
    order: an index built from other shards, or from shards said to be other objects', carries
    another digest and is not trusted."""
    text = json.dumps([[s["file"], int(s["obj_id"]), int(s["entries"]), int(s["bytes"]), s["sha256"]]
                       for s in shards])
    return hashlib.sha256(text.encode()).hexdigest()


def _descriptor(w: _Where, d) -> int:
    w.dict_(d, "descriptor", ("architecture", "feature_dim", "patch", "features", "feature_dtype", "sha256",
                              "weights"))
    w.str_(d["architecture"], "descriptor.architecture")
    F = w.int_(d["feature_dim"], "descriptor.feature_dim", 1, MAX_F)
    w.dict_(d["patch"], "descriptor.patch", ("metric_size_mm",))
    w.num(d["patch"]["metric_size_mm"], "descriptor.patch.metric_size_mm", 0, MAX_MM, lo_open=True)
    if d["features"] != "unit":
        w.fail("descriptor.features", d["features"], "'unit'")
    if d["feature_dtype"] not in ("float32", "float16"):
        w.fail("descriptor.feature_dtype", d["feature_dtype"], "'float32' or 'float16'")
    w.sha(d["sha256"], "descriptor.sha256")
    w.str_(d["weights"], "descriptor.weights")
    return F


def check_inplane(angles) -> tuple:
    """The in-plane angles as a tuple of floats (degrees): a non-empty list of distinct finite
    numbers in (-180, 180] (ConfError naming the value otherwise)."""
    ok = isinstance(angles, (list, tuple)) and len(angles) > 0 and all(
        isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) and -180 < a <= 180
        for a in angles)
    if not ok or len(set(float(a) for a in angles)) != len(angles):
        raise ConfError(f"inplane={angles!r}: expected a non-empty list of distinct angles in degrees in "
                        f"(-180, 180], e.g. [0] (plain views) or [-45, -30, -15, 0, 15, 30, 45]")
    return tuple(float(a) for a in angles)



def _config(w: _Where, c, F: int) -> None:
    from . import index as cbindex

    w.dict_(c, "config", ("step", "feature_dtype", "shard_entries", "index"))
    w.int_(c["step"], "config.step", 1, 1 << 20)
    w.int_(c["shard_entries"], "config.shard_entries", 1, MAX_ENTRIES)
    if c["feature_dtype"] not in ("float32", "float16"):
        w.fail("config.feature_dtype", c["feature_dtype"], "'float32' or 'float16'")
    if "inplane" in c:   # absent in codebooks built before in-plane angles existed: [0]
        try:
            check_inplane(c["inplane"])
        except ConfError:
            w.fail("config.inplane", c["inplane"], "a non-empty list of distinct angles in degrees in (-180, 180]")
    _index_conf(w, c["index"], "config.index", F, cbindex)


def _index_conf(w: _Where, conf, key: str, F: int, cbindex) -> None:
    w.dict_(conf, key)
    unknown = sorted(set(conf) - set(cbindex.DEFAULTS))
    if unknown:
        w.fact(f"{key} holds unknown settings {unknown}")
    try:
        cbindex.check_conf(conf, F)
    except ConfError as exc:
        w.fact(f"{key}: {exc}")
    if "seed" in conf:   # the k-means seed, which check_conf leaves to faiss
        w.int_(conf["seed"], f"{key}.seed", 0, MAX_ID)


def _object(w: _Where, o, k: str) -> None:
    w.dict_(o, k, OBJECT_KEYS)
    src = w.dict_(o["source"], f"{k}.source", ("kind", "path", "sha256"))
    if src["kind"] not in ("views", "models"):
        w.fail(f"{k}.source.kind", src["kind"], "'views' or 'models'")
    w.str_(src["path"], f"{k}.source.path")
    w.sha(src["sha256"], f"{k}.source.sha256")
    w.str_(o["views"], f"{k}.views")
    w.sha(o["views_sha256"], f"{k}.views_sha256", none=True)
    w.sha(o["model_sha256"], f"{k}.model_sha256", none=True)
    c = o["centre"]
    if not isinstance(c, list) or len(c) != 3:
        w.fail(f"{k}.centre", c, "a list of 3 numbers (mm)")
    for i, x in enumerate(c):
        w.num(x, f"{k}.centre[{i}]", -MAX_MM, MAX_MM)
    w.num(o["diameter"], f"{k}.diameter", 0, MAX_MM, lo_open=True)
    w.int_(o["views_used"], f"{k}.views_used", 1, MAX_ID)
    w.int_(o["entries"], f"{k}.entries", 1, MAX_ENTRIES)
    if not isinstance(o["shards"], list) or not o["shards"]:
        w.fail(f"{k}.shards", o["shards"], "a non-empty list of shard file names (an object without a shard "
                                           "has no entries)")
    for j, f in enumerate(o["shards"]):
        w.plain(f, f"{k}.shards[{j}]", ".safetensors")
    if "name" in o and (not isinstance(o["name"], str) or not o["name"].strip() or len(o["name"]) > 200
                        or any(c in o["name"] for c in "\r\n\t")):
        w.fail(f"{k}.name", o["name"], "a non-empty name of at most 200 characters on one line")
    if "obj_id_from" in o:
        w.str_(o["obj_id_from"], f"{k}.obj_id_from")
    if "mesh_sha256" in o:
        w.sha(o["mesh_sha256"], f"{k}.mesh_sha256", none=True)


def _index(w: _Where, rec, F: int) -> None:
    from . import index as cbindex

    if rec is None:
        return
    w.dict_(rec, "index", INDEX_KEYS)
    if rec["type"] not in cbindex.TYPES:
        w.fail("index.type", rec["type"], f"one of {list(cbindex.TYPES)}")
    _index_conf(w, rec["params"], "index.params", F, cbindex)
    if rec["params"].get("type") != rec["type"]:
        w.fact(f"index.type {rec['type']!r} differs from index.params.type {rec['params'].get('type')!r}")
    w.plain(rec["file"], "index.file", ".faiss")
    w.int_(rec["bytes"], "index.bytes", 1, MAX_BYTES)
    w.sha(rec["sha256"], "index.sha256")
    w.sha(rec["shards"], "index.shards")
    w.int_(rec["entries"], "index.entries", 0, MAX_ENTRIES)
    if "rerank" in rec and rec["rerank"] not in ("shards", "copy"):
        w.fail("index.rerank", rec["rerank"], "'shards' or 'copy' (or no key: an index holding its own copy)")
