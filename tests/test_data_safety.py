"""Data is never destroyed, mixed or trusted wrongly.

Relative paths from another working folder, a views folder made from another model, concurrent
and killed writers (the output lock), empty renders and failed checks, truncated views on resume,
half-written leftovers, and what "reproducible" means for views. The rendering tests use one
Blender backend (Debian's Blender 3.4, else the bpy wheel) unless behaviour differs between them;
views are small (level 0: 12 views, 160x120).
"""
from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gen import presets, procedural, views
from gen.errors import ConfError, OutputError, RenderError
from gen.formats.exr import read_exr, write_exr
from gen.formats.lock import lock_path, output_lock, read_lock
from gen.formats.viewfile import read_view
from gen.models import Model, save_ply

from _halfsteps import half_steps

REPO = Path(__file__).resolve().parents[1]
SMALL = ["--level", "0", "--width", "160", "--height", "120", "--K", "143", "143", "79.5", "59.5"]
SMALL_CONF = {"level": 0, "width": 160, "height": 120, "K": [[143.0, 0, 79.5], [0, 143.0, 59.5], [0, 0, 1]]}


@pytest.fixture(scope="module")
def backend():
    """One Blender backend for the tests whose behaviour does not depend on it."""
    import shutil
    exe = os.environ.get("PATCHVOTE_BLENDER") or shutil.which("blender")
    bpy = os.environ.get("PATCHVOTE_BPY_PYTHON") or str(REPO / ".venv-bpy" / "bin" / "python")
    path = exe or (bpy if Path(bpy).is_file() else None)
    if path is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("a Blender backend is required in CI (CI=true) but missing")
        pytest.skip("no Blender backend")
    return path


def _ply(path: Path, name: str = "block", scale: float = 1.0) -> Path:
    m = procedural.make(name)
    save_ply(Model(m.vertices * scale, m.faces, m.colors, name), path)
    return path


