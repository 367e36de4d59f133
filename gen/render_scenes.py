"""Render synthetic RGB-D test scenes in BOP format, with a depth-sensor model.

Usage (Blender's own Python, e.g. Debian's Blender 3.4)::

    blender -b --factory-startup --python-exit-code 1 -P gen/render_scenes.py -- \\
        --models obj_000001.ply obj_000005.ply --ids 1 5 --out DATASET [--preset occlusion] \\
        [--frames 10] [--scene-id 0] [--seed 0] [--no-sensor] [--overwrite | --append] \\
        [--randomise [--distractor-models MESH ...]]

or with the ``bpy`` wheel: ``python gen/render_scenes.py -- ...``. The host launcher is
``gen render-scenes``. Writes a BOP dataset: ``DATASET/camera.json``,
``DATASET/models/models_info.json`` and the scene folder ``DATASET/test/<scene_id:06d>/``
(``rgb/``, ``depth/``, ``mask/``, ``mask_visib/``, ``xyz/``, ``scene_gt.json``,
``scene_camera.json``, ``scene_gt_info.json``, and ``scene_meta.json`` with the resolved
configuration, the sensor parameters, each frame's layout and, under ``"objects"``, each object's
name, source mesh (path, sha256) and where its id came from). ``--randomise`` adds the domain
randomisation of :mod:`gen.domain` (walls, markers, 10-30 distractors, exposure, saturation and
contrast per frame). Frame i is drawn from
``numpy.random.default_rng([seed, scene_id, i])``: reproducible, and resumable frame by frame.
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

from gen import conventions, domain, presets, scene_layout  # noqa: E402
from gen.formats.bop import models_info_entry  # noqa: E402
from gen.formats.exr import read_exr  # noqa: E402
from gen.command import ArgumentParser, run  # noqa: E402
from gen.errors import InputError, RenderError  # noqa: E402
from gen.formats.fileio import ensure_writable_dir  # noqa: E402
from gen.formats.lock import output_lock  # noqa: E402
from gen.scene_layout import frame_spec, m2c  # noqa: E402
from gen.viewplan import crop_box, read_mesh  # noqa: E402

def _render_raw(bs, scene, path: str, box=None, size=None) -> dict:
    W, H = size
    bs.set_crop(scene, box, W, H)
    from gen.blender.runtime import quiet_stdout
    with quiet_stdout():
        bs.render_to(scene, path)
    _, ch = read_exr(path)
    return ch


def _find(ch, suffix):
    hits = [k for k in ch if k.endswith(suffix)]
    if len(hits) != 1:
        raise RenderError(f"render: expected one channel ending in {suffix!r}, got {sorted(ch)}")
    return np.asarray(ch[hits[0]], np.float32)


def render_frame(bs, tt, scene, conf, models, meshes, spec, tmp: Path, extra_meshes=None) -> dict:
    """Build frame ``spec`` in Blender and render it. Returns clean arrays:
    rgb (H, W, 3) float32 sRGB, depth (H, W) float32 mm (0 = nothing), xyz (H, W, 3) float32 mm
    (NaN off targets), inst (H, W) int32 (gt index + 1, 0 = none), full_masks [(mask, offset)],
    timing {pass: seconds}, silhouette_fixups_px (frame pixels added to the full masks, see below)."""
    from gen.blender import backdrop
    K = np.asarray(conf["K"], np.float64)
    W, H = conf["width"], conf["height"]
    keep = {"camera", "camera_space"}
    tt.clear_frame(keep)
    space = bs.set_intrinsics(scene, K, W, H)
    rng = np.random.default_rng(spec["table_seed"])
    targets = []
    for j, t in enumerate(spec["targets"]):
        R, tt_ = m2c(spec, t["R_m2w"], t["t_m2w"])
        targets.append(tt.add_object(f"target_{j}", meshes[t["obj_id"]], space, R, tt_, pass_index=j + 1))
    for j, d in enumerate(spec["distractors"]):
        R, tt_ = m2c(spec, d["R_m2w"], d["t_m2w"])
        tt.add_object(f"distractor_{j}", meshes[d["obj_id"]], space, R, tt_)
    def frame_mesh(name, v, f, col, mat, R, t):  # a mesh of this frame only (clear_frame removes it)
        me = bs.make_mesh(name, v, f, col, mat)
        me["patchvote_frame"] = True
        tt.add_object(name, me, space, R, t)

    for j, c in enumerate(spec["clutter"]):
        v, f = scene_layout.clutter_mesh(c["kind"], np.asarray(c["size"]))
        mat = (backdrop.textured_material(f"clutter_{j}", c["texture"]) if "texture" in c
               else tt.lit_material(f"clutter_{j}", c["color"], float(rng.uniform(0.3, 0.9))))
        frame_mesh(f"clutter_{j}", v, f, None, mat, *m2c(spec, c["R_m2w"], c["t_m2w"]))
    dom = spec.get("domain")
    for j, (obj, t) in enumerate(zip(targets, spec["targets"]) if dom else []):  # each target's own look
        has_col = meshes[t["obj_id"]].color_attributes.get("Col") is not None
        backdrop.own_material(obj, backdrop.object_material(f"target_{j}", dom["appearance"][j],
                                                            None if has_col else (0.35, 0.35, 0.35)))
    for j, e in enumerate(spec.get("extras", [])):
        R, tt_ = m2c(spec, e["R_m2w"], e["t_m2w"])
        obj = tt.add_object(f"extra_{j}", extra_meshes[e["name"]], space, R, tt_)
        if extra_meshes[e["name"]].color_attributes.get("Col") is None:  # a mesh without colours: a texture
            backdrop.own_material(obj, backdrop.textured_material(f"extra_{j}", e["texture"]))
    tv = np.array([[-3000, -3000, 0], [3000, -3000, 0], [3000, 3000, 0], [-3000, 3000, 0]], np.float64)
    table = tt.table_material(rng) if dom is None else backdrop.textured_material("table", dom["table_texture"])
    frame_mesh("table", tv, backdrop.quad_faces(), None, table, spec["R_w2c"], spec["t_w2c"])
    for j, w in enumerate(dom["walls"] if dom else []):
        frame_mesh(f"wall_{j}", np.asarray(w["quad"]), backdrop.quad_faces(), None,
                   backdrop.textured_material(f"wall_{j}", w["texture"]), spec["R_w2c"], spec["t_w2c"])
    for j, mk in enumerate(dom["markers"] if dom else []):
        v, f, col = domain.marker_mesh(np.random.default_rng(mk["seed"]), mk["side"])
        R_m, t_m = conventions.rot_z(mk["yaw"]), np.array([mk["xy"][0], mk["xy"][1], domain.MARKER_LIFT_MM])
        frame_mesh(f"marker_{j}", v, f, conventions.srgb_to_linear(col), tt.lit_material(f"marker_{j}"),
                   *m2c(spec, R_m, t_m))
    for L in spec["lights"]:
        tt.add_light(L, space, spec["R_w2c"], spec["t_w2c"], 1.0e6 * float(conf["light_scale"]))
    raw = str(tmp / "raw.exr")
    timing = {}
    t0 = time.time()
    # geometry pass, whole frame
    tt.set_pass(scene, "geometry")
    ch = _render_raw(bs, scene, raw, None, (W, H))
    depth = _find(ch, ".planarz.X")
    inst = np.rint(_find(ch, ".inst.X")).astype(np.int32)
    alpha = _find(ch, ".Combined.A") > 0.5
    depth = np.where(alpha, depth, 0.0).astype(np.float32)
    inst[~alpha] = 0
    xyz = np.stack([_find(ch, f".objcoord.{c}") for c in "RGB"], -1)
    xyz[inst == 0] = np.nan
    timing["geometry"] = time.time() - t0
    t0 = time.time()
    # full (unoccluded) masks on a canvas three times the image, like bop_toolkit's calc_gt_info
    Kb = K.copy()
    Kb[0, 2] += W
    Kb[1, 2] += H
    bs.set_intrinsics(scene, Kb, 3 * W, 3 * H)
    full = []
    others = tt.mesh_objects()
    for j, (obj, t) in enumerate(zip(targets, spec["targets"])):
        for o in others:
            o.hide_render = o is not obj
        R, tt_ = m2c(spec, t["R_m2w"], t["t_m2w"])
        box = crop_box(models[t["obj_id"]]["vertices"], Kb, R, tt_, 3 * W, 3 * H, 2)
        if box is None:
            full.append((np.zeros((1, 1), bool), (0, 0)))
            continue
        chj = _render_raw(bs, scene, raw, box, (3 * W, 3 * H))
        full.append((_find(chj, ".Combined.A") > 0.5, (box[0] - W, box[1] - H)))
    for o in others:
        o.hide_render = False
    # The alone-renders use a 3x canvas whose rays differ from the frame's in the last float bits, so a
    # grazing silhouette pixel can flip: a pixel seen as the object in the frame belongs to its silhouette.
    fixed = 0
    for j, (m, (ox, oy)) in enumerate(full):
        vy, vx = np.nonzero(inst == j + 1)
        if not len(vy):
            continue
        x0, y0 = min(ox, int(vx.min())), min(oy, int(vy.min()))
        x1 = max(ox + m.shape[1], int(vx.max()) + 1)
        y1 = max(oy + m.shape[0], int(vy.max()) + 1)
        big = np.zeros((y1 - y0, x1 - x0), bool)
        big[oy - y0:oy - y0 + m.shape[0], ox - x0:ox - x0 + m.shape[1]] = m
        fixed += int((~big[vy - y0, vx - x0]).sum())
        big[vy - y0, vx - x0] = True
        full[j] = (big, (x0, y0))
    bs.set_intrinsics(scene, K, W, H)
    timing["full_masks"] = time.time() - t0
    t0 = time.time()
    # colour pass
    tt.set_pass(scene, "color", conf["samples"], conf["filter_width"], conf["bounces"])
    ch = _render_raw(bs, scene, raw, None, (W, H))
    rgb = np.stack([_find(ch, f".Combined.{c}") for c in "RGB"], -1)
    if dom:
        rgb = domain.photometric(rgb, dom["exposure"], dom["saturation"])
    rgb = conventions.linear_to_srgb(rgb)
    if dom:
        rgb = domain.tone(rgb, dom["contrast"])
    timing["color"] = time.time() - t0
    return {"timing": timing, "silhouette_fixups_px": fixed, "rgb": rgb, "depth": depth, "xyz": xyz,
            "inst": inst, "full_masks": full}


def _kept_meshes(bs, tt, models: dict, name) -> dict:
    """{key: mesh datablock} of ``models`` ({key: loaded model}), named ``name(key)``, with a lit
    material (vertex colours, or grey without them), both kept across frames (fake users)."""
    out = {}
    for key, m in models.items():
        mat = tt.lit_material(name(key), None if m["colors"] is not None else (0.35, 0.35, 0.35))
        mat.use_fake_user = True
        col = None if m["colors"] is None else conventions.srgb_to_linear(m["colors"])
        out[key] = bs.make_mesh(name(key), m["vertices"], m["faces"], col, mat)
        out[key].use_fake_user = True
    return out


def main(conf: dict, model_paths: dict, output, mode: str = "new", log=None, distractors=(),
         objects: dict | None = None) -> Path:
    """Render ``conf['frames']`` frames of scene ``conf['scene_id']`` into the BOP dataset ``output``.

    model_paths: {obj_id: PLY or prepared .npz}. mode: 'new' (refuse an existing scene),
    'overwrite', 'append' (add frames after the existing ones) or 'resume' (finish an interrupted
    run of the same configuration). distractors: PLY or .npz meshes the domain randomisation places
    unannotated (keyed by file stem). objects: {obj_id: {'name', 'source', 'sha256', 'obj_id_from'}},
    recorded as ``scene_meta.json``'s ``"objects"`` (what each object is and where its id came
    from). The dataset root is locked for the run (:mod:`gen.formats.lock`). Returns the scene folder.
    """
    log = sys.stderr if log is None else log
    output = Path(output).resolve()
    if not model_paths:
        raise InputError("no models given")
    model_paths = {k: Path(p).resolve() for k, p in model_paths.items()}
    distractors = [Path(p).resolve() for p in distractors]
    if distractors and not conf["domain"]["enabled"]:
        raise InputError("--distractor-models: distractor meshes are placed by the domain randomisation only; "
                         "add --randomise")
    ensure_writable_dir(output)
    with output_lock(output, "render_scenes.py", log=log):
        return _render(conf, model_paths, output, mode, log, distractors, objects)


def _render(conf: dict, model_paths: dict, output: Path, mode: str, log, distractors: list,
            objects: dict | None) -> Path:
    from gen.blender import scene as bs
    from gen.blender import tabletop as tt
    from gen import sensor
    from gen.blender.runtime import open_template
    from gen.formats import bopwrite

    models = {int(k): read_mesh(p) for k, p in model_paths.items()}
    extra = {p.stem: read_mesh(p) for p in distractors}
    if len(extra) != len(distractors):
        raise InputError(f"--distractor-models: two files share a name ({[p.name for p in distractors]}); "
                         f"give each distractor mesh its own file name")
    K = conventions.check_intrinsics(conf["K"], conf["width"], conf["height"])
    W, H = int(conf["width"]), int(conf["height"])
    scene_dir = output / "test" / f"{int(conf['scene_id']):06d}"
    meta_path = scene_dir / bopwrite.META
    old_meta = json.loads(meta_path.read_text()) if meta_path.exists() else None
    if mode == "resume":
        if old_meta is None:
            mode = "new"
        elif {k: v for k, v in {"domain": presets.DOMAIN, **old_meta.get("config", {})}.items() if k != "frames"} != \
                {k: v for k, v in json.loads(json.dumps(conf)).items() if k != "frames"}:  # scenes older than gen.domain: off
            raise FileExistsError(f"{scene_dir}: cannot resume, it was rendered with another configuration; "
                                  f"pass --overwrite or --append")
    wmode = "append" if mode in ("append", "resume") else mode
    sens = sensor.resolved(conf["sensor_params"].get("depth"), conf["sensor_params"].get("color"))
    meta = {"format": "patchvote-scene/1", "config": conf, "sensor": sens if conf["sensor"] else None,
            "blender": None, "frames": dict(old_meta.get("frames", {})) if old_meta and wmode == "append" else {}}
    objs = dict(old_meta.get("objects") or {}) if old_meta and wmode == "append" else {}   # (appended frames: both)
    objs.update({str(k): dict(v) for k, v in (objects or {}).items()})
    if objs:
        meta["objects"] = dict(sorted(objs.items(), key=lambda kv: int(kv[0])))
    cam = {"K": K, "width": W, "height": H, "depth_scale": conf["depth_scale"]}
    mdir = output / "models"
    missing = {k: m for k, m in models.items() if not (mdir / f"obj_{k:06d}.ply").exists()}
    info = None
    if missing or not (mdir / "models_info.json").exists():
        info = {k: models_info_entry(m["vertices"]) for k, m in models.items()}
    bopwrite.write_dataset_info(output, cam, {k: {"vertices": m["vertices"], "faces": m["faces"],
                                                  "colors": m["colors"]} for k, m in missing.items()}, info)
    writer = bopwrite.SceneWriter(scene_dir, K, W, H, conf["depth_scale"], mode=wmode, meta=meta)
    first = writer.next_id
    last = int(conf["frames"]) if mode == "resume" else first + int(conf["frames"])
    todo = list(range(first, last))
    print(f"render_scenes: preset {conf['preset']}, {len(todo)} frames ({first}..{last - 1}) of scene "
          f"{conf['scene_id']} with objects {sorted(models)} -> {scene_dir}", file=log, flush=True)
    if not todo:
        writer.close()
        return scene_dir
    scene = open_template(bs)
    meta["blender"] = ".".join(str(x) for x in bs.version())
    bs.configure(scene, presets.RENDER_VIEWS, K, W, H)
    scene.render.threads_mode = "FIXED" if conf.get("threads") else "AUTO"
    if conf.get("threads"):
        scene.render.threads = int(conf["threads"])
    tt.add_inst_aov(scene)
    meshes = _kept_meshes(bs, tt, models, lambda oid: f"obj_{oid:06d}")
    extra_meshes = _kept_meshes(bs, tt, extra, lambda n: f"extra_{n}")
    for d in output.glob(".tmp-scene-*"):  # left by a killed run (we hold the lock)
        shutil.rmtree(d, ignore_errors=True)
    tmp = output / f".tmp-scene-{os.getpid()}"
    tmp.mkdir()
    t_start = time.time()
    try:
        for n, i in enumerate(todo, 1):
            for attempt in range(3):
                spec = frame_spec(conf, models, i, attempt, extra)
                out = render_frame(bs, tt, scene, conf, models, meshes, spec, tmp, extra_meshes)
                vis = [float((out["inst"] == j + 1).sum()) / max(1.0, float(m.sum()))
                       for j, (m, _) in enumerate(out["full_masks"])]
                if min(vis) >= 0.5 * spec["min_visib"]:
                    break
            else:
                raise scene_layout.LayoutError(
                    f"frame {i}: the target instances cannot be placed without (near) full occlusion: visible "
                    f"fractions {np.round(vis, 2).tolist()} after 3 rendered layouts; use fewer instances or a "
                    f"lower min_visib")
            rs = np.random.default_rng(spec["sensor_seed"])
            if conf["sensor"]:
                depth = sensor.apply_depth(out["depth"], K, rs, sens["depth"])
                rgb = sensor.apply_color(out["rgb"], rs, sens["color"])
            else:
                depth = out["depth"]
                rgb = np.rint(np.clip(out["rgb"], 0, 1) * 255).astype(np.uint8)
            objs = []
            for t, (mask, off) in zip(spec["targets"], out["full_masks"]):
                R, tc = m2c(spec, t["R_m2w"], t["t_m2w"])
                objs.append({"obj_id": t["obj_id"], "R": R, "t": tc, "mask": mask, "mask_offset": off})
            meta["frames"][str(i)] = {
                "targets": [t["obj_id"] for t in spec["targets"]],
                "distractors": [d["obj_id"] for d in spec["distractors"]],
                "clutter": [c["kind"] for c in spec["clutter"]], "lights": spec["lights"],
                **({"extras": [e["name"] for e in spec["extras"]], "walls": len(spec["domain"]["walls"]),
                    "markers": len(spec["domain"]["markers"]), "exposure": spec["domain"]["exposure"],
                    "saturation": spec["domain"]["saturation"],
                    "contrast": spec["domain"]["contrast"]} if spec["domain"] else {}),
                "layout_tries": spec["tries"], "attempt": attempt, "seconds": out["timing"],
                "silhouette_fixups_px": out["silhouette_fixups_px"]}
            im = writer.add_frame(rgb, depth, objs, out["inst"], out["xyz"], spec["R_w2c"], spec["t_w2c"])
            assert im == i, (im, i)
            rate = (time.time() - t_start) / n
            print(f"  [{n:4d}/{len(todo)}] frame {i}: {rate:.2f} s/frame", file=log, flush=True)
    finally:
        writer.close()
        shutil.rmtree(tmp, ignore_errors=True)
    return scene_dir


def cli(argv=None) -> int:
    """The script's command line (the arguments after ``--``); bad input: one line, exit 2."""
    if argv is None:
        from gen.blender.runtime import blender_argv
        argv = blender_argv()
    return run("render_scenes", _cli, argv)


