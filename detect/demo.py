"""The demo, from nothing but the project: ``main(conf, inputs, output, overwrite=False) -> Path``.

    detect demo --out out/demo            # a few minutes on 2 cores; run it again to resume

Stages, each skipped when its output is complete on disk (so an interrupted demo resumes):

1. ``views/obj_<id>/``: the built-in procedural objects (ids 1-3: block, can, lamp;
   :mod:`gen.procedural`) rendered from the views of a refined icosahedron (:mod:`gen.views`);
2. ``codebook/``: their codebook (:mod:`codebook.build`, the shipped default descriptor);
3. ``scene/``: a cluttered test scene with known poses, BOP format, sensor model on
   (:mod:`gen.scenes`, preset ``occlusion``: the three objects together, touching and occluding;
   the camera 500-620 mm away, so that they fill the frame);
4. ``detections/``: ``detect run`` under the LineMOD protocol (each frame's objects looked for;
   :mod:`detect.run`), with ``results.csv``, one JSON per frame and the pictures;
5. ``report.json`` and a table on the terminal: per frame and object, the detection's score,
   translation error (mm), rotation error (degrees), ADD and ADI as a share of the diameter,
   and whether it is correct by ``detect eval``'s rule (below 0.1 of the diameter, ADD, or ADI
   for objects whose ``models_info.json`` lists symmetries).

inputs: unused (the demo makes its own); conf: :data:`DEFAULTS` overridden.
"""
from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import numpy as np

from gen.conf import merge
from gen.formats.fileio import atomic_write_bytes
from gen.rotations import angle_deg

DEFAULTS = {
    "level": 2,                 # icosahedron refinement of the views: 162 views per object
    "frames": 3,                # test frames
    "scene_preset": "occlusion",
    # the scene preset's layout updated by this: the camera near enough that the objects fill the
    # frame (the preset's 750-1200 mm leave them a fifth of its width) and high enough that the table,
    # not the empty space behind it, is the background; distances mm, elevations degrees
    "layout": {"distance": [500.0, 620.0], "elevation": [30.0, 45.0]},
    "seed": 3,
    "samples": 8,               # Cycles samples of the scene's colour pass
    "detect_preset": "default",
    "threads": 2,
    # the codebook's in-plane angles: the demo's generated cameras roll within 5 degrees, which the
    # plain views cover, so the in-plane cuts of codebook build's default would cost 9x the entries
    # for nothing here (they pay on real frames: benchmarks/report/failures.md)
    "inplane": [0.0],
}


def main(conf: dict | None, inputs: dict | None, output, overwrite: bool = False, blender: str | None = None,
         log=None) -> Path:
    """Run the demo into ``output`` (module docstring); returns ``output/report.json``."""
    log = sys.stderr if log is None else log
    from codebook import build
    from gen import presets, scenes, views

    from . import run as detect_run

    c = merge(DEFAULTS, conf or {}, "demo")
    out = Path(output).resolve()
    out.mkdir(parents=True, exist_ok=True)
    models = scenes.builtin_models()
    vconf = presets.resolve("default", level=int(c["level"]))
    folders = {}
    for n, (oid, m) in enumerate(sorted(models.items()), 1):
        print(f"demo: [1/4] views of object {oid} ({m.source}), {n}/{len(models)}", file=log, flush=True)
        folders[oid] = views.main(vconf, m, out / "views" / f"obj_{oid:06d}", overwrite=overwrite, blender=blender,
                                  log=io.StringIO(), obj_id=int(oid))
    print("demo: [2/4] codebook", file=log, flush=True)
    cb = build.main({"threads": int(c["threads"]), "inplane": c["inplane"]}, folders, out / "codebook", overwrite=overwrite, log=log)
    print("demo: [3/4] test scene", file=log, flush=True)
    sconf = scenes.resolve(preset=c["scene_preset"], frames=int(c["frames"]), samples=int(c["samples"]),
                           seed=int(c["seed"]), layout=c["layout"])
    scene_root = out / "scene"
    mode = "overwrite" if overwrite else ("resume" if (scene_root / "test").exists() else "new")
    scenes.main(sconf, models, scene_root, mode=mode, blender=blender, log=io.StringIO())
    print("demo: [4/4] detection", file=log, flush=True)
    results = detect_run.main({}, {"dataset": str(scene_root), "codebook": str(cb), "protocol": "single"},
                              out / "detections", overwrite=True, preset=c["detect_preset"], log=log)
    rows = pose_errors(results, scene_root)
    report = {"conf": c, "codebook": str(cb), "scene": str(scene_root), "results": str(results),
              "found": sum(r["correct"] for r in rows), "targets": len(rows), "rows": rows,
              "pictures": sorted(str(p) for p in (out / "detections" / "pictures").rglob("detections.png"))}
    path = out / "report.json"
    atomic_write_bytes(path, json.dumps(report, indent=1).encode())
    print(table(report), file=log)
    return path


