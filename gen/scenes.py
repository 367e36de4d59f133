"""The render-scenes stage on the host: prepare the models, run Blender, return the scene folder.

``main(conf, models, output, mode='new') -> Path`` where models maps BOP object ids to mesh
files or :class:`gen.models.Model` objects. The dataset root ``output`` receives
``models/obj_<id:06d>.ply`` (mm, vertex colours) with ``models/models_info.json``, and
``camera.json``; the scene goes to ``output/test/<scene_id:06d>/`` (see ``gen/render_scenes.py``).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from . import presets
from .launcher import run_script
from .formats.bop import write_models_info
from .formats.fileio import ensure_writable_dir
from .formats.lock import output_lock
from .models import Model, load_model, model_info, save_ply, save_prepared
from .errors import InputError


def resolve(**overrides) -> dict:
    """Defaults of ``gen.presets.RENDER_SCENES`` updated by non-None overrides (see
    :func:`gen.presets.resolve_scenes`)."""
    return presets.resolve_scenes(**overrides)


def builtin_models() -> dict:
    """The built-in procedural objects with BOP ids 1, 2, 3 (block, can, lamp)."""
    from .procedural import BUILTIN, make
    return {i + 1: make(n) for i, n in enumerate(BUILTIN)}


def symmetries_of(model: Model) -> dict:
    """The BOP ``symmetries_discrete`` / ``symmetries_continuous`` of a model, for its
    ``models_info.json`` entry: a built-in object's (:data:`gen.procedural.SYMMETRIES`), or those
    of the ``models_info.json`` beside a BOP model file ``obj_<id>.ply`` (the LM-O eggbox and glue
    carry one); {} when none is known."""
    import json

    from .procedural import SYMMETRIES

    src = str(model.source)
    if src.startswith("builtin:"):
        return dict(SYMMETRIES.get(src.split(":", 1)[1], {}))
    path = Path(src)
    info = path.parent / "models_info.json"
    if not (path.stem.startswith("obj_") and info.is_file()):
        return {}
    try:
        entry = json.loads(info.read_text()).get(str(int(path.stem[4:])), {})
    except (OSError, ValueError):
        return {}
    return {k: entry[k] for k in ("symmetries_discrete", "symmetries_continuous") if entry.get(k)}


def prepare_models(models: dict, root: Path, log=None) -> dict:
    """Write ``root/models`` (PLY in mm + models_info.json) and the renderer's .npz files.
    Returns {obj_id: npz path}."""
    log = sys.stderr if log is None else log
    loaded = {oid: m if isinstance(m, Model) else load_model(m) for oid, m in sorted(models.items())}
    mdir = ensure_writable_dir(root / "models")  # after loading: a refused model leaves no folder behind
    infos, npz = {}, {}
    for oid, m in loaded.items():
        ply = mdir / f"obj_{int(oid):06d}.ply"
        save_ply(m, ply)
        npz[int(oid)] = save_prepared(m, mdir / ".prepared" / f"obj_{int(oid):06d}.npz")
        infos[int(oid)] = dict(model_info(m), **symmetries_of(m))
    write_models_info(mdir / "models_info.json", infos)
    return npz


def objects_record(models: dict, id_from: dict | None = None) -> dict:
    """{obj_id: {'name', 'source', 'sha256', 'obj_id_from'}} of {obj_id: mesh file or Model}: what
    ``scene_meta.json`` records of each object (name: the file stem, or a built-in object's name;
    sha256: of the file, None for a Model; obj_id_from: ``id_from``'s, else 'given')."""
    from .formats.fileio import sha256_file

    out = {}
    for oid, m in sorted(models.items()):
        src = m.source if isinstance(m, Model) else str(Path(m).resolve())
        name = src.split(":", 1)[1] if src.startswith("builtin:") else Path(src).stem or str(oid)
        out[int(oid)] = {"name": name, "source": src, "sha256": None if isinstance(m, Model) else sha256_file(src),
                         "obj_id_from": (id_from or {}).get(oid) or ("built-in object" if src.startswith("builtin:")
                                                                    else "given")}
    return out


def main(conf: dict, models: dict, output, mode: str = "new", blender: str | None = None, log=None,
         distractors=(), id_from: dict | None = None) -> Path:
    """Render one scene of ``conf['frames']`` frames. mode: 'new' (refuse an existing scene),
    'overwrite', 'append' (add frames) or 'resume' (finish an interrupted run). distractors: mesh
    files the domain randomisation (``conf['domain']``) places unannotated, e.g. the other LineMOD
    objects. Paths are resolved against the working folder; the dataset root is locked for the run
    (:mod:`gen.formats.lock`). id_from: {obj_id: where its id came from}, recorded with each
    object's name and source in ``scene_meta.json`` (:func:`objects_record`). Returns the scene folder."""
    log = sys.stderr if log is None else log
    if mode not in ("new", "overwrite", "append", "resume"):
        raise InputError(f"mode must be 'new', 'overwrite', 'append' or 'resume', got {mode!r}")
    if not models:
        raise InputError("no models given: pass at least one object")
    # every model is loaded before the dataset folder is made: a refused model leaves nothing behind
    given = models
    models = {k: (m if isinstance(m, Model) else load_model(Path(m).resolve())) for k, m in sorted(models.items())}
    record = objects_record(given, id_from)
    extra = [(Path(p).resolve(), load_model(Path(p).resolve())) for p in distractors]
    if extra and not conf.get("domain", {}).get("enabled"):
        raise InputError("distractor models are placed by the domain randomisation only; pass --randomise "
                         "(domain.enabled) with --distractor-models")
    root = ensure_writable_dir(Path(output).resolve())
    with output_lock(root, "gen render-scenes", log=log):
        npz = prepare_models(models, root, log)
        args = ["--out", root, "--config-json", json.dumps(conf), "--mode", mode, "--models"]
        args += [str(p) for p in npz.values()] + ["--ids"] + [str(i) for i in npz]
        args += ["--objects-json", json.dumps(record)]
        if extra:
            names = [f"{k:02d}_{p.stem}" for k, (p, _) in enumerate(extra)]
            args += ["--distractor-models"] + [str(save_prepared(m, root / ".distractors" / f"{n}.npz"))
                                               for n, (_, m) in zip(names, extra)]
        run_script("gen/render_scenes.py", args, blender=blender, echo=log)
    return root / "test" / f"{int(conf['scene_id']):06d}"
