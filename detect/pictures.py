"""Pictures of one detection run, like the paper's figures (PNG, written atomically).

For a frame, into a folder: ``samples.png`` (the grid samples on the RGB; skipped ones, without
depth or patch, in red, those on the dominant plane in blue), ``votes.png`` (every vote's
projected centroid, coloured by weight, dark to bright), ``filtered.png`` (the filtered vote map
of the strongest object, with its modes), ``detections.png`` (:func:`detections_picture`: the
frame with each detection outlined and labelled with its number, name and score, the ground
truth, where the dataset has it, outlined dashed in another colour, a legend below, and beside
the frame one zoomed crop per detection with its pose error) and ``segmentation.png`` (per pixel
the best detection whose silhouette covers it, in its object's colour); ``patches.png`` shows,
for the sample nearest the best detection's centre, the scene patch beside its k retrieved
synthetic patches.

Conventions: images (H, W, 3) uint8; K (3, 3) pixels.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from gen.rotations import angle_deg

from . import drawing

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


def frame_pictures(folder, rgb, depth, K, info: dict, found: list, det, gt=None) -> Path:
    """Write the pictures of one frame into ``folder`` (module docstring); returns it. gt: the
    frame's ground truth ([{'obj_id', 'R' (3, 3), 't' (3,) mm}], a BOP scene_gt.json entry) or None
    where it is not known."""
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
    seg = np.zeros_like(rgb)
    for d in found:
        seg[d.mask & (seg.sum(2) == 0)] = colour(d.obj_id)
    models = getattr(det, "models", {})
    save_png(folder / "detections.png", detections_picture(rgb, K, found, getattr(det, "names", {}), gt, models).image)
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
    hits = det.codebook.search(f, det.conf["k"], objects=[detection.obj_id], distinct=det.conf["distinct"])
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


ESTIMATE = np.array([255, 150, 30], np.uint8)      # the detections' outlines and labels (orange)
TRUTH = np.array([40, 200, 255], np.uint8)         # the ground truth's outlines, dashed (sky blue)
BACKGROUND = (32, 32, 32)                          # the canvas around the frame and the crops
TILE = 180                                         # pixels: a crop's side in the panel
GAP = 6                                            # pixels between the panel's tiles


class DetectionsPicture(NamedTuple):
    """:func:`detections_picture`'s result. image (H', W', 3) uint8; labels: the box (x0, y0, x1,
    y1) px of each label on the frame, detections first, then the missed ground truth instances;
    tiles: the box of each detection's crop in the panel, in the order of the detections."""
    image: np.ndarray
    labels: list
    tiles: list


def _name(names: dict, oid: int) -> str:
    return str(names.get(int(oid), f"object {int(oid)}"))


def match_truth(found: list, gt) -> list:
    """For each detection (in order) the index into ``gt`` of the ground truth instance of its
    object nearest its translation that no earlier detection took, or None (none left, or ``gt``
    None)."""
    taken, out = set(), []
    for d in found:
        cand = [j for j, g in enumerate(gt or ()) if int(g["obj_id"]) == int(d.obj_id) and j not in taken]
        dist = [float(np.linalg.norm(np.asarray(gt[j]["t"], np.float64).reshape(3) - d.t)) for j in cand]
        j = cand[int(np.argmin(dist))] if cand else None
        if j is not None:
            taken.add(j)
        out.append(j)
    return out