def parser(prog: str = "render_scenes.py") -> ArgumentParser:
    """The script's command line (the arguments after ``--``)."""
    ap = ArgumentParser(prog=prog, description=__doc__.split("\n")[0], example=(
        "blender -b --factory-startup --python-exit-code 1 -P gen/render_scenes.py -- "
        "--models obj_000001.ply obj_000005.ply --ids 1 5 --out DATASET --frames 2"))
    ap.add_argument("--models", nargs="+", required=True, help="PLY or prepared .npz files (required)")
    presets.add_scene_flags(ap)
    ap.add_argument("--config-json", help="a fully resolved configuration, as the 'gen' launcher passes it "
                                          "(default: resolved from the flags)")
    ap.add_argument("--mode", choices=["new", "overwrite", "append", "resume"], help="new refuses an existing "
                    "scene, overwrite replaces it, append adds frames, resume finishes an interrupted run (default: "
                    "from --overwrite, --append, --resume; else new)")
    ap.add_argument("--objects-json", help="{obj_id: {name, source, sha256, obj_id_from}} of the models, recorded "
                    "in scene_meta.json (as the 'gen' launcher passes it; default: the --models files)")
    return ap


def _cli(argv) -> None:
    a = parser().parse_args(argv)
    ids = presets.scene_ids(a.models, a.ids)
    flags, flag_mode = presets.scene_overrides(a)
    given = json.loads(a.config_json) if a.config_json else {}
    given.update(flags)
    conf = presets.resolve_scenes(**given)
    objects = json.loads(a.objects_json) if a.objects_json else {
        str(k): {"name": Path(p).stem, "source": str(Path(p).resolve()), "obj_id_from": w} for k, (p, w) in ids.items()}
    main(conf, {k: p for k, (p, _) in ids.items()}, a.out, a.mode or flag_mode, distractors=a.distractor_models or (),
         objects=objects)


if __name__ == "__main__":
    code = cli()
    if code:
        sys.exit(code)
