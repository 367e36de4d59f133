"""A BOP dataset's meshes against a codebook's objects: one id is one object in both.

A dataset's ``models/obj_NNNNNN.ply`` and the codebook's object NNNNNN must be the same mesh, or
every detection of it is scored against another object's ground truth. They are the same when
the file's sha256 is the one the codebook recorded of the mesh it was made from (the manifest's
``mesh_sha256``; a 'models' object's source; a views folder's ``model_info.json``), or, where
the bytes differ (``gen render-scenes`` writes its own copy of each mesh, in mm), when the shapes
agree: the same diameter (within :data:`codebook.verify.DIAMETER_TOLERANCE`) and the same
bounding box (within that share of the diameter). Anything else is refused, naming both files
and both ids. Objects the dataset has no mesh of are not checked.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gen.errors import InputError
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
