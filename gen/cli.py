"""``gen``: command-line front of the generation stages. It only maps flags onto the stage functions.

    gen demo [--out out/demo]                       built-in objects -> views, check, contact sheets
    gen prepare MODEL --out DIR [--units U] [--repair]
    gen render-views --model MODEL --out DIR [--obj-id N] [--preset P] [--level L] [--radii R ...] ...
    gen check-views DIR                             back-projection check of a views folder
    gen render-scenes --out DATASET [--models M ... --ids I ...] [--preset occlusion] [--frames N] ...
    gen semireal --scene SCENE --models DIR --out DATASET [--split train|eval|all] [--frames N] [--seed S]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from . import presets
from .command import ArgumentParser, run
from .errors import RenderError


def _add_render_flags(ap):
    presets.add_view_flags(ap)
    ap.add_argument("--blender", help="Blender executable or a Python with bpy (default: $BLENDER, PATH)")


def _conf(a) -> dict:
    return presets.resolve(a.preset, level=a.level, radii=a.radii, inplane=a.inplane, hemisphere=a.hemisphere,
                           width=a.width, height=a.height, K=presets.K_from_flags(a.K), threads=a.threads)


def _paths(a, *names):
    """Resolve the path flags ``names`` of ``a`` against the working folder, once, before anything
    runs (the Blender scripts run with the repository as their working folder)."""
    for n in names:
        v = getattr(a, n, None)
        if isinstance(v, list):
            setattr(a, n, [str(Path(x).resolve()) for x in v])
        elif v is not None:
            setattr(a, n, str(Path(v).resolve()))


def cmd_prepare(a):
    from .views import prepare
    _paths(a, "model", "out")
    p = prepare(a.model, Path(a.out), a.units, a.repair)
    print(json.dumps(json.loads((Path(a.out) / "model_info.json").read_text())["models_info"], indent=1))
    print(f"wrote {p}")


def cmd_render(a):
    from . import views
    _paths(a, "model", "out")
    out = views.main(_conf(a), a.model, a.out, overwrite=a.overwrite, units=a.units, do_repair=a.repair,
                     blender=a.blender, obj_id=a.obj_id)
    r = views.check(out)
    print(json.dumps(r, indent=1))
    if not views.passes(r):
        raise RenderError(f"{out} fails the back-projection check ({views.describe(r)}); render it again with "
                          f"--overwrite, and check the model's units and faces")


def cmd_check(a):
    from . import views
    _paths(a, "dir")
    r = views.check(a.dir)
    print(json.dumps(r, indent=1))
    if not views.passes(r):
        raise RenderError(f"{a.dir} fails the back-projection check ({views.describe(r)})")


def cmd_demo(a):
    from . import procedural, views
    from .preview import contact_sheet
    _paths(a, "out")
    out = Path(a.out)
    conf = _conf(a)
    for name in procedural.BUILTIN:
        d = views.main(conf, procedural.make(name), out / name, overwrite=a.overwrite, blender=a.blender)
        r = views.check(d)
        sheet = contact_sheet(d, out / f"{name}_views.png")
        print(f"{name}: {r['views']} views in {d}; back-projection error median {r['median_mm']:.5f} mm, "
              f"p99 {r['p99_mm']:.5f} mm; {r['mean_bytes'] / 1e3:.0f} kB/view; sheet {sheet}")


def cmd_scenes(a):
    from . import scenes
    _paths(a, "models", "out", "distractor_models")
    overrides, mode = presets.scene_overrides(a)
    conf = scenes.resolve(**overrides)
    if a.models:
        ids = presets.scene_ids(a.models, a.ids)
        models, id_from = {k: p for k, (p, _) in ids.items()}, {k: w for k, (_, w) in ids.items()}
    else:
        models, id_from = scenes.builtin_models(), None
    d = scenes.main(conf, models, a.out, mode=mode, blender=a.blender, distractors=a.distractor_models or (),
                    id_from=id_from)
    print(f"scene written to {d}")


def cmd_semireal(a):
    from . import semireal
    conf = {"split": a.split, "seed": a.seed, "max_depth_mm": a.max_depth, "frames": a.frames}
    d = semireal.main(conf, a.scene, a.models, a.out, overwrite=a.overwrite)
    print(f"scene written to {d}")


def main(argv=None) -> int:
    ap = ArgumentParser(prog="gen", description="patchvote generation stages")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("demo", help="render the views of the built-in objects")
    p.add_argument("--out", default="out/demo")
    _add_render_flags(p)
    p.set_defaults(func=cmd_demo)
    p = sub.add_parser("prepare", help="load, check units, optionally repair, and describe a model")
    p.add_argument("model")
    p.add_argument("--out", required=True)
    p.add_argument("--units", default="auto", choices=["auto", "mm", "cm", "m"])
    p.add_argument("--repair", action="store_true")
    p.set_defaults(func=cmd_prepare)
    p = sub.add_parser("render-views", help="render the views of one model")
    p.add_argument("--model", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--units", default="auto", choices=["auto", "mm", "cm", "m"])
    p.add_argument("--repair", action="store_true")
    p.add_argument("--obj-id", type=int, help="the object's id, recorded in model_info.json for codebook build "
                                              "(default: the number of a BOP file name obj_NNNNNN.ply)")
    _add_render_flags(p)
    p.set_defaults(func=cmd_render)
    p = sub.add_parser("render-scenes", help="render a synthetic BOP test scene")
    p.add_argument("--models", nargs="+", help="mesh files (default: the built-in objects, ids 1-3)")
    presets.add_scene_flags(p)
    p.add_argument("--blender")
    p.set_defaults(func=cmd_scenes)
    p = sub.add_parser("semireal", help="complete a BOP scene of real RGB and poses with rendered depth")
    p.add_argument("--scene", required=True, help="BOP scene folder: rgb/, scene_camera.json, scene_gt.json")
    p.add_argument("--models", required=True, help="folder of the scene's obj_XXXXXX.ply models")
    p.add_argument("--out", required=True, help="BOP dataset to write (out/test/<scene id>, out/models)")
    p.add_argument("--split", default="eval", choices=["train", "eval", "all"],
                   help="frames by sorted id: first half train, the rest eval (default eval)")
    p.add_argument("--frames", type=int, help="only the split's first N frames")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-depth", type=float, default=2500.0, help="the table plane is cut off beyond this (mm)")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_semireal)
    p = sub.add_parser("check-views", help="check a views folder's geometry")
    p.add_argument("dir")
    p.set_defaults(func=cmd_check)
    a = ap.parse_args(argv)
    return run(f"gen {a.cmd}", a.func, a)


if __name__ == "__main__":
    sys.exit(main())
