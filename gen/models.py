"""Model preparation on the host: load, check units, repair, describe (BOP models_info).

Reads PLY, OBJ, STL, OFF, GLB/GLTF with trimesh; vertex colours are kept,
textures are baked to vertex colours (after subdividing the mesh so that the
colour keeps the texture's detail). Output is a prepared ``.npz`` that the
Blender renderer reads directly (``vertices`` (N, 3) float32 mm, ``faces``
(M, 3) int32, ``colors`` (N, 3) float32 sRGB in [0, 1], ``units`` 'mm').

Units: millimetres on disk. The file's units are detected from the extent
(:func:`gen.conventions.detect_units`) unless given, and the decision is reported.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .conventions import detect_units, unit_scale
from .errors import ModelError
from .formats.fileio import atomic_write_bytes
from .formats.bop import models_info_entry
from .formats.ply import write_ply

FORMATS = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")


@dataclass
class Model:
    """A triangle mesh in millimetres.

    vertices: (N, 3) float64, mm, model frame. faces: (M, 3) int64.
    colors: (N, 3) float32 sRGB in [0, 1], or None (render grey).
    """
    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None
    source: str = ""
    units_in_file: str = "mm"
    report: list[str] = field(default_factory=list)


def load_model(path, units: str = "auto", bake_max_edge_mm: float | None = None) -> Model:
    """Load a mesh file and convert it to millimetres.

    units: 'auto' (from the extent), 'mm', 'cm' or 'm'. Textured meshes are
    subdivided until no edge is longer than ``bake_max_edge_mm`` (default: 1/100
    of the bounding-box diagonal, capped at 2 M faces) and the texture is sampled
    at the vertices. Raises ModelError for a missing, unreadable or unrenderable file.
    """
    import trimesh

    path = Path(path)
    if not path.exists():
        raise ModelError(f"{path}: model file not found")
    if path.suffix.lower() not in FORMATS:
        raise ModelError(f"{path}: unknown model format {path.suffix!r}; expected one of {', '.join(FORMATS)}")
    if path.suffix.lower() == ".ply":  # trimesh reads bad counts, indices and colours without a word
        from .formats.ply import read_ply
        read_ply(path)
    try:
        loaded = trimesh.load(str(path), process=False, force="mesh")
    except Exception as exc:  # trimesh raises many kinds
        raise ModelError(f"{path}: cannot be read as a mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ModelError(f"{path}: the file holds no triangle faces; nothing to render")
    mesh = loaded
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces)
    if f.min() < 0 or f.max() >= len(v):
        raise ModelError(f"{path}: face indices outside 0..{len(v) - 1} (the file has {len(v)} vertices); "
                         f"export the model again")
    bad = ~np.isfinite(v).all(1)
    if bad.any():
        raise ModelError(f"{path}: {int(bad.sum())} of {len(v)} vertices are NaN or infinite")
    try:
        decided = detect_units(v, str(path)) if units == "auto" else units
        scale = unit_scale(decided)
    except ValueError as exc:
        raise ModelError(str(exc)) from exc
    report = [f"units: file is in {decided}" + (" (detected from the extent)" if units == "auto" else " (given)")
              + ("" if scale == 1 else f"; scaled by {scale:g} to mm")]
    colors = None
    kind = getattr(mesh.visual, "kind", None)
    if kind == "texture" and getattr(mesh.visual, "uv", None) is not None and mesh.visual.material is not None:
        _check_texture(path, mesh.visual.material)
        mesh, colors, msg = _bake_texture(mesh, scale, bake_max_edge_mm)
        report.append(msg)
    elif kind == "vertex":
        colors = np.asarray(mesh.visual.vertex_colors, np.float32)[:, :3] / 255.0
        report.append("colour: per-vertex")
    elif kind == "face":
        fc = np.asarray(mesh.visual.face_colors, np.float32)[:, :3] / 255.0
        mesh = mesh.copy()
        mesh.unmerge_vertices()
        colors = np.repeat(fc, 3, axis=0)
        report.append("colour: per-face (vertices split so each face keeps its colour)")
    else:
        report.append("colour: none; the renderer will use a uniform grey")
    verts = np.asarray(mesh.vertices, np.float64) * scale
    return Model(verts, np.asarray(mesh.faces, np.int64), colors, str(path), decided, report)


def _check_texture(path: Path, material) -> None:
    """Refuse a material whose texture image trimesh could not load (a missing or unreadable file)."""
    image = getattr(material, "image", None)
    if image is None:
        image = getattr(material, "baseColorTexture", None)
    if image is not None:
        return
    names = []
    for mtl in path.parent.glob("*.mtl"):
        names += [ln.split(None, 1)[1].strip() for ln in mtl.read_text(errors="replace").splitlines()
                  if ln.strip().lower().startswith("map_kd") and len(ln.split(None, 1)) > 1]
    raise ModelError(f"{path}: the model has texture coordinates but its texture image "
                     f"{', '.join(repr(n) for n in names) or '(none named)'} is missing or unreadable; "
                     f"put the image beside the model (as its .mtl names it) or remove the texture reference")


def _bake_texture(mesh, scale: float, max_edge_mm):
    import trimesh

    diag = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0])) * scale
    max_edge = (max_edge_mm or diag / 100.0) / scale
    uv = np.asarray(mesh.visual.uv, np.float64)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    attrs = np.concatenate([v, uv], axis=1)
    n0 = len(f)
    while True:
        edges = np.linalg.norm(attrs[f[:, [1, 2, 0]], :3] - attrs[f, :3], axis=2).max()
        if edges <= max_edge or len(f) * 4 > 2_000_000:
            break
        attrs, f = subdivide_with_attrs(attrs, f)
    tm = trimesh.Trimesh(attrs[:, :3], f, process=False,
                         visual=trimesh.visual.TextureVisuals(uv=attrs[:, 3:], material=mesh.visual.material))
    cols = np.asarray(tm.visual.to_color().vertex_colors, np.float32)[:, :3] / 255.0
    return tm, cols, f"colour: texture baked to vertex colours ({n0} -> {len(f)} faces)"


def subdivide_with_attrs(attrs: np.ndarray, faces: np.ndarray):
    """4-way midpoint subdivision that interpolates every vertex attribute column."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(e, axis=0, return_inverse=True)
    mids = (attrs[uniq[:, 0]] + attrs[uniq[:, 1]]) / 2.0
    m = inv.reshape(3, -1).T + len(attrs)
    a, b, c = faces.T
    ab, bc, ca = m.T
    nf = np.concatenate([np.stack([a, ab, ca], 1), np.stack([b, bc, ab], 1),
                         np.stack([c, ca, bc], 1), np.stack([ab, bc, ca], 1)])
    return np.concatenate([attrs, mids]), nf


