"""A BOP dataset's objects and a codebook's: one id is one object in both, and its name.

A dataset's ``models/obj_NNNNNN.ply`` and the codebook's object NNNNNN must be the same mesh, or
every detection of it is scored against another object's ground truth. They are the same when
the file's sha256 is the one the codebook recorded of the mesh it was made from (the manifest's
``mesh_sha256``; a 'models' object's source; a views folder's ``model_info.json``), or, where
the bytes differ (``gen render-scenes`` writes its own copy of each mesh, in mm), when the shapes
agree: the same diameter (within :data:`codebook.verify.DIAMETER_TOLERANCE`) and the same
bounding box (within that share of the diameter). Anything else is refused, naming both files
and both ids. Objects the dataset has no mesh of are not checked. :func:`report_names` gives the
names a report shows beside the ids.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gen.errors import InputError, PatchvoteError
from gen.formats.fileio import sha256_file


def models_folders(dataset, scene_dirs) -> list[Path]:
    """The ``models/`` folders of a dataset given as its root, a split or a scene folder: the
    root's own, and the one two levels above each scene folder (root/split/scene), present ones
    only, each once."""
    out: list[Path] = []
    for d in [Path(dataset) / "models", *(Path(s).parent.parent / "models" for s in scene_dirs)]:
        if d.is_dir() and d.absolute() not in out:
            out.append(d.absolute())
    return out


def recorded_mesh_sha256(manifest: dict, oid: int) -> str | None:
    """sha256 of the mesh file codebook object ``oid`` was made from, None where it is not known."""
    from codebook.inputs import mesh_file_sha256

    rec = manifest["objects"][str(oid)]
    if rec.get("mesh_sha256"):
        return rec["mesh_sha256"]
    src = rec.get("source") or {}
    if src.get("kind") == "models":
        return src.get("sha256")
    return mesh_file_sha256("views", src["path"]) if Path(src.get("path", "")).is_dir() else None


def _box(vertices) -> np.ndarray:
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    return np.concatenate([v.min(0), v.max(0)])


def check(codebook, dataset, scene_dirs) -> list[str]:
    """Refuse (InputError) a dataset whose ``models/obj_NNNNNN.ply`` is not the mesh of the
    codebook's object NNNNNN (module docstring). Returns the notes (one line each) on same-shaped
    copies of other bytes, for the caller to print once the run's other checks have passed.
    codebook: a :class:`codebook.search.Codebook`."""
    from codebook.manifest import object_name
    from codebook.verify import DIAMETER_TOLERANCE, load_mesh, object_mesh
    from gen.formats.bop import diameter

    notes = []
    m, folder = codebook.manifest, codebook.folder
    shas = {int(o): recorded_mesh_sha256(m, int(o)) for o in m["objects"]}
    for models in models_folders(dataset, scene_dirs):
        for oid in sorted(shas):
            ply = models / f"obj_{oid:06d}.ply"
            if not ply.is_file():
                continue
            got = sha256_file(ply)
            if got == shas[oid]:
                continue
            mine = object_mesh(folder, m, oid)
            theirs_v, _ = load_mesh(ply)
            mine_v, _ = load_mesh(mine)
            d_theirs, d_mine = diameter(theirs_v), float(m["objects"][str(oid)]["diameter"])
            tol = DIAMETER_TOLERANCE * d_mine
            if abs(d_theirs - d_mine) <= tol and np.abs(_box(theirs_v) - _box(mine_v)).max() <= tol:
                notes.append(f"note: {ply} is not byte for byte the mesh codebook {folder} built object {oid} "
                             f"from ({mine}), but has its shape (diameter {d_theirs:.2f} mm, the same bounding box)")
                continue
            other = next((o for o, s in shas.items() if s == got and o != oid), None)
            also = (f"; it is the mesh of the codebook's object {other} ({object_name(m, other)})"
                    if other is not None else "")
            raise InputError(
                f"{ply} (the dataset's object {oid}) is not the mesh of codebook {folder}'s object {oid} "
                f"({object_name(m, oid)}, {mine}): sha256 {got[:12]} vs {(shas[oid] or 'unrecorded')[:12]}, "
                f"diameter {d_theirs:.2f} vs {d_mine:.2f} mm{also}; the dataset and the codebook number their "
                f"objects differently: rebuild the codebook with the dataset's ids (codebook build --ids), or "
                f"detect in a dataset of these objects")
    return notes


def report_names(results, dataset, oids) -> dict[str, str]:
    """{obj_id (str): name} of the objects ``oids`` of a report: the names the codebook of the run
    the results belong to records (the run's ``conf.json`` names it), else those the dataset's
    ``scene_meta.json`` files record (``gen render-scenes``), else the stem of the dataset's
    model file (``obj_000005``), else the id."""
    from codebook import manifest as mf
    from gen.formats.bopscene import find_scenes

    from .runfolder import read_run_record

    names: dict[int, str] = {}
    try:
        rec = read_run_record(Path(results).resolve().parent) or {}
        cb = (rec.get("inputs") or {}).get("codebook")
        if isinstance(cb, str):
            names = mf.object_names(mf.read(cb))
    except (PatchvoteError, OSError, ValueError):
        names = {}   # a codebook moved, removed or changed since the run: the dataset's names
    want = {int(o) for o in oids} - set(names)
    if want:
        try:
            scenes = find_scenes(dataset)
        except OSError:
            scenes = []
        for s in scenes:
            try:
                objs = json.loads((s / "scene_meta.json").read_text()).get("objects") or {}
                for k, v in objs.items():
                    if int(k) in want and isinstance(v, dict) and isinstance(v.get("name"), str) and v["name"]:
                        names.setdefault(int(k), v["name"])
            except (OSError, ValueError, AttributeError, TypeError):
                continue
    for o in sorted({int(o) for o in oids} - set(names)):
        names[o] = f"obj_{o:06d}" if _model_file(dataset, o) else str(o)
    return {str(o): names[int(o)] for o in sorted({int(o) for o in oids})}


def _model_file(dataset, oid: int) -> bool:
    dataset = Path(dataset).absolute()
    return any((p / "models" / f"obj_{oid:06d}.ply").is_file() for p in [dataset, *dataset.parents][:3])
