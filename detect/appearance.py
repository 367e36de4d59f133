"""Appearance agreement of a hypothesis with the frame's colour, beside verification's depth and
normals: a detection on clutter of the right shape but another colour, or a pose turned so that
the model's colours fall on other colours of the frame, looks wrong in colour.

Where verification's check finds the scene *agreeing* with the rendered model (the pixels of its
silhouette the camera sees, occluders left out: :func:`detect.verification.check_many`), the
model's colour there (the rendered face's: :class:`ModelColours`) is compared with the frame's.
Three measures (``verification.appearance``; ``off``: not measured, depth and normals alone):

* ``hue`` (the default): the share, in [0, 1], of those pixels where both colours are grey
  (chroma, max - min of the sRGB channels, below :data:`GREY_CHROMA`: white, grey, black and dark
  pixels, whose hue is noise) or both coloured with hues within :data:`HUE_DEG` of each other.
  A surface's hue does not change with the brightness of the light on it, nor with its shading.
* ``colour``: the normalised cross-correlation, in [-1, 1], of the model's colour shaded as its
  views are lit (docs/views.md, "How the views are lit": albedo * (0.35 + 0.65 max(0, n . v)),
  v towards the camera, in linear light) and the frame's colour, per channel (each channel's mean
  taken out: a camera's per-channel gain and offset leave it unchanged), the channels' mean.
* ``edges``: the normalised cross-correlation, in [-1, 1], of the gradients of the two grey
  images (central differences at verification's ``stride``, where a pixel and its four
  neighbours all agree): edges of the texture that fall on edges of the frame.

On the semi-real train split ``hue`` told right detections from wrong ones best; under real light
the shading the other two compare is the room's, not the views' (benchmarks/report/failures.md,
"Appearance in verification").

NaN where it cannot tell: the model has no vertex colours, fewer than ``appearance_pixels``
pixels to compare (a hypothesis off the image or hidden), a frame without colour (its three
channels equal everywhere: a grey or black image), or for ``colour`` and ``edges`` no variation in
one of the two. A NaN never refuses.

Conventions: mm; scene camera (OpenCV); ``x_cam = R @ x_model + t``; rgb (H, W, 3) uint8 sRGB.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

AMBIENT, DIFFUSE = 0.35, 0.65    # the views' lighting (gen/blender: docs/views.md)
GREY_CHROMA = 0.12   # sRGB max - min below this: a grey (white, black, dark) pixel, its hue not compared
HUE_DEG = 30.0       # two coloured pixels agree when their hues are this close (degrees)
MEASURES = ("hue", "colour", "edges")
# verification alone measures no appearance; the detector's presets turn it on (detect.pipeline)
# appearance_weight w: a hypothesis's confidence is (1 - w) score + w appearance where the appearance
# is known (:func:`detect.verification.confidence`), so colour decides between poses depth cannot tell apart
DEFAULTS = {"appearance": "off", "min_appearance": 0.1, "appearance_pixels": 50, "appearance_weight": 0.0}


class ModelColours(NamedTuple):
    """An object's colours for the appearance check, one per face of the mesh verification renders
    (the decimated mesh of :class:`gen.surface.SurfaceModel`): srgb (F', 3) float32 in [0, 1]
    and linear (F', 3) float32 (light), the colour of the vertex of the full mesh nearest the
    face's centre (a face of the decimated mesh covers about one pixel at ``stride``, LineMOD's
    vertices lie ~2 mm apart); hue (F',) float32 degrees and chroma (F',) float32 of srgb
    (:func:`hue_chroma`)."""
    srgb: np.ndarray
    linear: np.ndarray
    hue: np.ndarray
    chroma: np.ndarray


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB values in [0, 1] (any shape) to linear light (the sRGB transfer function), float64."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] (any shape) to sRGB values in [0, 1], float64 (values clipped to [0, 1])."""
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def model_colours(vertices, colors, model) -> ModelColours | None:
    """The :class:`ModelColours` of ``model``'s decimated mesh (a :class:`gen.surface.SurfaceModel`)
    from a mesh's vertices (V, 3) mm and vertex colours (V, 3) sRGB in [0, 1] (as
    :func:`gen.viewplan.read_mesh` and :func:`gen.models.load_model` give them); None when
    ``colors`` is None (a mesh without colours: the check cannot judge it)."""
    if colors is None:
        return None
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, np.float64)
    c = np.asarray(colors, np.float64)
    if c.shape != v.shape:
        raise ValueError(f"vertex colours {c.shape} do not match the vertices {v.shape}: expected one RGB per vertex")
    centres = np.asarray(model.coarse_vertices, np.float64)[np.asarray(model.coarse_faces)].mean(1)
    _, nearest = cKDTree(v).query(centres)
    srgb = np.clip(c[nearest], 0.0, 1.0)
    hue, chroma = hue_chroma(srgb)
    return ModelColours(srgb.astype(np.float32), srgb_to_linear(srgb).astype(np.float32), hue.astype(np.float32),
                        chroma.astype(np.float32))


