"""The build's inputs and their object ids: from metadata, never from the digits of a name.

* A views folder (``gen render-views``) carries its id in ``model_info.json`` (``"obj_id"``,
  written by ``gen render-views --obj-id N``, or taken from a BOP mesh name ``obj_NNNNNN.ply``);
  ``--ids`` may give it too; when both are given they must agree.
* A mesh file (``--models``) has its id from ``--ids`` or from its name when that is exactly BOP's
  ``obj_NNNNNN.ply`` (the format's own metadata); any other name needs ``--ids``.

Ids are positive integers (not bools). One mesh under two ids, or one id given twice, is refused
(:func:`check_meshes` compares the mesh checksums of :func:`mesh_sha256`).
"""
from __future__ import annotations

from pathlib import Path

from gen.errors import ConfError, FormatError, InputError
from gen.formats.bop import model_file_id as bop_id
from gen.formats.fileio import sha256_file
from gen.formats.jsonfile import parse_json

def check_id(value, what: str) -> int:
    """``value`` as a positive integer object id; ConfError naming ``what`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfError(f"{what}: object id {value!r}; expected a positive integer (1, 2, ...)")
    return int(value)


def model_info(folder) -> dict:
    """A views folder's ``model_info.json`` as a dict ({} when there is none); FormatError naming
    the file when it is not a JSON object."""
    path = Path(folder) / "model_info.json"
    if not path.is_file():
        return {}
    try:
        rec = parse_json(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise FormatError(f"{path}: not valid JSON ({str(exc)[:200]}); render the views again") from None
    if not isinstance(rec, dict):
        raise FormatError(f"{path}: expected a JSON object, got {type(rec).__name__}; render the views again")
    return rec


def recorded_id(folder) -> int | None:
    """The object id a views folder records (None: none recorded): its ``model_info.json``'s
    ``obj_id`` (``gen render-views``), else the BOP file name ``obj_NNNNNN.ply`` of the mesh its
    ``views.json`` says it was rendered from (views rendered straight in Blender,
    ``gen/render_views.py``, have no model_info.json)."""
    rec = model_info(folder)
    if "obj_id" in rec:
        return check_id(rec["obj_id"], str(Path(folder) / "model_info.json"))
    try:
        model = parse_json((Path(folder) / "views.json").read_bytes()).get("model")
    except (OSError, ValueError, AttributeError):
        return None   # (an unreadable views.json is refused, naming it, when the build checks the views)
    path = model.get("path") if isinstance(model, dict) else None
    return bop_id(path) if isinstance(path, str) else None


def object_ids(paths: list, ids: list | None, kind: str = "views") -> dict:
    """{obj_id: path} of the command line's inputs (``kind`` 'views' folders or 'models' files).

    ``ids`` (``--ids``) in order; else each views folder's recorded id, or each mesh's BOP file
    name. ConfError for counts that differ, an id not positive, an id given twice, a recorded
    id that differs from ``--ids``, or an input without an id."""
    if ids is not None and len(ids) != len(paths):
        raise ConfError(f"--ids: {len(paths)} inputs but {len(ids)} ids; give one id per input")
    out: dict[int, str] = {}
    for n, p in enumerate(paths):
        given = check_id(ids[n], "--ids") if ids is not None else None
        if kind == "views":
            if not (Path(p) / "views.json").is_file():
                raise FormatError(f"{Path(p) / 'views.json'}: missing; expected a views folder rendered by "
                                  f"'gen render-views'")
            rec = recorded_id(p)
            if given is not None and rec is not None and given != rec:
                raise ConfError(f"--ids gives {p} id {given}, but its model_info.json records id {rec}; "
                                f"give --ids {rec} or re-render the views with --obj-id {given}")
            oid = given if given is not None else rec
            if oid is None:
                raise ConfError(f"{p}: no object id (its model_info.json records none); pass --ids, or "
                                f"re-render the views with 'gen render-views --obj-id N'")
        else:
            oid = given if given is not None else bop_id(p)
            if oid is None:
                raise ConfError(f"{p}: no object id (only a BOP file name obj_NNNNNN.ply carries one); pass --ids")
        if oid in out:
            raise ConfError(f"object id {oid} is given twice ({out[oid]} and {p}); give each input its own id "
                            f"with --ids")
        out[oid] = p
    return out


def mesh_sha256(kind: str, path) -> str | None:
    """The checksum that identifies an input's mesh: a views folder's ``model.npz`` (the prepared
    mesh), else its ``model_info.json`` ``made_from`` sha256; a mesh file's own sha256. None when
    a views folder records no mesh."""
    path = Path(path)
    if kind != "views":
        return sha256_file(path)
    if (path / "model.npz").is_file():
        return sha256_file(path / "model.npz")
    made = model_info(path).get("made_from")
    sha = made.get("sha256") if isinstance(made, dict) else None
    return sha if isinstance(sha, str) else None


def check_inputs(kind: str, inputs: dict) -> dict:
    """Check the API's {obj_id: path} before anything is written: ids positive, every path there
    (views folders: ``views.json``; a folder's recorded id equal to the key). Returns
    {obj_id: mesh sha256 or None}."""
    meshes = {}
    for oid, p in inputs.items():
        p = Path(p)
        if kind == "views":
            if not (p / "views.json").is_file():
                raise FormatError(f"{p / 'views.json'}: missing; expected a views folder rendered by 'gen render-views'")
            rec = recorded_id(p)
            if rec is not None and rec != oid:
                raise InputError(f"{p} is given as object {oid}, but its model_info.json records object {rec}; "
                                 f"build it as object {rec} or re-render the views with --obj-id {oid}")
        elif not p.is_file():
            raise InputError(f"{p}: mesh file not found; expected a PLY, OBJ, STL or .npz model")
        meshes[oid] = mesh_sha256(kind, p)
    return meshes


def check_meshes(meshes: dict, paths: dict, known: dict | None = None) -> None:
    """Refuse one mesh under two ids. meshes: {obj_id: sha256 or None} of the new inputs; paths:
    {obj_id: path}; known: {obj_id: (sha256 or None, where)} of objects already in the codebook
    that stay there."""
    where_from: dict[Path, int] = {}
    for oid in sorted(meshes):
        p = Path(paths[oid]).resolve()
        if p in where_from:
            raise InputError(f"{paths[oid]} is given twice, as objects {where_from[p]} and {oid}; one input is "
                             f"one object: drop one of them")
        where_from[p] = oid
    seen: dict[str, tuple[int, str]] = {}
    for oid, (sha, where) in sorted((known or {}).items()):
        if sha:
            seen.setdefault(sha, (oid, where))
    for oid in sorted(meshes):
        sha = meshes[oid]
        if not sha:
            continue
        other = seen.get(sha)
        if other is not None and other[0] != oid:
            raise InputError(f"{paths[oid]} (object {oid}) holds the same mesh (sha256 {sha[:12]}) as object "
                             f"{other[0]} ({other[1]}); one mesh is one object: drop one of them or fix the ids")
        seen[sha] = (oid, str(paths[oid]))
