"""Drawing for the pictures a person reads: outlines with a dark edge, text in boxes, labels placed
apart from each other, a legend strip, crops scaled to a tile.

Conventions: images (H, W, 3) uint8, drawn on in place where a function says so; masks (H, W)
bool; boxes (x0, y0, x1, y1) int pixels, x1 and y1 exclusive; colours (3,) uint8-valued RGB. Text
uses PIL's built-in scalable font, so no font file has to be installed.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

TEXT_PX = 13      # font size of labels and captions, pixels
PAD = 2           # pixels between a label's text and its box's edge
DARK = (0, 0, 0)  # the edge drawn around outlines and the text colour on a coloured box


@lru_cache(maxsize=8)
def font(size: int = TEXT_PX):
    """PIL's built-in scalable font at ``size`` pixels (Pillow >= 10.1), made once per size."""
    from PIL import ImageFont
    return ImageFont.load_default(size=size)


def text_size(text: str, size: int = TEXT_PX) -> tuple[int, int]:
    """(width, height) pixels of ``text``'s box (the text and :data:`PAD` around it)."""
    x0, y0, x1, y1 = font(size).getbbox(text)
    return int(x1) + 2 * PAD, int(max(y1, size)) + 2 * PAD


def outline(mask: np.ndarray, width: int = 2) -> np.ndarray:
    """(H, W) bool: the mask's boundary pixels, ``width`` px wide, inside the mask."""
    m = np.asarray(mask, bool)
    inner = m.copy()
    for a in range(1, width + 1):
        inner[a:] &= m[:-a]
        inner[:-a] &= m[a:]
        inner[:, a:] &= m[:, :-a]
        inner[:, :-a] &= m[:, a:]
    return m & ~inner


def grow(mask: np.ndarray, px: int = 1) -> np.ndarray:
    """(H, W) bool: ``mask`` dilated by ``px`` pixels (a square neighbourhood)."""
    m = np.asarray(mask, bool)
    out = m.copy()
    for a in range(1, px + 1):
        out[a:] |= m[:-a]
        out[:-a] |= m[a:]
        out[:, a:] |= m[:, :-a]
        out[:, :-a] |= m[:, a:]
    return out


def draw_outline(img: np.ndarray, mask: np.ndarray, col, width: int = 2) -> np.ndarray:
    """Draw ``mask``'s outline (``width`` px) in ``col`` on ``img`` in place, with a 1 px dark edge
    on both sides so that it reads on light and dark backgrounds alike. Returns ``img``."""
    line = outline(mask, width)
    if line.any():
        img[grow(line, 1)] = DARK
        img[line] = col
    return img