def _gen(args, cwd, backend, timeout=300, **kw):
    """Run the ``gen`` CLI of this worktree in ``cwd``; returns the CompletedProcess (or Popen with popen=True)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "gen.cli", *args, "--blender", backend]
    if kw.pop("popen", False):
        return subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def _render(backend, model, out, log=None, overwrite=False, units="auto", **over):
    conf = presets.resolve("default", **{**SMALL_CONF, **over})
    return views.main(conf, model, out, overwrite=overwrite, units=units, blender=backend,
                      log=log if log is not None else io.StringIO())


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def _holder(target, is_file=False):
    """A live process holding the lock of ``target``; returns (Popen, pid). Kill it when done."""
    code = ("import sys, time; from gen.formats.lock import output_lock\n"
            f"with output_lock({str(target)!r}, 'test holder', is_file={is_file}):\n"
            "    print('held', flush=True); time.sleep(120)\n")
    p = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                         stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def _scene(d):
    from gen.formats.bopwrite import SceneWriter
    K = np.array([[500.0, 0, 79.5], [0, 500.0, 59.5], [0, 0, 1]])
    with SceneWriter(d, K, 160, 120) as w:
        depth = np.full((120, 160), 800.0, np.float32)
        w.add_frame(np.zeros((120, 160, 3), np.uint8), depth, [], np.zeros((120, 160), np.int32))
    return d


# --- 1. relative paths ---------------------------------------------------------------------------

@pytest.mark.blender
def test_relative_paths_resolve_against_the_callers_folder(tmp_path, backend):
    work = tmp_path / "elsewhere"
    (work / "models").mkdir(parents=True)
    _ply(work / "models" / "block.ply")
    assert not (REPO / "rel_views").exists()
    r = _gen(["render-views", "--model", "models/block.ply", "--out", "rel_views", *SMALL], work, backend)
    assert r.returncode == 0, r.stderr
    p = json.loads((work / "rel_views" / "views.json").read_text())
    assert p["complete"] and len(list((work / "rel_views").glob("*.exr"))) == 12
    # --overwrite from another folder replaces the caller's folder, not one of the same name in the project
    r = _gen(["render-views", "--model", "models/block.ply", "--out", "rel_views", "--overwrite", *SMALL],
             work, backend)
    assert r.returncode == 0, r.stderr
    assert not (REPO / "rel_views").exists() and not (REPO / "models" / "block.ply").exists()
    assert json.loads((work / "rel_views" / "model_info.json").read_text())["made_from"]["path"] == \
        str(work / "models" / "block.ply")


# --- 2. stale prepared models --------------------------------------------------------------------

@pytest.mark.blender
def test_another_model_into_a_finished_folder_is_refused_or_redone(tmp_path, backend):
    block, can = _ply(tmp_path / "block.ply"), _ply(tmp_path / "can.ply", "can")
    out = _render(backend, block, tmp_path / "v")
    before = {f.name: f.read_bytes() for f in out.glob("*.exr")}
    with pytest.raises(OutputError, match="--overwrite") as e:
        _render(backend, can, out)
    assert str(block) in str(e.value) and str(can) in str(e.value)
    assert {f.name: f.read_bytes() for f in out.glob("*.exr")} == before  # nothing touched
    log = io.StringIO()
    _render(backend, can, out, overwrite=True, log=log)
    assert "skipping" not in log.getvalue()
    assert json.loads((out / "model_info.json").read_text())["made_from"]["path"] == str(can)
    after = {f.name: f.read_bytes() for f in out.glob("*.exr")}
    assert after.keys() == before.keys() and after != before  # the can's views, not the block's
    # the same file with other content (edited in place) counts as another model too
    _ply(can, "lamp")
    with pytest.raises(OutputError, match="sha256"):
        _render(backend, can, out)


@pytest.mark.blender
def test_resume_after_a_kill_with_another_model_is_refused(tmp_path, backend):
    block, can = _ply(tmp_path / "block.ply"), _ply(tmp_path / "can.ply", "can")
    out = _render(backend, block, tmp_path / "v")
    p = json.loads((out / "views.json").read_text())
    # as a killed run leaves it: the index not complete, some views missing
    (out / "views.json").write_text(json.dumps(dict(p, complete=False)))
    for f in sorted(out.glob("*.exr"))[6:]:
        f.unlink()
    with pytest.raises(OutputError, match="not from .*can.ply"):
        _render(backend, can, out)
    log = io.StringIO()  # the same model resumes
    _render(backend, block, out, log=log)
    assert "6 already done" in log.getvalue()


# --- 3. concurrent writers -------------------------------------------------------------------------

def test_lock_refuses_a_second_writer_and_takes_over_a_dead_ones(tmp_path):
    d = tmp_path / "out"
    with output_lock(d, "first") as path:
        rec = read_lock(path)
        assert rec["pid"] == os.getpid() and rec["host"] == socket.gethostname() and rec["what"] == "first"
        with pytest.raises(OutputError, match=f"another writer.*process {os.getpid()}.*first") as e:
            with output_lock(d, "second"):
                pass
        assert str(d) in str(e.value) and "delete" in str(e.value)
    assert not (d / ".lock").exists()  # released
    (d / ".lock").write_text(json.dumps({"pid": _dead_pid(), "host": socket.gethostname(),
                                         "started": "2026-01-01T00:00:00Z", "what": "killed"}))
    log = io.StringIO()
    with output_lock(d, "third", log=log):
        assert read_lock(d / ".lock")["what"] == "third"
    assert "no longer running" in log.getvalue() and not (d / ".lock").exists()


def test_codebook_stages_are_locked(tmp_path):
    from codebook import pool, train
    patches = np.random.default_rng(0).uniform(-1, 1, (64, 4, 32, 32)).astype(np.float32)
    np.save(tmp_path / "p.npy", patches)
    h = _holder(tmp_path / "w")
    try:
        with pytest.raises(OutputError, match=f"process {h.pid}"):
            train.main({"architecture": "pca", "feature_dim": 32, "pca_patches": 64}, tmp_path / "p.npy",
                       tmp_path / "w")
        assert not (tmp_path / "w" / "train.json").exists()
    finally:
        h.kill()
        h.wait()
    _scene(tmp_path / "ds" / "test" / "000000")
    h = _holder(tmp_path / "pool.npy", is_file=True)
    try:
        with pytest.raises(OutputError, match=f"process {h.pid}"):
            pool.main({}, [tmp_path / "ds"], tmp_path / "pool.npy")
        assert not (tmp_path / "pool.npy").exists() and not list(tmp_path.glob(".tmp-*"))
    finally:
        h.kill()
        h.wait()
    assert lock_path(tmp_path / "pool.npy", is_file=True) == str(tmp_path / "pool.npy.lock")


@pytest.mark.blender
def test_two_concurrent_overwrite_writers(tmp_path, backend):
    _ply(tmp_path / "block.ply")
    out = tmp_path / "v"
    # the first writer renders 642 views, so that it is still at work when the second has started,
    # even on a loaded machine where starting a command takes seconds (162 views once finished first)
    a = _gen(["render-views", "--model", "block.ply", "--out", "v", "--overwrite", *SMALL, "--level", "3",
              "--radii", "500"], tmp_path, backend, popen=True)
    t0 = time.time()
    while not (out / ".lock").exists() and a.poll() is None and time.time() - t0 < 60:
        time.sleep(0.02)
    b = _gen(["render-views", "--model", "block.ply", "--out", "v", "--overwrite", *SMALL, "--level", "2",
              "--radii", "700"], tmp_path, backend)
    assert a.poll() is None, "the first writer finished before the second started; the test proves nothing"
    _, err_a = a.communicate(timeout=300)
    assert a.returncode == 0, err_a
    assert b.returncode == 2, b.stderr
    line = b.stderr.strip().splitlines()[-1]
    assert line.startswith("gen render-views: error: ") and str(out) in line and f"process {a.pid}" in line
    p = json.loads((out / "views.json").read_text())
    assert p["complete"] and p["config"]["radii"] == [500.0]
    assert {round(v["radius"], 3) for v in p["views"]} == {500.0}
    assert not (out / ".lock").exists()


@pytest.mark.blender
def test_a_killed_render_leaves_no_lock_or_temp_folder_that_blocks(tmp_path, backend):
    """The raw-render scratch folder (/dev/shm/patchvote-render-<pid>, else <out>/.tmp-render-<pid>)
    of a killed render is removed by the next run, and its lock taken over."""
    _ply(tmp_path / "block.ply")
    out = tmp_path / "v"
    a = _gen(["render-views", "--model", "block.ply", "--out", "v", *SMALL, "--level", "2"], tmp_path, backend,
             popen=True)

    def scratch():
        """This render's scratch folders: named for a process of its group (another render on the
        machine, such as a benchmark set being made, has its own)."""
        found = set()
        for d in list(Path("/dev/shm").glob("patchvote-render-*")) + list(out.glob(".tmp-render-*")):
            try:
                if os.getpgid(int(d.name.rsplit("-", 1)[1])) == a.pid:
                    found.add(d)
            except (ValueError, ProcessLookupError):
                pass
        return found

    t0 = time.time()
    while not scratch() and a.poll() is None and time.time() - t0 < 60:
        time.sleep(0.02)
    assert a.poll() is None, "the render finished (or never made its scratch folder) before the kill"
    left = scratch()
    assert left
    os.killpg(a.pid, signal.SIGKILL)  # the launcher and Blender
    a.wait()
    assert (out / ".lock").exists() and read_lock(out / ".lock")["pid"] == a.pid
    assert all(d.exists() for d in left)
    r = _gen(["render-views", "--model", "block.ply", "--out", "v", *SMALL, "--level", "2"], tmp_path, backend)
    assert r.returncode == 0, r.stderr
    assert "no longer running" in r.stderr
    assert json.loads((out / "views.json").read_text())["complete"]
    assert not any(d.exists() for d in left)
    assert not list(out.glob(".tmp-*")) and not (out / ".lock").exists()


# --- 4. exit status and empty output ---------------------------------------------------------------

def _degenerate():
    m = procedural.make("block")
    f = np.stack([np.arange(len(m.vertices) - 1)] * 2 + [np.arange(1, len(m.vertices))], 1)
    return Model(m.vertices, f, m.colors, "degenerate")


@pytest.mark.blender
@pytest.mark.parametrize("case", ["camera-inside", "metres-as-mm", "degenerate-faces", "off-image"])
def test_empty_views_are_an_error_and_not_complete(tmp_path, backend, case):
    kw, model = {}, procedural.make("block")
    if case == "camera-inside":
        kw["radii"] = [20.0]
    elif case == "metres-as-mm":
        model, kw["units"] = _ply(tmp_path / "m.ply", scale=0.001), "mm"
    elif case == "degenerate-faces":
        model = _degenerate()
    else:
        kw["poses"] = [{"R": np.eye(3).reshape(-1).tolist(), "t": [3000.0, 0.0, 500.0]}]
    with pytest.raises(RenderError) as e:
        _render(backend, model, tmp_path / "v", **kw)
    msg = str(e.value)
    assert str(tmp_path / "v") in msg and "--units" in msg and "--radii" in msg
    assert "no object pixel" in msg or "camera is inside" in msg
    assert json.loads((tmp_path / "v" / "views.json").read_text())["complete"] is False


def test_a_nan_radius_is_refused_before_anything_is_written(tmp_path):
    """--radii nan (an empty render once) is refused where the conf is resolved."""
    with pytest.raises(ConfError, match=r"--radii NaN .*finite and > 0"):
        views.main(presets.resolve("default", radii=[float("nan")], **SMALL_CONF), procedural.make("block"),
                    tmp_path / "v", log=io.StringIO())
    assert not (tmp_path / "v").exists()


@pytest.mark.blender
def test_cli_exits_2_on_empty_views_and_on_a_failed_back_projection_check(tmp_path, backend):
    _ply(tmp_path / "block.ply")
    r = _gen(["render-views", "--model", "block.ply", "--out", "e", *SMALL, "--radii", "20"], tmp_path, backend)
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 2 and ("camera is inside" in last or "no object pixel" in last), r.stderr
    r = _gen(["render-views", "--model", "block.ply", "--out", "v", *SMALL], tmp_path, backend)
    assert r.returncode == 0, r.stderr
    f = tmp_path / "v" / "000004.exr"  # a view whose depth disagrees with its coordinates by 5 mm
    hdr, ch = read_exr(f)
    ch["depth.Z"] = np.where(ch["depth.Z"] > 0, ch["depth.Z"] + 5, 0).astype(np.float32)
    x0, y0, x1, y1 = hdr["dataWindow"]
    write_exr(f, ch, (160, 120), (x0, y0), strings={"patchvote.format": "views-exr/1", "patchvote.view": "4"})
    r = _gen(["render-views", "--model", "block.ply", "--out", "v", *SMALL], tmp_path, backend)
    assert r.returncode == 2 and "back-projection" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-m", "gen.cli", "check-views", "v"], cwd=tmp_path, capture_output=True,
                       text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert r.returncode == 2 and "back-projection" in r.stderr


# --- 5. truncated or corrupt files ------------------------------------------------------------------

@pytest.mark.blender
def test_truncated_view_is_rendered_again_on_resume_and_named_by_the_readers(tmp_path, backend):
    out = _render(backend, procedural.make("block"), tmp_path / "v")
    f = out / "000003.exr"
    good = f.read_bytes()
    f.write_bytes(good[: len(good) // 2])
    r = subprocess.run([sys.executable, "-m", "gen.cli", "check-views", str(out)], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert r.returncode == 2 and str(f) in r.stderr.strip().splitlines()[-1], r.stderr
    from codebook import pool
    with pytest.raises(Exception, match="000003.exr"):
        pool.main({"patches_per_frame": 10}, [out], tmp_path / "p.npy")
    assert not list(tmp_path.glob("*.npy")) and not list(tmp_path.glob(".tmp-*"))
    log = io.StringIO()
    _render(backend, procedural.make("block"), out, log=log)  # the folder said complete: it is not trusted
    assert "000003.exr is unreadable" in log.getvalue() and "11 already done" in log.getvalue()
    assert f.read_bytes() == good
    assert views.passes(views.check(out))


# --- 6. half-written leftovers ------------------------------------------------------------------------

@pytest.mark.parametrize("bad", [{"patches_per_frame": -5}, {"patches_per_frame": 0}, {"object_share": 1.5},
                                 {"max_frames": 0}, {"patches_per_frame": "many"}])
def test_pool_checks_its_conf_before_writing(tmp_path, bad):
    from codebook import pool
    _scene(tmp_path / "ds" / "test" / "000000")
    with pytest.raises(ConfError, match=list(bad)[0]):
        pool.main(bad, [tmp_path / "ds"], tmp_path / "out" / "p.npy")
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_train_on_a_missing_cuda_writes_nothing(tmp_path, monkeypatch):
    import torch
    from codebook import train
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    np.save(tmp_path / "p.npy", np.zeros((16, 4, 32, 32), np.float32))
    with pytest.raises(ConfError, match="CUDA"):
        train.main({"device": "cuda", "iterations": 2, "warmup": 0}, tmp_path / "p.npy", tmp_path / "w")
    assert not (tmp_path / "w").exists()
    with pytest.raises(ConfError, match="not a torch device"):
        train.main({"device": "gpu0", "iterations": 2, "warmup": 0}, tmp_path / "p.npy", tmp_path / "w")
    assert not (tmp_path / "w").exists()


def test_render_scenes_is_locked(tmp_path):
    from gen import scenes
    h = _holder(tmp_path / "ds")
    try:
        with pytest.raises(OutputError, match=f"process {h.pid}"):
            scenes.main(scenes.resolve(frames=1), scenes.builtin_models(), tmp_path / "ds", log=io.StringIO())
        assert not (tmp_path / "ds" / "models").exists()  # nothing written
    finally:
        h.kill()
        h.wait()


@pytest.mark.blender
def test_the_blender_script_run_directly_takes_the_lock(tmp_path, backend):
    _ply(tmp_path / "block.ply")
    h = _holder(tmp_path / "v")
    try:
        cmd = [backend] if "python" in Path(backend).name else [backend, "-b", "--factory-startup",
                                                                  "--python-exit-code", "1", "-P"]
        r = subprocess.run(cmd + [str(REPO / "gen" / "render_views.py"), "--", "--model", "block.ply", "--out", "v",
                                  *SMALL], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                           env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
        assert r.returncode == 2 and f"process {h.pid}" in r.stderr + r.stdout
        assert not (tmp_path / "v" / "views.json").exists()
    finally:
        h.kill()
        h.wait()


# --- 7. what "reproducible" means for views ------------------------------------------------------------

@pytest.mark.blender
def test_two_identical_renders_agree_as_the_readme_says(tmp_path, blender_backend):
    """Depth, object coordinates and masks bit-identical; RGB within one half-float step."""
    a = _render(blender_backend, procedural.make("can"), tmp_path / "a", level=1)
    b = _render(blender_backend, procedural.make("can"), tmp_path / "b", level=1)
    for fa in sorted(a.glob("*.exr")):
        va, vb = read_view(fa), read_view(b / fa.name)
        assert va["box"] == vb["box"]
        np.testing.assert_array_equal(va["mask"], vb["mask"])
        np.testing.assert_array_equal(va["depth"], vb["depth"])
        np.testing.assert_array_equal(va["xyz"], vb["xyz"])  # NaN where absent, in both
        assert half_steps(va["rgb"], vb["rgb"]).max() <= 1, fa.name


def test_a_killed_process_not_yet_reaped_is_not_alive():
    """A zombie (killed, its parent not having waited for it yet) holds no lock and no scratch folder."""
    from gen.formats.lock import process_alive

    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        assert process_alive(p.pid)
        p.kill()
        t0 = time.time()
        while process_alive(p.pid) and time.time() - t0 < 10:   # a zombie until waited for
            time.sleep(0.01)
        assert not process_alive(p.pid)
        assert open(f"/proc/{p.pid}/stat").read().rsplit(")", 1)[1].split()[0] == "Z"
    finally:
        p.wait()
    assert not process_alive(p.pid)


# --- codebook build killed and resumed ---

def _synthetic_views():
    """conftest.synthetic_views of the bad-input suite (small card views, no Blender)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("_bad_input_conftest", REPO / "tests" / "bad_input" / "conftest.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.synthetic_views


def _codebook_files(folder: Path) -> dict:
    """sha256 of what a codebook is (manifest.json, every shard, index.faiss); build_log.json holds
    timings and is left out."""
    import hashlib
    files = [folder / "manifest.json", folder / "index.faiss", *sorted((folder / "shards").glob("*"))]
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files if p.is_file()}


