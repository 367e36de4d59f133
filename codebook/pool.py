"""The training-patch pool: random RGB-D patches cut from a pool of frames, saved as one .npy.

``main(conf, inputs, output, overwrite=False) -> Path`` (hloc style; skips work on disk).
inputs are folders of any of these kinds, found by what they hold:

* a BOP scene folder (``scene_camera.json``, ``rgb/``, ``depth/``): the project's synthetic
  scenes (clutter, sensor model) or a real BOP dataset's scene with depth;
* a BOP dataset root or split (``test/``, ``train_pbr/`` ...): every scene folder below it;
* a rendered-views folder (``views.json``): each view with the sensor model applied to its
  clean depth and colour (so that view patches look measured).

Centres are drawn uniformly among the pixels with depth, half of them (``object_share``) on
annotated objects where the scene has ``mask_visib``. Output: (N, 4, 32, 32) float32 in
[-1, 1] (see :mod:`codebook.patches`), written atomically, plus ``<output>.json`` recording
the inputs, the configuration and the patch count per frame.
"""
from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from gen.conf import merge
from gen.formats.bopscene import BopScene, find_scenes
from gen.formats.fileio import atomic_write_bytes
from gen.formats.viewfile import read_views_index

from .patches import extract_patches
from gen.errors import ConfError, FormatError, InputError
from gen.formats.lock import output_lock

DEFAULTS = {"patches_per_frame": 1000, "object_share": 0.5, "max_frames": None, "seed": 0,
            "metric_size_mm": 50.0, "view_sensor": True}


def check_conf(c: dict) -> dict:
    """Refuse pool settings out of range (ConfError naming the key and value); returns ``c``."""
    def bad(k, want):
        raise ConfError(f"pool setting {k}={json.dumps(c[k])}: expected {want}; fix --set {k}=...")

    def integer(v):
        return isinstance(v, int) and not isinstance(v, bool)

    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    if not integer(c["patches_per_frame"]) or c["patches_per_frame"] < 1:
        bad("patches_per_frame", "a whole number >= 1")
    if not number(c["object_share"]) or not 0 <= c["object_share"] <= 1:
        bad("object_share", "a number in [0, 1] (the share of patches on annotated objects)")
    if c["max_frames"] is not None and (not integer(c["max_frames"]) or c["max_frames"] < 1):
        bad("max_frames", "null (every frame) or a whole number >= 1")
    if not integer(c["seed"]) or c["seed"] < 0:
        bad("seed", "a whole number >= 0")
    if not number(c["metric_size_mm"]) or c["metric_size_mm"] <= 0:
        bad("metric_size_mm", "a patch size in mm > 0")
    if not isinstance(c["view_sensor"], bool):
        bad("view_sensor", "true or false")
    return c


BENCHMARK_MARKER = "benchmark_set.json"  # written by benchmarks/sets.py at a benchmark set's root


def refuse_benchmark(folder: Path, frames: str | None = None) -> None:
    """Refuse a training input that is (or lies below) a benchmark set of ``benchmarks/sets.py``,
    or a semi-real dataset (``gen semireal``) of another split than 'train': InputError naming it
    (and ``frames``, the frames asked for, where given)."""
    folder = Path(folder).resolve()
    which = f"{folder}: frames {frames}" if frames else str(folder)
    for q in [folder, *folder.parents]:
        if (q / BENCHMARK_MARKER).is_file():
            raise InputError(f"{which}: part of the benchmark set {q} ({BENCHMARK_MARKER}); benchmark sets are "
                             f"never used in training: use other scenes")
        split = q / "split.json"
        if split.is_file():
            try:
                name = json.loads(split.read_text()).get("split")
            except (OSError, ValueError, AttributeError):
                name = None
            if name != "train":
                raise InputError(f"{which}: a semi-real dataset of split {name!r} ({split}); only the 'train' "
                                 f"split may be used for training (gen semireal --split train)")


def find_frames(inputs) -> list[tuple[str, Path, int]]:
    """[(kind 'bop' | 'view', folder, image or view id)] for every usable frame below ``inputs``.
    Raises ValueError naming an input with no usable frame, InputError for a benchmark set or a
    semi-real evaluation split (:func:`refuse_benchmark`)."""
    frames = []
    for inp in [inputs] if isinstance(inputs, (str, Path)) else inputs:
        p = Path(inp)
        found = []
        refuse_benchmark(p)
        if (p / "views.json").is_file():
            views = read_views_index(p)["views"]
            found = [("view", p, int(v["id"])) for v in views if (p / v["file"]).exists()]
        else:
            for folder in find_scenes(p):
                refuse_benchmark(folder)
                found += [("bop", folder, im) for im in BopScene(folder).image_ids()]
        if not found:
            raise InputError(f"{p}: no usable RGB-D frames (expected a BOP scene with rgb/ and depth/, a BOP "
                             f"dataset root, or a rendered-views folder with views.json)")
        frames += found
    return frames


def load_frame(kind: str, folder: Path, im: int, rng: np.random.Generator, conf: dict, scenes: dict | None = None):
    """(rgb (H, W, 3) uint8, depth (H, W) float32 mm, K (3, 3), object mask (H, W) bool or None)."""
    if kind == "bop":
        scene = scenes.get(folder) if scenes is not None else None
        if scene is None:
            scene = BopScene(folder)
            if scenes is not None:   # the caller's cache: a scene's JSON files are read once
                scenes[folder] = scene
        f = scene.frame(im, masks=True)
        found = [m for m in f["mask_visib"] if m is not None]
        obj = np.logical_or.reduce(found) if found else None
        return f["rgb"], f["depth"], f["K"], obj
    from gen import sensor
    from gen.formats.viewfile import read_view
    index = read_views_index(folder)
    v = read_view(folder / f"{im:06d}.exr")
    K = np.asarray(index["K"], np.float64)
    depth, rgb = v["depth"], v["rgb"]
    if conf["view_sensor"]:
        depth = sensor.apply_depth(depth, K, rng)
        rgb = sensor.apply_color(rgb, rng)
    else:
        rgb = np.rint(np.clip(rgb, 0, 1) * 255).astype(np.uint8)
    return rgb, depth, K, v["mask"]


