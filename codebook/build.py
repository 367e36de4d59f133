"""The codebook build stage: ``main(conf, inputs, output, overwrite=False) -> Path``.

inputs: {obj_id: views folder} (rendered by ``gen render-views``) or {obj_id: mesh file} with
``conf['inputs'] = 'models'`` (views rendered first, through the launcher, into
``output/views/obj_<id>/``, resumable, the next object's while this one is cut and encoded
(:class:`codebook.executors.RenderAhead`); on Ray each worker renders in a folder of its own). Ids
are positive integers; a views folder whose ``model_info.json`` records another id, or one mesh
under two ids, is refused (:mod:`codebook.inputs`).

For each object: patch centres on a grid of ``step`` pixels over every view's foreground,
scale-invariant patches, local votes and unit features (:mod:`codebook.entries`), written as
one shard (:mod:`codebook.shard`); then one faiss index over all shards (:mod:`codebook.index`).
Building into an existing codebook adds the new objects and leaves the others untouched; an
object already built from the same views (content, not path) is skipped, its record following
an input that moved and taking a name given anew; one built from other views is refused unless
``replace``.

Validate, then write, then swap (the same for ``codebook merge`` and ``remove``,
:mod:`codebook.maintain`):

1. every input is checked first (views complete and every view file readable, ids, meshes,
   descriptor, conf) and the output must be absent, an empty folder, or a codebook recognised by
   its own ``manifest.json`` (``format`` ``patchvote-codebook``); any other folder is refused and
   left as it is, with or without ``--overwrite``;
2. the new codebook is written into the sibling staging folder ``<parent>/.<name>.staging``
   (:func:`codebook.staging.open_staging`; marked ``.staging.json`` with the command and a key of its inputs and
   settings). When extending a codebook, its shards, index and ``views/`` are hard-linked (or
   copied) there, not re-encoded; the manifest is rewritten after every shard, so a killed build
   rerun with the same command continues in its staging folder where it stopped (a staging
   folder of other inputs or settings is discarded);
3. when the staging folder is complete (manifest, every shard, index), ``swap`` renames the
   old codebook aside (``<parent>/.<name>.old``), renames the staging folder in and deletes the
   old one. ``recover``, run first by every writing command, completes or undoes a swap a
   kill interrupted (the output missing but its aside copy there); both in :mod:`codebook.staging`.

The old codebook is never changed in place, so it survives any failure. All three commands
hold the same lock, the sibling file ``<parent>/<name>.lock`` (:mod:`gen.formats.lock`), so they
exclude each other.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path

from gen.conf import merge
from gen.errors import ConfError, FormatError, OutputError
from gen.formats.fileio import atomic_write_bytes, sha256_file
from gen.formats.lock import output_lock

from . import executors
from . import index as cbindex
from . import manifest as mf
from .staging import carry, existing, open_staging, recover, swap
from .entries import check_step
from .manifest_check import check_inplane
from .shard import bytes_per_entry, split_points, write_shard
from .build_index import index_current, shard_features, write_index  # noqa: F401 (maintain and tests import them here)

DEFAULTS = {
    "inputs": "views",          # 'views': inputs are views folders; 'models': mesh files rendered first
    "step": 8,                  # pixels between patch centres on each view's foreground
    # in-plane angles (degrees) every view patch is also cut at (codebook.entries): real cameras roll
    # (LM-O: -23 to +15 degrees from the 10th to the 90th percentile, up to +-50) and objects lean (its
    # eggbox, 60 degrees), which views of one roll do not show (benchmarks/report/failures.md); [0.0]:
    # the paper's plain codebook, 9x fewer entries
    "inplane": [-60.0, -45.0, -30.0, -15.0, 0.0, 15.0, 30.0, 45.0, 60.0],
    "feature_dtype": "float32",  # or 'float16' (half the feature bytes)
    "executor": "local",        # 'local' (process pool) or 'ray'
    "address": None,            # Ray cluster address (None: a local Ray instance)
    "workers": 0,               # worker processes (0: one per core, at most 4 and one an object: executors.check)
    "threads": 0,               # torch threads per worker (0: the machine's cores / workers)
    "shard_entries": 250_000,   # at most this many entries a shard (an object splits at view boundaries)
    "index": dict(cbindex.DEFAULTS),
    "render": {},               # view-render overrides for 'models' (gen.presets.RENDER_VIEWS keys)
    # the views at two distances, 800 and 1,200 mm (gen.presets 'codebook'), so that a distant object's coarse,
    # blurred patches meet views as coarse (8 LM-O objects: occlusion AR named 0.779 -> 0.788, tejani F1
    # 0.777 -> 0.793, eval split AR 0.792 -> 0.794, 1.44x the entries: benchmarks/report/failures.md)
    "render_preset": "codebook",
    "blender": None,            # Blender for 'models' (default: the launcher's search)
}


def resolve(conf: dict | None) -> dict:
    """DEFAULTS updated by conf (one conf merge), with the values checked."""
    c = merge(DEFAULTS, conf or {}, "build")
    if c["inputs"] not in ("views", "models"):
        raise ConfError(f"inputs={c['inputs']!r}: expected 'views' or 'models'")
    if c["feature_dtype"] not in ("float32", "float16"):
        raise ConfError(f"feature_dtype={c['feature_dtype']!r}: expected 'float32' or 'float16'")
    check_step(c["step"])
    c["inplane"] = list(check_inplane(c["inplane"]))
    if isinstance(c["shard_entries"], bool) or not isinstance(c["shard_entries"], int) or c["shard_entries"] < 1:
        raise ConfError(f"shard_entries={c['shard_entries']!r}: expected a positive integer")
    executors.check(c["executor"], c["workers"], c["threads"])
    c["index"] = merge(cbindex.DEFAULTS, c["index"], "index")
    cbindex.check_conf(c["index"])   # checked; kept as given (None: the type's default, resolved at build time)
    return c


def _source(kind: str, path: Path) -> dict:
    """What an object is built from: its views folder (or mesh) and that input's checksum."""
    p = path / "views.json" if kind == "views" else path
    if not p.is_file():
        raise FormatError(f"{p}: missing; expected " + ("a views folder rendered by 'gen render-views'"
                                                        if kind == "views" else "a mesh file"))
    return {"kind": kind, "path": str(path), "sha256": sha256_file(p)}


