"""Minimal PLY reader (ascii and binary) and writer for triangle meshes with vertex colours.

Blender-safe: imports only numpy, so ``gen/render_views.py`` can read a PLY
inside Blender without trimesh. Host code uses :mod:`gen.models` (trimesh),
which also handles OBJ, STL and textures.
"""
from __future__ import annotations

import numpy as np

from ..errors import FormatError
from .fileio import atomic_write_bytes

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


class PlyError(FormatError):
    """A PLY file this reader cannot use; the message names the file."""


def _header(path, data: bytes):
    """(format, elements, body offset) of a PLY header; elements: [{'name', 'count', 'props'}]."""
    if not data.startswith(b"ply"):
        raise PlyError(f"{path}: not a PLY file (missing 'ply' magic)")
    end = data.find(b"end_header")
    if end < 0:
        raise PlyError(f"{path}: PLY header has no 'end_header'")
    nl = data.find(b"\n", end)
    body_start = len(data) if nl < 0 else nl + 1
    fmt, elements = None, []
    for line in data[:end].decode("latin-1").splitlines():
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info", "ply"):
            continue
        if tok[0] == "format":
            fmt = tok[1] if len(tok) > 1 else None
        elif tok[0] == "element":
            if len(tok) != 3 or not (tok[2].isascii() and tok[2].isdigit()):
                raise PlyError(f"{path}: bad header line {line.strip()!r}; expected 'element NAME COUNT'")
            if tok[1] in [e["name"] for e in elements]:
                raise PlyError(f"{path}: element {tok[1]!r} is declared twice; {_FIX}")
            if len(tok[2]) > 18 or int(tok[2]) > len(data):
                raise PlyError(f"{path}: element {tok[1]!r} declares {tok[2][:30]} rows, more than the "
                               f"{len(data)}-byte file can hold; {_FIX}")
            elements.append({"name": tok[1], "count": int(tok[2]), "props": []})
        elif tok[0] == "property":
            if not elements:
                raise PlyError(f"{path}: property before any element")
            if len(tok) >= 3 and tok[-1] in [p[0] for p in elements[-1]["props"]]:
                raise PlyError(f"{path}: element {elements[-1]['name']!r} declares property {tok[-1]!r} twice; "
                               f"{_FIX}")
            if len(tok) == 5 and tok[1] == "list" and tok[2] in _TYPES and tok[3] in _TYPES:
                elements[-1]["props"].append((tok[4], "list", _TYPES[tok[2]], _TYPES[tok[3]]))
            elif len(tok) == 3 and tok[1] in _TYPES:
                elements[-1]["props"].append((tok[2], _TYPES[tok[1]]))
            else:
                raise PlyError(f"{path}: unknown PLY property {line.strip()!r}; expected 'property TYPE NAME' "
                               f"or 'property list TYPE TYPE NAME' with TYPE one of {sorted(_TYPES)}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise PlyError(f"{path}: unknown PLY format {fmt!r}")
    return fmt, elements, body_start


_FIX = "the header's element counts or properties disagree with the data; export the file again"


def _declared(elements) -> str:
    return ", ".join(f"{e['count']} {e['name']}" for e in elements)


def _parse_ascii(path, body: bytes, elements) -> dict:
    lines = [ln for ln in body.decode("latin-1").split("\n") if ln.strip()]
    li, parsed = 0, {}
    for el in elements:
        rows = [ln.split() for ln in lines[li:li + el["count"]]]
        li += el["count"]
        if len(rows) < el["count"]:
            raise PlyError(f"{path}: file ends inside element {el['name']!r} ({len(rows)} of {el['count']} "
                           f"lines); {_FIX}")
        n = len(el["props"])
        try:
            if any(p[1] == "list" for p in el["props"]):
                for r, row in enumerate(rows):
                    if n == 1 and not (row[0].isascii() and row[0].isdigit() and len(row) == 1 + int(row[0])):
                        raise PlyError(f"{path}: line {r} of element {el['name']!r} is {' '.join(row)!r}, not "
                                       f"a count followed by that many values; {_FIX}")
                parsed[el["name"]] = [np.array(r, np.float64) for r in rows]
                continue
            for r, row in enumerate(rows):
                if len(row) != n:
                    raise PlyError(f"{path}: line {r} of element {el['name']!r} has {len(row)} values, expected "
                                   f"{n} ({', '.join(p[0] for p in el['props'])}); {_FIX}")
            arr = np.array([v for row in rows for v in row], np.float64).reshape(-1, n)
        except ValueError as exc:
            if isinstance(exc, PlyError):
                raise
            raise PlyError(f"{path}: element {el['name']!r} holds a value that is not a number ({exc}); "
                           f"export the file again") from None
        parsed[el["name"]] = {p[0]: arr[:, i] for i, p in enumerate(el["props"])}
    if li < len(lines):
        raise PlyError(f"{path}: {len(lines) - li} data lines after the declared elements "
                       f"({_declared(elements)}); {_FIX}")
    return parsed


def _parse_binary(path, body: bytes, elements, order: str) -> dict:
    pos, parsed = 0, {}

    def need(nbytes, el):
        if pos + nbytes > len(body):
            raise PlyError(f"{path}: truncated binary PLY: element {el['name']!r} needs {nbytes} bytes at "
                           f"offset {pos} of the data, which holds {len(body)}; copy or export the file again")

    for el in elements:
        if not any(p[1] == "list" for p in el["props"]):
            dt = np.dtype([(p[0], order + p[1]) for p in el["props"]])
            need(dt.itemsize * el["count"], el)
            arr = np.frombuffer(body, dt, el["count"], pos)
            pos += dt.itemsize * el["count"]
            with np.errstate(invalid="ignore"):   # a signalling NaN stays NaN, without a warning
                parsed[el["name"]] = {p[0]: arr[p[0]].astype(np.float64) for p in el["props"]}
            continue
        if len(el["props"]) != 1:
            raise PlyError(f"{path}: element {el['name']!r} mixes lists and scalars, which is not supported")
        _, _, ct, it = el["props"][0]
        ct_dt, it_dt = np.dtype(order + ct), np.dtype(order + it)
        # fast path: all triangles
        tri = np.dtype([("n", ct_dt), ("i", it_dt, (3,))])
        if el["count"] and pos + tri.itemsize * el["count"] <= len(body):
            arr = np.frombuffer(body, tri, el["count"], pos)
            if np.all(arr["n"] == 3):
                parsed[el["name"]] = arr["i"].astype(np.int64)
                pos += tri.itemsize * el["count"]
                continue
        rows = []
        for _ in range(el["count"]):
            need(ct_dt.itemsize, el)
            n = int(np.frombuffer(body, ct_dt, 1, pos)[0])
            pos += ct_dt.itemsize
            if n < 0:
                raise PlyError(f"{path}: element {el['name']!r} has a list of {n} values at offset "
                               f"{pos - ct_dt.itemsize} of the data; {_FIX}")
            need(it_dt.itemsize * n, el)
            rows.append(np.frombuffer(body, it_dt, n, pos).astype(np.int64))
            pos += it_dt.itemsize * n
        parsed[el["name"]] = rows
    if body[pos:].strip(b"\r\n\t \x00"):
        raise PlyError(f"{path}: {len(body) - pos} bytes after the declared elements ({_declared(elements)}); "
                       f"{_FIX}")
    return parsed


def _colors(path, v: dict, types: dict):
    """(N, 3) float32 in [0, 1] from the vertex colour properties, or None; refuses out-of-range values."""
    for names in (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"), ("r", "g", "b")):
        if not all(n in v for n in names):
            continue
        c = np.stack([v[n] for n in names], axis=1)
        integer = types[names[0]][0] in "iu"
        if not np.isfinite(c).all():
            raise PlyError(f"{path}: {int((~np.isfinite(c)).any(1).sum())} vertex colours are NaN or infinite; "
                           f"give colours in 0..255 (integers) or 0..1 (floats)")
        top = 255.0 if integer or c.max() > 1.0 else 1.0
        bad = (c < 0).any(1) | (c > 255.0).any(1)
        if bad.any():
            i = int(np.argmax(bad))
            raise PlyError(f"{path}: {int(bad.sum())} vertex colours lie outside 0..255 (vertex {i}: "
                           f"{c[i].tolist()}); give colours in 0..255 (integers) or 0..1 (floats)")
        return (c / top).astype(np.float32)
    return None


def read_ply(path) -> dict:
    """Read a PLY mesh and check that its data agrees with its header.

    Returns a dict: ``vertices`` (N, 3) float64 in the file's units,
    ``faces`` (M, 3) int64 (polygons fan-triangulated), ``colors`` (N, 3) float32
    in [0, 1] (sRGB-encoded, as stored) or None when the file has no vertex colour.
    Raises PlyError naming the file for a header whose counts disagree with the data, a
    truncated file, face indices outside 0..N-1 and colours outside 0..255.
    """
    with open(path, "rb") as fh:
        data = fh.read()
    fmt, elements, body_start = _header(path, data)
    body = data[body_start:]
    if fmt == "ascii":
        parsed = _parse_ascii(path, body, elements)
    else:
        parsed = _parse_binary(path, body, elements, "<" if fmt == "binary_little_endian" else ">")
    if "vertex" not in parsed:
        raise PlyError(f"{path}: no 'vertex' element")
    v = parsed["vertex"]
    if not isinstance(v, dict) or not all(k in v for k in "xyz"):
        raise PlyError(f"{path}: vertex element lacks x, y or z")
    verts = np.stack([v["x"], v["y"], v["z"]], axis=1)
    faces = parsed.get("face", np.zeros((0, 3), np.int64))
    if isinstance(faces, dict):
        raise PlyError(f"{path}: element 'face' has no list property of vertex indices")
    if isinstance(faces, list):
        tris = []
        for r, row in enumerate(faces):
            if fmt == "ascii" and not (np.isfinite(row).all() and (row == np.round(row)).all()):
                raise PlyError(f"{path}: face {r} holds {row[1:].tolist()[:8]}, not whole vertex indices; {_FIX}")
            idx = row[1:].astype(np.int64) if fmt == "ascii" else row
            for k in range(1, len(idx) - 1):
                tris.append((idx[0], idx[k], idx[k + 1]))
        faces = np.asarray(tris, np.int64).reshape(-1, 3)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
        bad = (faces < 0).any(1) | (faces >= len(verts)).any(1)
        i = int(np.argmax(bad))
        raise PlyError(f"{path}: {int(bad.sum())} faces index vertices outside 0..{len(verts) - 1} (face {i}: "
                       f"{faces[i].tolist()}); {_FIX}")
    types = {p[0]: p[1] for p in next(e for e in elements if e["name"] == "vertex")["props"]}
    return {"vertices": verts, "faces": faces, "colors": _colors(path, v, types)}


def write_ply(path, vertices, faces, colors=None, comment: str = "patchvote, units mm") -> None:
    """Write a binary little-endian PLY atomically: the one PLY writer of the project.

    vertices: (N, 3) float, written as float32 (mm by convention); faces: (M, 3) int, written as
    ``list uchar int``; colors: None, (N, 3) uint8, or (N, 3) float in [0, 1] (rounded to uchar).
    """
    v = np.ascontiguousarray(vertices, np.float32).reshape(-1, 3)
    f = np.ascontiguousarray(faces, np.int32).reshape(-1, 3)
    props = "property float x\nproperty float y\nproperty float z\n"
    vdt = [("p", "<f4", 3)]
    if colors is not None:
        c = np.asarray(colors)
        c = np.clip(np.rint(c * 255) if np.issubdtype(c.dtype, np.floating) else c, 0, 255).astype(np.uint8)
        props += "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        vdt.append(("c", "u1", 3))
    head = (f"ply\nformat binary_little_endian 1.0\ncomment {comment}\nelement vertex {len(v)}\n"
            f"{props}element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    va = np.empty(len(v), vdt)
    va["p"] = v
    if colors is not None:
        va["c"] = c.reshape(-1, 3)
    fa = np.empty(len(f), [("n", "u1"), ("i", "<i4", 3)])
    fa["n"], fa["i"] = 3, f
    atomic_write_bytes(path, head.encode() + va.tobytes() + fa.tobytes())
