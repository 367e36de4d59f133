"""Build the view-rendering template scene and save it as a .blend for the running Blender.

Usage::

    blender -b --factory-startup --python-exit-code 1 -P blend_templates/make_templates.py [-- --out PATH]
    .venv-bpy/bin/python blend_templates/make_templates.py [-- --out PATH]

Default output: ``blend_templates/build/views_<major>.<minor>.blend`` (not committed: a file saved
by Blender 5 does not open in 3.4, so each version gets its own, built from the same code and
``blend_templates/views_scene.json``). ``gen/render_views.py`` builds it on first use.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def make(path=None) -> Path:
    import bpy

    from gen.blender import scene as bs

    tpl = json.loads((ROOT / "blend_templates" / "views_scene.json").read_text())
    v = bs.version()
    path = Path(path or ROOT / "blend_templates" / "build" / f"views_{v[0]}.{v[1]}.blend")
    path.parent.mkdir(parents=True, exist_ok=True)
    bs.build_template(tpl)
    tmp = path.with_name(f".tmp-{path.name}")
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp), compress=True, copy=True)
    tmp.replace(path)
    return path


def cli():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    ap = argparse.ArgumentParser(prog="make_templates.py")
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    print(f"make_templates: wrote {make(a.out)}", file=sys.stderr)


if __name__ == "__main__":
    cli()