def check_view_files(folder: Path) -> None:
    """Every view file of complete views folder ``folder`` reads back whole; FormatError naming
    the first that does not (checked before a build writes anything)."""
    from gen.formats.viewfile import verify_view

    from .entries import read_views

    index = read_views(folder)
    for v in index["views"]:
        why = verify_view(folder / v["file"], v["id"], (index["width"], index["height"]))
        if why is not None:
            raise FormatError(f"{folder / v['file']}: view {v['id']} is {why}; render the views again "
                              f"(gen render-views with the same flags)")


def main(conf: dict | None, inputs: dict, output, overwrite: bool = False, replace: bool = False,
         descriptor=None, log=None, names: dict | None = None, id_from: dict | None = None) -> Path:
    """Build (or extend) the codebook in folder ``output``; returns it. See the module docstring.
    names: {obj_id: name} recorded with each object (default: its mesh's file stem,
    :func:`codebook.inputs.default_name`); id_from: {obj_id: where its id came from}, recorded
    where given (the command line's :func:`codebook.inputs.object_ids_from`)."""
    from gen.formats.bop import check_object_id

    from .inputs import check_inputs, check_name, default_name, mesh_file_sha256

    log = sys.stderr if log is None else log
    c = resolve(conf)
    output = Path(output).resolve()
    if not inputs:
        raise ConfError("no objects given: pass --views folders or --models files")
    inputs = {check_object_id(k, f"input {v}"): Path(v).resolve() for k, v in inputs.items()}
    meshes = check_inputs(c["inputs"], inputs)
    for oid, n in (names or {}).items():
        check_name(n, f"names: {n!r} (object {oid})")
    labels = {oid: {"name": (names or {}).get(oid) or default_name(c["inputs"], p),
                    "obj_id_from": (id_from or {}).get(oid), "mesh_sha256": mesh_file_sha256(c["inputs"], p)}
              for oid, p in inputs.items()}
    if c["inputs"] == "views":
        from .entries import read_views
        for p in inputs.values():   # a broken or incomplete views index is refused before any work starts
            read_views(p)
    else:   # the views' render settings, checked before anything is written
        from gen import presets
        presets.resolve(c["render_preset"], **c["render"])
    from .descriptors import descriptor_record   # torch, only once the inputs are checked
    desc = descriptor_record(descriptor)
    cbindex.check_conf(c["index"], desc["feature_dim"])
    if c["executor"] == "ray":
        executors.check_address(c["address"])
    with output_lock(output, f"codebook build ({len(inputs)} objects)", is_file=True, log=log):
        recover(output, log)
        return _build(c, inputs, meshes, output, overwrite, replace, desc, log, labels, names or {})


