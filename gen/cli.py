"""``gen``: command-line front of the generation stages. It only maps flags onto the stage functions.

    gen demo [--out out/demo]                       built-in objects -> views, check, contact sheets
    gen prepare MODEL --out DIR [--units U] [--repair]
    gen render-views --model MODEL --out DIR [--obj-id N] [--preset P] [--level L] [--radii R ...] ...
    gen check-views DIR                             back-projection check of a views folder
    gen render-scenes --out DATASET [--models M ... --ids I ...] [--preset occlusion] [--frames N] ...
    gen semireal --scene SCENE --models DIR --out DATASET [--split train|eval|all] [--frames N] [--seed S]
    gen catalogue --count N --out DIR [--models DIR ...] [--seed S]   procedural objects for scale tests

Each stage's parser is built by a function of :data:`PARSERS` (``fn(prog) -> ArgumentParser``);
``--set KEY=VALUE`` sets keys of the stage's configuration (:mod:`gen.presets`,
:data:`gen.semireal.DEFAULTS`) under its flags.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from . import presets
from .command import ArgumentParser, add_set, run_stage
from .conf import overlay, parse_sets
from .errors import RenderError

STAGES = {"demo": "render the views of the built-in objects, check them, draw contact sheets",
          "prepare": "load, check units, optionally repair, and describe a model",
          "render-views": "render the views of one model", "check-views": "check a views folder's geometry",
          "render-scenes": "render a synthetic BOP test scene",
          "semireal": "complete a BOP scene of real RGB and poses with rendered depth",
          "catalogue": "make a seeded catalogue of distinct procedural objects (a BOP models folder)"}
EXAMPLE = """gen render-views --model ../shared/data/lmo/models/obj_000005.ply --out out/views/obj_000005 --preset fast
gen render-scenes --models ../shared/data/lmo/models/obj_000005.ply --out out/scenes --frames 2"""
UNITS_HELP = ("the model file's length unit: auto decides from the model's extent, or mm, cm, m as given "
              "(default auto)")
BLENDER_HELP = "Blender executable or a Python with bpy (default: $BLENDER, else blender on PATH)"
VIEWS_SET = ("the view rendering (gen.presets.RENDER_VIEWS: centre, ambient, diffuse, grey, crop, crop_margin, "
             "exr_level, seed, ...)", "views.json's config")


def _view_conf(a) -> dict:
    flags = {"level": a.level, "radii": a.radii, "inplane": a.inplane, "hemisphere": a.hemisphere, "width": a.width,
             "height": a.height, "K": presets.K_from_flags(a.K), "threads": a.threads}
    return presets.resolve(a.preset, **overlay(parse_sets(a.set), flags))


def _paths(a, *names):
    """Resolve the path flags ``names`` of ``a`` against the working folder, once, before anything
    runs (the Blender scripts run with the repository as their working folder)."""
    for n in names:
        v = getattr(a, n, None)
        if isinstance(v, list):
            setattr(a, n, [str(Path(x).resolve()) for x in v])
        elif v is not None:
            setattr(a, n, str(Path(v).resolve()))


def demo_parser(prog: str = "gen demo") -> ArgumentParser:
    ap = ArgumentParser(prog=prog, description=STAGES["demo"], example="gen demo --out out/demo --preset fast")
    ap.add_argument("--out", default="out/demo", help="output folder: one views folder and one contact sheet "
                                                      "(PNG) per object (default out/demo)")
    presets.add_view_flags(ap)
    ap.add_argument("--blender", help=BLENDER_HELP)
    add_set(ap, *VIEWS_SET, "ambient=0.5")
    return ap


def prepare_parser(prog: str = "gen prepare") -> ArgumentParser:
    ap = ArgumentParser(prog=prog, description=STAGES["prepare"], example=(
        "gen prepare ../shared/data/lmo/models/obj_000005.ply --out out/prepared/obj_000005"))
    ap.add_argument("model", help="mesh file (.ply, .obj, .stl, .off, .glb, .gltf; required)")
    ap.add_argument("--out", required=True, help="output folder for model.npz (mm) and model_info.json (required)")
    ap.add_argument("--units", default="auto", choices=["auto", "mm", "cm", "m"], help=UNITS_HELP)
    ap.add_argument("--repair", action="store_true", help="merge vertices closer than 0.001 mm, drop degenerate "
                    "and duplicate faces, orient faces outward (pymeshlab; default: off)")
    return ap


def render_views_parser(prog: str = "gen render-views") -> ArgumentParser:
    ap = ArgumentParser(prog=prog, description=STAGES["render-views"], example=(
        "gen render-views --model ../shared/data/lmo/models/obj_000005.ply --out out/views/obj_000005 --preset fast\n"
        "gen render-views --model ../shared/data/lmo/models/obj_000001.ply --out out/views/ape --radii 600 900"))
    ap.add_argument("--model", required=True, help="mesh file (.ply, .obj, .stl, .off, .glb, .gltf) or a .npz "
                                                   "from gen prepare (required)")
    ap.add_argument("--out", required=True, help="views folder to write: views.json and one EXR per view (required)")
    ap.add_argument("--units", default="auto", choices=["auto", "mm", "cm", "m"], help=UNITS_HELP)
    ap.add_argument("--repair", action="store_true", help="repair the mesh first, as gen prepare --repair "
                                                          "(default: off)")
    ap.add_argument("--obj-id", type=int, help="the object's id, recorded in model_info.json for codebook build "
                                              "(default: the number of a BOP file name obj_NNNNNN.ply)")
    presets.add_view_flags(ap)
    ap.add_argument("--blender", help=BLENDER_HELP)
    ap.add_argument("--processes", type=int, help="Blender processes the views are split over, each rendering "
                                                  "every N-th view (default: one per render thread, at most 4; "
                                                  "they change no depth, coordinate or mask value)")
    add_set(ap, *VIEWS_SET, "crop_margin=4")
    return ap


def check_views_parser(prog: str = "gen check-views") -> ArgumentParser:
    ap = ArgumentParser(prog=prog, description=STAGES["check-views"] + ": back-project every view's depth and "
                        "compare with its object coordinates (passes: median < 0.5 mm, p99 < 2 mm)",
                        example="gen check-views out/views/obj_000005")
    ap.add_argument("dir", help="views folder written by gen render-views (required)")
    return ap


def render_scenes_parser(prog: str = "gen render-scenes") -> ArgumentParser:
    ap = ArgumentParser(prog=prog, description=STAGES["render-scenes"], example=(
        "gen render-scenes --models ../shared/data/lmo/models/obj_000001.ply ../shared/data/lmo/models/obj_000005.ply "
        "--ids 1 5 --out out/scenes --frames 2\n"
        "gen render-scenes --out out/scenes_lm --preset lm --scene-id 1 --frames 5 --set layout.clutter=2"))
    ap.add_argument("--models", nargs="+", help="mesh files of the annotated objects (default: the built-in "
                                                "objects block, can, lamp with ids 1-3)")
    presets.add_scene_flags(ap)
    ap.add_argument("--blender", help=BLENDER_HELP)
    add_set(ap, "the scene rendering (gen.presets.RENDER_SCENES: layout.*, domain.*, samples, bounces, light_scale, "
                "depth_scale, ...)", "the scene's scene_meta.json config", "layout.clutter=2")
    return ap


def semireal_parser(prog: str = "gen semireal") -> ArgumentParser:
    from .semireal import DEFAULTS
    ap = ArgumentParser(prog=prog, description=STAGES["semireal"], example=(
        "gen semireal --scene ../shared/data/lmo/test/000002 --models ../shared/data/lmo/models "
        "--out out/data/lmo_real_eval --frames 5"))
    ap.add_argument("--scene", required=True, help="BOP scene folder: rgb/, scene_camera.json, scene_gt.json "
                                                   "(required)")
    ap.add_argument("--models", required=True, help="folder of the scene's obj_NNNNNN.ply models, mm (required)")
    ap.add_argument("--out", required=True, help="BOP dataset to write: OUT/test/<scene id>, OUT/models (required)")
    ap.add_argument("--split", choices=["train", "eval", "all"],
                    help="frames by sorted image id: train the first half, eval the rest, all every frame "
                         f"(default {DEFAULTS['split']})")
    ap.add_argument("--frames", type=int, help="only the split's first N frames (default: all of them)")
    ap.add_argument("--seed", type=int, help=f"seed of the depth sensor model's noise (default {DEFAULTS['seed']})")
    ap.add_argument("--max-depth", type=float, help="the table plane is cut off beyond this depth, mm "
                                                    f"(default {DEFAULTS['max_depth_mm']:g})")
    ap.add_argument("--overwrite", action="store_true", help="write the scene afresh (default: resume it, "
                                                             "finished frames kept)")
    add_set(ap, "gen.semireal.DEFAULTS (split, seed, max_depth_mm, frames)", "the scene's scene_meta.json semireal",
            "max_depth_mm=2000")
    return ap


def cmd_prepare(argv, prog):
    from .views import prepare
    a = prepare_parser(prog).parse_args(argv)
    _paths(a, "model", "out")
    p = prepare(a.model, Path(a.out), a.units, a.repair)
    print(json.dumps(json.loads((Path(a.out) / "model_info.json").read_text())["models_info"], indent=1))
    print(f"wrote {p}")


def cmd_render(argv, prog):
    from . import views
    a = render_views_parser(prog).parse_args(argv)
    _paths(a, "model", "out")
    out = views.main(_view_conf(a), a.model, a.out, overwrite=a.overwrite, units=a.units, do_repair=a.repair,
                     blender=a.blender, obj_id=a.obj_id, processes=a.processes)
    r = views.check(out)
    print(json.dumps(r, indent=1))
    if not views.passes(r):
        raise RenderError(f"{out} fails the back-projection check ({views.describe(r)}); render it again with "
                          f"--overwrite, and check the model's units and faces")


def cmd_check(argv, prog):
    from . import views
    a = check_views_parser(prog).parse_args(argv)
    _paths(a, "dir")
    r = views.check(a.dir)
    print(json.dumps(r, indent=1))
    if not views.passes(r):
        raise RenderError(f"{a.dir} fails the back-projection check ({views.describe(r)})")


def cmd_demo(argv, prog):
    from . import procedural, views
    from .preview import contact_sheet
    a = demo_parser(prog).parse_args(argv)
    _paths(a, "out")
    out = Path(a.out)
    conf = _view_conf(a)
    for name in procedural.BUILTIN:
        d = views.main(conf, procedural.make(name), out / name, overwrite=a.overwrite, blender=a.blender)
        r = views.check(d)
        sheet = contact_sheet(d, out / f"{name}_views.png")
        print(f"{name}: {r['views']} views in {d}; back-projection error median {r['median_mm']:.5f} mm, "
              f"p99 {r['p99_mm']:.5f} mm; {r['mean_bytes'] / 1e3:.0f} kB/view; sheet {sheet}")


def cmd_scenes(argv, prog):
    from . import scenes
    a = render_scenes_parser(prog).parse_args(argv)
    _paths(a, "models", "out", "distractor_models")
    overrides, mode = presets.scene_overrides(a)
    conf = scenes.resolve(**overlay(parse_sets(a.set), overrides))
    if a.models:
        ids = presets.scene_ids(a.models, a.ids)
        models, id_from = {k: p for k, (p, _) in ids.items()}, {k: w for k, (_, w) in ids.items()}
    else:
        models, id_from = scenes.builtin_models(), None
    d = scenes.main(conf, models, a.out, mode=mode, blender=a.blender, distractors=a.distractor_models or (),
                    id_from=id_from)
    print(f"scene written to {d}")


def cmd_semireal(argv, prog):
    from . import semireal
    a = semireal_parser(prog).parse_args(argv)
    flags = {"split": a.split, "seed": a.seed, "max_depth_mm": a.max_depth, "frames": a.frames}
    d = semireal.main(overlay(parse_sets(a.set), flags), a.scene, a.models, a.out, overwrite=a.overwrite)
    print(f"scene written to {d}")


def catalogue_parser(prog: str = "gen catalogue") -> ArgumentParser:
    from .catalogue import DEFAULTS
    ap = ArgumentParser(prog=prog, description=STAGES["catalogue"], example=(
        "gen catalogue --count 50 --out out/catalogue\n"
        "gen catalogue --count 200 --out out/catalogue200 --models ../shared/data/lmo/models "
        "../shared/data/lm_extra_models"))
    ap.add_argument("--out", required=True, help="output folder: models/obj_<id>.ply, models/models_info.json and "
                                                 "catalogue.json, each object's recipe (required)")
    ap.add_argument("--count", type=int, help="objects in the catalogue, the given "
                    f"meshes among them (default {DEFAULTS['count']})")
    ap.add_argument("--models", nargs="+", default=[], metavar="DIR", help="BOP models folders whose obj_<id>.ply "
                    "meshes come first, under their own ids (default: none)")
    ap.add_argument("--seed", type=int, help=f"catalogue seed (default {DEFAULTS['seed']})")
    ap.add_argument("--overwrite", action="store_true", help="make every object again (default: keep the meshes "
                                                             "an earlier run wrote with the same recipe)")
    add_set(ap, "the catalogue (gen.catalogue.DEFAULTS: min_size, max_size, max_edge)", "catalogue.json's config",
            "max_size=150")
    return ap


def cmd_catalogue(argv, prog):
    from . import catalogue
    a = catalogue_parser(prog).parse_args(argv)
    conf = overlay(parse_sets(a.set), {"count": a.count, "seed": a.seed})
    out = catalogue.main(conf, Path(a.out), a.models, overwrite=a.overwrite, log=sys.stderr)
    print(f"catalogue written to {out}")


PARSERS = {"demo": demo_parser, "prepare": prepare_parser, "render-views": render_views_parser,
           "check-views": check_views_parser, "render-scenes": render_scenes_parser, "semireal": semireal_parser,
           "catalogue": catalogue_parser}
HANDLERS = {"demo": cmd_demo, "prepare": cmd_prepare, "render-views": cmd_render, "check-views": cmd_check,
            "render-scenes": cmd_scenes, "semireal": cmd_semireal, "catalogue": cmd_catalogue}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    return run_stage("gen", __doc__, STAGES, HANDLERS, argv, EXAMPLE)


if __name__ == "__main__":
    sys.exit(main())
