"""``detect``: the command line of the detector.

    detect run   --codebook CB (--dataset DIR [--scenes ID ...] [--images ID ...] [--targets F]
                 | --rgb PNG --depth PNG --K fx fy cx cy [--depth-scale S]) --out OUT
                 [--objects ID ...] [--protocol all|linemod] [--preset paper|default|fast]
                 [--device cpu|cuda] [--set KEY=VALUE ...] [--no-pictures] [--overwrite]
    detect eval  --results OUT/results.csv --dataset DIR [--protocol linemod|instances|bop]
                 [--km 0.1] [--min-visib 0.1] [--top N] [--symmetric ID ...] [--targets F]
                 [--json F] [--markdown F]
    detect demo  --out DIR [--frames N] [--level L] [--set KEY=VALUE ...] [--overwrite]
    detect linemod --views DIR ... [--ids ID ...] [--model DIR] --dataset DIR [--scenes ID ...]
                 [--images ID ...] [--targets F] [--objects ID ...] [--protocol all|linemod]
                 [--preset paper|default|fast] [--set KEY=VALUE ...] --out OUT [--overwrite]

``detect linemod`` is the classical baseline (OpenCV's LINEMOD on the views, through our
verification; :mod:`detect.linemod`, ``pip install -e '.[linemod]'``), written as ``detect run``
writes, so that ``detect eval`` scores it unchanged; ``--set train.KEY=VALUE`` sets its training.

``detect run`` writes ``results.csv`` (``results_<split>.csv`` each when the dataset holds several
splits), and ``detect eval`` scores a CSV on the split it was made from (:mod:`detect.run`,
:mod:`detect.eval`): --km in (0, 1], --min-visib in [0, 1], --top >= 1, --symmetric ids of the
dataset's objects.

Each subcommand only maps its flags onto a stage function (:mod:`detect.run`,
:mod:`detect.eval`, :mod:`detect.demo`); errors are one line ``detect <stage>: error: ...`` and exit 2.
"""
from __future__ import annotations

import sys
from pathlib import Path

from gen.command import ArgumentParser, run_stage
from gen.conf import parse_sets

STAGES = {"run": "detect objects in BOP frames or one RGB-D frame", "eval": "score results against ground truth",
          "demo": "built-in objects -> views -> codebook -> test scene -> detections and their pose errors",
          "linemod": "the LINEMOD baseline (OpenCV) on BOP frames, through the same verification"}


