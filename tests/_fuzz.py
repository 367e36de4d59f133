"""Mutation fuzzing of the project's file readers: the edits, the targets' form
and the property, shared by ``tests/test_fuzz.py`` (a bounded, derandomised run in CI) and
``scripts/fuzz.py`` (the long run); the targets are in ``tests/_fuzz_media.py`` (PLY, EXR, view
files, PNG) and ``tests/_fuzz_records.py`` (views.json, BOP JSON, shards, faiss index, manifest,
results.csv, frame records), listed by :func:`targets`.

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
import json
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


# --------------------------------------------------------------------------- shared seeds and targets
def tetra():
    """A closed tetrahedron (vertices mm, faces, uchar colours): the mesh of the seeds."""
    v = np.array([[0, 0, 0], [60, 0, 0], [0, 60, 0], [0, 0, 60]], np.float64)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int64)
    c = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [128, 128, 128]], np.uint8)
    return v, f, c


def targets() -> dict[str, Target]:
    """Every fuzzed reader by name (the targets: ``tests/_fuzz_media.py``, ``tests/_fuzz_records.py``)."""
    import _fuzz_media as me
    import _fuzz_records as re_

    ts = [me.ply_target(), me.exr_target(), me.view_target(), re_.views_index_target(),
          *(re_.bop_target(k) for k in re_.BOP_SEEDS), re_.shard_target(), re_.index_target(), me.png_target(),
          re_.manifest_target(), re_.results_target(), re_.frame_target()]
    return {t.name: t for t in ts}
