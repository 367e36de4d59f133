"""Mutation fuzzing of the project's file readers (issue 24, item 7): the targets, their seeds and
the property, shared by ``tests/test_fuzz.py`` (a bounded, derandomised run in CI) and
``scripts/fuzz.py`` (the long run).

Each target starts from small valid files the project's own writers make (its *seeds*) and reads
mutated copies of them: byte edits (flip, set, truncate, insert, delete, repeat a byte, splice,
write an interesting integer), structure edits for JSON (replace the value at any key path by
random JSON: text, booleans, null, NaN, infinities, huge and negative integers, nested lists;
delete or add keys) and header-field edits for the binary formats (an EXR's boxes, channel types,
sizes and chunk offsets; a PLY header's tokens; a safetensors header is JSON and edited as such).

The property (:func:`run`): reading a mutated file either succeeds, and then its result has the
documented shapes and dtypes (each target's ``check``), or raises a
:class:`gen.errors.PatchvoteError` whose message names the file. Any other exception escaping
the reader (IndexError, KeyError, struct.error, OverflowError, MemoryError, ...) is a failure,
which hypothesis shrinks to a minimal list of edits.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import struct
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import seed as hseed
from hypothesis import strategies as st

from gen.errors import PatchvoteError

# --------------------------------------------------------------------------- edits
INTERESTING = [0, 1, -1, 2, 3, 7, 8, 16, 255, 256, 2 ** 15 - 1, 2 ** 16 - 1, 2 ** 16, 2 ** 31 - 1, -2 ** 31,
               2 ** 32 - 1, 2 ** 40, 2 ** 63 - 1, -2 ** 63]
INT_FORMATS = ["<b", "<B", "<h", "<i", "<I", "<q", "<Q", ">i", ">I", ">Q"]
_POS = st.integers(0, 1 << 20)
BYTE_EDIT = st.one_of(
    st.tuples(st.just("flip"), _POS, st.integers(1, 255)),
    st.tuples(st.just("set"), _POS, st.integers(0, 255)),
    st.tuples(st.just("truncate"), _POS),
    st.tuples(st.just("insert"), _POS, st.binary(min_size=1, max_size=16)),
    st.tuples(st.just("delete"), _POS, st.integers(1, 64)),
    st.tuples(st.just("repeat"), _POS, st.sampled_from(b"[{\"0 \n\x00\xff9-,.e"), st.integers(1, 20000)),
    st.tuples(st.just("splice"), _POS, _POS, st.integers(1, 64)),
    st.tuples(st.just("int"), _POS, st.sampled_from(INTERESTING), st.sampled_from(INT_FORMATS)),
)


def _packed(value: int, fmt: str) -> bytes:
    """``value`` packed as ``fmt``, wrapped to the format's width (so every integer fits)."""
    size = struct.calcsize(fmt)
    value %= 1 << (8 * size)
    if fmt[1].islower() and value >= 1 << (8 * size - 1):
        value -= 1 << (8 * size)
    return struct.pack(fmt, value)


def apply_bytes(data: bytes, edits) -> bytes:
    """``data`` after the byte edits (positions taken modulo the length)."""
    b = bytearray(data)
    for e in edits:
        kind, n = e[0], len(b)
        p = e[1] % (n + 1)
        if kind == "flip" and n:
            b[p % n] ^= e[2]
        elif kind == "set" and n:
            b[p % n] = e[2]
        elif kind == "truncate":
            del b[p:]
        elif kind == "insert":
            b[p:p] = e[2]
        elif kind == "delete":
            del b[p:p + e[2]]
        elif kind == "repeat":
            b[p:p] = bytes([e[2]]) * e[3]
        elif kind == "splice" and n:
            src = e[2] % n
            b[p:p] = b[src:src + e[3]]
        elif kind == "int":
            v = _packed(e[2], e[3])
            b[p:p + len(v)] = v
    return bytes(b)


HUGE = [10 ** 400, -10 ** 400, 2 ** 63, 2 ** 64, -2 ** 63 - 1, 10 ** 30, 1e308, -1e308, 5e-324]
JSON_LEAF = st.one_of(st.none(), st.booleans(), st.integers(-2 ** 40, 2 ** 40), st.sampled_from(HUGE),
                      st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                      st.sampled_from(["", "0", "-1", "1e5", "nan", "F32", "I32", "scanlineimage", "views-exr/1"]))