def load_colours(path, model) -> ModelColours | None:
    """:func:`model_colours` of ``model`` from a prepared ``model.npz`` or a mesh file (the one the
    detector verifies with: :func:`codebook.verify.object_mesh`); None when it has no vertex colours."""
    from pathlib import Path

    p = Path(path)
    if p.suffix == ".npz":
        from gen.viewplan import read_mesh
        m = read_mesh(p)
        return model_colours(m["vertices"], m["colors"], model)
    from gen.models import load_model
    m = load_model(p)
    return model_colours(m.vertices, m.colors, model)


def object_colours(codebook, oid: int, model) -> ModelColours | None:
    """:func:`load_colours` of object ``oid`` of a :class:`codebook.search.Codebook`, from the mesh
    its manifest records (:func:`codebook.verify.object_mesh`: InputError naming the object when
    it is not found), for ``model``, the object's :class:`gen.surface.SurfaceModel`."""
    from codebook.verify import object_mesh

    return load_colours(object_mesh(codebook.folder, codebook.manifest, int(oid)), model)


def shaded(linear: np.ndarray, normal: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(m, 3) float64 sRGB in [0, 1]: colours ``linear`` (m, 3) (light) lit as the views are, at
    points P (m, 3) mm with normals (m, 3) unit, camera frame."""
    view = -P / (np.linalg.norm(P, axis=1, keepdims=True) + 1e-12)
    light = AMBIENT + DIFFUSE * np.maximum(0.0, np.einsum("ni,ni->n", normal, view))
    return linear_to_srgb(linear * light[:, None])


def hue_chroma(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(hue (m,) degrees in (-180, 180], chroma (m,) in [0, 1]) of sRGB colours c (m, 3) in [0, 1]:
    chroma max - min of the channels, hue the angle in the chromaticity plane (red 0, green 120,
    blue -120)."""
    c = np.asarray(c, np.float64)
    a = c[:, 0] - 0.5 * (c[:, 1] + c[:, 2])
    b = (np.sqrt(3) / 2) * (c[:, 1] - c[:, 2])
    return np.degrees(np.arctan2(b, a)), c.max(1) - c.min(1)


def hue_agreement(ha: np.ndarray, ca: np.ndarray, seen: np.ndarray, group: np.ndarray, n: int, least: int
                  ) -> np.ndarray:
    """(n,) float64 in [0, 1] per ``group`` (m,) int in [0, n): the share of pixels whose model colour
    (hue ``ha`` (m,) degrees, chroma ``ca`` (m,): :func:`hue_chroma`) and frame colour ``seen``
    (m, 3) sRGB in [0, 1] are both grey or both coloured with hues within :data:`HUE_DEG`; NaN where
    a group has fewer than ``least`` pixels."""
    hb, cb = hue_chroma(seen)
    ga, gb = ca < GREY_CHROMA, cb < GREY_CHROMA
    near = np.abs((ha - hb + 180.0) % 360.0 - 180.0) <= HUE_DEG
    same = (ga & gb) | (~ga & ~gb & near)
    count = np.bincount(group, minlength=n)
    out = np.bincount(group, same.astype(np.float64), n) / np.maximum(count, 1)
    out[count < least] = np.nan
    return out


def _ncc(a: np.ndarray, b: np.ndarray, group: np.ndarray, n: int, centre: bool, least: int) -> np.ndarray:
    """(n,) float64 per ``group`` (m,) int in [0, n): the normalised cross-correlation of a and b
    (m, c) over the group's rows, each column's mean taken out first when ``centre``, the columns'
    mean when centred, their pooled one otherwise; NaN where a group has fewer than ``least`` rows
    or a column (pooled: all) without variation."""
    count = np.bincount(group, minlength=n).astype(np.float64)
    if centre:
        cnt = np.maximum(count, 1.0)[:, None]
        a = a - (np.stack([np.bincount(group, a[:, k], n) for k in range(a.shape[1])], 1) / cnt)[group]
        b = b - (np.stack([np.bincount(group, b[:, k], n) for k in range(b.shape[1])], 1) / cnt)[group]
    ab = np.stack([np.bincount(group, a[:, k] * b[:, k], n) for k in range(a.shape[1])], 1)
    aa = np.stack([np.bincount(group, a[:, k] ** 2, n) for k in range(a.shape[1])], 1)
    bb = np.stack([np.bincount(group, b[:, k] ** 2, n) for k in range(a.shape[1])], 1)
    if not centre:
        ab, aa, bb = ab.sum(1, keepdims=True), aa.sum(1, keepdims=True), bb.sum(1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        # a variance below (1/255)^2 per pixel is the quantisation of an 8-bit image: no variation
        tiny = (aa <= 1e-5 * count[:, None]) | (bb <= 1e-5 * count[:, None])
        r = np.where(tiny, np.nan, ab / np.sqrt(aa * bb))
    out = r.mean(1)
    out[count < least] = np.nan
    return out


def agreement(colours: list, frags, agree: np.ndarray, rgb, Ks: np.ndarray, shape: tuple[int, int], stride: int,
              conf: dict) -> np.ndarray:
    """(n,) float64 (``hue``: in [0, 1]; else in [-1, 1]) or NaN: the appearance agreement (module
    docstring) of n hypotheses (``colours``: n :class:`ModelColours` or None) from verification's
    fragments ``frags`` (:class:`gen.raster.Fragments` of the decimated meshes rendered with Ks
    (3, 3) at ``stride`` into images of ``shape`` (h, w)) and their ``agree`` (m,) bool; rgb
    (H, W, 3) uint8 the full frame. ``conf``: verification's (``appearance``,
    ``appearance_pixels``); all NaN when ``appearance`` is off."""
    n = len(colours)
    out = np.full(n, np.nan)
    measure = conf.get("appearance", DEFAULTS["appearance"])
    if n == 0 or rgb is None or measure not in MEASURES:
        return out
    rgb = np.asarray(rgb)
    if np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 1], rgb[..., 2]):
        return out            # a frame without colour: nothing to compare
    least = int(conf.get("appearance_pixels", DEFAULTS["appearance_pixels"]))
    hs, ws = shape
    s = int(stride)
    has = np.array([c is not None for c in colours])
    sel = np.flatnonzero(agree & has[frags.image])
    if len(sel) == 0:
        return out
    g, pix, face = frags.image[sel], frags.pixel[sel], frags.face[sel]
    vv, uu = pix // ws, pix % ws
    seen = rgb[s * vv, s * uu].astype(np.float64) / 255.0
    start = np.searchsorted(g, np.arange(n + 1))          # fragments come ordered by image
    if measure == "hue":
        ha, ca = np.empty(len(sel)), np.empty(len(sel))
        for i in np.flatnonzero(has):
            part = slice(start[i], start[i + 1])
            ha[part], ca[part] = colours[i].hue[face[part]], colours[i].chroma[face[part]]
        return hue_agreement(ha, ca, seen, g, n, least)
    z, nrm = frags.depth[sel], frags.normal[sel]
    P = np.stack([(uu - Ks[0, 2]) / Ks[0, 0] * z, (vv - Ks[1, 2]) / Ks[1, 1] * z, z], 1)
    lin = np.empty((len(sel), 3))
    for i in np.flatnonzero(has):
        part = slice(start[i], start[i + 1])
        lin[part] = colours[i].linear[face[part]]
    ren = shaded(lin, nrm, P)
    if measure == "colour":
        return _ncc(ren, seen, g, n, True, least)
    # edges: gradients of the grey images where a pixel and its 4 neighbours all agree
    grey_r = np.zeros((n, hs, ws))
    grey_f = np.zeros((n, hs, ws))
    on = np.zeros((n, hs, ws), bool)
    at = g * (hs * ws) + pix
    grey_r.reshape(-1)[at] = ren.mean(1)
    grey_f.reshape(-1)[at] = seen.mean(1)
    on.reshape(-1)[at] = True
    inner = (uu >= 1) & (uu < ws - 1) & (vv >= 1) & (vv < hs - 1)
    at, gi = at[inner], g[inner]
    flat = on.reshape(-1)
    ok = flat[at - 1] & flat[at + 1] & flat[at - ws] & flat[at + ws]
    at, gi = at[ok], gi[ok]
    fr, ff = grey_r.reshape(-1), grey_f.reshape(-1)
    gr = np.stack([fr[at + 1] - fr[at - 1], fr[at + ws] - fr[at - ws]], 1)
    gf = np.stack([ff[at + 1] - ff[at - 1], ff[at + ws] - ff[at - ws]], 1)
    return _ncc(gr, gf, gi, n, False, least)