def _dashed(line: np.ndarray, period: int = 8) -> np.ndarray:
    yy, xx = np.indices(line.shape)
    return line & (((xx + yy) // (period // 2)) % 2 == 0)


def _truth_masks(gt, models, K, shape) -> list:
    """The silhouette (H, W) bool of each ground truth instance, None for an object without a model."""
    from gen.raster import silhouettes

    have = [j for j, g in enumerate(gt or ()) if int(g["obj_id"]) in models]
    masks = [None] * len(gt or ())
    if have:
        ms = [models[int(gt[j]["obj_id"])] for j in have]
        sil = silhouettes([(m.vertices, m.faces) for m in ms], [np.asarray(gt[j]["R"]) for j in have],
                          [np.asarray(gt[j]["t"], np.float64).reshape(3) for j in have], K, shape)
        for j, s in zip(have, sil):
            masks[j] = s
    return masks


def _draw_pair(img, est, truth, width: int = 2):
    """Outlines on ``img`` in place: the estimate's solid, the ground truth's dashed over it (where
    they coincide both show), each with a dark edge."""
    lines = [None if m is None else drawing.outline(m, width) for m in (est, truth)]
    if lines[1] is not None:
        img[drawing.grow(lines[1], 1)] = drawing.DARK
    if est is not None:
        drawing.draw_outline(img, est, ESTIMATE, width)
    if lines[1] is not None:
        img[_dashed(lines[1])] = TRUTH


def pose_notes(found: list, gt, match: list) -> list[str]:
    """Per detection what its crop says of its pose: ``t X mm, R Y°`` (translation and rotation
    error) against its ground truth instance (``match``: :func:`match_truth`), else why there is
    none: the ground truth not known, its object's instances matched to better detections
    (``ground truth matched to #k``), or no instance of its object in the frame."""
    out = []
    for d, j in zip(found, match):
        if j is not None:
            out.append(f"t {np.linalg.norm(np.asarray(gt[j]['t'], np.float64).reshape(3) - d.t):.1f} mm, "
                       f"R {float(angle_deg(d.R, gt[j]['R'])):.1f}°")
        elif gt is None:
            out.append("ground truth not known")
        else:
            owner = [n for n, (e, i) in enumerate(zip(found, match), 1)
                     if i is not None and int(gt[i]["obj_id"]) == int(d.obj_id)]
            out.append(f"ground truth matched to #{owner[0]}" if owner else "not in the ground truth")
    return out


def _tile(rgb, d, k: int, names: dict, truth_mask, note: str) -> np.ndarray:
    """(TILE + caption, TILE, 3) uint8: detection ``d`` (number ``k``) cut from the frame around its
    and its ground truth's silhouettes, both outlined, with its name, id, score and ``note``."""
    boxes = [b for b in (drawing.box_of(d.mask), None if truth_mask is None else drawing.box_of(truth_mask)) if b]
    if boxes:
        box = drawing.square_around((min(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes),
                                     max(b[3] for b in boxes)))
    else:
        box = (0, 0, max(rgb.shape[:2]), max(rgb.shape[:2]))
    img = drawing.crop(rgb, box, TILE).copy()
    truth_crop = None if truth_mask is None else drawing.crop(truth_mask, box, TILE)
    _draw_pair(img, drawing.crop(d.mask, box, TILE), truth_crop)
    lines = [f"#{k} {_name(names, d.obj_id)} (id {d.obj_id})", f"score {d.score:.2f}", note]
    lh = drawing.text_size("Ag")[1]
    cap = np.empty((len(lines) * lh + 4, TILE, 3), np.uint8)
    cap[:] = BACKGROUND
    cap[:2] = ESTIMATE
    for n, text in enumerate(lines):
        drawing.draw_text(cap, text, (0, 3 + n * lh), (235, 235, 235))
    return np.concatenate([img, cap], 0)


def detections_picture(rgb, K, found: list, names: dict | None = None, gt=None, models=None) -> DetectionsPicture:
    """The frame with each detection's silhouette outlined (solid, :data:`ESTIMATE`) and labelled
    ``#k name score``, each ground truth instance's outlined (dashed, :data:`TRUTH`; those no
    detection matched labelled ``not found``), the labels placed apart, a legend below, and to the
    right one crop per detection (:func:`_tile`). rgb (H, W, 3) uint8; K (3, 3) px; found:
    detections (obj_id, R, t mm, score, mask (H, W) bool), best first; names {obj_id: name} (an
    object without one is ``object <id>``); gt: [{'obj_id', 'R', 't' mm}] or None (not known);
    models {obj_id: mesh with vertices (V, 3) mm, faces (F, 3)}: the ground truth of an object
    without one is not drawn."""
    names, models = dict(names or {}), dict(models or {})
    h, w = rgb.shape[:2]
    truth = _truth_masks(gt, models, K, (h, w))
    match = match_truth(found, gt)
    frame = rgb.copy()
    for j, m in enumerate(truth):
        if m is not None and j not in match:
            _draw_pair(frame, None, m)
    for d, j in zip(found, match):
        _draw_pair(frame, d.mask, None if j is None else truth[j])
    missed = [j for j, m in enumerate(truth) if m is not None and j not in match]
    texts = [f"#{k} {_name(names, d.obj_id)} {d.score:.2f}" for k, d in enumerate(found, 1)]
    texts += [f"not found: {_name(names, gt[j]['obj_id'])}" for j in missed]
    boxes = [drawing.box_of(d.mask) for d in found] + [drawing.box_of(truth[j]) for j in missed]
    objects = np.zeros((h, w), bool)
    for m in [d.mask for d in found] + [m for m in truth if m is not None]:
        objects |= m
    labels = drawing.place_labels([drawing.text_size(t) for t in texts], boxes, (h, w), objects)
    segs = [drawing.leader(lab, m) for lab, m in zip(labels, [d.mask for d in found] + [truth[j] for j in missed])]
    for n, seg in enumerate(segs):            # every line first: no line crosses a label
        if seg is not None:
            drawing.draw_line(frame, *seg, drawing.DARK, 3)
            drawing.draw_line(frame, *seg, ESTIMATE if n < len(found) else TRUTH, 1)
    for n, (text, lab) in enumerate(zip(texts, labels)):
        drawing.draw_text(frame, text, lab[:2], drawing.DARK, ESTIMATE if n < len(found) else TRUTH)
    items = [(ESTIMATE, "estimate: #number name score (crops at the right)" if found else "estimate", False)]
    if gt is not None:
        items.append((TRUTH, "ground truth", True))
    note = "" if found else "no detections"
    if gt is None:
        note = (note + "; " if note else "") + "ground truth not known"
    left = np.concatenate([frame, drawing.legend(w, items, note)], 0)
    tiles = [_tile(rgb, d, k, names, None if j is None else truth[j], txt)
             for k, (d, j, txt) in enumerate(zip(found, match, pose_notes(found, gt, match)), 1)]
    if not tiles:
        return DetectionsPicture(left, labels, [])
    th = tiles[0].shape[0]
    rows = min(max(1, (left.shape[0] - GAP) // (th + GAP)), len(tiles))   # as many as the frame's height holds
    cols = -(-len(tiles) // rows)
    rows = -(-len(tiles) // cols)
    canvas = np.empty((max(left.shape[0], rows * (th + GAP) + GAP), w + cols * (TILE + GAP) + GAP, 3), np.uint8)
    canvas[:] = BACKGROUND
    canvas[: left.shape[0], :w] = left
    boxes = []
    for n, t in enumerate(tiles):            # read left to right, then down
        x, y = w + GAP + (n % cols) * (TILE + GAP), GAP + (n // cols) * (th + GAP)
        canvas[y: y + th, x: x + TILE] = t
        boxes.append((x, y, x + TILE, y + th))
    return DetectionsPicture(canvas, labels, boxes)