def _run(argv, prog):
    from . import pipeline
    from . import run as stage
    ap = ArgumentParser(prog=prog, description=STAGES["run"])
    ap.add_argument("--codebook", required=True)
    ap.add_argument("--dataset")
    ap.add_argument("--scenes", type=int, nargs="+")
    ap.add_argument("--images", type=int, nargs="+")
    ap.add_argument("--targets")
    ap.add_argument("--rgb")
    ap.add_argument("--depth")
    ap.add_argument("--K", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"))
    ap.add_argument("--depth-scale", type=float, default=1.0, help="mm per depth PNG unit (default 1)")
    ap.add_argument("--objects", type=int, nargs="+")
    ap.add_argument("--protocol", choices=["all", "linemod"], default="all")
    ap.add_argument("--preset", default="default", choices=sorted(pipeline.PRESETS))
    ap.add_argument("--device", choices=["cpu", "cuda"])
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", required=True)
    ap.add_argument("--no-pictures", action="store_true")
    ap.add_argument("--overwrite", action="store_true")
    a = ap.parse_args(argv)
    conf = parse_sets(a.set)
    if a.device:
        conf["device"] = a.device
    if a.dataset:
        inputs = {"dataset": a.dataset, "codebook": a.codebook, "scenes": a.scenes, "images": a.images,
                  "targets": a.targets, "objects": a.objects, "protocol": a.protocol}
        out = stage.main(conf, inputs, a.out, overwrite=a.overwrite, preset=a.preset, pictures=not a.no_pictures)
    elif a.rgb and a.depth and a.K:
        out = stage.single(conf, {"rgb": a.rgb, "depth": a.depth, "K": a.K, "depth_scale": a.depth_scale,
                                  "codebook": a.codebook, "objects": a.objects}, a.out, overwrite=a.overwrite,
                           preset=a.preset, pictures=not a.no_pictures)
    else:
        from gen.errors import ConfError
        raise ConfError("give --dataset DIR, or --rgb, --depth and --K for one frame")
    print(f"detect: wrote {out}")


def _eval(argv, prog):
    from . import eval as evaluate
    ap = ArgumentParser(prog=prog, description=STAGES["eval"])
    ap.add_argument("--results", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--protocol", choices=["linemod", "instances", "bop"], default="instances",
                    help="bop: BOP 2019 average recall of VSD, MSSD and MSPD (needs the depth images)")
    ap.add_argument("--km", type=float, default=0.1)
    ap.add_argument("--min-visib", type=float, default=0.1)
    ap.add_argument("--top", type=int)
    ap.add_argument("--symmetric", type=int, nargs="*")
    ap.add_argument("--targets", help="BOP 2019 targets JSON (test_targets_bop19.json), --protocol bop only")
    ap.add_argument("--json")
    ap.add_argument("--markdown", help="write the table as Markdown to this file")
    a = ap.parse_args(argv)
    rep = evaluate.main(a.results, a.dataset, protocol=a.protocol, km=a.km, min_visib=a.min_visib, top=a.top,
                        symmetric=a.symmetric, json_out=Path(a.json) if a.json else None,
                        targets=a.targets, markdown_out=Path(a.markdown) if a.markdown else None)
    print(evaluate.table(rep))


def _demo(argv, prog):
    from . import demo
    ap = ArgumentParser(prog=prog, description=STAGES["demo"])
    ap.add_argument("--out", default="out/demo")
    ap.add_argument("--frames", type=int, help=f"test frames (default {demo.DEFAULTS['frames']})")
    ap.add_argument("--level", type=int, help=f"view refinement level (default {demo.DEFAULTS['level']})")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--blender", help="Blender executable or a Python with bpy (default: $BLENDER, PATH)")
    ap.add_argument("--overwrite", action="store_true", help="redo every stage")
    a = ap.parse_args(argv)
    conf = parse_sets(a.set)
    for k in ("frames", "level"):
        if getattr(a, k) is not None:
            conf[k] = getattr(a, k)
    path = demo.main(conf, None, a.out, overwrite=a.overwrite, blender=a.blender)
    print(f"detect: wrote {path}")


def _linemod(argv, prog):
    from codebook.inputs import object_ids_from
    from gen.formats.bop import ID_RULE

    from . import pipeline
    from . import run as stage
    ap = ArgumentParser(prog=prog, description=STAGES["linemod"])
    ap.add_argument("--views", nargs="+", required=True, help="views folders (gen render-views), one per object")
    ap.add_argument("--ids", type=int, nargs="+", help=f"object ids, one per views folder, recorded in the run's "
                    f"conf.json with where each came from (default: {ID_RULE})")
    ap.add_argument("--model", help="folder of the trained templates (default OUT/model; trained on first use)")
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--scenes", type=int, nargs="+")
    ap.add_argument("--images", type=int, nargs="+")
    ap.add_argument("--targets")
    ap.add_argument("--objects", type=int, nargs="+")
    ap.add_argument("--protocol", choices=["all", "linemod"], default="all")
    ap.add_argument("--preset", default="default", choices=sorted(pipeline.PRESETS))
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", required=True)
    ap.add_argument("--overwrite", action="store_true")
    a = ap.parse_args(argv)
    ids = object_ids_from(a.views, a.ids)
    inputs = {"views": {k: p for k, (p, _) in ids.items()}, "ids_from": {k: w for k, (_, w) in ids.items()},
              "model": a.model, "dataset": a.dataset, "scenes": a.scenes,
              "images": a.images, "targets": a.targets, "objects": a.objects, "protocol": a.protocol}
    out = stage.linemod(parse_sets(a.set), inputs, a.out, overwrite=a.overwrite, preset=a.preset)
    print(f"detect: wrote {out}")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    return run_stage("detect", __doc__, STAGES, {"run": _run, "eval": _eval, "demo": _demo, "linemod": _linemod}, argv)


if __name__ == "__main__":
    sys.exit(main())