def sample_centres(depth, obj, n: int, share: float, rng: np.random.Generator) -> np.ndarray:
    """(m, 2) int64 (u, v) pixel centres with depth, ``share`` of them on ``obj`` (if given)."""
    valid = depth > 0
    out = []
    n_obj = int(round(n * share)) if obj is not None else 0
    for m, k in ((valid & obj, n_obj) if obj is not None else (None, 0), (valid, n - n_obj)):
        if m is None or k <= 0:
            continue
        vv, uu = np.nonzero(m)
        if len(vv):
            i = rng.integers(0, len(vv), k)
            out.append(np.stack([uu[i], vv[i]], 1))
    return np.concatenate(out) if out else np.zeros((0, 2), np.int64)


def up_to_date(output: Path, record: dict, overwrite: bool, stage: str, made: str, log) -> bool:
    """Whether ``output`` and its record beside it (``output`` with suffix .json) hold what
    ``record`` describes (its keys compared; then ``stage`` says so on ``log``). False when either is
    missing or with ``overwrite``; FileExistsError when they were ``made`` from another record."""
    rec_path = output.with_suffix(".json")
    if overwrite or not (output.exists() and rec_path.exists()):
        return False
    old = json.loads(rec_path.read_text())
    if {k: old.get(k) for k in record} == json.loads(json.dumps(record)):
        print(f"{stage}: {output} is up to date", file=log)
        return True
    raise FileExistsError(f"{output} was {made} from other inputs or settings; pass --overwrite")


def main(conf: dict, inputs, output, overwrite: bool = False, log=None) -> Path:
    """Cut the pool; returns the .npy path (resolved). Skips the work if ``output`` exists with the
    same record. The conf is checked before anything is written; ``output`` is locked
    (``<output>.lock``, :mod:`gen.formats.lock`) while it is cut; no temp file survives an error."""
    log = sys.stderr if log is None else log
    c = check_conf(merge(DEFAULTS, conf, "pool"))
    output = Path(output).resolve()
    inputs = [Path(inputs).resolve()] if isinstance(inputs, (str, Path)) else [Path(p).resolve() for p in inputs]
    frames = find_frames(inputs)
    output.parent.mkdir(parents=True, exist_ok=True)
    with output_lock(output, "codebook pool", is_file=True, log=log):
        return _cut(c, inputs, frames, output, overwrite, log)


def _cut(c: dict, inputs: list, frames: list, output: Path, overwrite: bool, log) -> Path:
    if c["max_frames"]:
        idx = np.random.default_rng(c["seed"]).permutation(len(frames))[: int(c["max_frames"])]
        frames = [frames[i] for i in sorted(idx)]
    record = {"conf": c, "inputs": [str(Path(p).resolve()) for p in ([inputs] if isinstance(inputs, (str, Path))
                                                                       else inputs)], "frames": len(frames)}
    rec_path = output.with_suffix(".json")
    if up_to_date(output, record, overwrite, "pool", "cut", log):
        return output
    n = int(c["patches_per_frame"])
    tmp = output.with_name(f".tmp-{output.name}")
    for t in (tmp, tmp.with_name(tmp.name + ".2")):  # left by a killed run (we hold the lock)
        t.unlink(missing_ok=True)
    counts, pos = [], 0
    scenes: dict = {}
    try:
        arr = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(len(frames) * n, 4, 32, 32))
        for f, (kind, folder, im) in enumerate(frames):
            rng = np.random.default_rng([int(c["seed"]), f])
            rgb, depth, K, obj = load_frame(kind, folder, im, rng, c, scenes)
            centres = sample_centres(depth, obj, n, float(c["object_share"]), rng)
            patches, _ = extract_patches(rgb, depth, K, centres, c["metric_size_mm"])
            bad = int((~np.isfinite(patches)).any(axis=(1, 2, 3)).sum())
            if bad:
                src = folder / f"{im:06d}.exr" if kind == "view" else folder / "rgb" / f"{im:06d}.png"
                raise FormatError(f"{src}: frame {im} gives {bad} patches with NaN or infinite values (colour or "
                                  f"depth not finite); fix or leave out this input")
            arr[pos:pos + len(patches)] = patches
            pos += len(patches)
            counts.append(int(len(patches)))
            if (f + 1) % 10 == 0 or f + 1 == len(frames):
                print(f"pool: [{f + 1}/{len(frames)}] {pos} patches", file=log, flush=True)
        arr.flush()
        del arr
        if pos < len(frames) * n:  # shrink to what was cut
            full = np.load(tmp, mmap_mode="r")
            small = np.lib.format.open_memmap(tmp.with_name(tmp.name + ".2"), mode="w+", dtype=np.float32,
                                              shape=(pos, 4, 32, 32))
            small[:] = full[:pos]
            small.flush()
            del small, full
            os.replace(tmp.with_name(tmp.name + ".2"), tmp)
        os.replace(tmp, output)
    finally:
        for t in (tmp, tmp.with_name(tmp.name + ".2")):
            if t.exists():
                t.unlink()
    atomic_write_bytes(rec_path, json.dumps(dict(record, patches=pos, per_frame=counts), indent=1).encode())
    return output


if __name__ == "__main__":   # the command line is codebook/cli.py's
    sys.exit("python -m codebook.pool: run 'codebook pool' instead (codebook pool --help)")
