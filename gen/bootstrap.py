"""Run, not imported, by the bpy entry scripts before they import anything of the project:

    runpy.run_path(str(Path(__file__).resolve().parents[1] / "gen" / "bootstrap.py"))

It makes ``import gen`` and ``import blend_templates`` find the packages beside the script and
nothing else found there: an installed copy lies in a site-packages whose numpy 2, torch, ...
must not reach Blender's Python, so the folder is not put on ``sys.path``. Standard library only;
installing it twice is harmless (the second run sees the first finder).
"""
import importlib.machinery
import sys
from pathlib import Path


class _OwnPackages:
    root = str(Path(__file__).resolve().parents[1])

    @classmethod
    def find_spec(cls, name, path=None, target=None):
        return importlib.machinery.PathFinder.find_spec(name, [cls.root]) if name in ("gen", "blend_templates") else None


if not any(getattr(f, "root", None) == _OwnPackages.root for f in sys.meta_path):
    sys.meta_path.insert(0, _OwnPackages)
