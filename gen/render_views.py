"""Render the synthetic RGB-D views of one CAD model on a refined icosahedron.

Usage (Blender's own Python, e.g. Debian's Blender 3.4)::

    blender -b --factory-startup --python-exit-code 1 -P gen/render_views.py -- \\
        --model model.ply --out views/obj_000001 [--preset default] [--level 2] \\
        [--radii 800] [--hemisphere] [--inplane 0 ...] [--units auto] [--overwrite] \\
        [--part I/N] [--render-threads T]

or with the ``bpy`` wheel (4.2 to 5.x) in its own environment::

    python gen/render_views.py -- --model model.ply --out views/obj_000001

Writes ``<out>/views.json`` (K, image size, every view's pose, the resolved
configuration, Blender's version) and one EXR per view, ``<out>/<id:06d>.exr``
(format in :mod:`gen.formats.viewfile`). Reproducible (depth, coordinates and masks
bit-identical; RGB within one half-float step with Blender 3.4, see docs/views.md); resumable:
finished views that read back whole are skipped, and an output folder holding views of other
settings or another model (its sha256) is refused unless ``--overwrite`` is given. The folder is
locked while it is written (``gen/formats/lock.py``); empty views raise RenderError. Models: PLY (read in numpy) or the ``.npz``
written by ``gen prepare`` (for OBJ, STL, textures and repaired meshes).
Only bpy, mathutils, numpy, the standard library and the project's
Blender-safe modules are imported here.
"""
from __future__ import annotations

import json
import os
import runpy
import shutil
import sys
import time
from pathlib import Path

# import gen and blend_templates from beside this script only (gen/bootstrap.py says why)
runpy.run_path(str(Path(__file__).resolve().parents[1] / "gen" / "bootstrap.py"))

import numpy as np  # noqa: E402

from gen import conventions, presets  # noqa: E402
from gen.command import ArgumentParser, run  # noqa: E402
from gen.errors import FormatError, InputError, RenderError  # noqa: E402
from gen.formats.exr import read_exr  # noqa: E402
from gen.formats.fileio import atomic_write_bytes, ensure_writable_dir, sha256_file  # noqa: E402
from gen.formats.lock import output_lock, process_alive  # noqa: E402
from gen.formats.viewfile import read_views_index  # noqa: E402
from gen.viewplan import crop_box, moved_note, plan, read_mesh, same_plan  # noqa: E402

TMP_PREFIX = ".tmp-render-"  # scratch folder of a running render inside its output folder (no /dev/shm)
SHM_PREFIX = "patchvote-render-"  # scratch folder in shared memory: /dev/shm/patchvote-render-<pid>
PART_LOOP = "part-loop:"  # a part's line 'part-loop: I/N START END VIEWS' (epoch seconds) for the launcher
NEAR_MM = 1.0  # a view needs every vertex at least this far in front of the camera (as crop_box)


def _clear_stale_temps(output: Path) -> None:
    """Remove the scratch folders of killed runs, in ``output`` and in /dev/shm: those whose
    process is gone (the other parts of a render split over processes are at work beside this one)."""
    shm = Path("/dev/shm")
    for prefix, d in [(TMP_PREFIX, d) for d in output.glob(TMP_PREFIX + "*")] + \
            [(SHM_PREFIX, d) for d in (shm.glob(SHM_PREFIX + "*") if shm.is_dir() else [])]:
        pid = d.name[len(prefix):]
        if d.is_dir() and (not pid.isdigit() or not process_alive(int(pid))):
            shutil.rmtree(d, ignore_errors=True)


def _scratch(output: Path) -> Path:
    """This run's scratch folder for Blender's raw render: in /dev/shm when it is writable (a raw
    EXR written and read back per view: on disk it costs ~20 % of the render loop), else in
    ``output``; a killed run's is removed by the next run (:func:`_clear_stale_temps`)."""
    shm = Path("/dev/shm")
    if shm.is_dir() and os.access(shm, os.W_OK):
        d = shm / f"{SHM_PREFIX}{os.getpid()}"
    else:
        d = output / f"{TMP_PREFIX}{os.getpid()}"
    d.mkdir(exist_ok=True)
    return d


