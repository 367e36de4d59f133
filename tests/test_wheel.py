"""A wheel that works: built from the working tree and installed into a fresh virtual environment
(no editable install, no repository on any path), it renders views with the system Blender and
loads the shipped descriptor weights, run from a folder outside the repository.

Costs about a minute (pip's cache is reused; torch is the pinned CPU build). Outside CI it skips
when git, venv, Blender or the build requirements (setuptools from the package index) are
missing; with CI=true it fails instead.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.blender]

REPO = Path(__file__).resolve().parents[1]
CI = os.environ.get("CI", "").lower() == "true"
TORCH = "torch==2.13.0"  # the CPU build, as .ci/setup: an unpinned torch pulls a multi-GB CUDA build
# what a missing package index or build requirement looks like in pip's output
UNREACHABLE = ("No matching distribution found", "Could not find a version", "Failed to establish a new connection",
               "Temporary failure in name resolution", "Network is unreachable")

# Run inside Blender by the installed launcher: load the installed render_views.py as Blender does
# (its imports and path set-up; --help stops it), then report what Blender's Python sees.
PROBE = """\
import json, runpy, sys
try:
    runpy.run_path({script!r}, run_name="__main__")
except SystemExit as e:
    assert not e.code, e.code
import gen, numpy
print("PROBE " + json.dumps({{"numpy": numpy.__file__, "numpy_version": numpy.__version__, "gen": gen.__file__,
                             "path": sys.path, "torch": "torch" in sys.modules}}))
"""

# Run with the fresh venv's Python: a patch of the rendered view through the default weights.
ENCODE = """\
import json
import numpy as np
import codebook, gen
from codebook.descriptors import DEFAULT_WEIGHTS, load_descriptor
from codebook.patches import extract_patches, foreground_centres
from gen.formats.viewfile import read_view
index = json.load(open("views/views.json"))
v = read_view("views/" + index["views"][0]["file"])
patches, _ = extract_patches(v["rgb"], v["depth"], np.asarray(index["K"]), foreground_centres(v["mask"], step=8))
f = load_descriptor().encode(patches)
print(json.dumps({"weights": str(DEFAULT_WEIGHTS), "gen": gen.__file__, "codebook": codebook.__file__,
                  "patches": len(patches), "features": list(f.shape), "finite": bool(np.isfinite(f).all())}))