def pose_errors(results, dataset) -> list[dict]:
    """Per ground-truth instance of every frame the run processed: its object's best detection
    (top score) with its errors. Returns [{'scene_id', 'im_id', 'obj_id', 'found', 'score',
    't_err_mm', 'R_err_deg', 'add', 'adi' (shares of the diameter), 'metric' (the one that decides:
    'ADI' for objects whose models_info lists symmetries, else 'ADD'), 'correct'}]."""
    from . import eval as ev

    rows = ev.read_results(results)
    gt, points, diameters, symmetric = ev.ground_truth(dataset)
    best = ev.best_per_object(rows)
    out = []
    for (sid, im), insts in sorted(ev.evaluated_frames(results, rows, gt).items()):
        for g in insts:
            oid = g["obj_id"]
            d = best.get((sid, im, oid))
            rec = {"scene_id": sid, "im_id": im, "obj_id": oid, "found": d is not None,
                   "metric": "ADI" if oid in symmetric else "ADD"}
            if d is not None:
                ang = float(angle_deg(d["R"], g["R"]))
                add = ev.add_error(d["R"], d["t"], g["R"], g["t"], points[oid]) / diameters[oid]
                adi = ev.adi_error(d["R"], d["t"], g["R"], g["t"], points[oid]) / diameters[oid]
                rec.update(score=float(d["score"]), t_err_mm=float(np.linalg.norm(np.asarray(d["t"]) - g["t"])),
                           R_err_deg=ang, add=add, adi=adi,
                           correct=bool((adi if oid in symmetric else add) < 0.1))
            else:
                rec["correct"] = False
            out.append(rec)
    return out


def table(report: dict) -> str:
    """The report's rows as a terminal table (each object's id and name: the report's 'names', else
    those its codebook records), then the pictures."""
    from codebook import manifest as mf

    names = {int(k): v for k, v in (report.get("names") or {}).items()}
    if not names and report.get("codebook"):
        try:
            names = mf.object_names(mf.read(report["codebook"]))
        except (OSError, ValueError):   # (FormatError is a ValueError) a codebook gone since: ids alone
            names = {}
    label = {r["obj_id"]: str(names.get(r["obj_id"], r["obj_id"])) for r in report["rows"]}
    w = max([4] + [len(v) for v in label.values()])
    lines = [f"{'frame':>6s} {'obj':>4s} {'name':<{w}s} {'score':>6s} {'t err mm':>9s} {'R err deg':>10s} "
             f"{'ADD/d':>6s} {'ADI/d':>6s}  correct"]
    for r in report["rows"]:
        if r["found"]:
            lines.append(f"{r['im_id']:6d} {r['obj_id']:4d} {label[r['obj_id']]:<{w}s} {r['score']:6.2f} "
                         f"{r['t_err_mm']:9.1f} {r['R_err_deg']:10.1f} {r['add']:6.2f} {r['adi']:6.2f}  "
                         f"{'yes' if r['correct'] else 'no'}")
        else:
            lines.append(f"{r['im_id']:6d} {r['obj_id']:4d} {label[r['obj_id']]:<{w}s} {'-':>6s} {'-':>9s} "
                         f"{'-':>10s} {'-':>6s} {'-':>6s}  not found")
    adi = sorted({r["obj_id"] for r in report["rows"] if r["metric"] == "ADI"})
    rule = f"ADI for the symmetric {adi}, ADD for the others" if adi else "ADD"
    lines.append(f"{report['found']} of {report['targets']} objects within 0.1 of their diameter ({rule})")
    lines += ["pictures:"] + [f"  {p}" for p in report["pictures"]]
    return "\n".join(lines)
