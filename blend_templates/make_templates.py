"""Build the view-rendering template scene and save it as a .blend for the running Blender.

Usage::

    blender -b --factory-startup --python-exit-code 1 -P blend_templates/make_templates.py [-- --out PATH]
    .venv-bpy/bin/python blend_templates/make_templates.py [-- --out PATH]

Default output: the template cache, ``<cache>/templates/views_<major>.<minor>-<key>.blend``
(:func:`gen.blender.runtime.template_path`; not committed: a file saved by Blender 5 does not open
in 3.4, so each version gets its own, built from the same code and
``blend_templates/views_scene.json``). ``gen/render_views.py`` builds it on first use.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib.machinery
import os
import sys
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[1])


class _OwnPackages:
    """Import gen and blend_templates from beside this script, and nothing else found there: an
    installed copy lies in a site-packages whose numpy 2, torch, ... must not reach Blender."""
    @staticmethod
    def find_spec(name, path=None, target=None):
        return importlib.machinery.PathFinder.find_spec(name, [_ROOT]) if name in ("gen", "blend_templates") else None


sys.meta_path.insert(0, _OwnPackages)


def make(path=None) -> Path:
    """Build the template into ``path`` (default: the cache path for this Blender), atomically."""
    import bpy

    from gen.blender import runtime, scene as bs
    from gen.errors import OutputError

    path = Path(path or runtime.template_path(bs))
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")  # concurrent first runs each write their own
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        bs.build_template(runtime.template_spec())
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), compress=True, copy=True)
        tmp.replace(path)
    except (OSError, RuntimeError) as e:  # bpy reports a failed save as RuntimeError
        with contextlib.suppress(OSError):
            tmp.unlink()
        why = e.strerror if isinstance(e, OSError) and e.strerror else " ".join(str(e).split())
        raise OutputError(f"{path.parent}: cannot write the Blender template here ({why}); set PATCHVOTE_CACHE "
                          f"to a writable folder") from e
    return path


def cli():
    from gen.blender.runtime import blender_argv
    from gen.command import run
    ap = argparse.ArgumentParser(prog="make_templates.py")
    ap.add_argument("--out")
    a = ap.parse_args(blender_argv())
    return run("make_templates.py", lambda a: print(f"make_templates: wrote {make(a.out)}", file=sys.stderr), a)


if __name__ == "__main__":
    code = cli()
    if code:
        sys.exit(code)
