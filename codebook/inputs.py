"""The build's inputs: their object ids (the one rule of :func:`gen.formats.bop.object_ids`), names
and mesh checksums.

Ids: ``--ids`` if given; else a views folder's recorded id (``model_info.json``'s ``"obj_id"``,
written by ``gen render-views --obj-id N`` or taken from a BOP mesh name ``obj_NNNNNN.ply``; views
rendered straight in Blender: the BOP file name of the mesh their ``views.json`` names); else a
mesh file's BOP name ``obj_NNNNNN.ply``; else the position 1, 2, ... of the input. ``--ids`` that
differ from a folder's recorded id, one id given twice, two inputs whose defaults are the same id,
and inputs of which only some carry an id are refused. Names: ``--names``, else the stem of the
mesh (:func:`names_from_flags`, :func:`default_name`). One mesh under two ids is refused too
(:func:`check_meshes` compares the mesh checksums of :func:`mesh_sha256`).
"""
from __future__ import annotations

from pathlib import Path

from gen.errors import ConfError, FormatError, InputError
from gen.formats.bop import check_object_id
from gen.formats.bop import model_file_id as bop_id
from gen.formats.bop import object_ids as id_rule
from gen.formats.fileio import sha256_file
from gen.formats.jsonfile import parse_json


def read_model_info(folder) -> dict:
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


def recorded(folder) -> tuple[int, str] | None:
    """(object id, where it is recorded) of a views folder, None when none is: its
    ``model_info.json``'s ``obj_id`` (``gen render-views``), else the BOP file name
    ``obj_NNNNNN.ply`` of the mesh its ``views.json`` says it was rendered from (views rendered
    straight in Blender, ``gen/render_views.py``, have no model_info.json)."""
    rec = read_model_info(folder)
    if "obj_id" in rec:
        path = Path(folder) / "model_info.json"
        how = rec.get("obj_id_from")
        return check_object_id(rec["obj_id"], str(path)), f"{path}" + (f" ({how})" if isinstance(how, str) else "")
    try:
        model = parse_json((Path(folder) / "views.json").read_bytes()).get("model")
    except (OSError, ValueError, AttributeError):
        return None   # (an unreadable views.json is refused, naming it, when the build checks the views)
    path = model.get("path") if isinstance(model, dict) else None
    oid = bop_id(path) if isinstance(path, str) else None
    return None if oid is None else (oid, f"BOP file name {Path(path).name} of the mesh its views.json names")


def recorded_id(folder) -> int | None:
    """The object id a views folder records (:func:`recorded`), None when none is."""
    rec = recorded(folder)
    return None if rec is None else rec[0]


def object_ids_from(paths: list, ids: list | None, kind: str = "views") -> dict[int, tuple[str, str]]:
    """{obj_id: (path, where the id came from)} of the command line's inputs (``kind`` 'views'
    folders or 'models' files), in input order, by the rule of :func:`gen.formats.bop.object_ids`.
    ConfError for its refusals and for ``--ids`` that differ from a folder's recorded id;
    FormatError for a views folder without ``views.json``."""
    recs = None
    if kind == "views":
        recs = []
        for p in paths:
            if not (Path(p) / "views.json").is_file():
                raise FormatError(f"{Path(p) / 'views.json'}: missing; expected a views folder rendered by "
                                  f"'gen render-views'")
            recs.append(recorded(p))
        if ids is not None and len(ids) == len(paths):
            for p, i, rec in zip(paths, ids, recs):
                if rec is not None and check_object_id(i, "--ids") != rec[0]:
                    raise ConfError(f"--ids gives {p} id {i}, but the folder records id {rec[0]} ({rec[1]}); "
                                    f"give --ids {rec[0]} or re-render the views with --obj-id {i}")
    return id_rule(paths, ids, recs, "--views" if kind == "views" else "--models")


def default_name(kind: str, path) -> str:
    """An object's name when none is given: the stem of its mesh file (``obj_000005``,
    ``driller``); for a views folder, of the mesh its ``model_info.json`` says it was made from,
    else the folder's own name."""
    path = Path(path)
    if kind != "views":
        return path.stem
    try:
        made = read_model_info(path).get("made_from")
    except FormatError:
        made = None
    src = made.get("path") if isinstance(made, dict) else None
    if isinstance(src, str) and src.startswith("builtin:"):   # a built-in object (gen.procedural): its name
        return src.split(":", 1)[1] or path.name
    return Path(src).stem if isinstance(src, str) and not src.startswith("<") and Path(src).stem else path.name


def check_name(name, what: str) -> str:
    """``name`` as an object's name: a non-empty string of at most 200 characters on one line;
    ConfError starting with ``what`` otherwise."""
    if not isinstance(name, str) or not name.strip() or any(c in name for c in "\r\n\t") or len(name) > 200:
        raise ConfError(f"{what} is not a name; expected a non-empty word of at most 200 characters on one line")
    return name


def names_from_flags(names: list | None, inputs: dict, kind: str = "views") -> dict[int, str]:
    """{obj_id: name} of {obj_id: path} ``inputs`` (in input order): ``names`` (``--names``, one per
    input) or :func:`default_name`. ConfError for a count that differs, an empty name, a name with
    a line break, or one name given twice."""
    if names is None:
        return {oid: default_name(kind, p) for oid, p in inputs.items()}
    names = list(names)
    if len(names) != len(inputs):
        raise ConfError(f"--names: {len(inputs)} inputs but {len(names)} names; give one name per input, in the "
                        f"order of the inputs")
    out: dict[int, str] = {}
    for (oid, p), n in zip(inputs.items(), names):
        check_name(n, f"--names: {n!r} (for {p}, object {oid})")
        if n in out.values():
            first = next(o for o, v in out.items() if v == n)
            raise ConfError(f"--names: {n!r} is given twice (objects {first} and {oid}); give each object its "
                            f"own name")
        out[oid] = n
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
    made = read_model_info(path).get("made_from")
    sha = made.get("sha256") if isinstance(made, dict) else None
    return sha if isinstance(sha, str) else None


def mesh_file_sha256(kind: str, path) -> str | None:
    """sha256 of the mesh file an input was made from: a mesh file's own; a views folder's
    ``model_info.json`` ``made_from`` sha256 (None when it records none). What a dataset's
    ``models/obj_NNNNNN.ply`` is compared with."""
    if kind != "views":
        return sha256_file(path)
    try:
        made = read_model_info(path).get("made_from")
    except FormatError:
        return None
    sha = made.get("sha256") if isinstance(made, dict) else None
    return sha if isinstance(sha, str) and len(sha) == 64 else None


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
