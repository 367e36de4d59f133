"""Helpers of the bpy entry scripts that are about Blender itself: their arguments, the blend
template and Blender's own log output. Runs inside Blender (the template is built with bpy).

The template (``blend_templates/views_scene.json`` built by :func:`make_template`)
is generated per Blender version on first use, into a cache folder outside the package, since an
installed package's folder may be read-only: ``$PATCHVOTE_CACHE``, else
``$XDG_CACHE_HOME/patchvote``, else ``~/.cache/patchvote``. Its file name carries the Blender
version and a hash of what the template is built from, so checkouts and installs of other versions
share the folder without ever loading another's template.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
from importlib import resources
from pathlib import Path

from gen.errors import BlenderError, OutputError

SPEC = resources.files("blend_templates") / "views_scene.json"
# what a template is made from: its description and the code that builds it
TEMPLATE_SOURCES = (SPEC, resources.files("gen.blender") / "runtime.py",
                    resources.files("gen.blender") / "scene.py")


def template_spec() -> dict:
    return json.loads(SPEC.read_text())


def cache_dir() -> Path:
    """``$PATCHVOTE_CACHE``, else ``$XDG_CACHE_HOME/patchvote``, else ``~/.cache/patchvote``."""
    if os.environ.get("PATCHVOTE_CACHE"):
        return Path(os.environ["PATCHVOTE_CACHE"]).expanduser().resolve()
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache"  # XDG: a relative value is ignored
    return base / "patchvote"


def template_key() -> str:
    """12 hex digits of the sha256 of the template's description and of the code that builds it."""
    h = hashlib.sha256()
    for src in TEMPLATE_SOURCES:
        h.update(src.read_bytes())
    return h.hexdigest()[:12]


def template_path(bs) -> Path:
    """``<cache>/templates/views_<major>.<minor>-<key>.blend`` for the running Blender."""
    v = bs.version()
    return cache_dir() / "templates" / f"views_{v[0]}.{v[1]}-{template_key()}.blend"


def open_template(bs):
    """Load the template for this Blender version, building (and caching) it if absent."""
    tpl = template_spec()
    path = template_path(bs)
    if not path.exists():
        make_template(path)
    try:
        return bs.load_template(path, tpl)
    except RuntimeError as e:  # bpy cannot open it, or it is no template of this format
        detail = " ".join(str(e).split())  # bpy's messages run over several lines
        raise BlenderError(f"{path}: cannot use this cached Blender template; delete the file, it is rebuilt "
                           f"on the next run ({detail})") from e


def make_template(path) -> Path:
    """Build the template (``blend_templates/views_scene.json``) into ``path``, atomically."""
    import bpy

    from gen.blender import scene as bs

    path = Path(path)
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")  # concurrent first runs each write their own
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        bs.build_template(template_spec())
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), compress=True, copy=True)
        tmp.replace(path)
    except (OSError, RuntimeError) as e:  # bpy reports a failed save as RuntimeError
        with contextlib.suppress(OSError):
            tmp.unlink()
        why = e.strerror if isinstance(e, OSError) and e.strerror else " ".join(str(e).split())
        raise OutputError(f"{path.parent}: cannot write the Blender template here ({why}); set PATCHVOTE_CACHE "
                          f"to a writable folder") from e
    return path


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
