"""Which detector stage lost each missed instance of a BOP dataset, per object (:mod:`detect.failures`).

    python -m benchmarks.failures --codebook CB --dataset DS [--scenes 2] [--images 3 7] [--frames 10] \
        [--descriptor W] [--preset default] [--set KEY=VALUE ...] [--named] [--out DIR] [--overwrite]

Runs the detector on every frame (the instances protocol: nothing named; with ``--named`` each
frame's annotated objects are named, as BOP's localisation task and ``detect run --objects`` do), classifies each
ground-truth instance with visib_fract >= 0.1 into found / no_mode / ranking / refused /
wrong_pose, prints the table per object and the totals, and by the object's apparent size (its
diameter in pixels at its true depth), with the machine, and with ``--out``
writes ``failures.json`` (the table, every instance's row, the detections and the command), ``failures.md`` and
one picture per miss, ``misses/<scene>_<image>_obj<id>_gt<instance index>_<stage>.png``: the frame cropped around the
truth, its outline dashed (sky blue) and the nearest mode / hypothesis's solid (orange),
captioned with the object, the stage and why.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks._machine import describe

CROP = 240   # px: side of a miss picture's crop


def symmetries_of(dataset) -> dict:
    """{obj_id: (S, 4, 4)} of the dataset's models_info (:func:`detect.failures.symmetry_transforms`)."""
    from detect.failures import symmetry_transforms
    from gen.formats import bop

    dataset = Path(dataset).absolute()
    root = next(p for p in [dataset, *dataset.parents] if (p / "models" / "models_info.json").is_file())
    return {o: symmetry_transforms(e) for o, e in bop.read_models_info(root / "models" / "models_info.json").items()}


def miss_picture(rgb, K, g: dict, row: dict, model, name: str) -> np.ndarray:
    """(CROP + caption, CROP, 3) uint8: the frame around ground truth ``g``'s silhouette (dashed,
    :data:`detect.pictures.TRUTH`) and the nearest pose's (:func:`detect.failures.classify`'s
    ``nearest``, solid, :data:`detect.pictures.ESTIMATE`), captioned with the stage and its detail."""
    from detect import drawing, pictures
    from gen.raster import silhouettes

    poses = [(np.asarray(g["R"], np.float64), np.asarray(g["t"], np.float64).reshape(3))]
    if row["nearest"] is not None:
        poses.append((row["nearest"]["R"], row["nearest"]["t"]))
    sil = silhouettes([(model.vertices, model.faces)] * len(poses), [p[0] for p in poses], [p[1] for p in poses],
                      K, rgb.shape[:2])
    boxes = [b for b in (drawing.box_of(s) for s in sil) if b]
    side = max(rgb.shape[:2])
    box = (drawing.square_around((min(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes),
                                  max(b[3] for b in boxes))) if boxes else (0, 0, side, side))
    img = drawing.crop(rgb, box, CROP).copy()
    truth = drawing.crop(sil[0], box, CROP)
    if len(sil) > 1:
        drawing.draw_outline(img, drawing.crop(sil[1], box, CROP), pictures.ESTIMATE, 2)
    line = drawing.outline(truth, 2)
    img[pictures._dashed(line)] = pictures.TRUTH
    n = row["nearest"]
    lines = [f"{name} (id {row['obj_id']}), visib {row['visib_fract']:.2f}", f"stage: {row['stage']}", *row["detail"].split("; "),
             f"nearest {n['kind']}: {n['gap_mm']:.0f} mm, {n['gap_deg']:.0f} deg" if n else "no mode of the object"]
    lh = drawing.text_size("Ag")[1]
    cap = np.empty((len(lines) * lh + 4, CROP, 3), np.uint8)
    cap[:] = pictures.BACKGROUND
    for k, text in enumerate(lines):
        drawing.draw_text(cap, text, (0, 2 + k * lh), (235, 235, 235))
    return np.concatenate([img, cap], 0)