def _empty_hint(model: dict, p: dict, conf: dict, empty: list, around: list) -> str:
    v = model["vertices"]
    extent = (v.max(0) - v.min(0)).round(3).tolist()
    radius = float(np.linalg.norm(v - np.asarray(p["centre"]), axis=1).max())
    what = []
    if empty:
        what.append(f"{len(empty)} of {len(p['views'])} views show no object pixel (views {empty[:8]})")
    if around:
        what.append(f"in {len(around)} views the camera is inside the model or part of the model lies behind "
                    f"it (views {around[:8]})")
    return (f"{' and '.join(what)}; the model (units: {model['units']}, extent {extent} mm, radius {radius:.4g} "
            f"mm about the centre) is off the image, too small to cover a pixel, or around the camera at camera "
            f"distance(s) {conf.get('radii') if not conf.get('poses') else 'given by --poses'} mm; check --units "
            f"(a mesh in metres read as mm is 1000 times too small, one in mm read as m 1000 times too large) and --radii (mm from the model centre, finite "
            f"and larger than the model's radius); the folder is left incomplete")


def main(conf: dict, model_path, output, overwrite: bool = False, units: str = "auto", log=None,
         part: tuple[int, int] = (0, 1), threads: int | None = None) -> Path:
    """Render every view of ``model_path`` into ``output``; skips views already on disk that read back
    whole. Raises RenderError (folder left incomplete) if a view shows no object pixel. Returns output.

    part (i, n): render only the views at positions i, i + n, i + 2n, ... of the plan, one of n
    processes at work on the folder at once (``gen.views`` starts them); such a part leaves the
    folder marked incomplete (the one that started the parts marks it complete once all are
    done) and prints ``part-loop: i/n START END VIEWS`` (epoch seconds). threads: the
    render threads of this process (default: the configuration's), which change no pixel."""
    log = sys.stderr if log is None else log
    output, model_path = Path(output).resolve(), Path(model_path).resolve()
    with output_lock(output, f"render_views.py --model {model_path}", log=log):
        return _render(conf, model_path, output, overwrite, units, log, part, threads)


