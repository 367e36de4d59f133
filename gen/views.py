"""The render-views stage on the host: prepare the model, run Blender, check the result.

``main(conf, model, output, overwrite=False) -> Path`` (hloc style) skips work
already on disk: finished views that read back whole are kept, and the prepared model is
reused while ``model_info.json`` records that it was made from the same content (sha256 of the
file; a file that moved is the same model, with a note) with the same units and repair setting.
Layout of ``output`` (one folder per object): ``model.npz`` (prepared mesh, mm),
``models_info.json`` entry in ``model_info.json``, ``views.json`` and
``<id:06d>.exr`` (see :mod:`gen.formats.viewfile`). ``model_info.json`` also records the object id
(``"obj_id"``, a positive integer, and ``"obj_id_from"``: ``--obj-id`` or the BOP file name
``obj_NNNNNN.ply``) that ``codebook build`` reads (:func:`object_id`).
"""
from __future__ import annotations

import hashlib
import json
import re
import sys
from pathlib import Path

import numpy as np

from .launcher import run_script
from .conventions import backproject
from .errors import ConfError, ModelError, OutputError, RenderError
from .formats.bop import model_file_id
from .formats.fileio import atomic_write_bytes, ensure_writable_dir, sha256_file
from .formats.lock import output_lock
from .models import Model, load_model, model_info, repair, save_prepared
from .formats.viewfile import read_view, read_views_index, verify_view


def source_record(model, units: str = "auto", do_repair: bool = False) -> dict:
    """What a prepared model is made from: {'path', 'sha256' (of the file's content, or of a
    Model's arrays), 'units', 'repair'}. A textured mesh's image files are not hashed."""
    if isinstance(model, Model):
        h = hashlib.sha256()
        for a in (model.vertices, model.faces, model.colors):
            if a is not None:
                a = np.ascontiguousarray(a)
                h.update(f"{a.dtype.str}{a.shape}".encode())
                h.update(a.tobytes())
        return {"path": model.source or "<in-memory Model>", "sha256": h.hexdigest(), "units": model.units_in_file,
                "repair": bool(do_repair)}
    path = Path(model).resolve()
    if not path.is_file():
        raise ModelError(f"{path}: model file not found")
    return {"path": str(path), "sha256": sha256_file(path), "units": units, "repair": bool(do_repair)}


def made_from(output) -> dict | None:
    """The source record of ``output/model.npz`` (see :func:`source_record`, plus 'prepared_sha256'),
    or None if there is none or the file no longer matches it."""
    output = Path(output)
    try:
        rec = json.loads((output / "model_info.json").read_text()).get("made_from")
        if not isinstance(rec, dict) or sha256_file(output / "model.npz") != rec.get("prepared_sha256"):
            return None
    except (OSError, ValueError, AttributeError):
        return None
    return rec


def prepare(model, output: Path, units: str = "auto", do_repair: bool = False, log=None) -> Path:
    """Write ``output/model.npz`` and ``output/model_info.json`` from a mesh file or a Model; the
    latter records what the model was made from (:func:`made_from`)."""
    log = sys.stderr if log is None else log
    output = Path(output).resolve()
    rec = source_record(model, units, do_repair)
    m = model if isinstance(model, Model) else load_model(rec["path"], units)
    if do_repair:
        m = repair(m)
    ensure_writable_dir(output)  # after loading: a refused model leaves no folder behind
    for line in m.report:
        print(f"prepare: {line}", file=log)
    info = model_info(m)
    npz = save_prepared(m, output / "model.npz")
    rec["prepared_sha256"] = sha256_file(npz)
    atomic_write_bytes(output / "model_info.json",
                       json.dumps({"source": m.source, "made_from": rec, "report": m.report, "models_info": info},
                                  indent=1).encode())
    return npz


def _same_source(a: dict | None, b: dict) -> bool:
    """Whether two source records name the same model: its content (sha256) and the settings it was
    prepared with; the path may differ (data that moved stays valid)."""
    return a is not None and all(a.get(k) == b[k] for k in ("sha256", "units", "repair"))


def _views_readable(output: Path, index: dict) -> bool:
    size = (index["width"], index["height"])
    return all(verify_view(output / v["file"], v["id"], size) is None for v in index["views"])


def object_id(model, obj_id=None) -> tuple[int, str] | None:
    """(id, where it came from) of the object a views folder shows: ``obj_id`` (a positive
    integer, ConfError otherwise) or, without one, the id in a mesh file named exactly BOP's
    ``obj_NNNNNN.ply``; None when neither gives one."""
    if obj_id is not None:
        if isinstance(obj_id, bool) or not isinstance(obj_id, int) or obj_id < 1:
            raise ConfError(f"--obj-id {obj_id!r}: expected a positive integer (the object's id)")
        return int(obj_id), "--obj-id"
    oid = None if isinstance(model, Model) else model_file_id(model)
    return None if oid is None else (oid, f"BOP file name {Path(model).name}")


