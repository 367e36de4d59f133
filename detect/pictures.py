"""Pictures of one detection run, like the paper's figures (PNG, written atomically).

For a frame, into a folder: ``samples.png`` (the grid samples on the RGB; skipped ones, without
depth or patch, in red, those on the dominant plane in blue), ``votes.png`` (every vote's projected centroid, coloured by weight, dark
to bright), ``filtered.png`` (the filtered vote map of the strongest object, with its modes),
``detections.png`` (each detection's silhouette outline in its object's colour, labelled with its
id and score) and ``segmentation.png`` (per pixel the detection whose silhouette covers it, from
the supporting votes' synthetic foreground: the union of the silhouette and the supporting
samples); ``patches.png`` shows, for the sample nearest the best detection's centre, the scene
patch beside its k retrieved synthetic patches.

Conventions: images (H, W, 3) uint8; K (3, 3) pixels.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

PALETTE = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180],
                    [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128],
                    [220, 190, 255], [170, 110, 40], [255, 250, 200], [128, 0, 0]], np.uint8)


def colour(obj_id: int) -> np.ndarray:
    return PALETTE[int(obj_id) % len(PALETTE)]


def _dots(img, uv, col, r: int = 1):
    h, w = img.shape[:2]
    uv = np.rint(np.asarray(uv)).astype(np.int64)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            u, v = uv[:, 0] + dx, uv[:, 1] + dy
            ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            img[v[ok], u[ok]] = col if np.ndim(col) == 1 else np.asarray(col)[ok]
    return img


def outline(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the mask's boundary pixels (2 px wide)."""
    m = mask.astype(bool)
    inner = m.copy()
    for a in (1, 2):
        inner[a:] &= m[:-a]
        inner[:-a] &= m[a:]
        inner[:, a:] &= m[:, :-a]
        inner[:, :-a] &= m[:, a:]
    return m & ~inner


def _label(img, text: str, xy, col):
    from PIL import Image, ImageDraw
    im = Image.fromarray(img)
    ImageDraw.Draw(im).text((int(xy[0]), int(xy[1])), text, fill=tuple(int(c) for c in col))
    img[...] = np.asarray(im)


def frame_pictures(folder, rgb, depth, K, info: dict, found: list, det) -> Path:
    """Write the pictures of one frame into ``folder`` (module docstring); returns it."""
    from gen.preview import save_png

    from gen.conventions import project

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    dim = (rgb.astype(np.float32) * 0.6).astype(np.uint8)
    img = _dots(dim.copy(), info["samples"], np.array([0, 255, 0], np.uint8))
    if len(info["skipped"]):
        img = _dots(img, info["skipped"], np.array([255, 0, 0], np.uint8))
    if len(info.get("on_plane", ())):
        img = _dots(img, info["on_plane"], np.array([60, 120, 255], np.uint8))
    save_png(folder / "samples.png", img)
    v = info["votes"]
    img = (dim * 0.5).astype(np.uint8)
    if len(v):
        uv = project(v.centroids, K)
        ok = np.isfinite(uv).all(1)
        w = v.weights[ok] / max(v.weights.max(), 1e-12)
        order = np.argsort(w)
        cols = (np.stack([0.4 + 0.6 * w, 0.2 + 0.8 * w ** 2, 0.2 + 0 * w], 1) * 255).astype(np.uint8)
        img = _dots(img, uv[ok][order], cols[order], r=1)
    save_png(folder / "votes.png", img)
    if info["grids"]:
        best = found[0].obj_id if found else max(info["grids"], key=lambda o: info["grids"][o].max())
        g = info["grids"][best]
        g = (255 * g / max(g.max(), 1e-12)).astype(np.uint8)
        cell = det.conf["filtering"]["cell"]
        big = np.kron(g, np.ones((cell, cell), np.uint8))[: rgb.shape[0], : rgb.shape[1]]
        img = np.stack([big, big, big], 2)
        for m in info["modes"]:
            if m.obj_id == best:
                img = _dots(img, project(m.centroid[None], K), colour(best), r=2)
        save_png(folder / "filtered.png", img)
    img = rgb.copy()
    seg = np.zeros_like(rgb)
    for d in found:
        col = colour(d.obj_id)
        img[outline(d.mask)] = col
        seg[d.mask & (seg.sum(2) == 0)] = col
        ys, xs = np.nonzero(d.mask)
        if len(ys):
            _label(img, f"{d.obj_id} ({d.score:.2f})", (xs.min(), max(ys.min() - 12, 0)), col)
    save_png(folder / "detections.png", img)
    save_png(folder / "segmentation.png", seg)
    if found and len(info["samples"]):
        patch_comparison(folder / "patches.png", rgb, depth, K, info, found[0], det)
    return folder


def patch_comparison(path, rgb, depth, K, info: dict, detection, det) -> Path:
    """The scene patch of the sample nearest ``detection``'s projected centre beside its k
    retrieved synthetic patches (cut again from the views they were built from: a views folder whose
    views.json is not the one the codebook recorded is not shown)."""
    from codebook.patches import extract_patches
    from codebook.picture import patch_tile
    from gen.formats.fileio import sha256_file
    from gen.formats.viewfile import read_view, read_views_index
    from gen.preview import save_png

    from gen.conventions import project

    c = project(np.asarray(detection.t, np.float64)[None], K)[0]
    s = info["samples"][np.argmin(np.linalg.norm(info["samples"] - c, axis=1))]
    metric = float(det.codebook.manifest["descriptor"]["patch"]["metric_size_mm"])
    p, _ = extract_patches(rgb, depth, K, s[None], metric)
    f = det.descriptor.encode(p, unit=True)
    hits = det.codebook.search(f, det.conf["k"], objects=[detection.obj_id])
    tiles = [patch_tile(p[0])]
    for e in hits.entry_ids[0]:
        if e < 0:
            continue
        rec = det.codebook.entry(int(e))
        obj = det.codebook.manifest["objects"][str(rec["obj_id"])]
        views = Path(obj["views"]) if obj.get("views") else None
        try:   # only the views the entries were cut from (views.json as at the build), never others
            if views is None or sha256_file(views / "views.json") != obj.get("views_sha256"):
                continue
            idx = read_views_index(views)
            vw = read_view(views / f"{rec['view_id']:06d}.exr")
        except (OSError, ValueError):
            continue
        rgb8 = np.rint(np.clip(vw["rgb"], 0, 1) * 255).astype(np.uint8)
        q, _ = extract_patches(rgb8, vw["depth"], np.asarray(idx["K"]), np.asarray([rec["pixel"]]), metric)
        if len(q):
            tiles.append(patch_tile(q[0]))
    sep = np.full((tiles[0].shape[0], 4, 3), 255, np.uint8)
    row = np.concatenate(sum([[t, sep] for t in tiles], [])[:-1], 1)
    return save_png(path, np.kron(row, np.ones((3, 3, 1), np.uint8)))