RUNTIME_KEYS = ("executor", "address", "workers", "threads")   # settings that do not change the result


def _build(c: dict, inputs: dict, meshes: dict, output: Path, overwrite: bool, replace: bool, desc: dict,
           log, labels: dict, names: dict) -> Path:
    """The body of :func:`main`, run while holding the codebook's lock. An object already built from
    the same content is skipped, its record following a move and taking a name given in ``names``."""
    from .inputs import check_meshes, mesh_sha256

    existing(output, "codebook build")
    base = None if overwrite or not (output / mf.NAME).is_file() else mf.read(output)
    if base is not None:
        diff = mf.differences(base["descriptor"], dict(desc, feature_dtype=c["feature_dtype"]))
        was = mf.entry_settings(base["config"])
        diff += [f"{k}: {was[k]!r} vs {c[k]!r}" for k in mf.ENTRY_KEYS if was[k] != c[k]]
        if diff:
            raise OutputError(f"{output} holds a codebook of another descriptor or patch settings ({'; '.join(diff)}); "
                              f"build into another folder, or pass --overwrite to replace it")
    m = json.loads(json.dumps(base)) if base else mf.empty(dict(desc, feature_dtype=c["feature_dtype"]), c)
    m["config"] = c
    todo, updates = [], {}   # updates: {obj_id: new record} of the skipped objects this run changes
    for oid, path in sorted(inputs.items()):
        src = _source(c["inputs"], path)
        have = m["objects"].get(str(oid))
        if have is not None:
            if _same_source(have["source"], src) and mf.views_checksums(
                    path if c["inputs"] == "views" else have["views"]) == (have["views_sha256"], have["model_sha256"]):
                upd = _follow(have, oid, src, path, c["inputs"], log)
                was = mf.object_name(m, oid)
                if names.get(oid) not in (None, was):
                    print(f"build: note: object {oid} is now named {names[oid]!r} (was {was!r})", file=log)
                    upd["name"] = names[oid]
                if upd:
                    m["objects"][str(oid)] = updates[oid] = dict(have, **upd)
                print(f"build: object {oid} is already in {output}; skipping", file=log)
                continue
            if not replace:
                raise OutputError(f"object {oid} is already in {output}, built from {have['source']['path']}; "
                                  f"pass --replace to rebuild it from {path}")
        todo.append((oid, path, src))
    new = {oid for oid, _, _ in todo}
    known = {}
    for k, o in m["objects"].items():
        if int(k) not in new:
            s = o.get("source") or {}
            sha = o.get("model_sha256") or (s.get("sha256") if s.get("kind") == "models" else
                                             mesh_sha256("views", s["path"]) if Path(s.get("path", "")).is_dir()
                                             else None)
            known[int(k)] = (sha, s.get("path"))
    check_meshes(meshes, inputs, known)
    if c["inputs"] == "views":
        for _, path, _ in todo:
            check_view_files(path)
    if not todo and base is not None and index_current(output, m):
        if updates:
            mf.write(output, m)
        print(f"build: {output} is up to date ({len(m['objects'])} objects)", file=log)
        return output
    key = staging_key({"descriptor": desc, "config": {k: v for k, v in c.items() if k not in RUNTIME_KEYS},
                  "inputs": {str(oid): dict(src, path=None) for oid, _, src in todo}, "replace": replace,   # content
                  "base": sha256_file(output / mf.NAME) if base else None})
    staging, reused = open_staging(output, "codebook build", key)
    try:
        return _build_in(staging, reused, base, m, c, todo, output, desc, log, labels, updates)
    except BaseException:
        if staging.is_dir() and not (staging / mf.NAME).exists():   # nothing built yet: nothing left behind
            shutil.rmtree(staging, ignore_errors=True)
        raise   # (else it is kept: the same command continues where this one stopped)