def _record_id(output: Path, oid: tuple[int, str] | None, overwrite: bool, check_only: bool) -> None:
    """Check (``check_only``) or write the object id into ``output/model_info.json``; another id
    recorded there is refused unless ``overwrite``."""
    path = output / "model_info.json"
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        info = None
    if oid is None or not isinstance(info, dict):
        return
    had = info.get("obj_id")
    if had is not None and had != oid[0] and not overwrite:
        raise OutputError(f"{path} records object {had} ({info.get('obj_id_from')}), not {oid[0]} ({oid[1]}); "
                          f"pass --overwrite to render the folder again as object {oid[0]}, or choose another --out")
    if not check_only and (had != oid[0] or info.get("obj_id_from") != oid[1]):
        atomic_write_bytes(path, json.dumps(dict(info, obj_id=oid[0], obj_id_from=oid[1]), indent=1).encode())


MAX_PROCESSES = 4   # Blender processes one render is split over at most (processes=None)


def processes_for(conf: dict, processes: int | None = None, threads: int | None = None) -> tuple[int, int | None]:
    """(Blender processes, render threads of each; None = the configuration's) for a render whose
    thread budget is ``threads`` (default the configuration's ``threads``; 0: one per core).
    processes None: one process per thread of the budget, at most :data:`MAX_PROCESSES`, the
    budget shared out over them. Blender's render of one view is mostly serial work (2 threads
    render 1.1-1.4x the views a second of 1), so processes of one thread each use the cores better.
    ConfError for a count that is not a positive integer."""
    import os
    for name, v in (("processes", processes), ("threads", threads)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise ConfError(f"{name}={v!r}: expected a positive number of Blender {name}")
    budget = threads or int(conf.get("threads") or 0) or os.cpu_count() or 1
    n = processes or max(1, min(MAX_PROCESSES, budget))
    if n == 1:
        return 1, threads
    return n, max(1, budget // n)


def main(conf: dict, model, output, overwrite: bool = False, units: str = "auto", do_repair: bool = False,
         blender: str | None = None, log=None, obj_id: int | None = None, processes: int | None = None,
         threads: int | None = None) -> Path:
    """Render the views of ``model`` (a path or a :class:`gen.models.Model`) into ``output``.

    Paths are resolved against the caller's working folder first. The folder is locked for the
    whole run (:mod:`gen.formats.lock`). A folder made from another model or other settings is
    refused (OutputError, FileExistsError) unless ``overwrite``. Raises RenderError (folder left
    incomplete) when a view is empty or the back-projection check fails. ``obj_id`` (or a BOP
    file name, :func:`object_id`) is recorded in ``model_info.json``. ``processes``: Blender
    processes the views are split over, and ``threads`` the render's thread budget instead of the
    configuration's (:func:`processes_for`; with ``overwrite`` always one process); neither is
    recorded, and neither changes a depth, coordinate or mask value (a test). Returns output.
    """
    log = sys.stderr if log is None else log
    output = Path(output).resolve()
    if not isinstance(model, Model):
        model = Path(model).resolve()
    oid = object_id(model, obj_id)
    with output_lock(output, f"gen render-views --model {model if isinstance(model, Path) else model.source}",
                     log=log):
        _record_id(output, oid, overwrite, check_only=True)
        _render(conf, model, output, overwrite, units, do_repair, blender, log, processes, threads)
        _record_id(output, oid, overwrite, check_only=False)
    return output


def _render(conf: dict, model, output: Path, overwrite: bool, units: str, do_repair: bool, blender, log,
            processes: int | None = None, threads: int | None = None) -> None:
    """The body of :func:`main`, run while holding the folder's lock."""
    rec = source_record(model, units, do_repair)
    index, npz = output / "views.json", output / "model.npz"
    old = made_from(output)
    if old is not None and _same_source(old, rec) and old.get("path") != rec["path"]:
        print(f"views: note: {output} was made from {old.get('path')}; {rec['path']} has the same content "
              f"(sha256 {rec['sha256'][:12]}), so its model and views stay valid", file=log)
    # a broken index is named (its reader says to --overwrite) unless it is being replaced anyway
    done = read_views_index(output) if index.exists() and not overwrite else None
    if done is not None and not overwrite and _same_source(old, rec) and done.get("complete") \
            and done.get("config") == json.loads(json.dumps(conf)) \
            and (done.get("model") or {}).get("sha256") == old["prepared_sha256"] and _views_readable(output, done):
        print(f"views: {output} is complete; skipping", file=log)
        return
    has_views = index.exists() or any(output.glob("*.exr"))
    if not _same_source(old, rec):
        if has_views and not overwrite:
            was = (f"{old['path']} (sha256 {old['sha256'][:12]}, units {old['units']}, repair {old['repair']})"
                   if old else "an unrecorded or changed model.npz")
            raise OutputError(f"{output} holds views made from {was}, not from {rec['path']} (sha256 "
                              f"{rec['sha256'][:12]}, units {rec['units']}, repair {rec['repair']}); pass "
                              f"--overwrite to replace them or choose another --out")
        prepare(model, output, units, do_repair, log)
    elif overwrite:
        prepare(model, output, units, do_repair, log)
    args = ["--model", npz, "--out", output, "--config-json", json.dumps(conf)]
    n, per = processes_for(conf, processes, threads)
    if overwrite:   # --overwrite may delete views: one process
        args.append("--overwrite")
        n, per = 1, threads
    if n == 1:
        run_script("gen/render_views.py", args + (["--render-threads", str(per)] if per else []), blender=blender,
                   echo=log)
    else:
        _render_parts(args, n, per, output, blender, log)
    r = check(output)
    if not passes(r):
        p = json.loads(index.read_text())
        atomic_write_bytes(index, json.dumps(dict(p, complete=False, check=r), indent=1).encode())
        raise RenderError(f"{output} fails its back-projection check ({describe(r)}); the folder is "
                          f"marked incomplete: check the model's units and faces, then render with --overwrite")


def _render_parts(args: list, n: int, threads: int, output: Path, blender, log) -> None:
    """Run render_views.py as ``n`` Blender processes at once, each rendering every n-th view
    (``--part i/n``) with ``threads`` render threads; then mark the folder complete, with the
    render loop's seconds from the first part's start to the last one's end. The first failure is
    raised once every part has ended (the folder stays incomplete; the same command resumes)."""
    import threading

    outs: list = [None] * n
    started: list = []   # the parts' Blender processes, stopped if this process is interrupted

    def one(i: int) -> None:
        try:
            outs[i] = run_script("gen/render_views.py", args + ["--part", f"{i}/{n}", "--render-threads", str(threads)],
                                 blender=blender, echo=log, started=started)
        except BaseException as exc:   # raised below, in the caller's thread
            outs[i] = exc

    workers = [threading.Thread(target=one, args=(i,), name=f"patchvote-render-part-{i}", daemon=True)
               for i in range(n)]
    try:
        for w in workers:
            w.start()
        for w in workers:
            w.join()
    except BaseException:   # Ctrl-C: no part may write on once the folder's lock is released
        for proc in list(started):
            proc.terminate()
        for proc in list(started):
            proc.wait()
        raise
    failed = [(i, o) for i, o in enumerate(outs) if isinstance(o, BaseException)]
    for i, exc in failed[1:]:
        print(f"views: part {i}/{n} of the render failed too: {str(exc).splitlines()[0] if str(exc) else exc!r}",
              file=log)
    if failed:
        raise failed[0][1]
    loops = [ln.split()[2:4] for o in outs for ln in o.splitlines() if ln.startswith("part-loop: ")]
    done = sum(int(m.group(1)) for o in outs for m in re.finditer(r"^render_views: part \d+/\d+: .*; (\d+) already done$",
                                                                     o, re.M))
    p = read_views_index(output)
    size = (p["width"], p["height"])
    missing = [v["id"] for v in p["views"] if verify_view(output / v["file"], v["id"], size) is not None]
    if missing:
        raise RenderError(f"{output}: {len(missing)} views missing after the render's {n} parts (views "
                          f"{missing[:8]}); render again with the same command (it resumes)")
    print(f"render_views: {len(p['views'])} views in {n} Blender processes; {done} already done", file=log)
    if loops:
        p["seconds"] = round(max(float(b) for _, b in loops) - min(float(a) for a, _ in loops), 3)
    p["complete"] = True
    atomic_write_bytes(output / "views.json", json.dumps(p, indent=1).encode())


def passes(r: dict) -> bool:
    """Whether a :func:`check` result passes: mask == depth > 0, median < 0.5 mm, p99 < 2 mm."""
    return bool(r["mask_is_depth"] and r["median_mm"] < 0.5 and r["p99_mm"] < 2.0)


def describe(r: dict) -> str:
    return (f"{r['pixels']} pixels of {r['views']} views: median {r['median_mm']:.4f} mm, p99 {r['p99_mm']:.4f} mm, "
            f"mask equals depth > 0: {r['mask_is_depth']}")


def check(output) -> dict:
    """Back-project every view's depth with K and its pose and compare with its object coordinates.

    Returns {'views', 'pixels', 'median_mm', 'p99_mm', 'max_mm', 'mask_is_depth', 'mean_bytes'}.
    """
    output = Path(output)
    p = read_views_index(output)
    K = np.asarray(p["K"])
    errs, sizes, mask_ok = [], [], True
    for v in p["views"]:
        f = output / v["file"]
        d = read_view(f, crop=True)
        sizes.append(f.stat().st_size)
        mask_ok &= bool(np.array_equal(d["mask"], d["depth"] > 0))
        R, t = np.asarray(v["R"]).reshape(3, 3), np.asarray(v["t"])
        P = backproject(d["depth"], K, offset=d["box"][:2])
        X = (P - t) @ R
        errs.append(np.linalg.norm(X - d["xyz"], axis=-1)[d["mask"]])
    e = np.concatenate(errs) if errs else np.zeros(0)
    return {"views": len(p["views"]), "pixels": int(e.size),
            "median_mm": float(np.median(e)) if e.size else float("nan"),
            "p99_mm": float(np.percentile(e, 99)) if e.size else float("nan"),
            "max_mm": float(e.max()) if e.size else float("nan"), "mask_is_depth": mask_ok,
            "mean_bytes": float(np.mean(sizes)) if sizes else 0.0}

