"""Checking a built codebook whole (``codebook verify``) and the checks the detector and
``Codebook.open`` share with it.

:func:`verify` lists every problem, one line each naming the file ([] = sound): the manifest
(:func:`codebook.manifest.read`: structure, ranges, records that agree, its digest), every shard
(sha256, size, entry count, header obj_id, F, feature dtype, and every value finite and in range:
:func:`shard_values`), every object's views and mesh (:func:`object_mesh`, views.json against
its recorded sha256), the descriptor weights (when still there) and the index (present, sha256,
size, dimension F, entry count, built from these shard records). A codebook it calls sound is one
``Codebook.open`` and the detector accept.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gen.errors import ConfError, FormatError, InputError, PatchvoteError
from gen.formats.fileio import sha256_file

from . import manifest as mf
from .shard import read_shard

UNIT_TOLERANCE = 1e-3   # a stored feature's or quaternion's norm may differ from 1 by this much (float16)
CHUNK = 65536           # rows checked at a time (shards are memory-mapped)
DIAMETER_TOLERANCE = 1e-3   # a mesh's diameter may differ from the manifest's by this share (float32 vertices)


def shard_values(arrays: dict, path) -> list[str]:
    """The value problems of one shard's arrays (:mod:`codebook.shard`), one line each naming
    ``path``: features finite with unit norm, quaternions finite and unit, offsets and points
    finite, points in front of the camera (z > 0), view ids and pixels >= 0, patch sizes finite
    and > 0. Reads the arrays in chunks of :data:`CHUNK` rows."""
    bad: dict = {}
    n = len(arrays["features"])
    for a in range(0, n, CHUNK):
        sl = slice(a, min(n, a + CHUNK))
        f = np.asarray(arrays["features"][sl], np.float32)
        q = np.asarray(arrays["quaternions"][sl], np.float64)
        with np.errstate(all="ignore"):
            fn = np.linalg.norm(f.astype(np.float64), axis=1)
            qn = np.linalg.norm(q, axis=1)
            pts = np.asarray(arrays["points"][sl])
            px = np.asarray(arrays["patch_px"][sl])
            rows = {
                "features not finite": ~np.isfinite(f).all(1),
                f"features not of unit norm (|norm - 1| > {UNIT_TOLERANCE:g})": np.isfinite(fn) & ~(
                    np.abs(fn - 1) <= UNIT_TOLERANCE),
                "quaternions not finite and unit": ~(np.abs(qn - 1) <= UNIT_TOLERANCE),
                "offsets not finite": ~np.isfinite(np.asarray(arrays["offsets"][sl])).all(1),
                "points not finite or behind the camera (z <= 0)": ~(np.isfinite(pts).all(1) & (pts[:, 2] > 0)),
                "view_ids negative": np.asarray(arrays["view_ids"][sl]) < 0,
                "pixels negative": (np.asarray(arrays["pixels"][sl]) < 0).any(1),
                "patch_px not finite and > 0": ~(np.isfinite(px) & (px > 0)),
            }
        for what, r in rows.items():
            if r.any():
                first, count = bad.get(what, (None, 0))
                bad[what] = (first if first is not None else a + int(np.flatnonzero(r)[0]), count + int(r.sum()))
    return [f"{path}: {count} of {n} entries have {what} (the first: entry {first}); the shard is corrupt: "
            f"rebuild the object (codebook build --replace)" for what, (first, count) in bad.items()]


def check_shard(folder: Path, m: dict, s: dict, sha: bool, values: bool) -> dict:
    """One shard record ``s`` of manifest ``m`` checked against its file: size (stat), then (sha)
    its sha256, its header (format, obj_id, entry count), its arrays' shapes, F and dtype, and
    (values) :func:`shard_values`. Returns its arrays; FormatError naming the file at the first
    problem."""
    p = folder / "shards" / s["file"]
    if not p.is_file():
        raise FormatError(f"{p}: shard missing; run 'codebook verify' and rebuild the object (codebook build "
                          f"--replace)")
    size = p.stat().st_size
    if size != s["bytes"] and not sha:   # with sha, a changed file is named by its checksum first
        raise FormatError(f"{p}: {size} bytes, the manifest records {s['bytes']}: the shard is truncated or was "
                          f"replaced; rebuild the object (codebook build --replace)")
    meta, arrs = read_shard(p, s["sha256"] if sha else None)
    if size != s["bytes"]:
        raise FormatError(f"{p}: {size} bytes, the manifest records {s['bytes']}; rebuild the object (codebook "
                          f"build --replace)")
    if meta.get("obj_id") != str(s["obj_id"]):
        raise FormatError(f"{p}: holds the entries of object {meta.get('obj_id')!r}, the manifest records object "
                          f"{s['obj_id']}; shard files were swapped or renamed: rebuild both objects (codebook "
                          f"build --replace)")
    n = len(arrs["features"])
    if n != s["entries"] or meta.get("entries", str(n)) != str(n):
        raise FormatError(f"{p}: holds {n} entries, the manifest says {s['entries']}; rebuild the object")
    F, dtype = int(m["descriptor"]["feature_dim"]), m["descriptor"]["feature_dtype"]
    if arrs["features"].shape[1] != F or arrs["features"].dtype.name != dtype:
        raise FormatError(f"{p}: features {arrs['features'].dtype.name} of dimension {arrs['features'].shape[1]}, "
                          f"the manifest's descriptor has F = {F}, {dtype}; rebuild the object")
    if values:
        problems = shard_values(arrs, p)
        if problems:
            raise FormatError(problems[0])
    return arrs


def mesh_candidates(folder, m: dict, oid: int) -> list[tuple[Path, str | None]]:
    """(file, recorded sha256) of the meshes object ``oid`` may be verified against, in the order
    they are looked for: a 'models' object's mesh file, the model.npz of its views folder, the
    model.npz of the codebook's own ``views/obj_<id>``."""
    o = m["objects"][str(oid)]
    src = o["source"]
    cands = [(Path(src["path"]), src["sha256"])] if src["kind"] == "models" else []
    if o["views"]:
        cands.append((Path(o["views"]) / "model.npz", o["model_sha256"]))
    own = Path(folder) / "views" / f"obj_{oid:06d}" / "model.npz"
    if own not in [p for p, _ in cands]:
        cands.append((own, o["model_sha256"]))
    return cands


