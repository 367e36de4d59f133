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


def read_ply(path) -> dict:
    """Read a PLY mesh.

    Returns a dict: ``vertices`` (N, 3) float64 in the file's units,
    ``faces`` (M, 3) int64 (polygons fan-triangulated), ``colors`` (N, 3) float32
    in [0, 1] (sRGB-encoded, as stored) or None when the file has no vertex colour.
    """
    with open(path, "rb") as fh:
        data = fh.read()
    if not data.startswith(b"ply"):
        raise PlyError(f"{path}: not a PLY file (missing 'ply' magic)")
    end = data.find(b"end_header")
    if end < 0:
        raise PlyError(f"{path}: PLY header has no 'end_header'")
    body_start = data.index(b"\n", end) + 1
    fmt, elements = None, []
    for line in data[:end].decode("latin-1").splitlines():
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info", "ply"):
            continue
        if tok[0] == "format":
            fmt = tok[1]
        elif tok[0] == "element":
            elements.append({"name": tok[1], "count": int(tok[2]), "props": []})
        elif tok[0] == "property":
            if not elements:
                raise PlyError(f"{path}: property before any element")
            if tok[1] == "list":
                elements[-1]["props"].append((tok[4], "list", _TYPES[tok[2]], _TYPES[tok[3]]))
            else:
                if tok[1] not in _TYPES:
                    raise PlyError(f"{path}: unknown PLY property type {tok[1]!r}")
                elements[-1]["props"].append((tok[2], _TYPES[tok[1]]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise PlyError(f"{path}: unknown PLY format {fmt!r}")
    body = data[body_start:]
    parsed = {}
    if fmt == "ascii":
        lines = body.decode("latin-1").split("\n")
        li = 0
        for el in elements:
            rows = lines[li:li + el["count"]]
            li += el["count"]
            if len(rows) < el["count"]:
                raise PlyError(f"{path}: file ends inside element {el['name']!r}")
            if any(p[1] == "list" for p in el["props"]):
                parsed[el["name"]] = [np.array(r.split(), np.float64) for r in rows]
            else:
                arr = np.array(" ".join(rows).split(), np.float64)
                n = len(el["props"])
                if arr.size != n * el["count"]:
                    raise PlyError(f"{path}: element {el['name']!r} has {arr.size} values, expected {n * el['count']}")
                parsed[el["name"]] = {p[0]: arr.reshape(-1, n)[:, i] for i, p in enumerate(el["props"])}
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        pos = 0
        for el in elements:
            if not any(p[1] == "list" for p in el["props"]):
                dt = np.dtype([(p[0], order + p[1]) for p in el["props"]])
                arr = np.frombuffer(body, dt, el["count"], pos)
                pos += dt.itemsize * el["count"]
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
                n = int(np.frombuffer(body, ct_dt, 1, pos)[0])
                pos += ct_dt.itemsize
                rows.append(np.frombuffer(body, it_dt, n, pos).astype(np.int64))
                pos += it_dt.itemsize * n
            parsed[el["name"]] = rows
    if "vertex" not in parsed:
        raise PlyError(f"{path}: no 'vertex' element")
    v = parsed["vertex"]
    if not all(k in v for k in "xyz"):
        raise PlyError(f"{path}: vertex element lacks x, y or z")
    verts = np.stack([v["x"], v["y"], v["z"]], axis=1)
    faces = parsed.get("face", np.zeros((0, 3), np.int64))
    if isinstance(faces, list):
        tris = []
        for row in faces:
            idx = row[1:].astype(np.int64) if fmt == "ascii" else row
            for k in range(1, len(idx) - 1):
                tris.append((idx[0], idx[k], idx[k + 1]))
        faces = np.asarray(tris, np.int64).reshape(-1, 3)
    colors = None
    for names in (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"), ("r", "g", "b")):
        if all(n in v for n in names):
            c = np.stack([v[n] for n in names], axis=1)
            prop_types = dict((p[0], p[1]) for p in elements[[e["name"] for e in elements].index("vertex")]["props"])
            scale = 255.0 if prop_types[names[0]] in ("u1", "i1") or c.max() > 1.0 else 1.0
            colors = (c / scale).astype(np.float32)
            break
    return {"vertices": verts, "faces": faces, "colors": colors}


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