def _render(conf: dict, model_path: Path, output: Path, overwrite: bool, units: str, log,
            part: tuple[int, int] = (0, 1), threads: int | None = None) -> Path:
    from gen.blender import scene as bs
    from gen.blender.runtime import open_template, quiet_stdout
    from gen.formats.viewfile import blender_layers, verify_view, write_view

    model = read_mesh(model_path, units)
    for w in model["warnings"]:
        print(f"warning: {w}", file=log)
    p = plan(conf, model)
    p["model"] = {"path": str(model_path), "sha256": sha256_file(model_path), "units_in_file": model["units"],
                  "vertices": int(len(model["vertices"])), "faces": int(len(model["faces"])),
                  "colored": model["colors"] is not None}
    index = output / "views.json"
    if index.exists():
        try:
            old = read_views_index(output)
        except FormatError:
            if not overwrite:
                raise
            old = {}  # --overwrite replaces an unreadable index
        if not same_plan(old, p):
            if not overwrite:
                was = (old.get("model") or {}).get("path")
                raise FileExistsError(f"{output} holds views rendered with other settings or another model "
                                      f"(they were made from {was}, sha256 "
                                      f"{str((old.get('model') or {}).get('sha256'))[:12]}; now {model_path}, "
                                      f"sha256 {p['model']['sha256'][:12]}); pass --overwrite to replace them "
                                      f"or choose another --out")
            for f in output.glob("*.exr"):
                f.unlink()
        elif moved_note(old, p) is not None:   # the same content at another path: resumed, with a note
            print(f"render_views: {moved_note(old, p)}", file=log)
    ensure_writable_dir(output)
    _clear_stale_temps(output)
    p["blender"] = ".".join(str(x) for x in bs.version())
    p["complete"] = False
    atomic_write_bytes(index, json.dumps(p, indent=1).encode())

    size = (p["width"], p["height"])
    todo = []
    for k, v in enumerate(p["views"]):
        if k % part[1] != part[0]:
            continue
        why = verify_view(output / v["file"], v["id"], size)
        if why is not None:
            if why != "missing":
                print(f"render_views: {output / v['file']} is {why}; rendering it again", file=log)
            todo.append(v)
    share = len(range(part[0], len(p["views"]), part[1]))
    print(f"render_views: {'' if part[1] == 1 else f'part {part[0]}/{part[1]}: {share} of '}{len(p['views'])} views "
          f"of {model_path} (units: {model['units']}) -> {output}; {share - len(todo)} already done", file=log)
    empty, around = [], []
    if todo:
        K = np.asarray(p["K"])
        W, H = size
        scene = open_template(bs)
        space = bs.configure(scene, conf, K, W, H)
        if threads:
            scene.render.threads_mode = "FIXED"
            scene.render.threads = int(threads)
        colors = None if model["colors"] is None else conventions.srgb_to_linear(model["colors"])
        obj = bs.add_mesh(model["vertices"], model["faces"], colors)
        bs.attach(obj, space)
        tmp = _scratch(output)
        t0 = time.time()
        from concurrent.futures import ThreadPoolExecutor

        def store(n: int, v: dict, raw: str, box) -> None:
            """Read Blender's raw EXR of view ``v`` back and write the view file (in a thread: Cycles
            releases the GIL while it renders the next view, so this costs the loop nothing)."""
            _, chans = read_exr(raw)
            layers = blender_layers(chans, raw)
            exp = (box[3] - box[1] + 1, box[2] - box[0] + 1)
            if layers["z"].shape != exp:
                raise RenderError(f"Blender rendered a {layers['z'].shape} region, expected {exp}")
            if not (layers["rgba"][..., 3] > 0.5).any():
                empty.append(v["id"])
                return
            write_view(output / v["file"], layers, box[:2], (W, H), v["id"], conf["exr_level"])
            if n == len(todo) or n % 10 == 0:
                rate = n / (time.time() - t0)
                print(f"  [{n:5d}/{len(todo)}] {rate:6.1f} views/s", file=log, flush=True)

        pending, rendered = None, 0   # the view being stored while the next one renders (two raw files in turn)
        try:
            with ThreadPoolExecutor(max_workers=1, thread_name_prefix="patchvote-store") as writer:
                for n, v in enumerate(todo, 1):
                    R, t = np.asarray(v["R"]).reshape(3, 3), np.asarray(v["t"])
                    box = crop_box(model["vertices"], K, R, t, W, H, conf["crop_margin"]) if conf["crop"] else (0, 0, W - 1, H - 1)
                    if not np.all(np.isfinite(t)):
                        empty.append(v["id"])
                        continue
                    if float((model["vertices"] @ R[2] + t[2]).min()) <= NEAR_MM:  # part of it behind the camera
                        around.append(v["id"])
                        continue
                    if box is None:  # nothing of the model on the image
                        empty.append(v["id"])
                        continue
                    bs.set_crop(scene, box, W, H)
                    bs.set_model_pose(obj, R, t)
                    raw = str(tmp / f"raw{rendered % 2}.exr")   # not the file the view before is read from
                    rendered += 1
                    with quiet_stdout():
                        bs.render_to(scene, raw)
                    if pending is not None:
                        pending.result()   # the view before, stored (its error raised here)
                    pending = writer.submit(store, n, v, raw, box)
                if pending is not None:
                    pending.result()
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        p["seconds"] = round(time.time() - t0, 3)
        if part[1] > 1:
            print(f"{PART_LOOP} {part[0]}/{part[1]} {t0:.3f} {time.time():.3f} {len(todo)}", file=log, flush=True)
    if empty or around:
        raise RenderError(f"{output}: " + _empty_hint(model, p, conf, empty, around))
    if part[1] > 1:   # the launcher marks the folder complete once every part is done
        return output
    p["complete"] = True
    atomic_write_bytes(index, json.dumps(p, indent=1).encode())
    return output