"""


def _need(what: str):
    if CI:
        pytest.fail(f"{what} is required in CI (CI=true) but missing")
    pytest.skip(f"{what} not available")


def _run(cmd, what: str, cwd=None, env=None, timeout=900) -> str:
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    out = r.stdout + r.stderr
    if r.returncode != 0:
        if what.startswith("pip") and any(s in out for s in UNREACHABLE):
            _need(f"the package index for {what} ({out.strip().splitlines()[-1]})")
        pytest.fail(f"{what} failed (exit {r.returncode}): {' '.join(map(str, cmd))}\n{out[-4000:]}")
    return out


def _copy_working_tree(dest: Path):
    """The files git would commit now (tracked and untracked-but-not-ignored), as they are on disk."""
    if shutil.which("git") is None:
        _need("git")
    r = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                       capture_output=True)
    if r.returncode != 0:
        _need(f"a git checkout at {REPO}")
    for rel in filter(None, r.stdout.decode().split("\0")):
        src = REPO / rel
        if src.is_file() and not src.is_symlink():  # skip deleted files and the .venv links
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def _files(site: Path) -> set[str]:
    return {p.relative_to(site).as_posix() for pkg in ("gen", "codebook", "detect", "blend_templates")
            for p in (site / pkg).rglob("*") if p.is_file() and "__pycache__" not in p.parts}


def test_wheel_installs_renders_and_loads_the_default_weights(tmp_path):
    blender = shutil.which("blender")
    if blender is None:
        _need("the system blender")
    times = {}
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env.update(PIP_DISABLE_PIP_VERSION_CHECK="1", PATCHVOTE_CACHE=str(tmp_path / "cache"))

    t = time.perf_counter()
    _copy_working_tree(tmp_path / "src")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", tmp_path / "dist", tmp_path / "src"],
         "pip wheel (the build)", env=env)
    (wheel,) = (tmp_path / "dist").glob("patchvote-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for need in ("codebook/weights/cae128_unseen_metric_flat.safetensors",
                 "codebook/weights/cae128_unseen_metric.safetensors", "codebook/weights/cae128_unseen.safetensors",
                 "codebook/weights/cae128.safetensors",
                 "blend_templates/views_scene.json",
                 "blend_templates/make_templates.py", "blend_templates/__init__.py", "gen/render_views.py",
                 "gen/render_scenes.py", "gen/blender/runtime.py", "gen/blender/scene.py", "gen/formats/exr.py",
                 "detect/__init__.py"):
        assert need in names, f"{wheel.name} lacks {need}"
    assert not [n for n in names if n.startswith(("tests/", "benchmarks/", "scripts/"))]
    times["build"] = time.perf_counter() - t

    t = time.perf_counter()
    venv = tmp_path / "venv"
    r = subprocess.run([sys.executable, "-m", "venv", venv], capture_output=True, text=True)
    if r.returncode != 0:
        _need(f"python -m venv ({r.stderr.strip()[-200:]})")
    py = venv / "bin" / "python"
    _run([py, "-m", "pip", "install", "-q", TORCH], "pip install torch", env=env)
    _run([py, "-m", "pip", "install", "-q", wheel], "pip install the wheel", env=env)
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], "sysconfig",
                     env=env).strip())
    before = _files(site)
    times["install"] = time.perf_counter() - t

    t = time.perf_counter()
    work = tmp_path / "work"  # outside the repository; relative paths from here
    work.mkdir()
    _run([py, "-c", "from gen import procedural; from gen.models import save_ply; "
                    "save_ply(procedural.make('block'), 'block.ply')"], "writing the built-in block", work, env)
    _run([venv / "bin" / "gen", "render-views", "--model", "block.ply", "--out", "views", "--level", "0",
          "--width", "160", "--height", "120", "--K", "143", "143", "80", "60"], "gen render-views", work, env)
    index = json.loads((work / "views" / "views.json").read_text())
    assert index["complete"] and len(index["views"]) == 12
    assert len(list((work / "views").glob("*.exr"))) == 12
    _run([venv / "bin" / "gen", "check-views", "views"], "gen check-views", work, env)
    # the template was built into the cache, and nothing was written into the installed package
    assert [p.name.split("-")[0] for p in (tmp_path / "cache" / "templates").iterdir()] == [
        "views_" + ".".join(index["blender"].split(".")[:2])]
    assert _files(site) == before
    times["render"] = time.perf_counter() - t

    t = time.perf_counter()
    got = json.loads(_run([py, "-c", ENCODE], "encoding a rendered patch", work, env).strip().splitlines()[-1])
    assert Path(got["weights"]).is_relative_to(site) and Path(got["gen"]).is_relative_to(site), got
    assert got["patches"] > 0 and got["features"] == [got["patches"], 128] and got["finite"], got
    times["weights"] = time.perf_counter() - t

    # Blender's Python imports the installed gen and none of the venv's packages (numpy 2, torch)
    t = time.perf_counter()
    backends = {"blender-exe": blender, "bpy-wheel": os.environ.get("PATCHVOTE_BPY_PYTHON")
                or str(REPO / ".venv-bpy" / "bin" / "python")}
    for name, backend in backends.items():
        if not Path(backend).is_file():
            if CI:
                pytest.fail(f"Blender backend {name} is required in CI (CI=true) but missing")
            continue
        probe = tmp_path / f"probe_{name}.py"
        probe.write_text(PROBE.format(script=str(site / "gen" / "render_views.py")))
        out = _run([py, "-c", "import sys; from gen.launcher import run_script; "
                              "print(run_script(sys.argv[1], ['--help'], blender=sys.argv[2], echo=None))",
                    probe, backend], f"the numpy probe in {name}", work, env)
        seen = json.loads(next(ln for ln in out.splitlines() if ln.startswith("PROBE "))[6:])
        assert Path(seen["gen"]).is_relative_to(site), (name, seen)
        assert not Path(seen["numpy"]).resolve().is_relative_to(venv.resolve()), (name, seen)
        assert not [p for p in seen["path"] if p and Path(p).resolve().is_relative_to(venv.resolve())], (name, seen)
        assert not seen["torch"], (name, seen)
    times["probe"] = time.perf_counter() - t
    print("wheel test seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in times.items()))
