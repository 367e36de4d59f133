"""Shared fixtures: the real-data folder and the Blender backends.

``shared_data``: ``../shared/data`` beside the repository; tests that need it skip when it
is absent on a user's machine and fail when ``CI=true``.
``blender_backend``: parametrised over the Blender backends found (Debian's Blender 3.x
executable and a Python with the ``bpy`` wheel); in CI both must be present.
``any_blender``: skip (fail in CI) without any Blender backend; ``ray_available``: the same
without Ray.
``builtin_frame``: the built-in objects' views (level 1), their codebook and one generated
'occlusion' frame, made once per session.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CI = os.environ.get("CI", "").lower() == "true"


def _need(what: str):
    if CI:
        pytest.fail(f"{what} is required in CI (CI=true) but missing")
    pytest.skip(f"{what} not available")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = Path(os.environ.get("PATCHVOTE_SHARED_DATA", REPO.parent / "shared" / "data"))
    if not (d / "lmo" / "models").is_dir():
        _need(f"real LineMOD data at {d}")
    return d


def _backends() -> dict[str, str | None]:
    exe = os.environ.get("PATCHVOTE_BLENDER") or shutil.which("blender")
    bpy = os.environ.get("PATCHVOTE_BPY_PYTHON") or str(REPO / ".venv-bpy" / "bin" / "python")
    return {"blender-exe": exe, "bpy-wheel": bpy if Path(bpy).is_file() else None}


@pytest.fixture(scope="session")
def any_blender() -> None:
    """Skip (fail in CI) unless some Blender backend is there: for fixtures that render with the
    launcher's own choice of Blender."""
    if _backends()["blender-exe"] is None and _backends()["bpy-wheel"] is None:
        _need("a Blender backend")


@pytest.fixture(scope="session")
def ray_available() -> None:
    """Skip (fail in CI) unless Ray can be imported."""
    try:
        import ray  # noqa: F401
    except ImportError:
        _need("Ray (pip install -e '.[ray]')")


@pytest.fixture(scope="session", params=["blender-exe", "bpy-wheel"])
def blender_backend(request) -> str:
    path = _backends()[request.param]
    if path is None:
        _need(f"Blender backend {request.param}")
    return path


@pytest.fixture(scope="session")
def tiny_sets(tmp_path_factory, shared_data, any_blender) -> Path:
    """The tiny benchmark sets (``benchmarks/sets.py --tiny``), made once per test session; returns
    their folder. Read them only: tests that change a set copy it first."""
    import subprocess
    import sys

    out = tmp_path_factory.mktemp("tiny_sets") / "sets"
    r = subprocess.run([sys.executable, "benchmarks/sets.py", "--out", str(out), "--tiny"], capture_output=True,
                       text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    return out


@pytest.fixture(scope="session")
def builtin_frame(tmp_path_factory, any_blender) -> dict:
    """Views of the three built-in objects (level 1), their codebook and a BOP dataset of one
    generated 'occlusion' frame (4 samples, seed 3, sensor model on), made once per session; returns
    {'models': {obj_id: model}, 'codebook': Path, 'dataset': Path}. Read them only."""
    import io

    from codebook import build
    from gen import presets, scenes
    from gen import views as gviews

    root = tmp_path_factory.mktemp("builtin_frame")
    models = scenes.builtin_models()
    conf = presets.resolve("default", level=1)
    views = {oid: gviews.main(conf, m, root / "views" / f"obj_{oid:06d}", log=io.StringIO())
             for oid, m in models.items()}
    cb = build.main({"threads": 2, "inplane": [0.0]}, views, root / "cb", log=io.StringIO())
    scenes.main(scenes.resolve(preset="occlusion", frames=1, samples=4, seed=3), models, root / "ds",
                log=io.StringIO())
    return {"models": models, "codebook": cb, "dataset": root / "ds"}
