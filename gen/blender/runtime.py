"""Helpers of the bpy entry scripts that are about Blender itself: their arguments, the blend
template and Blender's own log output. Runs inside Blender (the template is built with bpy)."""
from __future__ import annotations

import contextlib
import json
import os
import sys
from pathlib import Path

TEMPLATES = Path(__file__).resolve().parents[2] / "blend_templates"


def template_spec() -> dict:
    return json.loads((TEMPLATES / "views_scene.json").read_text())


def template_path(bs) -> Path:
    """``blend_templates/build/views_<major>.<minor>.blend`` for the running Blender."""
    v = bs.version()
    return TEMPLATES / "build" / f"views_{v[0]}.{v[1]}.blend"


def open_template(bs):
    """Load the template for this Blender version, building (and caching) it if absent."""
    tpl = template_spec()
    path = template_path(bs)
    if not path.exists():
        from blend_templates.make_templates import make
        make(path)
    return bs.load_template(path, tpl)


@contextlib.contextmanager
def quiet_stdout():
    """Silence Blender's per-render log lines (C-level stdout), keep ours on stderr."""
    sys.stdout.flush()
    saved = os.dup(1)
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(null)
        os.close(saved)


def blender_argv() -> list[str]:
    """The arguments after '--' (how Blender passes a script its own arguments)."""
    return sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