def main(conf: dict, inputs: dict, output=None, overwrite: bool = False) -> dict:
    """Classify every instance of ``inputs['dataset']``'s frames (``conf``: scenes, images, frames
    (at most this many, in order), preset, km, min_visib, command (recorded)) with the detector of
    ``inputs['codebook']`` (and ``inputs['descriptor']``, None: the codebook's);
    with ``output``, write failures.json, failures.md and misses/*.png there (an existing
    failures.json refused unless ``overwrite``). Returns the report {'table', 'rows', 'frames', ...}."""
    from detect import Detector, failures
    from detect.eval import ground_truth
    from gen.formats.bopscene import BopScene, find_scenes
    from gen.preview import save_png

    out = None if output is None else Path(output)
    if out is not None and (out / "failures.json").exists() and not overwrite:
        sys.exit(f"{out / 'failures.json'}: exists; give --overwrite or another --out")
    det = Detector(inputs["codebook"], inputs.get("descriptor"), conf=conf.get("detect") or None,
                   preset=conf.get("preset", "default"))
    gt_all, points, diameters, symmetric = ground_truth(inputs["dataset"])
    syms = symmetries_of(inputs["dataset"])
    centres = {int(o): np.asarray(r["centre"], np.float64) for o, r in det.codebook.manifest["objects"].items()}
    scenes = [BopScene(s) for s in find_scenes(inputs["dataset"])]
    frames = [(int(sc.dir.name), sc, im) for sc in scenes for im in sc.image_ids()
              if (not conf.get("scenes") or int(sc.dir.name) in conf["scenes"])
              and (not conf.get("images") or im in conf["images"])][: conf.get("frames")]
    if not frames:
        sys.exit(f"{inputs['dataset']}: no frames (scenes {conf.get('scenes')}, images {conf.get('images')})")
    rows, times, dets = [], [], []
    if out is not None:
        (out / "misses").mkdir(parents=True, exist_ok=True)
        for old in (out / "misses").glob("*.png"):     # --overwrite: the pictures of an earlier run go
            old.unlink()
    for n, (sid, sc, im) in enumerate(frames, 1):
        fr = sc.frame(im)
        gt = gt_all[(sid, im)]
        keep = [j for j, g in enumerate(gt) if int(g["obj_id"]) in centres]   # other objects: not its misses
        info: dict = {}
        t0 = time.perf_counter()
        named = sorted({int(gt[j]["obj_id"]) for j in keep}) if conf.get("named") else None
        found = det(fr["rgb"], fr["depth"], fr["K"], objects=named, info=info)
        times.append(time.perf_counter() - t0)
        dets += [{"scene_id": sid, "im_id": im, "obj_id": int(d.obj_id), "score": float(d.score), "R": d.R.tolist(),
                  "t": d.t.tolist()} for d in found]
        mine = failures.classify([gt[j] for j in keep], info, found, centres, points, diameters, symmetric, syms,
                                 conf.get("km", 0.1), conf.get("min_visib", 0.1))
        for r in mine:
            r.update(scene_id=sid, im_id=im, index=keep[r["index"]])     # the index into the frame's scene_gt
            tz = float(np.asarray(gt[r["index"]]["t"], np.float64).reshape(3)[2])
            r["size_px"] = float(diameters[r["obj_id"]] * fr["K"][0, 0] / tz)   # its diameter in pixels
            if out is not None and r["stage"] != "found":
                name = det.names.get(r["obj_id"], str(r["obj_id"]))
                save_png(out / "misses" / f"{sid:06d}_{im:06d}_obj{r['obj_id']:02d}_gt{r['index']}_{r['stage']}.png",
                         miss_picture(fr["rgb"], fr["K"], gt[r["index"]], r, det.model(r["obj_id"]), name))
        rows += mine
        print(f"[{n}/{len(frames)}] scene {sid} image {im}: " + ", ".join(
            f"{det.names.get(r['obj_id'], r['obj_id'])} {r['stage']}" for r in mine), flush=True)
    tab = failures.tally(rows, det.names)
    found = sum(r["stage"] == "found" for r in rows)
    pr = {"detected": len(dets), "true_positives": found, "precision": found / len(dets) if dets else 0.0,
          "recall": found / len(rows) if rows else 0.0}
    rep = {"command": conf.get("command"), "machine": describe(),
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "frames": len(frames),
           "preset": conf.get("preset", "default"), "named": bool(conf.get("named")), "detect": conf.get("detect") or {}, **pr, "km": conf.get("km", 0.1), "min_visib": conf.get("min_visib", 0.1),
           "median_frame_s": float(np.median(times)), "table": tab, "by_size": failures.by_size(rows),
           "detections": dets,
           "rows": [{k: v for k, v in r.items() if k != "nearest"} | (
               {"nearest": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r["nearest"].items()}}
               if r["nearest"] else {"nearest": None}) for r in rows]}
    md = (f"{len(frames)} frames of {inputs['dataset']}, codebook {inputs['codebook']}, preset {rep['preset']}, "
          f"{'objects named (each frame its annotated ones)' if conf.get('named') else 'nothing named'}, ADD(-S) < {rep['km']} d, visib_fract >= {rep['min_visib']}; {rep['machine']}; "
          f"{rep['date']}.\n\n" + failures.markdown(tab) + "\nBy the object's apparent size (its diameter in pixels "
          "at its true depth):\n\n" + failures.size_markdown(rep["by_size"]) + f"\n\nPrecision {pr['precision']:.3f} ({found} of "
          f"{len(dets)} detections right), recall {pr['recall']:.3f}; median detection {rep['median_frame_s']:.2f} s "
          f"a frame.\n")
    print(md)
    if out is not None:
        (out / "failures.json").write_text(json.dumps(rep, indent=1, default=str))
        (out / "failures.md").write_text(md)
        print(f"written: {out / 'failures.json'}, {out / 'failures.md'}, {out / 'misses'}")
    return rep