def _beside(out: Path) -> list[str]:
    """Staging and aside folders and locks beside codebook ``out``, temp files in it."""
    near = [p.name for p in (out.parent / f".{out.name}.staging", out.parent / f".{out.name}.old",
                             out.parent / f"{out.name}.lock") if p.exists()]
    return sorted(near + [str(p) for p in out.rglob("*") if p.name.startswith(".tmp") or p.name == ".lock"])


@pytest.mark.slow
def test_a_codebook_build_killed_at_random_points_resumes_to_the_same_bytes(tmp_path, capsys):
    """Ten seeded kill -9 points of ``codebook build`` extending a codebook of object 1 by objects 2
    and 3 (several shards each), timed over the build's working span (from the moment its staging
    folder appears to its exit, measured on an uninterrupted run). After each kill the codebook is
    the old one, byte for byte, or the new one (or, killed between the swap's two renames, aside);
    the same command run again gives manifest.json, every shard and index.faiss byte-identical to
    the uninterrupted build, and nothing is left beside or inside it (staging, aside, lock, temp)."""
    import random
    import shutil

    from codebook import cli as codebook_cli

    synthetic_views = _synthetic_views()
    views = {i: synthetic_views(tmp_path / "views" / f"obj_{i:06d}", i, obj_id=i, mesh=f"m{i}") for i in (1, 2, 3)}
    flags = ["--threads", "1", "--inplane", "0", "--step", "4", "--set", "shard_entries=500"]
    assert codebook_cli.main(["build", "--views", str(views[1]), "--out", str(tmp_path / "base"), *flags]) == 0
    base = _codebook_files(tmp_path / "base")
    env = dict(os.environ, PYTHONPATH=str(REPO))

    def start(out: Path):
        shutil.copytree(tmp_path / "base", out)
        argv = ["build", "--views", str(views[2]), str(views[3]), "--out", str(out), *flags]
        p = subprocess.Popen([sys.executable, "-m", "codebook.cli", *argv], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
        staging = out.parent / f".{out.name}.staging"
        while not staging.exists() and p.poll() is None:
            time.sleep(0.002)
        return p, argv, time.time()

    p, _, t0 = start(tmp_path / "whole")
    assert p.wait(120) == 0
    span = time.time() - t0
    whole = _codebook_files(tmp_path / "whole")
    assert len([f for f in whole if f.startswith("shards/")]) >= 9 and whole != base
    rng = random.Random(24)
    states = []
    for n in range(10):
        out = tmp_path / f"killed{n}"
        p, argv, t0 = start(out)
        time.sleep(max(0.0, t0 + rng.uniform(0, span) - time.time()))
        p.send_signal(signal.SIGKILL)
        p.wait()
        now = _codebook_files(out) if out.exists() else None
        assert now in (base, whole) or (now is None and (out.parent / f".{out.name}.old").is_dir()), n
        states.append("old" if now == base else "new" if now == whole else "aside")
        assert codebook_cli.main(argv) == 0, n
        capsys.readouterr()
        assert _codebook_files(out) == whole, n
        assert _beside(out) == [], n
    assert "old" in states, states   # some kills did land while the build was at work


# --- detect run killed and resumed ---
def _detect_inputs(root: Path):
    """(codebook, dataset) for the kill test: a one-object codebook of synthetic card views (the
    bad-input suite's) and one BOP scene of 4 frames, 160x120."""
    import importlib.util

    import trimesh

    from codebook import build
    from gen.formats.bopwrite import SceneWriter
    spec = importlib.util.spec_from_file_location("_bad_input_fixtures", REPO / "tests" / "bad_input" / "conftest.py")
    fx = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fx)
    views = fx.synthetic_views(root / "obj_000001", 1)
    box = trimesh.creation.box((60.0, 50.0, 20.0))
    from gen.models import save_prepared
    save_prepared(Model(np.asarray(box.vertices), np.asarray(box.faces), None), views / "model.npz")
    cb = build.main({"step": 8, "threads": 1, "inplane": [0.0]}, {1: views}, root / "cb", log=io.StringIO())
    rng = np.random.default_rng(24)
    R = np.array(fx.R90, float).reshape(3, 3)
    with SceneWriter(root / "ds" / "test" / "000000", fx.K, 160, 120) as w:
        for j in range(4):
            depth = np.full((120, 160), 800.0, np.float32)
            mask = np.zeros((120, 160), bool)
            mask[30 + 3 * j:80, 50:100 + 2 * j] = True
            depth[mask] = 700.0
            w.add_frame(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), depth,
                        [{"obj_id": 1, "R": R, "t": [0, 0, 700.0], "mask": mask}], mask.astype(np.int32))
    return cb, root / "ds"


