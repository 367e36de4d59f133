"""Pictures a person can check at a glance: view contact sheets and silhouette overlays (PIL)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .formats.fileio import atomic_write_bytes


def depth_to_grey(depth: np.ndarray) -> np.ndarray:
    """(H, W) float mm, 0 = invalid -> (H, W) uint8: near = bright, invalid = black."""
    out = np.zeros(depth.shape, np.uint8)
    m = depth > 0
    if m.any():
        lo, hi = depth[m].min(), depth[m].max()
        out[m] = (40 + 215 * (1 - (depth[m] - lo) / max(hi - lo, 1e-6))).astype(np.uint8)
    return out


def save_png(path, image: np.ndarray) -> Path:
    """Write an (H, W) or (H, W, 3) uint8 image as PNG atomically."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def contact_sheet(views_dir, path, n: int = 12, cell: int = 160) -> Path:
    """RGB above depth for ``n`` evenly spaced views of a views folder, cropped around the object."""
    from PIL import Image

    from .formats.viewfile import read_view, read_views_index

    views_dir = Path(views_dir)
    p = read_views_index(views_dir)
    ids = np.linspace(0, len(p["views"]) - 1, min(n, len(p["views"]))).astype(int)
    tiles = []
    for i in ids:
        d = read_view(views_dir / p["views"][i]["file"], crop=True)
        rgb = (np.clip(d["rgb"], 0, 1) * 255).astype(np.uint8)
        dep = np.repeat(depth_to_grey(d["depth"])[..., None], 3, 2)
        col = []
        for im in (rgb, dep):
            h, w = im.shape[:2]
            s = cell / max(h, w)
            img = Image.fromarray(im).resize((max(1, int(w * s)), max(1, int(h * s))), Image.NEAREST)
            canvas = Image.new("RGB", (cell, cell))
            canvas.paste(img, ((cell - img.width) // 2, (cell - img.height) // 2))
            col.append(np.asarray(canvas))
        tiles.append(np.concatenate(col, 0))
    return save_png(path, np.concatenate(tiles, 1))


def overlay(rgb: np.ndarray, mask: np.ndarray, box_a=None, box_b=None, color=(0, 255, 0)) -> np.ndarray:
    """Tint ``mask`` pixels on an (H, W, 3) uint8 image, outline its edge, and draw boxes
    (x, y, w, h): ``box_a`` in green (e.g. ground truth), ``box_b`` in magenta (e.g. ours)."""
    out = rgb.copy()
    m = mask.astype(bool)
    out[m] = (0.5 * out[m] + 0.5 * np.asarray(color)).astype(np.uint8)
    edge = m & ~(np.roll(m, 1, 0) & np.roll(m, -1, 0) & np.roll(m, 1, 1) & np.roll(m, -1, 1))
    out[edge] = color
    for box, c in ((box_a, (0, 255, 0)), (box_b, (255, 0, 255))):
        if box is None:
            continue
        x, y, w, h = [int(v) for v in box]
        H, W = m.shape
        x1, y1 = min(W - 1, x + w - 1), min(H - 1, y + h - 1)
        x, y = max(0, x), max(0, y)
        out[y, x:x1 + 1] = c
        out[y1, x:x1 + 1] = c
        out[y:y1 + 1, x] = c
        out[y:y1 + 1, x1] = c
    return out