def _build_in(staging: Path, reused: bool, base: dict | None, m: dict, c: dict, todo: list, output: Path,
              desc: dict, log, labels: dict, updates: dict) -> Path:
    """Build the objects ``todo`` [(obj_id, path, source)] into ``staging`` and swap it in. A
    resumed build's staged records take this run's ``updates`` ({obj_id: record}) and, for objects
    it built before, this run's paths and ``labels``."""
    if reused and (staging / mf.NAME).is_file():
        m = mf.read(staging)
        m["config"] = c
        m["objects"].update({str(oid): rec for oid, rec in updates.items() if str(oid) in m["objects"]})
    elif base is not None:
        carry(output, staging, [s["file"] for s in base["shards"]], base.get("index"),
              skip_views=tuple(f"obj_{oid:06d}" for oid, _, _ in todo))   # --replace renders those afresh
    tasks = []
    for oid, path, src in todo:
        rec = m["objects"].get(str(oid))
        if _built(rec, src, path if c["inputs"] == "views" else staging / "views" / f"obj_{oid:06d}"):
            label = {k: v for k, v in labels.get(oid, {}).items() if v is not None}
            m["objects"][str(oid)] = dict(rec, **_follow(rec, oid, src, path, c["inputs"], log), **label)
        else:
            tasks.append(_task(oid, path, src, c, output, staging, desc))
    workers, threads = executors.check(c["executor"], c["workers"], c["threads"], len(tasks))
    t0 = time.time()
    done = [0]
    timings = []

    def on_result(r: dict) -> None:
        _write_object(staging, m, r, tasks, labels.get(int(r["obj_id"]), {}))
        done[0] += 1
        timings.append({"obj_id": r["obj_id"], "entries": int(len(r["arrays"]["features"])),
                        "views": r["views_used"], "worker": r["worker"], **r["seconds"]})
        s = r["seconds"]
        print(f"build: [{done[0]}/{len(tasks)}] object {r['obj_id']}: {r['views_used']} views, "
              f"{len(r['arrays']['features'])} entries, {s['total']:.1f} s (render {s['render']:.1f}, cut "
              f"{s['read_cut']:.1f}, encode {s['encode']:.1f}"
              + (f"; rendered in the background, waited {s['wait_render']:.1f}" if s.get("wait_render") is not None
                 and s["render"] else "") + ")", file=log, flush=True)

    # the render's threads change no pixel a build reads, so fewer objects than workers lend it the idle cores
    render_threads = threads if c["executor"] == "ray" else max(threads, (os.cpu_count() or 1) // workers)
    for t in tasks:
        t["threads"], t["render_threads"] = threads, render_threads
    if tasks:
        print(f"build: {len(tasks)} objects on {c['executor']}"
              + (f" ({workers} workers x {threads} threads)" if c["executor"] == "local" else ""), file=log)
    if c["executor"] == "ray":
        executors.run_ray(tasks, c["address"], threads, on_result, log)
    else:
        executors.run_local(tasks, workers, on_result, log)
    write_index(staging, m, log)
    if timings:   # timings vary from run to run, so they live beside the manifest, not in it
        atomic_write_bytes(staging / "build_log.json", json.dumps(
            {"executor": c["executor"], "workers": workers, "threads": threads, "seconds": round(time.time() - t0, 3),
             "objects": timings}, indent=1).encode())
    swap(staging, output)
    n = sum(int(s["entries"]) for s in m["shards"])
    print(f"build: {output}: {len(m['objects'])} objects, {n} entries, "
          f"{bytes_per_entry(desc['feature_dim'], c['feature_dtype'])} bytes/entry, index "
          f"{(m.get('index') or {}).get('type', c['index']['type'])}; {time.time() - t0:.1f} s", file=log)
    return output


def _built(rec: dict | None, src: dict, views) -> bool:
    """Whether object record ``rec`` (of the staging manifest) was built from ``src`` and the views
    folder ``views`` as it is now (its views.json and model.npz): a resumed build skips it. An
    object carried from the old codebook that ``--replace`` rebuilds from the same source but a
    changed mesh is not built."""
    return rec is not None and _same_source(rec.get("source"), src) and \
        mf.views_checksums(views) == (rec.get("views_sha256"), rec.get("model_sha256"))


def _follow(rec: dict, oid: int, src: dict, path: Path, kind: str, log) -> dict:
    """The fields of object record ``rec`` that change where its input of the same content
    (``src``) is now at ``path`` (data that moved: the record follows it, with a note); {} where
    it has not moved."""
    if rec["source"]["path"] == src["path"]:
        return {}
    print(f"build: note: object {oid} was built from {rec['source']['path']}; {path} has the same content, so "
          f"the codebook now refers to it", file=log)
    return {"source": src, **({"views": str(path)} if kind == "views" else {})}


def _same_source(a: dict | None, b: dict) -> bool:
    """Whether two source records ({kind, path, sha256}) name the same input: the same kind and
    content (sha256); the path may differ (data that moved stays valid)."""
    return a is not None and a.get("kind") == b["kind"] and a.get("sha256") == b["sha256"]


def staging_key(rec: dict) -> str:
    """A digest of a JSON-able record (the staging key of a build)."""
    import hashlib
    return hashlib.sha256(json.dumps(rec, sort_keys=True, default=str).encode()).hexdigest()


def _task(oid: int, path: Path, src: dict, c: dict, output: Path, staging: Path, desc: dict) -> dict:
    t = {"obj_id": oid, "source": src, "step": c["step"], "inplane": list(c["inplane"]),
         "metric_size_mm": float(desc["patch"]["metric_size_mm"]),
         "feature_dtype": c["feature_dtype"], "threads": c["threads"], "blender": c["blender"]}
    ray = c["executor"] == "ray"
    t["descriptor"] = {"data": Path(desc["weights"]).read_bytes()} if ray else {"path": desc["weights"]}
    if c["inputs"] == "views":
        t["views"] = str(path)
    else:
        from gen import presets
        t["render"] = presets.resolve(c["render_preset"], **c["render"])
        t["model"] = {"name": path.name, "data": path.read_bytes()} if ray else {"path": str(path)}
        if not ray:   # rendered into the staging folder, recorded where it will be after the swap
            t["views_out"] = str(staging / "views" / f"obj_{oid:06d}")
            t["views_record"] = str(output / "views" / f"obj_{oid:06d}")
    return t


def _write_object(output: Path, m: dict, r: dict, tasks: list[dict], label: dict) -> None:
    """Write one object's shard and record it in the manifest (atomically, in that order). label:
    its name, obj_id_from and mesh_sha256 (:func:`codebook.manifest.object_record`)."""
    oid = int(r["obj_id"])
    task = next(t for t in tasks if t["obj_id"] == oid)
    arrays, views = r["arrays"], r["arrays"]["view_ids"]
    cuts = split_points(views, int(m["config"]["shard_entries"]))
    names = [f"obj_{oid:06d}.safetensors"] if len(cuts) == 2 else [
        f"obj_{oid:06d}-{i:03d}.safetensors" for i in range(len(cuts) - 1)]
    old = m["objects"].get(str(oid), {}).get("shards", [])
    recs = []
    for name, a, b in zip(names, cuts[:-1], cuts[1:]):
        recs.append(write_shard(output / "shards" / name, {k: v[a:b] for k, v in arrays.items()}, oid,
                                {"views": r["views"], "source": task["source"]}))
    m["shards"] = [s for s in m["shards"] if int(s["obj_id"]) != oid] + recs
    m["objects"][str(oid)] = mf.object_record(task["source"], r["views"], r["centre"], r["diameter"], r["views_used"],
                                              int(len(views)), names, hashed=task.get("views_out"), **label)
    m["index"] = None
    mf.write(output, m)
    for f in set(old) - set(names):   # a replaced object's shards that are no longer listed
        (output / "shards" / f).unlink(missing_ok=True)


def info(folder) -> dict:
    """What ``codebook info`` prints: objects, entries, bytes, index, descriptor."""
    m = mf.read(folder)
    return {"folder": str(Path(folder).resolve()), "descriptor": {k: m["descriptor"][k] for k in
            ("architecture", "feature_dim", "features", "feature_dtype", "sha256")} | {"patch": m["descriptor"]["patch"]},
            "objects": {k: {"name": mf.object_name(m, int(k)), "entries": v["entries"], "views": v["views"]}
                        for k, v in sorted(m["objects"].items(), key=lambda kv: int(kv[0]))},
            "entries": sum(int(s["entries"]) for s in m["shards"]), "shard_bytes": sum(int(s["bytes"]) for s in m["shards"]),
            "bytes_per_entry": bytes_per_entry(m["descriptor"]["feature_dim"], m["descriptor"]["feature_dtype"]),
            "index": m.get("index"), "config": {k: m["config"][k] for k in ("step", "feature_dtype")}}


def dumps(d: dict) -> str:
    return json.dumps(d, indent=1)