def find_mesh(folder, m: dict, oid: int) -> Path | None:
    """The first of :func:`mesh_candidates` present, None if none is; InputError naming the object
    and the file when it is not what the codebook was built from (views re-rendered with another
    mesh, mesh replaced, or a model.npz that was not there at the build)."""
    fix = "rebuild the object from its views or mesh as they are now (codebook build --replace)"
    for p, sha in mesh_candidates(folder, m, oid):
        if not p.is_file():
            continue
        if sha is None:
            raise InputError(f"object {oid}: {p} was not there when codebook {folder} was built (the entries were "
                             f"cut from views without a model), so it is not what the codebook holds; {fix}")
        got = sha256_file(p)
        if got != sha:
            raise InputError(f"object {oid}: {p} changed since codebook {folder} was built (sha256 {got[:12]}..., "
                             f"the manifest records {sha[:12]}...): the views were re-rendered or the mesh replaced, "
                             f"and the codebook's entries are not of this mesh; {fix}")
        return p
    return None


def object_mesh(folder, m: dict, oid: int) -> Path:
    """:func:`find_mesh`, and InputError naming the object and the files looked for when none is there."""
    p = find_mesh(folder, m, oid)
    if p is None and all(sha is None for _, sha in mesh_candidates(folder, m, oid)):
        raise InputError(f"object {oid}: codebook {folder} was built from views without a mesh (no model.npz in "
                         f"{m['objects'][str(oid)]['views'] or 'its views'}), so the detector cannot verify it; "
                         f"render the views with 'gen render-views' (which writes model.npz) and rebuild the "
                         f"object (codebook build --replace)")
    if p is None:
        looked = ", ".join(str(p) for p, _ in mesh_candidates(folder, m, oid))
        raise InputError(f"object {oid}: its mesh is not found (looked for {looked}); the codebook was built from "
                         f"views or a mesh that is no longer there: put them back, or rebuild the object "
                         f"(codebook build --replace)")
    return p


def load_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64 mm, faces (F, 3) int64) of a prepared ``model.npz`` (read as the
    renderer reads it) or a mesh file."""
    p = Path(path)
    if p.suffix == ".npz":
        from gen.viewplan import read_mesh
        m = read_mesh(p)
        return m["vertices"], m["faces"]
    from gen.models import load_model
    m = load_model(p)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def check_diameter(folder, m: dict, oid: int, path, measured: float) -> None:
    """InputError naming object ``oid`` and its mesh ``path`` when the mesh's diameter ``measured``
    (mm) differs from the manifest's by more than :data:`DIAMETER_TOLERANCE` of it."""
    want = float(m["objects"][str(oid)]["diameter"])
    if not abs(float(measured) - want) <= DIAMETER_TOLERANCE * want:
        raise InputError(f"object {oid}: {path} has a diameter of {measured:.2f} mm, codebook {folder} records "
                         f"{want:.2f} mm: it is not the mesh the codebook was built from; rebuild the object "
                         f"(codebook build --replace)")