JSON_VALUE = st.recursive(JSON_LEAF, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c,
                                                                                       max_size=3), max_leaves=8)
JSON_EDIT = st.one_of(
    st.tuples(st.just("replace"), _POS, JSON_VALUE),
    st.tuples(st.just("delete"), _POS),
    st.tuples(st.just("add"), _POS, st.text(max_size=8), JSON_VALUE),
    st.tuples(st.just("dup"), _POS),
    st.tuples(st.just("nest"), _POS, st.integers(1, 3)),
)


def _paths(doc, prefix=()) -> list[tuple]:
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, prefix + (i,))
    return out


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def apply_json(doc, edits):
    """A deep copy of the JSON document ``doc`` after the structure edits (each picks a key path
    modulo the number of paths)."""
    doc = json.loads(json.dumps(doc))
    for e in edits:
        paths = _paths(doc)
        path = paths[e[1] % len(paths)]
        node = _get(doc, path)
        if e[0] == "replace" or (e[0] == "nest" and not path):
            val = e[2] if e[0] == "replace" else [node]
            if not path:
                doc = val
            else:
                _get(doc, path[:-1])[path[-1]] = val
        elif e[0] == "nest":
            val = node
            for _ in range(e[2]):
                val = [val]
            _get(doc, path[:-1])[path[-1]] = val
        elif e[0] == "delete" and path:
            del _get(doc, path[:-1])[path[-1]]
        elif e[0] == "add":
            if isinstance(node, dict):
                node[e[2]] = e[3]
            elif isinstance(node, list):
                node.append(e[3])
        elif e[0] == "dup" and path and isinstance(_get(doc, path[:-1]), list):
            _get(doc, path[:-1]).insert(path[-1], json.loads(json.dumps(node)))
    return doc


def dumps(doc) -> bytes:
    return json.dumps(doc, allow_nan=True).encode()


# --------------------------------------------------------------------------- targets
@dataclasses.dataclass
class Target:
    """One reader under the fuzzer.

    seeds: () -> list of seed payloads (bytes, or a JSON document for ``json`` targets);
    edits: the hypothesis strategy of one example's edits, ``make(seed, edits) -> bytes`` the file;
    read(path) -> result; check(result, path) asserts the result is well-formed;
    filename: the file's name in the example's folder (readers of a folder get the folder).
    """
    name: str
    seeds: Callable
    read: Callable
    check: Callable
    filename: str
    edits: object = None
    make: Callable = None
    folder: bool = False
    ci_examples: int = 150


def json_target(**kw) -> Target:
    """A target whose seeds are JSON documents: structure edits, then a few byte edits."""
    edits = st.tuples(st.lists(JSON_EDIT, max_size=4), st.lists(BYTE_EDIT, max_size=2))
    return Target(edits=edits, make=lambda doc, e: apply_bytes(dumps(apply_json(doc, e[0])), e[1]), **kw)


def bytes_target(fields: Callable | None = None, **kw) -> Target:
    """A target of binary seeds: byte edits, and with ``fields(seed) -> [(offset, fmt)]`` edits
    writing an interesting integer into a header field of the seed."""
    field_edit = st.tuples(st.just("field"), _POS, st.sampled_from(INTERESTING + [10 ** 6, 10 ** 9, 12345]))
    edits = st.lists(st.one_of(BYTE_EDIT, field_edit) if fields else BYTE_EDIT, min_size=1, max_size=4)

    def make(seed, e):
        b = seed
        for ed in e:
            if ed[0] == "field":
                fl = fields(b)
                if fl:
                    off, fmt = fl[ed[1] % len(fl)]
                    b = b[:off] + _packed(ed[2], fmt) + b[off + struct.calcsize(fmt):]
            else:
                b = apply_bytes(b, [ed])
        return b
    return Target(edits=edits, make=make, **kw)


# --------------------------------------------------------------------------- the property
@dataclasses.dataclass
class Outcome:
    examples: int = 0
    refused: int = 0
    accepted: int = 0
    failure: BaseException | None = None


MEMORY_LIMIT = 2 << 30   # bytes a read may allocate beyond what the process holds