def cli(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.failures", description=__doc__.split("\n")[0])
    ap.add_argument("--codebook", required=True, help="codebook folder")
    ap.add_argument("--dataset", required=True, help="BOP dataset (or scene folder) with ground truth and models")
    ap.add_argument("--scenes", type=int, nargs="+", help="only these scene ids")
    ap.add_argument("--images", type=int, nargs="+", help="only these image ids")
    ap.add_argument("--frames", type=int, help="at most this many frames, in order")
    ap.add_argument("--descriptor", help="descriptor weights (default: the one the codebook records, where it is)")
    ap.add_argument("--preset", default="default", help="detector preset (default: default)")
    ap.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                    help="detector settings over the preset (detect.pipeline.DEFAULTS keys, JSON values), e.g. k=5")
    ap.add_argument("--named", action="store_true",
                    help="name each frame's annotated objects to the detector, as BOP's 6D localisation does "
                         "(default: nothing named, every object of the codebook looked for)")
    ap.add_argument("--km", type=float, default=0.1, help="a pose is right below km x diameter ADD(-S) (default 0.1)")
    ap.add_argument("--min-visib", type=float, default=0.1, help="instances less visible are not counted (default 0.1)")
    ap.add_argument("--out", help="folder for failures.json, failures.md and misses/*.png")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing failures.json in --out")
    a = ap.parse_args(argv)
    print(f"machine: {describe()}")
    from gen.conf import parse_sets
    main({"scenes": a.scenes, "images": a.images, "frames": a.frames, "preset": a.preset, "detect": parse_sets(a.set),
          "named": a.named, "km": a.km,
          "min_visib": a.min_visib, "command": " ".join(["python -m benchmarks.failures", *(argv or sys.argv[1:])])},
         {"codebook": a.codebook, "dataset": a.dataset, "descriptor": a.descriptor}, a.out, a.overwrite)
    return 0


if __name__ == "__main__":
    sys.exit(cli())