def views_problems(folder: Path, m: dict, oid: str) -> tuple[list[str], dict | None]:
    """Object ``oid``'s views folder and mesh against its record: the folder and its views.json
    present with the recorded sha256 and centre (:func:`_centre_problems`), and its mesh
    (:func:`object_mesh`); one line each, naming the file. Also returns the views.json it read
    (parsed; None where it read none), for the in-plane check."""
    o = m["objects"][oid]
    out, index = [], None
    gone = bool(o["views"]) and not Path(o["views"]).is_dir()
    if gone:
        out.append(f"{o['views']}: object {oid}'s views folder is gone (moved or deleted since the build): pictures "
                   f"and the detector's mesh come from it; put it back or rebuild the object (codebook build "
                   f"--replace)")
    elif o["views"] and o["views_sha256"] is not None:
        j = Path(o["views"]) / "views.json"
        if not j.is_file():
            out.append(f"{j}: object {oid}'s views index is gone; put it back or rebuild the object (codebook build "
                       f"--replace)")
        elif sha256_file(j) != o["views_sha256"]:
            out.append(f"{j}: object {oid}'s views were re-rendered since the build (sha256 differs from the "
                       f"manifest's); its entries are not of these views: rebuild the object (codebook build "
                       f"--replace)")
        else:
            index, unread = _read_index(j)
            out += unread or _centre_problems(index, j, o, oid)
    try:
        p = find_mesh(folder, m, int(oid))
        if p is None and not gone:
            object_mesh(folder, m, int(oid))
        if p is not None:
            from gen.formats.bop import diameter
            check_diameter(folder, m, int(oid), p, diameter(load_mesh(p)[0]))
    except PatchvoteError as exc:
        out.append(str(exc))
    return out, index


def _read_index(views_json: Path) -> tuple[dict | None, list[str]]:
    """(views.json parsed, []) or (None, [one line naming it]) where it cannot be read."""
    try:
        return json.loads(views_json.read_text()), []
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        return None, [f"{views_json}: cannot be read ({exc}); re-render the views and rebuild the object"]


def _centre_problems(index: dict, views_json: Path, o: dict, oid: str) -> list[str]:
    """The record's centre against its (unchanged) views.json's (read as ``index``): the votes
    point at that centre."""
    try:
        c = np.asarray(index["centre"], np.float64)
    except (ValueError, KeyError, TypeError) as exc:
        return [f"{views_json}: its centre cannot be read ({exc}); re-render the views and rebuild the object"]
    if c.shape != (3,) or not np.allclose(c, o["centre"], rtol=0, atol=1e-6):
        return [f"{views_json}: centre {c.tolist()}, the manifest records {o['centre']} for object {oid}: the votes "
                f"point at the views' centre, so the detector's poses would be shifted; rebuild the object (codebook "
                f"build --replace)"]
    return []


INPLANE_TOLERANCE_DEG = 0.1   # an entry's in-plane angle may differ from its plan's by this much (float32)


def inplane_problems(index: dict, views_json: Path, shards: list, plan, oid: str) -> list[str]:
    """Object ``oid``'s entries against the in-plane plan the manifest records (``config.inplane``,
    degrees): each entry's rotation must be ``Rz(a) @ R_view`` of its view in ``views_json`` (read
    as ``index``) for an angle ``a`` of the plan (:mod:`codebook.entries`), within
    :data:`INPLANE_TOLERANCE_DEG`. shards: [(file name, arrays)]. One line naming the shard and the
    angles found otherwise."""
    from gen.rotations import inplane_deg

    from .votes import matrix_from_quat

    try:
        R = {int(v["id"]): np.asarray(v["R"], np.float64).reshape(3, 3) for v in index["views"]}
    except (ValueError, KeyError, TypeError) as exc:
        return [f"{views_json}: its views' rotations cannot be read ({exc}); re-render the views and rebuild the object"]
    want = np.asarray(plan, np.float64)
    out = []
    for name, a in shards:
        vid = np.asarray(a["view_ids"], np.int64)
        missing = sorted(set(np.unique(vid).tolist()) - set(R))
        if missing:
            out.append(f"{name}: entries of object {oid} cut from views {missing[:5]} that {views_json} does not "
                       f"list; rebuild the object (codebook build --replace)")
            continue
        Rv = np.stack([R[i] for i in vid.tolist()]) if len(vid) else np.zeros((0, 3, 3))
        with np.errstate(all="ignore"):   # a corrupt quaternion is shard_values' to name; here it is off-plan
            Re = matrix_from_quat(np.asarray(a["quaternions"], np.float64))
            ang = inplane_deg(Re, Rv)
            off_axis = ~(np.abs(np.einsum("nj,nj->n", Re[:, 2], Rv[:, 2]) - 1.0) <= 1e-4)   # (Re Rv^T)[2, 2]
        d = np.abs((ang[:, None] - want[None, :] + 180.0) % 360.0 - 180.0).min(axis=1) if len(ang) else ang
        bad = off_axis | (d > INPLANE_TOLERANCE_DEG)
        if bad.any():
            found = np.unique(np.round(ang[bad], 1))
            out.append(f"{name}: {int(bad.sum())} of {len(vid)} entries of object {oid} are not views of "
                       f"{views_json} turned by an in-plane angle of the manifest's plan {list(plan)} (found "
                       f"{'off-axis turns' if off_axis.any() else ''}{' and ' if off_axis.any() and len(found) else ''}"
                       f"{'angles ' + str(found[:8].tolist()) if len(found) else ''}): the shards were cut with another "
                       f"plan; rebuild the object (codebook build --replace with the plan you want)")
    return out


