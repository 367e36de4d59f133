"""``detect``: the command line of the detector.

    detect run   --codebook CB (--dataset DIR [--scenes ID ...] [--images ID ...] [--targets F]
                 | --rgb PNG --depth PNG --K fx fy cx cy [--depth-scale S]) --out OUT
                 [--objects ID ...] [--protocol single|instances|bop]
                 [--preset default|paper|fast|single-protocol] [--device cpu|cuda]
                 [--set KEY=VALUE ...] [--no-pictures] [--overwrite]
    detect eval  --results OUT/results.csv --dataset DIR [--protocol single|instances|bop]
                 [--km 0.1] [--min-visib 0.1] [--top N] [--symmetric ID ...] [--targets F]
                 [--json F] [--markdown F]
    detect demo  --out DIR [--frames N] [--level L] [--set KEY=VALUE ...] [--overwrite]
    detect linemod --views DIR ... [--ids ID ...] [--model DIR] --dataset DIR [--scenes ID ...]
                 [--images ID ...] [--targets F] [--objects ID ...] [--protocol single|instances|bop]
                 [--preset default|paper|fast|single-protocol] [--set KEY=VALUE ...] --out OUT
                 [--overwrite]

``detect linemod`` is the classical baseline (OpenCV's LINEMOD on the views, through our
verification; :mod:`detect.linemod`, ``pip install -e '.[linemod]'``), written as ``detect run``
writes, so that ``detect eval`` scores it unchanged; ``--set train.KEY=VALUE`` sets its training.

``detect run`` writes ``results.csv`` (``results_<split>.csv`` each when the dataset holds several
splits), and ``detect eval`` scores a CSV on the split it was made from (:mod:`detect.run`,
:mod:`detect.eval`): --km in (0, 1], --min-visib in [0, 1], --top >= 1, --symmetric ids of the
dataset's objects.

``--protocol`` has one vocabulary in ``run``, ``linemod`` and ``eval`` (:mod:`detect.protocols`):
``single`` (the LineMOD protocol), ``instances`` (the default) and ``bop``; the old names
``linemod`` (= single) and ``all`` (= instances) are accepted, not listed. So is the preset's old
name ``linemod-protocol`` (= single-protocol).

Each subcommand only maps its flags onto a stage function (:mod:`detect.run`, :mod:`detect.oneframe`,
:mod:`detect.eval`, :mod:`detect.demo`); its parser is built by a function of :data:`PARSERS`
(``fn(prog) -> ArgumentParser``); errors are one line ``detect <stage>: error: ...`` and exit 2.
"""
from __future__ import annotations

import sys
from pathlib import Path

from gen.command import ArgumentParser, add_set, run_stage
from gen.conf import parse_sets

STAGES = {"run": "detect objects in BOP frames or one RGB-D frame", "eval": "score results against ground truth",
          "demo": "built-in objects -> views -> codebook -> test scene -> detections and their pose errors",
          "linemod": "the LINEMOD baseline (OpenCV) on BOP frames, through the same verification"}
EXAMPLE = """detect demo --out out/demo
detect run --codebook out/demo/codebook --dataset out/demo/scene --protocol single --out out/det"""


def _frame_flags(ap, objects: str) -> None:
    """The flags choosing the frames of a BOP dataset and what is looked for in them (run, linemod);
    ``objects`` names where the objects come from."""
    from .protocols import DEFAULT, PROTOCOLS, from_flag, help_text
    ap.add_argument("--scenes", type=int, nargs="+", metavar="ID", help="only these scene ids (default: every scene)")
    ap.add_argument("--images", type=int, nargs="+", metavar="ID", help="only these image ids (default: every image)")
    ap.add_argument("--targets", help="BOP 2019 targets JSON (test_targets_bop19.json): only its frames and, per "
                                      "frame, its objects; required by --protocol bop (default: none)")
    ap.add_argument("--objects", type=int, nargs="+", metavar="ID", help="only look for these object ids (default: "
                                                                         f"every object of {objects})")
    ap.add_argument("--protocol", type=from_flag, choices=PROTOCOLS, default=DEFAULT, help=help_text("run"))


def _preset_flag(ap, what: str) -> None:
    from . import pipeline
    ap.add_argument("--preset", type=pipeline.preset_from_flag, default="default", choices=sorted(pipeline.PRESETS),
                    help=f"{what}: paper (the paper's values), fast (coarser samples, fewer hypotheses), "
                         "single-protocol (the paper's procedure for the single (LineMOD) protocol) (default default)")