def _detect_cmd(cb, ds, out, *extra):
    return [sys.executable, "-m", "detect.cli", "run", "--codebook", str(cb), "--dataset", str(ds), "--out", str(out),
            "--no-pictures", *extra]


def _no_leftovers(out: Path):
    """No staging or old run beside ``out``, no temp file below it, no lock."""
    assert not list(out.parent.glob(f".{out.name}.*")), list(out.parent.glob(f".{out.name}.*"))
    assert not [p for p in out.rglob("*") if p.name.startswith(".tmp") or p.name.endswith(".tmp")]
    assert not Path(f"{out}.lock").exists() and not (out / ".lock").exists()


def _untimed(path: Path) -> list[str]:
    """A results CSV's lines, byte for byte, without the last column (``time``, wall-clock seconds)."""
    return [line.rsplit(",", 1)[0] for line in path.read_bytes().decode().splitlines()]


@pytest.mark.slow
def test_detect_run_killed_at_random_points_then_run_again_gives_the_same_results(tmp_path):
    """``detect run`` (CLI subprocess, --no-pictures) killed with SIGKILL at 10 seeded random
    points over the measured duration of an uninterrupted run, then the same command again:
    results.csv equals the uninterrupted run's in every column but ``time`` (the frame's wall-clock
    seconds, which differ between any two runs by nature), byte for byte and in the same row order;
    no staging folder, temp file or lock is left. Every other trial is an ``--overwrite`` of a
    finished run of other inputs (the new run goes through the staging sibling and the swap); its
    old results must be the old run's until the new one is complete."""
    import shutil

    cb, ds = _detect_inputs(tmp_path)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    ref = tmp_path / "ref"
    t0 = time.time()
    r = subprocess.run(_detect_cmd(cb, ds, ref), env=env, capture_output=True, text=True, timeout=120)
    duration = time.time() - t0
    assert r.returncode == 0, r.stderr
    want = _untimed(ref / "results.csv")
    assert len(want) > 1                                       # some detections to compare
    old = tmp_path / "old"
    r = subprocess.run(_detect_cmd(cb, ds, old, "--images", "0"), env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    old_csv = (old / "results.csv").read_bytes()
    points = np.random.default_rng(2024).uniform(0.0, duration, 10)
    for n, when in enumerate(points):
        out = tmp_path / f"run{n}"
        extra = ["--overwrite"] if n % 2 else []
        if extra:
            shutil.copytree(old, out)
        p = subprocess.Popen(_detect_cmd(cb, ds, out, *extra), env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
        time.sleep(when)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        if extra:                          # the old run's results until the new one is swapped in complete
            got = (out / "results.csv").read_bytes()
            assert got == old_csv or _untimed(out / "results.csv") == want, f"trial {n}: the old results were lost"
        r = subprocess.run(_detect_cmd(cb, ds, out, *extra), env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, (n, when, r.stderr)
        assert _untimed(out / "results.csv") == want, (n, when)
        _no_leftovers(out)


def test_a_resumed_detect_run_removes_the_temp_files_a_killed_writer_left(tmp_path):
    """A run killed inside an atomic write leaves a ``.tmp-*`` file beside the frame record (or the
    results CSV) it was writing; the next run of the same command, the run's lock held, removes
    them, and its results are the uninterrupted run's. Files of others in the folder stay."""
    cb, ds = _detect_inputs(tmp_path)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = tmp_path / "run"
    r = subprocess.run(_detect_cmd(cb, ds, out), env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    want = _untimed(out / "results.csv")
    (out / "frames" / "test" / "000000_000002.json").unlink()   # killed before this frame was written ...
    stale = [out / "frames" / "test" / ".tmp-k1l2m3n4000000_000002.json", out / ".tmp-q9w8e7r6results.csv"]
    for p in stale:                                             # ... while these were half written
        p.write_bytes(b'{"half": ')
    (out / "notes.txt").write_text("mine")
    (out / ".tmp-notes").write_text("mine too")               # a temp-named file of the user's: not ours
    r = subprocess.run(_detect_cmd(cb, ds, out), env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert not any(p.exists() for p in stale) and (out / "notes.txt").read_text() == "mine"
    assert (out / ".tmp-notes").read_text() == "mine too"
    (out / ".tmp-notes").unlink()
    assert _untimed(out / "results.csv") == want
    _no_leftovers(out)


def test_a_killed_build_leaves_no_worker_behind(tmp_path):
    """``codebook build`` with 2 local workers killed with SIGKILL once its workers run: every worker
    process ends within seconds (none left holding memory and cores, waiting on a dead pipe)."""
    synthetic_views = _synthetic_views()
    views = [synthetic_views(tmp_path / "views" / f"obj_{i:06d}", i, obj_id=i, mesh=f"m{i}") for i in (1, 2, 3, 4)]
    cmd = [sys.executable, "-m", "codebook.cli", "build", "--views", *map(str, views), "--out", str(tmp_path / "cb"),
           "--workers", "2", "--threads", "1", "--inplane", "0", "--step", "2"]
    p = subprocess.Popen(cmd, env=dict(os.environ, PYTHONPATH=str(REPO)), stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)

    def children(pid: int) -> set[int]:
        out = set()
        for t in Path(f"/proc/{pid}/task").glob("*/children"):
            out |= {int(x) for x in t.read_text().split()}
        return out

    deadline, kids = time.time() + 60, set()
    while time.time() < deadline and p.poll() is None:
        kids = {k for k in children(p.pid) if "spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes().decode(
            errors="replace")} if Path(f"/proc/{p.pid}").exists() else set()
        if len(kids) >= 2:
            break
        time.sleep(0.05)
    assert len(kids) >= 2, "the build's two workers did not start"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    deadline = time.time() + 15
    while time.time() < deadline and any(Path(f"/proc/{k}").exists() for k in kids):
        time.sleep(0.1)
    left = [k for k in kids if Path(f"/proc/{k}").exists() and "zombie" not in Path(f"/proc/{k}/status").read_text()]
    assert not left, f"workers {left} outlived their killed build"
