"""Colour statistics of real, generated and rendered-view frames, side by side.

    python benchmarks/colour_stats.py --set real=out/data/lmo_real_train \
        --set generated=out/data/test --views out/data/views [--frames 40] [--json OUT.json] \
        [--picture benchmarks/out/real_vs_generated.png] [--pairs]

``--set NAME=DATASET``: a BOP dataset or scene (any number); ``--views DIR``: a folder of rendered
view folders (``obj_*``, the codebook side; their object pixels only). For every set it prints
the statistics of :mod:`benchmarks._colourstats` (medians over frames, with the 10th and 90th percentiles)
over two regions: ``frame`` (every pixel) and ``objects`` (the union of the annotated objects'
visible masks, ``mask_visib``). These are the figures the training's colour augmentation and the
sensor's colour model are matched to. ``--picture``: a PNG with one row of 4 frames per set (at
half size), the sets' look side by side. ``--pairs`` (needs ``--views``): the view renderer's colour against
each set's at the same surface point: up to 300 object pixels a frame (with ``xyz/``), each paired
with a view pixel of the same object within 3 mm of the same model point, seen from within 20
degrees of the frame's viewpoint; prints per object the mean colour of both and, over all pairs,
the least-squares fit ``set = a * view + b`` per channel (a gain and an offset for the renderer).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import describe  # noqa: E402
from benchmarks._colourstats import DESCRIPTIONS, KEYS, MIN_PIXELS, frame_stats, summarise  # noqa: E402
from gen.formats.bopscene import BopScene, find_scenes  # noqa: E402
from gen.formats.viewfile import read_view, read_views_index  # noqa: E402
from gen.preview import save_png  # noqa: E402

PICTURE_FRAMES = 4


def _spread(n: int, k: int) -> np.ndarray:
    """Up to k indices spread evenly over range(n)."""
    return np.unique(np.linspace(0, n - 1, min(k, n)).round().astype(int))


def _frames(root: Path) -> list:
    return [(s, im) for s in find_scenes(root) for im in BopScene(s).image_ids()]


def picture(sets: dict, path: Path) -> Path:
    """One row of PICTURE_FRAMES frames (evenly spread, every second pixel) per named dataset."""
    rows = []
    for name, root in sets.items():
        items = _frames(root)
        pick = _spread(len(items), PICTURE_FRAMES)
        cells = [BopScene(items[i][0]).frame(items[i][1])["rgb"][::2, ::2] for i in pick]
        h = max(c.shape[0] for c in cells)
        cells = [np.pad(c, ((0, h - c.shape[0]), (0, 4), (0, 0)), constant_values=255) for c in cells]
        rows.append(np.pad(np.concatenate(cells, 1), ((0, 4), (0, 0), (0, 0)), constant_values=255))
    w = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, w - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_png(path, np.concatenate(rows, 0))


def dataset_stats(root: Path, frames: int) -> dict:
    """{'frame': summary, 'objects': summary} over up to ``frames`` frames (evenly spread)."""
    items = _frames(root)
    if not items:
        sys.exit(f"benchmarks/colour_stats.py: no BOP scene with rgb and depth at or below {root}")
    pick = _spread(len(items), frames)
    whole, objs = [], []
    for i in pick:
        s, im = items[i]
        f = BopScene(s).frame(im, masks=True)
        whole.append(frame_stats(f["rgb"]))
        m = np.zeros(f["rgb"].shape[:2], bool)
        for mv in f["mask_visib"]:
            if mv is not None:
                m |= mv
        if m.sum() >= MIN_PIXELS:
            objs.append(frame_stats(f["rgb"], m))
    return {"frame": summarise(whole), "objects": summarise(objs) if objs else None}


def views_stats(root: Path, frames: int) -> dict:
    """{'objects': summary} over up to ``frames`` views spread over the objects of ``root``."""
    folders = sorted(p for p in root.iterdir() if (p / "views.json").is_file())
    if not folders:
        sys.exit(f"benchmarks/colour_stats.py: no rendered-view folder (views.json) in {root}")
    per = max(1, frames // len(folders))
    stats = []
    for folder in folders:
        views = read_views_index(folder)["views"]
        for i in _spread(len(views), per):
            r = read_view(folder / views[i]["file"])
            if r["mask"].sum() >= MIN_PIXELS:
                stats.append(frame_stats(r["rgb"], r["mask"]))
    return {"frame": None, "objects": summarise(stats)}


def _view_pixels(folder: Path, rng, per_view: int = 400):
    """Object pixels of one object's views: colour (N, 3) [0, 1], model point (N, 3) mm, unit
    viewpoint direction (N, 3) in the model frame."""
    C, X, D = [], [], []
    for v in read_views_index(folder)["views"]:
        r = read_view(folder / v["file"])
        ys, xs = np.nonzero(r["mask"])
        s = rng.choice(len(ys), min(len(ys), per_view), replace=False)
        R, t = np.asarray(v["R"], float).reshape(3, 3), np.asarray(v["t"], float)
        d = -R.T @ t
        C.append(r["rgb"][ys[s], xs[s], :3])
        X.append(r["xyz"][ys[s], xs[s]])
        D.append(np.repeat((d / np.linalg.norm(d))[None], len(s), 0))
    return np.concatenate(C), np.concatenate(X), np.concatenate(D)


def surface_pairs(root: Path, views: Path, frames: int) -> str:
    """The ``--pairs`` report for one dataset (see the module docstring)."""
    from scipy.spatial import cKDTree

    from gen.formats.bopwrite import read_xyz

    rng = np.random.default_rng(0)
    items = _frames(root)
    pick = _spread(len(items), frames)
    per: dict = {}
    for i in pick:
        s, im = items[i]
        f = BopScene(s).frame(im)
        xyz, inst = read_xyz(s / "xyz" / f"{im:06d}.exr")
        for j, e in enumerate(f["gt"]):
            ys, xs = np.nonzero((inst == j + 1) & np.isfinite(xyz).all(2))
            if len(ys) < MIN_PIXELS:
                continue
            sel = rng.choice(len(ys), min(len(ys), 300), replace=False)
            d = -e["R"].T @ e["t"]
            o = per.setdefault(e["obj_id"], [[], [], []])
            o[0].append(f["rgb"][ys[sel], xs[sel]].astype(np.float32) / 255)
            o[1].append(xyz[ys[sel], xs[sel]])
            o[2].append(np.repeat((d / np.linalg.norm(d))[None], len(sel), 0))
    lines, A, B = [], [], []
    for oid, (C, X, D) in sorted(per.items()):
        folder = views / f"obj_{oid:06d}"
        if not (folder / "views.json").is_file():
            continue
        C, X, D = map(np.concatenate, (C, X, D))
        vc, vx, vd = _view_pixels(folder, rng)
        dist, nn = cKDTree(vx).query(X, k=16, distance_upper_bound=3.0)
        best = np.full(len(X), -1)
        for k in range(nn.shape[1]):
            ok = np.isfinite(dist[:, k]) & (best < 0)
            n = np.where(ok, nn[:, k], 0)
            ok &= (vd[n] * D).sum(1) > np.cos(np.radians(20.0))
            best[ok] = n[ok]
        m = best >= 0
        A.append(C[m])
        B.append(vc[best[m]])
        lines.append(f"  obj {oid:3d}: {int(m.sum()):6d} pairs; mean RGB {np.round(C[m].mean(0), 3)} here, "
                     f"{np.round(vc[best[m]].mean(0), 3)} in the views (ratio {np.round(C[m].mean(0) / vc[best[m]].mean(0), 2)})")
    if not A:
        return f"  no pairs: {root} has no xyz/ or no views of its objects in {views}"
    a, b = np.concatenate(A), np.concatenate(B)
    fit = [np.linalg.lstsq(np.c_[b[:, c], np.ones(len(b))], a[:, c], rcond=None)[0] for c in range(3)]
    lines.append("  fit here = a * view + b: " + ", ".join(f"{'RGB'[c]} a {fit[c][0]:.3f} b {fit[c][1]:.3f}" for c in range(3))
                 + f"; mean ratio {np.round(a.mean(0) / b.mean(0), 3)}, std ratio {np.round(a.std(0) / b.std(0), 3)}")
    return "\n".join(lines)


def table(results: dict, region: str) -> str:
    rows = [f"{'region ' + region:24s}" + "".join(f"{k:>20s}" for k in KEYS)]
    for name, res in results.items():
        s = res[region]
        if s is None:
            continue
        cells = "".join(f"{s[k][1]:>8.3f} [{s[k][0]:.2f},{s[k][2]:.2f}]" if np.isfinite(s[k][1]) else f"{'-':>20s}"
                        for k in KEYS)
        rows.append(f"{name + ' (' + str(s['frames']) + ')':24s}" + cells)
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", action="append", default=[], metavar="NAME=DATASET",
                    help="a named BOP dataset or scene to measure (repeatable)")
    ap.add_argument("--views", help="folder of rendered view folders (obj_*/views.json)")
    ap.add_argument("--frames", type=int, default=40, help="frames (views) per set, evenly spread")
    ap.add_argument("--json", help="also write the figures here")
    ap.add_argument("--picture", help="write a PNG of 4 frames per set, one row per set")
    ap.add_argument("--pairs", action="store_true", help="compare the views' colour with each set's at the same surface points")
    a = ap.parse_args(argv)
    if not a.set and not a.views:
        ap.error("give at least one --set NAME=DATASET or --views DIR")
    if a.pairs and not a.views:
        ap.error("--pairs needs --views DIR (the rendered views to pair with)")
    t0 = time.time()
    sets: dict = {}
    for spec in a.set:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            ap.error(f"--set {spec!r}: expected NAME=DATASET, e.g. real=out/data/lmo_real_train")
        if not Path(path).exists():
            ap.error(f"--set {spec!r}: {path} does not exist")
        sets[name] = Path(path)
    results = {name: dataset_stats(root, a.frames) for name, root in sets.items()}
    if a.views:
        results["views"] = views_stats(Path(a.views), a.frames)
    print(f"machine: {describe()}; {time.time() - t0:.0f} s")
    print("statistics (median over frames [10th, 90th percentile]):")
    for k in KEYS:
        print(f"  {k:11s} {DESCRIPTIONS[k]}")
    for region in ("frame", "objects"):
        print()
        print(table(results, region))
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    if a.pairs:
        for name, root in sets.items():
            print(f"\nsurface pairs, {name} against the views:")
            print(surface_pairs(root, Path(a.views), a.frames))
    if a.picture:
        print(f"picture: {picture(sets, Path(a.picture))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
