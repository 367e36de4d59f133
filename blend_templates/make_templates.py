"""Build the view-rendering template scene and save it as a .blend for the running Blender.

Usage::

    blender -b --factory-startup --python-exit-code 1 -P blend_templates/make_templates.py [-- --out PATH]
    .venv-bpy/bin/python blend_templates/make_templates.py [-- --out PATH]

Default output: the template cache, ``<cache>/templates/views_<major>.<minor>-<key>.blend``
(:func:`gen.blender.runtime.template_path`, built by :func:`gen.blender.runtime.make_template`; not committed: a file saved by Blender 5 does not open
in 3.4, so each version gets its own, built from the same code and
``blend_templates/views_scene.json``). ``gen/render_views.py`` builds it on first use.
"""
from __future__ import annotations

import runpy
import sys
from pathlib import Path

# import gen and blend_templates from beside this script only (gen/bootstrap.py says why)
runpy.run_path(str(Path(__file__).resolve().parents[1] / "gen" / "bootstrap.py"))


def cli():
    from gen.blender import runtime, scene as bs
    from gen.command import ArgumentParser, run
    ap = ArgumentParser(prog="make_templates.py")
    ap.add_argument("--out", help="where to write the .blend (default: the template cache)")
    a = ap.parse_args(runtime.blender_argv())

    def build(out):
        path = runtime.make_template(Path(out).resolve() if out else runtime.template_path(bs))
        print(f"make_templates: wrote {path}", file=sys.stderr)

    return run("make_templates.py", build, a.out)


if __name__ == "__main__":
    code = cli()
    if code:
        sys.exit(code)