def run_parser(prog: str = "detect run") -> ArgumentParser:
    ap = ArgumentParser(prog=prog, description=STAGES["run"], example=(
        "detect run --codebook out/demo/codebook --dataset out/demo/scene --protocol single --out out/det\n"
        "detect run --codebook out/cb --rgb rgb.png --depth depth.png --K 572.4 573.6 325.3 242.0 --out out/one"))
    ap.add_argument("--codebook", required=True, help="codebook folder (codebook build) (required)")
    ap.add_argument("--dataset", help="BOP dataset root, split or scene folder: detects in every frame selected "
                                      "(this, or --rgb, --depth and --K, is required)")
    _frame_flags(ap, "the codebook")
    ap.add_argument("--rgb", help="one frame's colour PNG (with --depth and --K, instead of --dataset)")
    ap.add_argument("--depth", help="that frame's depth PNG, 16-bit, registered to the colour image, 0 = no depth")
    ap.add_argument("--K", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"),
                    help="that frame's camera intrinsics, px (OpenCV convention)")
    ap.add_argument("--depth-scale", type=float, default=1.0, help="mm per depth PNG unit (default 1)")
    _preset_flag(ap, "detector settings over detect.pipeline.DEFAULTS")
    ap.add_argument("--descriptor", help="the descriptor's weights file, where the codebook's record of it no longer "
                                         "points at it; it must be the file the codebook was built with (its "
                                         "sha256 is checked) (default: the file the codebook records)")
    ap.add_argument("--device", choices=["cpu", "cuda"], help="where the descriptor and the search run "
                                                              "(default cpu)")
    add_set(ap, "the detector (detect.pipeline.DEFAULTS: step, k, tau, hypotheses, verification.*, ...)",
            "OUT/conf.json", "verification.min_score=0.4")
    ap.add_argument("--out", required=True, help="run folder: conf.json, frames/, results.csv, pictures/ "
                                                 "(one frame: detections.json) (required)")
    ap.add_argument("--no-pictures", action="store_true", help="draw no pictures (default: each frame's in "
                                                               "OUT/pictures)")
    ap.add_argument("--overwrite", action="store_true", help="replace a run of another configuration or inputs "
                                                             "(default: resume the same run, refuse another)")
    ap.add_argument("--executor", choices=["local", "ray"], default="local",
                    help="where a dataset's frames are detected: here, or on Ray workers that each load the codebook "
                         "once (a local Ray instance, or --address; the codebook, dataset and OUT at the same paths "
                         "on every worker) (default local)")
    ap.add_argument("--address", help="with --executor ray: HOST:PORT of a running Ray cluster (default: start a "
                                      "local instance)")
    ap.add_argument("--workers", type=int, default=0, help="with --executor ray: Ray workers (default 0: one per "
                                                           "core, at most 4; each holds the whole codebook)")
    return ap


def _run(argv, prog):
    from . import oneframe
    from . import run as stage
    a = run_parser(prog).parse_args(argv)
    conf = parse_sets(a.set)
    if a.device:
        conf["device"] = a.device
    if a.dataset:
        inputs = {"dataset": a.dataset, "codebook": a.codebook, "scenes": a.scenes, "images": a.images,
                  "targets": a.targets, "objects": a.objects, "protocol": a.protocol, "descriptor": a.descriptor}
        out = stage.main(conf, inputs, a.out, overwrite=a.overwrite, preset=a.preset, pictures=not a.no_pictures,
                         executor=a.executor, address=a.address, workers=a.workers)
    elif a.rgb and a.depth and a.K:
        out = oneframe.one_frame(conf, {"rgb": a.rgb, "depth": a.depth, "K": a.K, "depth_scale": a.depth_scale,
                                        "codebook": a.codebook, "objects": a.objects, "descriptor": a.descriptor}, a.out,
                                 overwrite=a.overwrite, preset=a.preset, pictures=not a.no_pictures)
    else:
        from gen.errors import ConfError
        raise ConfError("give --dataset DIR, or --rgb, --depth and --K for one frame")
    print(f"detect: wrote {out}")


def eval_parser(prog: str = "detect eval") -> ArgumentParser:
    from .protocols import DEFAULT, PROTOCOLS, from_flag, help_text
    ap = ArgumentParser(prog=prog, description=STAGES["eval"], example=(
        "detect eval --results out/det/results.csv --dataset out/demo/scene --protocol single\n"
        "detect eval --results out/det/results.csv --dataset out/demo/scene --km 0.15 --markdown out/det/f1.md"))
    ap.add_argument("--results", required=True, help="BOP 2019 results CSV, e.g. OUT/results.csv of detect run "
                                                     "(required)")
    ap.add_argument("--dataset", required=True, help="the BOP dataset (root, split or scene folder) the results "
                                                     "were made on: its ground truth and models_info.json (required)")
    ap.add_argument("--protocol", type=from_flag, choices=PROTOCOLS, default=DEFAULT, help=help_text("eval"))
    ap.add_argument("--km", type=float, default=0.1, help="single, instances: a pose is correct when its ADD (ADI "
                    "for symmetric objects) is below km times the object's diameter, a fraction in (0, 1] "
                    "(default 0.1; the paper's Tejani protocol: 0.15)")
    ap.add_argument("--min-visib", type=float, default=0.1, help="instances, bop: ground-truth instances less "
                    "visible than this fraction in [0, 1] are not counted (default 0.1)")
    ap.add_argument("--top", type=int, help="instances: at most this many detections per frame, best first "
                                            "(default: all)")
    ap.add_argument("--symmetric", type=int, nargs="*", metavar="ID", help="object ids scored with ADI (default: "
                                                                           "those with symmetries in models_info.json)")
    ap.add_argument("--targets", help="BOP 2019 targets JSON (test_targets_bop19.json), --protocol bop only "
                                      "(default: every instance visible at least --min-visib)")
    ap.add_argument("--json", help="write the report as JSON to this file (default: none)")
    ap.add_argument("--markdown", help="write the table as Markdown to this file (default: none)")
    return ap