def run(target: Target, examples: int, seed: int | None = None, deadline_ms: float | None = None) -> Outcome:
    """Run ``target``'s property on ``examples`` examples: derandomised when ``seed`` is None, else
    seeded. Returns the counts; ``failure`` holds what hypothesis raised (the minimal failing
    example is in its notes and printed by hypothesis), None when nothing escaped."""
    seeds = target.seeds()
    out = Outcome()
    with tempfile.TemporaryDirectory(prefix=f"fuzz-{target.name}-") as tmp:
        root = Path(tmp)

        @settings(max_examples=examples, derandomize=seed is None, deadline=deadline_ms, database=None,
                  suppress_health_check=list(HealthCheck), print_blob=False, report_multiple_bugs=seed is not None)
        @given(which=st.integers(0, len(seeds) - 1), edits=target.edits)
        def prop(which, edits):
            out.examples += 1
            data = target.make(seeds[which], edits)
            d = Path(tempfile.mkdtemp(dir=root))
            path = d / target.filename
            path.write_bytes(data)
            arg = d if target.folder else path
            try:   # a huge size read from the file fails as MemoryError here, not on the machine
                with address_space_limit(MEMORY_LIMIT):
                    result = target.read(arg)
            except PatchvoteError as exc:
                assert path.name in str(exc) or str(d) in str(exc), f"the error does not name the file: {exc}"
                out.refused += 1
                return
            target.check(result, path)
            out.accepted += 1

        if seed is not None:
            prop = hseed(seed)(prop)
        try:
            prop()
        except Exception as exc:  # noqa: BLE001 - reported by the caller
            out.failure = exc
    return out


# --------------------------------------------------------------------------- seeds and checks
def _tetra():
    v = np.array([[0, 0, 0], [60, 0, 0], [0, 60, 0], [0, 0, 60]], np.float64)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int64)
    c = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [128, 128, 128]], np.uint8)
    return v, f, c