def box_of(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """The bounding box of the mask's pixels, None for an empty mask."""
    ys, xs = np.nonzero(mask)
    if not len(ys):
        return None
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def _hits(rects: np.ndarray, others) -> np.ndarray:
    """(n,) bool: which of the boxes ``rects`` (n, 4) overlap any of ``others`` (boxes)."""
    if not len(others):
        return np.zeros(len(rects), bool)
    o = np.asarray(others, np.int64)[None]
    r = rects[:, None]
    return ((np.minimum(r[..., 2], o[..., 2]) > np.maximum(r[..., 0], o[..., 0]))
            & (np.minimum(r[..., 3], o[..., 3]) > np.maximum(r[..., 1], o[..., 1]))).any(1)


def _covered(rects: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """(n,) int: the pixels of ``mask`` (H, W) bool under each of the boxes ``rects`` (n, 4) (a
    summed-area table: one lookup per box); zeros without a mask."""
    if mask is None:
        return np.zeros(len(rects), np.int64)
    sat = np.zeros((mask.shape[0] + 1, mask.shape[1] + 1), np.int64)
    sat[1:, 1:] = np.cumsum(np.cumsum(mask, 0), 1)
    x0, y0, x1, y1 = (np.clip(rects[:, k], 0, mask.shape[1 - k % 2]) for k in range(4))
    return sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0]


def place_labels(sizes, boxes, shape: tuple[int, int], masks=None) -> list[tuple[int, int, int, int]]:
    """A box for each label, inside the image, none overlapping another, each as near its object as
    the others allow. sizes: (w, h) per label; boxes: the object box each label belongs to (None:
    no object, placed top left); shape (H, W); masks: (H, W) bool, the pixels labels should leave
    visible (the objects), or None. The places tried: centred above the object, below it, left and
    right of it, above and below each label placed before, and every place on a grid of a quarter
    of a label's width by 2 px. Of those overlapping no placed label wins the one covering least
    of ``masks`` (counted in twentieths of the label's area), then the one whose centre is nearest
    that of the place centred above the object, then the first tried. Labels are placed in the
    order given (put the most important first); only when the image has no free place left does a
    label overlap another."""
    h, w = shape
    placed: list[tuple[int, int, int, int]] = []
    for (lw, lh), b in zip(sizes, boxes):
        b = b or (0, 0, 0, 0)
        x0, y0, x1, y1 = b
        near = [((x0 + x1 - lw) // 2, y0 - lh - 1), ((x0 + x1 - lw) // 2, y1 + 1), (x0 - lw - 1, y0), (x1 + 1, y0)]
        near += [xy for p in placed for xy in ((p[0], p[1] - lh - 1), (p[0], p[3] + 1))]   # stacked on another
        gy, gx = np.mgrid[0: max(h - lh, 0) + 1: 2, 0: max(w - lw, 0) + 1: max(lw // 4, 1)]
        xy = np.concatenate([np.array(near, np.int64), np.stack([gx.ravel(), gy.ravel()], 1)])
        xy = np.stack([np.clip(xy[:, 0], 0, max(w - lw, 0)), np.clip(xy[:, 1], 0, max(h - lh, 0))], 1)
        rects = np.concatenate([xy, xy + [lw, lh]], 1)
        free = np.flatnonzero(~_hits(rects, placed))
        if not len(free):
            placed.append(tuple(int(v) for v in rects[0]))
            continue
        r = rects[free]
        # the distance of the label's centre from where it would best be: centred just above the object
        gap = np.hypot((r[:, 0] + r[:, 2]) / 2 - (x0 + x1) / 2, (r[:, 1] + r[:, 3]) / 2 - (y0 - lh / 2 - 1))
        cover = _covered(r, masks) // max(lw * lh // 20, 1)      # in twentieths of a label: a corner's pixels are none
        best = np.lexsort((np.arange(len(r)), gap, cover))[0]    # least covered, then nearest, then first
        placed.append(tuple(int(v) for v in r[best]))
    return placed


def draw_text(img: np.ndarray, text: str, xy, fg, bg=None, size: int = TEXT_PX) -> tuple[int, int, int, int]:
    """Write ``text`` on ``img`` in place with its top left at ``xy``, on a filled ``bg`` box when
    given. Returns the box (x0, y0, x1, y1)."""
    from PIL import Image, ImageDraw

    w, h = text_size(text, size)
    x, y = int(xy[0]), int(xy[1])
    im = Image.fromarray(img)
    d = ImageDraw.Draw(im)
    if bg is not None:
        d.rectangle((x, y, x + w - 1, y + h - 1), fill=tuple(int(c) for c in bg))
    d.text((x + PAD, y + PAD), text, fill=tuple(int(c) for c in fg), font=font(size))
    img[...] = np.asarray(im)
    return x, y, x + w, y + h


def draw_line(img: np.ndarray, a, b, col, width: int = 1) -> np.ndarray:
    """A straight line from ``a`` to ``b`` (x, y) on ``img`` in place. Returns ``img``."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    ImageDraw.Draw(im).line([tuple(map(int, a)), tuple(map(int, b))], fill=tuple(int(c) for c in col), width=width)
    img[...] = np.asarray(im)
    return img


def leader(label, mask: np.ndarray) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """The segment from a label's box (x0, y0, x1, y1) to the nearest pixel of its object's
    ``mask`` (H, W) bool, from the box's point nearest that pixel; None when the label touches the
    object or the mask is empty (no line needed)."""
    ys, xs = np.nonzero(outline(mask, 1))
    if not len(ys):
        return None
    cx, cy = np.clip(xs, label[0], label[2] - 1), np.clip(ys, label[1], label[3] - 1)
    i = int(np.argmin((xs - cx) ** 2 + (ys - cy) ** 2))
    if abs(int(xs[i]) - int(cx[i])) + abs(int(ys[i]) - int(cy[i])) <= 2:
        return None
    return (int(cx[i]), int(cy[i])), (int(xs[i]), int(ys[i]))


def legend(width: int, items, note: str = "", size: int = TEXT_PX, background=(32, 32, 32)) -> np.ndarray:
    """(h, width, 3) uint8: a strip with, per item (colour, text, dashed), a swatch of the line
    (solid, or dashed on the dark edge) and its meaning, then ``note`` in grey; an item that does
    not fit on the line goes on the next one."""
    lh = text_size("Ag", size)[1] + 4
    parts = [(col, text, dashed) for col, text, dashed in items] + ([(None, note, False)] if note else [])
    spots, x, y = [], 6, 0
    for col, text, _ in parts:
        need = (30 if col is not None else 0) + text_size(text, size)[0]
        if x > 6 and x + need > width:
            x, y = 6, y + lh
        spots.append((x, y))
        x += need + 12
    img = np.empty((y + lh + 2, width, 3), np.uint8)
    img[:] = background
    for (col, text, dashed), (x, y) in zip(parts, spots):
        if col is None:
            draw_text(img, text, (x, y + 2), (170, 170, 170), size=size)
            continue
        c = y + 2 + lh // 2
        img[c - 3: c + 3, x: x + 24] = DARK
        for a in range(x, x + 24, 8 if dashed else 24):
            img[c - 2: c + 2, a: a + (4 if dashed else 24)] = col
        draw_text(img, text, (x + 30, y + 2), (235, 235, 235), size=size)
    return img


def square_around(box, margin: float = 0.25, least: int = 32) -> tuple[int, int, int, int]:
    """A square box around ``box``, ``margin`` of its longer side added on every side, at least
    ``least`` px wide; it may reach past the image (:func:`crop` pads)."""
    x0, y0, x1, y1 = box
    side = max(int(round(max(x1 - x0, y1 - y0) * (1 + 2 * margin))), least)
    cx, cy = (x0 + x1) // 2, (y0 + y1) // 2
    return cx - side // 2, cy - side // 2, cx - side // 2 + side, cy - side // 2 + side


def crop(img: np.ndarray, box, side: int) -> np.ndarray:
    """``img`` (H, W, 3) uint8 or (H, W) bool cut to ``box`` (zeros past the image) and scaled to
    (side, side): bilinear for colour, nearest for masks."""
    from PIL import Image

    x0, y0, x1, y1 = box
    h, w = img.shape[:2]
    out = np.zeros((y1 - y0, x1 - x0) + img.shape[2:], img.dtype)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0: sy1 - y0, sx0 - x0: sx1 - x0] = img[sy0:sy1, sx0:sx1]
    if out.dtype == bool:
        im = Image.fromarray(out.astype(np.uint8) * 255).resize((side, side), Image.NEAREST)
        return np.asarray(im) > 127
    return np.asarray(Image.fromarray(out).resize((side, side), Image.BILINEAR))