def _eval(argv, prog):
    from . import eval as evaluate
    a = eval_parser(prog).parse_args(argv)
    rep = evaluate.main(a.results, a.dataset, protocol=a.protocol, km=a.km, min_visib=a.min_visib, top=a.top,
                        symmetric=a.symmetric, json_out=Path(a.json) if a.json else None,
                        targets=a.targets, markdown_out=Path(a.markdown) if a.markdown else None)
    print(evaluate.table(rep))


def demo_parser(prog: str = "detect demo") -> ArgumentParser:
    from . import demo
    ap = ArgumentParser(prog=prog, description=STAGES["demo"], example="detect demo --out out/demo")
    ap.add_argument("--out", default="out/demo", help="output folder: views/, codebook/, scene/, detections/, "
                                                      "report.json (default out/demo)")
    ap.add_argument("--frames", type=int, help=f"frames of the test scene (default {demo.DEFAULTS['frames']})")
    ap.add_argument("--level", type=int, help="icosahedron refinement of the objects' views, as gen render-views "
                                              f"--level (default {demo.DEFAULTS['level']}: 162 views per object)")
    add_set(ap, f"the demo (detect.demo.DEFAULTS: {', '.join(demo.DEFAULTS)})", "OUT/report.json", "seed=4")
    ap.add_argument("--blender", help="Blender executable or a Python with bpy (default: $BLENDER, else blender "
                                      "on PATH)")
    ap.add_argument("--overwrite", action="store_true", help="redo every stage (default: finished stages kept)")
    return ap


def _demo(argv, prog):
    from . import demo
    a = demo_parser(prog).parse_args(argv)
    conf = parse_sets(a.set)
    for k in ("frames", "level"):
        if getattr(a, k) is not None:
            conf[k] = getattr(a, k)
    path = demo.main(conf, None, a.out, overwrite=a.overwrite, blender=a.blender)
    print(f"detect: wrote {path}")


def linemod_parser(prog: str = "detect linemod") -> ArgumentParser:
    from gen.formats.bop import ID_RULE
    ap = ArgumentParser(prog=prog, description=STAGES["linemod"], example=(
        "detect linemod --views out/demo/views/obj_000001 out/demo/views/obj_000002 out/demo/views/obj_000003 "
        "--dataset out/demo/scene --protocol single --out out/lm"))
    ap.add_argument("--views", nargs="+", required=True, help="views folders (gen render-views), one per object "
                                                              "(required)")
    ap.add_argument("--ids", type=int, nargs="+", help=f"object ids, one per views folder, recorded in the run's "
                    f"conf.json with where each came from (default: {ID_RULE})")
    ap.add_argument("--model", help="folder of the trained templates (default OUT/model; trained on first use)")
    ap.add_argument("--dataset", required=True, help="BOP dataset root, split or scene folder (required)")
    _frame_flags(ap, "--views")
    _preset_flag(ap, "the settings the baseline shares with the detector (detect.linemod.SHARED), as the detector's "
                     "presets set them")
    add_set(ap, "the baseline (detect.linemod.DEFAULTS: linemod.*, verification.*, ...; train.* its training, "
                "detect.linemod.TRAIN_DEFAULTS)", "OUT/conf.json", "linemod.threshold=70")
    ap.add_argument("--out", required=True, help="run folder, as detect run writes it (required)")
    ap.add_argument("--overwrite", action="store_true", help="replace a run of another configuration or inputs "
                                                             "(default: resume the same run, refuse another)")
    return ap


def _linemod(argv, prog):
    from codebook.inputs import object_ids_from

    from . import run as stage
    a = linemod_parser(prog).parse_args(argv)
    ids = object_ids_from(a.views, a.ids)
    inputs = {"views": {k: p for k, (p, _) in ids.items()}, "ids_from": {k: w for k, (_, w) in ids.items()},
              "model": a.model, "dataset": a.dataset, "scenes": a.scenes,
              "images": a.images, "targets": a.targets, "objects": a.objects, "protocol": a.protocol}
    out = stage.linemod(parse_sets(a.set), inputs, a.out, overwrite=a.overwrite, preset=a.preset)
    print(f"detect: wrote {out}")


PARSERS = {"run": run_parser, "eval": eval_parser, "demo": demo_parser, "linemod": linemod_parser}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    return run_stage("detect", __doc__, STAGES, {"run": _run, "eval": _eval, "demo": _demo, "linemod": _linemod}, argv,
                     EXAMPLE)


if __name__ == "__main__":
    sys.exit(main())