def parser(prog: str = "render_views.py") -> ArgumentParser:
    """The script's command line (the arguments after ``--``)."""
    ap = ArgumentParser(prog=prog, description=__doc__.split("\n")[0], example=(
        "blender -b --factory-startup --python-exit-code 1 -P gen/render_views.py -- "
        "--model model.ply --out views/obj_000001 --level 1"))
    ap.add_argument("--model", required=True, help="PLY, or .npz from 'gen prepare' (required)")
    ap.add_argument("--out", required=True, help="output folder for this object (required)")
    presets.add_view_flags(ap)
    ap.add_argument("--poses", help="JSON file of explicit poses [{'R': 9 floats, 't': 3 floats mm}] instead of the "
                                    "sphere (default: the sphere)")
    ap.add_argument("--units", default="auto", choices=["auto", "mm", "cm", "m"],
                    help="the model file's length unit: auto decides from the model's extent (default auto)")
    ap.add_argument("--no-crop", action="store_true", help="render and store whole images (default: only the "
                                                           "object's projected box)")
    ap.add_argument("--config-json", help="a fully resolved configuration, as the 'gen' launcher passes it "
                                          "(default: resolved from the flags)")
    ap.add_argument("--part", default="0/1", help="I/N: render only the views at positions I, I + N, ... and leave "
                                                 "the folder incomplete, one of N processes at work on it (the "
                                                 "launcher's split; default 0/1: every view)")
    ap.add_argument("--render-threads", type=int, help="render threads of this process, not recorded (they change "
                                                      "no pixel; default: the configuration's --threads)")
    return ap


def parse_part(text: str) -> tuple[int, int]:
    """'I/N' as (I, N) with 0 <= I < N; InputError naming the value otherwise."""
    try:
        i, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        i, n = -1, 0
    if not 0 <= i < n:
        raise InputError(f"--part {text!r}: expected I/N with 0 <= I < N, e.g. 0/2")
    return i, n


def parse_args(argv):
    return parser().parse_args(argv)


def cli(argv=None) -> int:
    """The script's command line (the arguments after ``--``); bad input: one line, exit 2."""
    from gen.blender.runtime import blender_argv
    return run("render_views", _cli, blender_argv() if argv is None else argv)


def _cli(argv) -> None:
    a = parse_args(argv)
    poses = None
    if a.poses:
        try:
            with open(a.poses) as fh:
                poses = json.load(fh)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"--poses {a.poses}: not valid JSON ({exc}); give a JSON list of "
                             f"{{'R': 9 floats, 't': 3 floats mm}}") from None
    K = presets.K_from_flags(a.K)
    if a.config_json:
        conf = presets.resolve("default", **json.loads(a.config_json))
    else:
        conf = presets.resolve(a.preset, level=a.level, radii=a.radii, inplane=a.inplane, hemisphere=a.hemisphere,
                               width=a.width, height=a.height, K=K, threads=a.threads,
                               crop=False if a.no_crop else None, poses=poses)
    if a.render_threads is not None and a.render_threads < 1:
        raise InputError(f"--render-threads {a.render_threads}: expected a positive number of threads")
    main(conf, a.model, a.out, overwrite=a.overwrite, units=a.units, part=parse_part(a.part),
         threads=a.render_threads)


if __name__ == "__main__":
    code = cli()
    if code:
        sys.exit(code)