def repair(model: Model, merge_mm: float = 1e-3) -> Model:
    """Merge vertices closer than ``merge_mm``, drop degenerate and duplicate faces and
    unreferenced vertices, and orient faces coherently and outward (pymeshlab + trimesh).

    Returns a new Model whose ``report`` says what changed.
    """
    import pymeshlab as ml
    import trimesh

    name = model.source or "model"
    try:
        return _repair(model, merge_mm, ml, trimesh, name)
    except ml.PyMeshLabException as exc:
        msg = " ".join(str(exc).split())
        raise ModelError(f"{name}: --repair failed in pymeshlab ({msg}); the mesh may be degenerate: check it "
                         f"in a mesh editor, or prepare it without --repair") from None


def _repair(model: Model, merge_mm: float, ml, trimesh, name: str) -> Model:
    ms = ml.MeshSet()
    kw = {}
    if model.colors is not None:
        rgba = np.ones((len(model.vertices), 4))
        rgba[:, :3] = model.colors
        kw["v_color_matrix"] = rgba
    ms.add_mesh(ml.Mesh(vertex_matrix=model.vertices, face_matrix=model.faces.astype(np.int32), **kw))
    nv0, nf0 = len(model.vertices), len(model.faces)
    ms.meshing_merge_close_vertices(threshold=ml.PureValue(float(merge_mm)))
    nv1 = ms.current_mesh().vertex_number()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_duplicate_faces()
    nf1 = ms.current_mesh().face_number()
    if nf1 == 0:
        raise ModelError(f"{name}: --repair removed all {nf0} faces (every face is degenerate or a duplicate after "
                         f"merging vertices closer than {merge_mm:g} mm); check the model's units, or export it again")
    ms.meshing_remove_unreferenced_vertices()
    ms.meshing_re_orient_faces_coherently()
    m = ms.current_mesh()
    v = np.asarray(m.vertex_matrix(), np.float64)
    f = np.asarray(m.face_matrix(), np.int64)
    cols = np.asarray(m.vertex_color_matrix(), np.float32)[:, :3] if model.colors is not None else None
    tm = trimesh.Trimesh(v, f, process=False)
    flipped = False
    if tm.is_watertight and tm.volume < 0:
        f = f[:, ::-1].copy()
        flipped = True
    rep = list(model.report)
    rep.append(f"repair: merged {nv0 - nv1} vertices closer than {merge_mm:g} mm, removed {nf0 - nf1} "
               f"degenerate/duplicate faces, {nv1 - len(v)} unreferenced vertices; faces oriented coherently"
               + ("; flipped inside-out mesh" if flipped else ""))
    return Model(v, f, cols, model.source, model.units_in_file, rep)


def model_info(model: Model) -> dict:
    """BOP ``models_info.json`` entry: diameter (exact max vertex distance), min_x/y/z, size_x/y/z, mm
    (:func:`gen.formats.bop.models_info_entry`, the one place it is computed)."""
    return models_info_entry(model.vertices)


def save_prepared(model: Model, path) -> Path:
    """Write the renderer's ``.npz`` (atomically). Returns the path."""
    import io

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    arrays = {"vertices": model.vertices.astype(np.float32), "faces": model.faces.astype(np.int32),
              "units": np.array("mm"), "report": np.array(json.dumps(model.report))}
    if model.colors is not None:
        arrays["colors"] = model.colors.astype(np.float32)
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return path


def save_ply(model: Model, path) -> Path:
    """Write a binary little-endian PLY in mm with vertex colours (uchar), atomically."""
    write_ply(path, model.vertices, model.faces, model.colors)
    return Path(path)