def ply_seeds() -> list[bytes]:
    from gen.formats.ply import write_ply

    v, f, c = _tetra()
    with tempfile.TemporaryDirectory() as d:
        write_ply(Path(d) / "a.ply", v, f, c)
        write_ply(Path(d) / "b.ply", v, f)
        binary = [(Path(d) / n).read_bytes() for n in ("a.ply", "b.ply")]
    head = ["ply", "format ascii 1.0", "comment seed", f"element vertex {len(v)}", "property float x",
            "property float y", "property float z", "property uchar red", "property uchar green",
            "property uchar blue", f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    rows = [" ".join(f"{x:g}" for x in p) + " " + " ".join(str(int(k)) for k in col) for p, col in zip(v, c)]
    rows += ["3 " + " ".join(str(int(i)) for i in t) for t in f] + ["4 0 1 2 3"]
    ascii_ = "\n".join(head).replace(f"element face {len(f)}", f"element face {len(f) + 1}") + "\n" + "\n".join(rows)
    return binary + [(ascii_ + "\n").encode()]


PLY_TOKENS = ["ply", "format", "ascii", "binary_little_endian", "binary_big_endian", "element", "property", "list",
              "vertex", "face", "x", "y", "z", "red", "uchar", "int", "float", "double", "char", "ushort", "uint",
              "0", "1", "3", "-1", "4294967296", "1000000000000", "\u00b2", "end_header", "comment", ""]


def ply_target() -> Target:
    """PLY: byte edits plus header-token edits (counts, types, formats, names)."""
    token_edit = st.tuples(st.just("token"), _POS, st.sampled_from(PLY_TOKENS))
    edits = st.lists(st.one_of(BYTE_EDIT, token_edit), min_size=1, max_size=4)

    def make(seed, e):
        b = seed
        for ed in e:
            if ed[0] != "token":
                b = apply_bytes(b, [ed])
                continue
            end = b.find(b"end_header")
            if end < 0:
                continue
            toks = b[:end].split(b" ")
            i = ed[1] % len(toks)
            # keep the token's line breaks, change its word
            t = toks[i]
            lead, word, trail = t[: len(t) - len(t.lstrip(b"\n"))], t.strip(b"\n"), t[len(t.rstrip(b"\n")):]
            if b"\n" in word:
                word, rest = word.split(b"\n", 1)
                trail = b"\n" + rest + trail
            toks[i] = lead + ed[2].encode("latin-1") + trail
            b = b" ".join(toks) + b[end:]
        return b

    def check(m, path):
        v, f, c = m["vertices"], m["faces"], m["colors"]
        assert v.dtype == np.float64 and v.ndim == 2 and v.shape[1] == 3, v.shape
        assert f.dtype == np.int64 and f.ndim == 2 and f.shape[1] == 3, f.shape
        assert not len(f) or (f.min() >= 0 and f.max() < len(v))
        assert c is None or (c.dtype == np.float32 and c.shape == v.shape and c.min() >= 0 and c.max() <= 1)

    from gen.formats.ply import read_ply
    return Target("ply", ply_seeds, read_ply, check, "mesh.ply", edits=edits, make=make, ci_examples=1000)


def _view_layers(h=5, w=6, seed=0):
    rng = np.random.default_rng(seed)
    rgba = rng.random((h, w, 4)).astype(np.float32)
    rgba[..., 3] = 1.0
    rgba[0, 0, 3] = 0.0
    return {"rgba": rgba, "z": rng.uniform(300, 400, (h, w)).astype(np.float32),
            "xyz": rng.uniform(-30, 30, (h, w, 3)).astype(np.float32)}


def exr_seeds() -> list[bytes]:
    from gen.formats.exr import write_exr
    from gen.formats.viewfile import write_view

    with tempfile.TemporaryDirectory() as d:
        write_view(Path(d) / "a.exr", _view_layers(), (3, 2), (16, 12), 7)
        write_view(Path(d) / "b.exr", _view_layers(20, 3, 1), (0, 0), (8, 24), 3)   # two ZIP blocks
        ch = {"R": np.arange(12, dtype=np.float16).reshape(3, 4), "Z": np.ones((3, 4), np.float32),
              "id": np.arange(12, dtype=np.uint32).reshape(3, 4)}
        write_exr(Path(d) / "c.exr", ch, (4, 3), compression="NONE")
        return [(Path(d) / n).read_bytes() for n in ("a.exr", "b.exr", "c.exr")]


def exr_fields(buf: bytes) -> list[tuple[int, str]]:
    """(offset, struct format) of the header fields of a single-part EXR this project wrote: the
    flags, each attribute's size, box2i corners, channel types and sampling, the compression
    byte, the chunk offsets and each block's line and size. [] if it no longer parses."""
    out = [(4, "<I")]
    try:
        pos = 8
        while buf[pos] != 0:
            name_end = buf.index(b"\0", pos)
            typ_end = buf.index(b"\0", name_end + 1)
            typ = buf[name_end + 1:typ_end]
            size_at = typ_end + 1
            (size,) = struct.unpack_from("<i", buf, size_at)
            out.append((size_at, "<i"))
            val = size_at + 4
            if typ == b"box2i":
                out += [(val + 4 * i, "<i") for i in range(4)]
            elif typ == b"compression":
                out.append((val, "<B"))
            elif typ == b"chlist":
                p = val
                while buf[p] != 0:
                    p = buf.index(b"\0", p) + 1
                    out += [(p, "<i"), (p + 8, "<i"), (p + 12, "<i")]
                    p += 16
            pos = val + size
        pos += 1
        first = struct.unpack_from("<Q", buf, pos)[0]
        n = (first - pos) // 8
        for i in range(n):
            out.append((pos + 8 * i, "<Q"))
            off = struct.unpack_from("<Q", buf, pos + 8 * i)[0]
            out += [(off, "<i"), (off + 4, "<i")]
    except (IndexError, ValueError, struct.error):
        pass
    return [(o, f) for o, f in out if o + struct.calcsize(f) <= len(buf)]


def exr_target() -> Target:
    from gen.formats.exr import read_exr

    def check(res, path):
        header, channels = res
        x0, y0, x1, y1 = header["dataWindow"]
        for name, a in channels.items():
            assert a.shape == (y1 - y0 + 1, x1 - x0 + 1), (name, a.shape, header["dataWindow"])
            assert a.dtype in (np.uint32, np.float16, np.float32), a.dtype
    return bytes_target(exr_fields, name="exr", seeds=exr_seeds, read=read_exr, check=check, filename="000007.exr",
                        ci_examples=1000)


def view_target() -> Target:
    """The host's view-file reader (OpenEXR library, then the view-file contract)."""
    from gen.formats.viewfile import read_view

    def check(v, path):
        W, H = v["size"]
        assert v["rgb"].shape == (H, W, 3) and v["rgb"].dtype == np.float32
        assert v["depth"].shape == (H, W) and v["depth"].dtype == np.float32
        assert v["xyz"].shape == (H, W, 3) and v["mask"].shape == (H, W) and v["mask"].dtype == bool
        assert np.isfinite(v["rgb"]).all() and np.isfinite(v["depth"]).all()
    return bytes_target(exr_fields, name="view", seeds=lambda: exr_seeds()[:2], read=read_view, check=check,
                        filename="000007.exr", ci_examples=400)


def views_index_seeds() -> list:
    from gen import presets, viewplan

    v, f, _ = _tetra()
    conf = presets.resolve(level=0, width=160, height=120, K=presets.K_from_flags([200, 200, 79.5, 59.5]))
    p = json.loads(json.dumps(dict(viewplan.plan(conf, {"vertices": v, "faces": f, "colors": None}), complete=True)))
    p["views"] = p["views"][:3]   # a short list keeps the edits on the keys
    return [p]


def views_index_target() -> Target:
    from gen.formats.viewfile import read_views_index

    def check(p, path):
        assert isinstance(p, dict) and isinstance(p["views"], list)
        assert isinstance(p["width"], int) and isinstance(p["height"], int)
        for v in p["views"]:
            assert isinstance(v["id"], int) and isinstance(v["file"], str)
    return json_target(name="views_json", seeds=views_index_seeds, read=read_views_index, check=check,
                       filename="views.json", folder=True, ci_examples=600)


# BOP JSON: one target per reader of gen/formats/bop.py
R0 = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
K0 = [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0]
BOP_SEEDS = {
    "camera": lambda: [{"cx": 325.2611, "cy": 242.04899, "depth_scale": 1.0, "fx": 572.4114, "fy": 573.57043,
                        "height": 480, "width": 640}],
    "scene_camera": lambda: [{"0": {"cam_K": K0, "depth_scale": 1.0}, "3": {"cam_K": K0, "depth_scale": 0.1,
                                                                            "cam_R_w2c": R0, "cam_t_w2c": [0, 0, 500]}}],
    "scene_gt": lambda: [{"0": [{"obj_id": 1, "cam_R_m2c": R0, "cam_t_m2c": [10.0, -5.0, 700.0]},
                                {"obj_id": 5, "cam_R_m2c": [0, -1, 0, 1, 0, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 800]}]}],
    "scene_gt_info": lambda: [{"0": [{"bbox_obj": [10, 20, 30, 40], "bbox_visib": [12, 20, 28, 40],
                                      "px_count_all": 900, "px_count_valid": 880, "px_count_visib": 850,
                                      "visib_fract": 0.94}]}],
    "models_info": lambda: [{"1": {"diameter": 102.1, "min_x": -37.9, "min_y": -38.7, "min_z": -45.9,
                                   "size_x": 75.9, "size_y": 77.6, "size_z": 91.7,
                                   "symmetries_discrete": [R0[:3] + [0] + R0[3:6] + [0] + R0[6:] + [0, 0, 0, 0, 1]]}}],
}


def bop_target(kind: str) -> Target:
    from gen.formats import bop

    read = getattr(bop, f"read_{kind}")

    def check(res, path):
        assert isinstance(res, dict)
        if kind == "camera":
            assert res["K"].shape == (3, 3) and res["width"] > 0 and res["height"] > 0
            assert math.isfinite(res["depth_scale"])
            return
        for k, v in res.items():
            assert isinstance(k, int)
            if kind == "scene_camera":
                assert v["K"].shape == (3, 3) and np.isfinite(v["K"]).all() and math.isfinite(v["depth_scale"])
                assert "R_w2c" not in v or (v["R_w2c"].shape == (3, 3) and v["t_w2c"].shape == (3,))
            elif kind == "scene_gt":
                for g in v:
                    assert isinstance(g["obj_id"], int) and g["R"].shape == (3, 3) and g["t"].shape == (3,)
                    assert np.isfinite(g["t"]).all()
            elif kind == "scene_gt_info":
                assert isinstance(v, list) and all(isinstance(g, dict) for g in v)
            else:
                assert isinstance(v, dict) and math.isfinite(v["diameter"]) and v["diameter"] > 0
    return json_target(name=f"bop_{kind}", seeds=BOP_SEEDS[kind], read=read, check=check,
                       filename=f"{kind}.json", ci_examples=600)


# codebook files
F_DIM = 8


def shard_arrays(n: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    feats = rng.normal(size=(n, F_DIM)).astype(np.float32)
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    q = rng.normal(size=(n, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return {"features": feats, "offsets": rng.normal(size=(n, 3)).astype(np.float32), "quaternions": q,
            "points": (rng.uniform(-50, 50, (n, 3)) + [0, 0, 600]).astype(np.float32),
            "view_ids": rng.integers(0, 10, n).astype(np.int32), "pixels": rng.integers(0, 100, (n, 2)).astype(np.int32),
            "patch_px": rng.uniform(20, 40, n).astype(np.float32)}


def shard_seeds() -> list[bytes]:
    from codebook.shard import shard_bytes

    src = {"views": "/data/views/obj_000001", "views_used": 3}
    return [shard_bytes(shard_arrays(5), 1, src), shard_bytes(shard_arrays(0), 2, src)]


def _split_safetensors(b: bytes):
    (n,) = struct.unpack_from("<Q", b)
    return json.loads(b[8:8 + n]), b[8 + n:]


def shard_target() -> Target:
    """Shards: edits of the safetensors header as JSON (dtypes, shapes, offsets, metadata), the
    file re-packed with its new header length, then byte edits of the whole file."""
    from codebook.shard import ARRAYS, read_shard

    edits = st.tuples(st.lists(JSON_EDIT, max_size=3), st.lists(BYTE_EDIT, max_size=2))

    def make(seed, e):
        header, data = _split_safetensors(seed)
        text = dumps(apply_json(header, e[0]))
        return apply_bytes(struct.pack("<Q", len(text)) + text + data, e[1])

    def check(res, path):
        meta, arrays = res
        assert isinstance(meta, dict) and set(arrays) == set(ARRAYS)
        n = len(arrays["features"])
        for name, (tail, dtypes) in ARRAYS.items():
            a = arrays[name]
            assert a.dtype.name in dtypes and a.shape[0] == n and a.ndim == 1 + len(tail), (name, a.shape)
            np.asarray(a).sum()   # every byte of the array lies in the file
    return Target("shard", shard_seeds, read_shard, check, "obj_000001.safetensors", edits=edits, make=make,
                  ci_examples=800)


@contextlib.contextmanager
def address_space_limit(extra: int):
    """Limit the process's address space to what it uses now plus ``extra`` bytes while inside
    (Linux; elsewhere no limit): an allocation over it fails as MemoryError / std::bad_alloc."""
    try:
        import resource
        used = int(Path("/proc/self/statm").read_text().split()[0]) * resource.getpagesize()
        old = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError):
        yield
        return
    resource.setrlimit(resource.RLIMIT_AS, (used + extra, old[1]))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, old)


INDEX_CONFS = [{"type": "flat"}, {"type": "ivf", "nlist": 2}, {"type": "hnsw", "M": 4}]


def index_seeds() -> list[bytes]:
    from codebook import index as cbindex

    feats = np.concatenate([shard_arrays(60, s)["features"] for s in (1, 2)])
    out = []
    with tempfile.TemporaryDirectory() as d:
        for i, conf in enumerate(INDEX_CONFS):
            cbindex.save(cbindex.build(feats, conf), Path(d) / f"{i}.faiss")
            out.append((Path(d) / f"{i}.faiss").read_bytes())
    return out


def index_target() -> Target:
    """The faiss index file, read with the checksum of the edited bytes (as a manifest forged to
    match would give it), so the edits reach faiss's deserialiser."""
    from codebook import index as cbindex

    def read(path):
        data = Path(path).read_bytes()
        return cbindex.load(path, hashlib.sha256(data).hexdigest(), {"type": "flat"})

    def check(index, path):
        assert index.d >= 1 and index.ntotal >= 0
    return bytes_target(name="index", seeds=index_seeds, read=read, check=check, filename="index.faiss",
                        ci_examples=600)


def _finite_number(x) -> bool:
    try:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
    except OverflowError:
        return False


def manifest_seeds() -> list:
    """A manifest of two objects with the structure of :mod:`codebook.manifest`'s docstring."""
    shards = [{"file": f"obj_{o:06d}_000.safetensors", "obj_id": o, "entries": 120, "bytes": 9000 + o,
               "sha256": hashlib.sha256(bytes([o])).hexdigest()} for o in (1, 5)]
    return [{"format": "patchvote-codebook", "format_version": 1,
             "descriptor": {"architecture": "cae", "feature_dim": 128,
                            "patch": {"metric_mm": 50.0, "size": 32, "channels": 4, "normalisation": "unit"},
                            "features": "unit", "feature_dtype": "float32",
                            "sha256": hashlib.sha256(b"weights").hexdigest(), "weights": "weights/cae.safetensors"},
             "config": {"stride_px": 8, "index": {"type": "flat"}},
             "objects": {str(o): {"views": f"/data/views/obj_{o:06d}", "centre": [0.5, -1.0, 2.0],
                                  "diameter": 102.0, "views_used": 3, "entries": 120,
                                  "shards": [f"obj_{o:06d}_000.safetensors"]} for o in (1, 5)},
             "shards": shards,
             "index": {"type": "flat", "params": {}, "file": "index.faiss", "sha256": "0" * 64, "shards": "1" * 64}}]


def manifest_target() -> Target:
    from codebook import manifest

    def count(x) -> bool:
        return isinstance(x, int) and not isinstance(x, bool) and x >= 0

    def check(m, path):
        """What a caller of manifest.read relies on (issue 24 item 2: every value finite, in range)."""
        assert isinstance(m, dict) and isinstance(m["objects"], dict) and isinstance(m["shards"], list)
        for s in m["shards"]:
            assert isinstance(s["file"], str) and isinstance(s["sha256"], str), s
            assert count(s["obj_id"]) and count(s["entries"]) and count(s["bytes"]), s
        for oid, o in m["objects"].items():
            assert isinstance(o, dict), (oid, o)
            if "centre" in o:
                assert len(o["centre"]) == 3 and all(_finite_number(x) for x in o["centre"]), (oid, o["centre"])
            if "diameter" in o:
                assert _finite_number(o["diameter"]) and o["diameter"] > 0, (oid, o["diameter"])
    return json_target(name="manifest", seeds=manifest_seeds, read=manifest.read, check=check,
                       filename="manifest.json", folder=True, ci_examples=600)


def results_seeds() -> list[bytes]:
    from detect.eval import write_results

    rows = [{"scene_id": 2, "im_id": i, "obj_id": o, "score": 0.5 + 0.1 * i, "R": np.eye(3),
             "t": [1.0 * i, -2.0, 700.0], "time": 0.25} for i in range(3) for o in (1, 5)]
    with tempfile.TemporaryDirectory() as d:
        write_results(Path(d) / "r.csv", rows)
        return [(Path(d) / "r.csv").read_bytes()]


def results_target() -> Target:
    from detect.eval import read_results

    def check(rows, path):
        for r in rows:
            assert r["R"].shape == (3, 3) and r["t"].shape == (3,)
            assert all(isinstance(r[k], int) for k in ("scene_id", "im_id", "obj_id"))
            assert math.isfinite(r["score"]) and np.isfinite(r["t"]).all()
    field_tokens = st.tuples(st.just("insert"), _POS, st.sampled_from([b",", b"\n", b"nan", b"inf", b"-1", b"1e400",
                                                                       b'"', b" ", b"\x00", b"\xff", b"9" * 30]))
    edits = st.lists(st.one_of(BYTE_EDIT, field_tokens), min_size=1, max_size=4)
    return Target("results_csv", results_seeds, read_results, check, "results.csv", edits=edits,
                  make=lambda s, e: apply_bytes(s, e), ci_examples=800)


def frame_seeds() -> list:
    """A frame record as ``detect.run.run_frames`` writes ``frames/<scene>_<image>.json``."""
    det = {"obj_id": 1, "score": 0.81, "support": 34, "visible": 0.7, "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
           "t": [10.0, -4.0, 650.0]}
    return [{"scene_id": 2, "im_id": 7, "objects": [1, 5], "seconds": 1.25,
             "timings_ms": {"sampling": 3.0, "search": 20.5, "voting": 4.0, "verification": 30.0},
             "samples": 400, "votes": 1200, "modes": 12, "matches": 3,
             "hypotheses": [{"obj_id": 1, "votes": 30.5, "R": det["R"], "t": det["t"], "scores": {"depth": 0.8}}],
             "detections": [det, dict(det, obj_id=5, score=0.4)]}]


def read_frame_record(path):
    """``detect.run.read_frame_record`` (added by issue 24's frame JSON reader), or an
    AttributeError saying that it does not exist yet."""
    import detect.run

    fn = getattr(detect.run, "read_frame_record", None)
    if fn is None:
        raise AttributeError("detect.run.read_frame_record does not exist: the frame JSON reader of issue 24 "
                             "item 7 is not on this branch yet")
    return fn(path)


def frame_target() -> Target:
    def check(rec, path):
        assert isinstance(rec, dict)
    return json_target(name="frame_json", seeds=frame_seeds, read=read_frame_record, check=check,
                       filename="000002_000007.json", ci_examples=600)


def png_seeds() -> list[bytes]:
    from gen.formats.png import write_png

    rng = np.random.default_rng(0)
    out = []
    with tempfile.TemporaryDirectory() as d:
        for i, (img, flt) in enumerate([(rng.integers(0, 255, (4, 5, 3), dtype=np.uint8), "sub"),
                                        (rng.integers(0, 65535, (3, 4), dtype=np.uint16), "paeth"),
                                        (rng.integers(0, 255, (2, 3, 4), dtype=np.uint8), "average")]):
            write_png(Path(d) / f"{i}.png", img, filter=flt)
            out.append((Path(d) / f"{i}.png").read_bytes())
    return out


def png_fields(buf: bytes) -> list[tuple[int, str]]:
    """The IHDR fields (width, height, depth, colour type, methods) and each chunk's length."""
    out, pos = [(16, ">I"), (20, ">I"), (24, ">B"), (25, ">B"), (26, ">B"), (27, ">B"), (28, ">B")], 8
    while pos + 8 <= len(buf):
        out.append((pos, ">I"))
        pos += 12 + struct.unpack_from(">I", buf, pos)[0]
    return [(o, f) for o, f in out if o + struct.calcsize(f) <= len(buf)]


def png_target() -> Target:
    """PNG (the frames' rgb and depth): header fields are edited with their CRC fixed, so the
    edits reach the decoder."""
    import zlib

    from gen.formats.png import read_png

    base = bytes_target(png_fields, name="png", seeds=png_seeds, read=read_png, check=None, filename="000007.png")

    edit = base.make

    def make(seed, e):
        b = bytearray(edit(seed, e))
        pos = 8
        while pos + 12 <= len(b):      # fix the CRCs, so not every edit stops at the CRC check
            n = struct.unpack_from(">I", b, pos)[0]
            if pos + 12 + n > len(b):
                break
            b[pos + 8 + n:pos + 12 + n] = struct.pack(">I", zlib.crc32(bytes(b[pos + 4:pos + 8 + n])) & 0xFFFFFFFF)
            pos += 12 + n
        return bytes(b)

    def check(img, path):
        assert img.dtype in (np.uint8, np.uint16) and img.ndim in (2, 3)
        assert img.ndim == 2 or img.shape[2] in (2, 3, 4)
    base.make, base.check, base.ci_examples = make, check, 800
    return base


def targets() -> dict[str, Target]:
    """Every fuzzed reader by name."""
    ts = [ply_target(), exr_target(), view_target(), views_index_target(),
          *(bop_target(k) for k in BOP_SEEDS), shard_target(), index_target(), png_target(),
          manifest_target(), results_target(), frame_target()]
    return {t.name: t for t in ts}


# readers owned by other work of issue 24 (their fuzz tests may fail until it lands)
NOT_OWNED = ("manifest", "results_csv", "frame_json")
