"""What the detector's verification knows of an object: an area-uniform sample of its surface (ICP),
its mesh subdivided to short edges (final silhouettes) and decimated (the per-hypothesis check);
:func:`fine_mesh` alone is what :mod:`gen.semireal` renders.

Conventions: mm, the model's own frame.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

MAX_EDGE_MM = 4.0  # the rendered mesh's longest edge: a triangle covers a few pixels at working distances
COARSE_FACES = 5000  # the mesh the per-hypothesis check renders (at ``stride``) is decimated to this


class SurfaceModel(NamedTuple):
    """What verification needs of a model. points (n, 3) float32 mm and normals (n, 3) float32 unit:
    an area-uniform surface sample in random order (ICP); vertices (V, 3) float64 mm and faces (F, 3) int64: the
    mesh subdivided to edges of at most ``MAX_EDGE_MM`` (rendering the final silhouettes); diameter
    float mm; coarse_vertices (V', 3) float64 mm and coarse_faces (F', 3) int64: the mesh decimated to
    at most ``COARSE_FACES`` faces (quadric edge collapse), which the per-hypothesis check renders at
    reduced resolution, where a triangle still covers about a pixel; coarse_planes (F', 4) float64 or
    None: the decimated mesh's outward face planes, for back-face culling where it renders the same
    with it (:func:`face_planes`)."""
    points: np.ndarray
    normals: np.ndarray
    diameter: float
    vertices: np.ndarray
    faces: np.ndarray
    coarse_vertices: np.ndarray
    coarse_faces: np.ndarray
    coarse_planes: np.ndarray | None = None

    def coarse(self) -> "SurfaceModel":
        """This model with the decimated mesh as its mesh (what :func:`check` renders)."""
        return self._replace(vertices=self.coarse_vertices, faces=self.coarse_faces)


def decimate(vertices, faces, most: int = COARSE_FACES) -> tuple[np.ndarray, np.ndarray]:
    """The mesh (V, 3) float mm, (F, 3) int with at most ``most`` faces: itself when it has no more,
    else pymeshlab's quadric edge collapse (normals preserved). Returns float64, int64 arrays."""
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    if len(f) <= most:
        return v, f
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f.astype(np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(most), preservenormal=True, qualitythr=0.5)
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), np.float64), np.asarray(m.face_matrix(), np.int64)


def sample_surface(vertices, faces, spacing_mm: float = 0.7, seed: int = 0, most: int = 400_000) -> SurfaceModel:
    """An area-uniform random sample of a triangle mesh, about one point per ``spacing_mm``^2
    (at most ``most``). vertices (V, 3) float mm, faces (F, 3) int."""
    from gen.formats.bop import diameter

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(n, axis=1)
    keep = area > 0
    a, b, c, n, area = a[keep], b[keep], c[keep], n[keep], area[keep]
    count = int(min(most, max(1000, area.sum() / spacing_mm ** 2)))
    rng = np.random.default_rng(seed)
    tri = rng.choice(len(area), count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    p = (1 - s)[:, None] * a[tri] + (s * (1 - r2))[:, None] * b[tri] + (s * r2)[:, None] * c[tri]
    nn = n[tri] / np.linalg.norm(n[tri], axis=1, keepdims=True)
    sv, sf = fine_mesh(v, f)
    cv, cf = decimate(v, f)
    return SurfaceModel(p.astype(np.float32), nn.astype(np.float32), float(diameter(v)), sv, sf, cv, cf,
                        face_planes(cv, cf))


def simplified(model: SurfaceModel, most: int) -> SurfaceModel:
    """``model`` with its decimated mesh decimated further, to at most ``most`` faces (its face planes
    measured again, :func:`face_planes`): what a check at a coarser pixel stride renders, where a
    triangle of the full decimated mesh covers a fraction of a pixel. ``most`` 0, or not fewer
    faces than the decimated mesh has: ``model`` itself."""
    if most <= 0 or len(model.coarse_faces) <= most:
        return model
    v, f = decimate(model.coarse_vertices, model.coarse_faces, most)
    return model._replace(coarse_vertices=v, coarse_faces=f,
                          coarse_planes=None if model.coarse_planes is None else face_planes(v, f))


def fine_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """The mesh (V, 3) mm, (F, 3) subdivided to edges of at most ``MAX_EDGE_MM`` (what
    :class:`SurfaceModel` renders full silhouettes from). Returns float64, int64 arrays."""
    from trimesh.remesh import subdivide_to_size

    sv, sf = subdivide_to_size(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), MAX_EDGE_MM, max_iter=20)
    return np.asarray(sv, np.float64), np.asarray(sf, np.int64)


def planes_of(vertices, faces, sign: int = 1) -> np.ndarray:
    """(F, 4) float64 planes (n, -n . a) of the faces (F, 3) of vertices (V, 3) mm, n = sign * (b - a) x (c - a)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    a = v[f[:, 0]]
    n = sign * np.cross(v[f[:, 1]] - a, v[f[:, 2]] - a)
    return np.concatenate([n, -np.einsum("ni,ni->n", n, a)[:, None]], 1)


def face_planes(vertices, faces, views: int = 12, size: int = 160) -> np.ndarray | None:
    """The outward face planes (F, 4) of a mesh (V, 3) mm, (F, 3), for back-face culling, or None
    when culling would change its pictures (open, or wound both ways). Measured, not assumed: the
    mesh is rendered from ``views`` directions around it at ``size`` px with and without culling
    (faces wound either way round); a winding is taken when at least 99.5 % of the silhouette
    pixels keep their depth (within 0.01 mm) and at most 0.5 % of the silhouette changes."""
    from gen.viewsampling import look_at
    from .raster import render_many

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    centre = 0.5 * (v.min(0) + v.max(0))
    radius = float(np.linalg.norm(v - centre, axis=1).max()) or 1.0
    K = np.array([[size, 0, (size - 1) / 2], [0, size, (size - 1) / 2], [0, 0, 1.0]])
    k = np.arange(views) + 0.5
    z = 1 - 2 * k / views                            # a Fibonacci sphere of directions
    turn = 2 * np.pi * k / ((1 + 5 ** 0.5) / 2)
    dirs = np.stack([np.sqrt(1 - z ** 2) * np.cos(turn), np.sqrt(1 - z ** 2) * np.sin(turn), z], 1)
    poses = [look_at(centre + 3 * radius * d, centre) for d in dirs]
    Rs, ts = [p[0] for p in poses], [p[1] for p in poses]
    meshes = [(v, f)] * views
    ref, _ = render_many(meshes, Rs, ts, K, (size, size))
    sil = ref > 0
    for sign in (1, -1):
        planes = planes_of(v, f, sign)
        got, _ = render_many(meshes, Rs, ts, K, (size, size), [planes] * views)
        same = sil & (got > 0) & (np.abs(got - ref) <= 0.01)
        if same.sum() >= 0.995 * sil.sum() and ((got > 0) != sil).sum() <= 0.005 * sil.sum():
            return planes
    return None