def verify(folder) -> list[str]:
    """Every problem of codebook ``folder``, one line each naming the file ([] = sound; see the
    module docstring)."""
    folder = Path(folder)
    try:
        m = mf.read(folder)
    except FormatError as exc:
        return [str(exc)]
    problems, shards = [], {}
    for s in m["shards"]:
        try:
            arrs = check_shard(folder, m, s, sha=True, values=False)
        except FormatError as exc:
            problems.append(str(exc))
            continue
        problems += shard_values(arrs, folder / "shards" / s["file"])
        shards.setdefault(str(s["obj_id"]), []).append((s["file"], arrs))
    plan = mf.entry_settings(m["config"])["inplane"]
    for oid in sorted(m["objects"], key=int):
        views, index = views_problems(folder, m, oid)
        problems += views
        o = m["objects"][oid]
        if not views and o["views"]:
            j = Path(o["views"]) / "views.json"
            if index is None:   # views recorded without a checksum: views_problems did not read them
                index, unread = _read_index(j)
                if unread:
                    problems += unread
                    continue
            problems += inplane_problems(index, j, shards.get(oid, []), plan, oid)
    w = Path(m["descriptor"]["weights"])
    if w.is_file() and sha256_file(w) != m["descriptor"]["sha256"]:
        problems.append(f"{w}: the descriptor weights changed since the build (sha256 differs from the "
                        f"manifest's); features of new scenes would not match the codebook: rebuild it")
    total = sum(s["entries"] for s in m["shards"])
    rec = m["index"]
    F = int(m["descriptor"]["feature_dim"])
    if not rec:
        problems.append(f"{folder}: no index recorded; run 'codebook build' on the folder again")
    elif rec["shards"] != mf.shards_digest(m["shards"]):
        problems.append(f"{folder / rec['file']}: built from other shards than the manifest lists; rebuild it")
    elif not (folder / rec["file"]).is_file():
        problems.append(f"{folder / rec['file']}: index file missing")
    else:
        try:
            idx = load_index(folder, rec)
            problems += index_problems(folder / rec["file"], idx, F, total)
        except (FormatError, ConfError) as exc:
            problems.append(str(exc))
    return problems


def stored_index(folder, m: dict) -> dict | None:
    """Manifest ``m``'s index record where its file is there and was built from these shard records
    (what ``Codebook.open`` loads); None where the index must be rebuilt (in memory)."""
    rec = m.get("index")
    ok = rec and rec.get("shards") == mf.shards_digest(m["shards"]) and (Path(folder) / rec["file"]).is_file()
    return rec if ok else None


def load_index(folder: Path, rec: dict):
    """The index file of record ``rec`` (sha256, then size checked; FormatError naming it)."""
    from . import index as cbindex

    p = folder / rec["file"]
    try:
        idx = cbindex.load(p, rec["sha256"], dict(cbindex.DEFAULTS, **rec["params"]))
    except RuntimeError as exc:   # faiss refusing the bytes a record vouches for
        raise FormatError(f"{p}: not a faiss index ({str(exc).strip().splitlines()[0][:120]}); rebuild the index "
                          f"with 'codebook build' on the same folder") from None
    if p.stat().st_size != rec["bytes"]:
        raise FormatError(f"{p}: {p.stat().st_size} bytes, the manifest records {rec['bytes']}; rebuild the index "
                          f"with 'codebook build' on the same folder")
    return idx


def index_problems(path: Path, idx, F: int, total: int) -> list[str]:
    """A loaded index's dimension and entry count against the codebook's F and entries."""
    out = []
    if idx.d != F:
        out.append(f"{path}: an index of dimension {idx.d}, the codebook's features have F = {F}; rebuild it with "
                   f"'codebook build' on the same folder")
    if idx.ntotal != total:
        out.append(f"{path}: index holds {idx.ntotal} entries, the shards {total}; rebuild it with 'codebook build' "
                   f"on the same folder")
    return out
