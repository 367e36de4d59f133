"""Layouts of synthetic test scenes: objects on a table, a camera looking at them, lights.

Blender-safe: numpy and the standard library only. Conventions (``gen/conventions.py``):
millimetres; the *world* frame has the table top at z = 0 with +z up; a model stands
upright when its +z axis is the world's +z (BOP/LineMOD models are modelled that way);
``R_m2w, t_m2w`` place a model in the world, ``R_w2c, t_w2c`` map world to the OpenCV
camera, so the BOP pose is ``R_m2c = R_w2c @ R_m2w``, ``t_m2c = R_w2c @ t_m2w + t_w2c``.
"""
from __future__ import annotations

import math

import numpy as np

from . import domain
from .conventions import project, rot_z
from .errors import PatchvoteError
from .viewsampling import look_at

class LayoutError(PatchvoteError, ValueError):
    """A layout that cannot be made (objects do not fit, or would be fully hidden)."""


def upright_footprint(vertices: np.ndarray) -> tuple[float, float, np.ndarray]:
    """For a model standing upright: (radius of its xy bounding circle about the bbox centre, mm;
    height of its lowest point above the model origin, mm; xy centre (2,) mm)."""
    v = np.asarray(vertices, np.float64)
    c = (v[:, :2].min(0) + v[:, :2].max(0)) / 2.0
    r = float(np.linalg.norm(v[:, :2] - c, axis=1).max())
    return r, float(v[:, 2].min()), c


def place(footprints: list[tuple[float, float, np.ndarray]], area: float, rng: np.random.Generator,
          gap: float = 3.0, tries: int = 400) -> list[tuple[np.ndarray, np.ndarray]]:
    """Place upright objects on the table without overlap, each with a random yaw.

    footprints: from :func:`upright_footprint`. area: radius (mm) of the disc on the table
    that holds the objects' centres. Returns [(R_m2w (3, 3), t_m2w (3,) mm)] in the given order.
    Raises LayoutError when an object cannot be placed after ``tries`` attempts.
    """
    placed: list[tuple[np.ndarray, float]] = []
    out: list = [None] * len(footprints)
    order = sorted(range(len(footprints)), key=lambda k: -footprints[k][0])  # largest first
    for k in order:
        r, zmin, c = footprints[k]
        if r > area * 1.5:
            raise LayoutError(f"object {k} (footprint radius {r:.0f} mm) does not fit on a table area of "
                              f"radius {area:.0f} mm; increase the area")
        reach = min(area, max(r, 0.25 * area))  # pack near the centre first, widen on failure
        for n in range(tries):
            if n and n % 10 == 0:
                reach = min(area, reach * 1.1)
            p = rng.uniform(-reach, reach, 2)
            if np.linalg.norm(p) > reach:
                continue
            if all(np.linalg.norm(p - q) > r + rq + gap for q, rq in placed):
                break
        else:
            raise LayoutError(f"cannot place object {k} (footprint radius {r:.0f} mm) beside {len(placed)} others "
                              f"within a table area of radius {area:.0f} mm after {tries} tries; "
                              f"use fewer objects or a larger area")
        out[k] = _upright_pose(p, zmin, c, rng.uniform(0, 2 * np.pi))
        placed.append((p, r))
    return out


def _upright_pose(p: np.ndarray, zmin: float, c: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """The pose standing a footprint's xy centre ``c`` at ``p`` (2,) mm on the table, turned by ``yaw``."""
    R = rot_z(yaw)
    return R, np.array([p[0], p[1], -zmin]) - R @ np.array([c[0], c[1], 0.0])


def scatter(footprints: list, radius: float, rng: np.random.Generator, placed: list, gap: float = 3.0,
            batch: int = 256, rounds: int = 3) -> list:
    """Scatter more upright objects over a disc of ``radius`` mm (uniform over its area), clear of
    each other and of ``placed`` [((2,) xy mm, footprint radius mm)]. Each object tries ``rounds``
    batches of ``batch`` random spots at once and is left out (None) when none is free: these are
    the domain randomisation's optional distractors. Returns [(R_m2w, t_m2w) or None], in order."""
    xy = np.array([q for q, _ in placed], np.float64).reshape(-1, 2)
    rad = np.array([rq for _, rq in placed], np.float64)
    out = []
    for r, zmin, c in footprints:
        pose = None
        for _ in range(rounds):
            a, u = rng.uniform(0, 2 * np.pi, batch), radius * np.sqrt(rng.uniform(0, 1, batch))
            cand = np.column_stack([u * np.cos(a), u * np.sin(a)])
            free = (np.linalg.norm(cand[:, None] - xy[None], axis=2) > rad[None] + r + gap).all(1)
            if free.any():
                p = cand[int(np.argmax(free))]
                pose = _upright_pose(p, zmin, c, float(rng.uniform(0, 2 * np.pi)))
                xy, rad = np.vstack([xy, p]), np.append(rad, r)
                break
        out.append(pose)
    return out


def sample_camera(centre: np.ndarray, rng: np.random.Generator, distance=(500.0, 1500.0),
                  elevation=(20.0, 70.0), roll=(-5.0, 5.0)) -> tuple[np.ndarray, np.ndarray]:
    """A camera at a random distance (mm) and elevation (degrees above the table) looking at
    ``centre`` (3,) mm, turned about its optical axis by a random ``roll`` in [low, high] degrees
    from image up along the world's +z. Returns (R_w2c (3, 3), t_w2c (3,) mm)."""
    d = rng.uniform(*distance)
    el = math.radians(rng.uniform(*elevation))
    az = rng.uniform(0, 2 * np.pi)
    eye = np.asarray(centre) + d * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    R, t = look_at(eye, np.asarray(centre, np.float64), up=(0.0, 0.0, 1.0))
    a = math.radians(rng.uniform(*roll))
    R = rot_z(a) @ R
    return R, -R @ eye


def _discs(spheres: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The image discs of bounding spheres (n, 4) (centre xyz camera frame mm, radius mm): (u, v, radius)
    each (n,) float64 px, the radius 0.75 of the sphere's (the sphere bounds the object; its silhouette
    is smaller). Centres nearer than 1e-6 mm are taken at 1e-6 mm."""
    c = np.array(spheres[:, :3], np.float64)
    c[:, 2] = np.maximum(c[:, 2], 1e-6)
    uv = project(c, K, min_z=None)
    return uv[:, 0], uv[:, 1], K[0, 0] * spheres[:, 3] / c[:, 2] * 0.75


def visibility_estimate(spheres_cam: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Rough visible fraction of each object from its bounding sphere: discs drawn far to near
    on a coarse grid. spheres_cam: (N, 4) centre xyz (camera frame, mm) and radius (mm).
    Returns (N,) float in [0, 1]; used to reject hopeless layouts before rendering."""
    s = 4
    W, H = width // s, height // s
    owner = np.full((H, W), -1, np.int64)
    total = np.zeros(len(spheres_cam))
    yy, xx = np.mgrid[0:H, 0:W] * s
    order = np.argsort(-spheres_cam[:, 2])
    for i in order:
        if spheres_cam[i, 2] <= spheres_cam[i, 3]:
            continue
        (u,), (v,), (rad,) = _discs(spheres_cam[i:i + 1], K)
        disc = (xx - u) ** 2 + (yy - v) ** 2 <= rad ** 2
        total[i] = max(1.0, math.pi * (rad / s) ** 2)
        owner[disc] = i
    vis = np.bincount(owner[owner >= 0].ravel(), minlength=len(spheres_cam)).astype(float)
    return np.clip(np.divide(vis, total, out=np.zeros_like(vis), where=total > 0), 0.0, 1.0)


def disc_cover(front: np.ndarray, back: np.ndarray, K: np.ndarray) -> np.ndarray:
    """How much of each ``back`` object's projected disc each ``front`` object's disc covers, where
    the front one is nearer. front (F, 4), back (B, 4): bounding spheres, centre xyz (camera frame,
    mm) and radius (mm), drawn as in :func:`visibility_estimate`. Returns (F, B) float in [0, 1]."""
    uf, vf, rf = _discs(front, K)
    ub, vb, rb = _discs(back, K)
    d = np.hypot(uf[:, None] - ub[None], vf[:, None] - vb[None])
    r1, r2 = np.broadcast_to(rf[:, None], d.shape), np.broadcast_to(rb[None], d.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        a1 = np.arccos(np.clip((d ** 2 + r1 ** 2 - r2 ** 2) / (2 * d * r1), -1, 1))
        a2 = np.arccos(np.clip((d ** 2 + r2 ** 2 - r1 ** 2) / (2 * d * r2), -1, 1))
        lens = r1 ** 2 * (a1 - np.sin(2 * a1) / 2) + r2 ** 2 * (a2 - np.sin(2 * a2) / 2)
    inter = np.where(d >= r1 + r2, 0.0, np.where(d <= np.abs(r1 - r2), np.pi * np.minimum(r1, r2) ** 2, lens))
    nearer = front[:, 2][:, None] < back[:, 2][None]
    return np.where(nearer & (front[:, 2][:, None] > 0), np.clip(inter / (np.pi * r2 ** 2), 0, 1), 0.0)


def sample_lights(rng: np.random.Generator, centre: np.ndarray) -> list[dict]:
    """1 to 3 lights above the table: kind ('POINT' or 'AREA'), location (mm), power (W at the
    scene's 1 mm = 1 unit scale), colour (linear RGB); plus one 'AMBIENT' entry (world strength)."""
    out = []
    for _ in range(int(rng.integers(1, 4))):
        az, el = rng.uniform(0, 2 * np.pi), math.radians(rng.uniform(35, 85))
        d = rng.uniform(900, 2200)
        loc = np.asarray(centre) + d * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        temp = rng.uniform(0.0, 1.0)  # warm .. cool white
        col = np.array([1.0, 0.93 + 0.05 * temp, 0.82 + 0.18 * temp])
        out.append({"kind": str(rng.choice(["POINT", "AREA"])), "location": loc.tolist(),
                    "power": float(rng.uniform(0.6, 1.6) * (d / 1000.0) ** 2), "size": float(rng.uniform(100, 500)),
                    "color": col.tolist()})
    out.append({"kind": "AMBIENT", "strength": float(rng.uniform(0.15, 0.5))})
    return out


def clutter_mesh(kind: str, size: np.ndarray, sections: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A closed primitive standing on z = 0: 'box', 'cylinder' or 'sphere' with extents ``size``
    (3,) mm. Returns (vertices (N, 3) float64 mm, faces (M, 3) int64)."""
    sx, sy, sz = [float(x) for x in size]
    if kind == "box":
        v = np.array([[x, y, z] for z in (0, sz) for y in (-sy / 2, sy / 2) for x in (-sx / 2, sx / 2)])
        f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                      [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
        return v, f
    if kind in ("cylinder", "sphere"):
        stacks = 1 if kind == "cylinder" else sections // 2
        a = np.linspace(0, 2 * np.pi, sections, endpoint=False)
        if kind == "cylinder":
            zs, rs = np.array([0.0, sz]), np.array([1.0, 1.0])
        else:
            ph = np.linspace(0, np.pi, stacks + 1)[1:-1]
            zs, rs = sz / 2 * (1 - np.cos(ph)), np.sin(ph)
        ring = np.stack([np.cos(a) * sx / 2, np.sin(a) * sy / 2], 1)
        v = np.concatenate([np.column_stack([np.repeat(rs, sections)[:, None] * np.tile(ring, (len(zs), 1)),
                                             np.repeat(zs, sections)]), [[0, 0, 0], [0, 0, sz]]])
        i = np.arange(sections)
        j = (i + 1) % sections
        f = []
        for s in range(len(zs) - 1):
            a0, a1, b0, b1 = s * sections + i, s * sections + j, (s + 1) * sections + i, (s + 1) * sections + j
            f += [np.stack([a0, a1, b1], 1), np.stack([a0, b1, b0], 1)]
        bot, top, last = len(v) - 2, len(v) - 1, (len(zs) - 1) * sections
        f += [np.stack([np.full(sections, bot), j, i], 1), np.stack([np.full(sections, top), last + i, last + j], 1)]
        return v, np.concatenate(f).astype(np.int64)
    raise ValueError(f"unknown clutter kind {kind!r}; expected box, cylinder or sphere")


CLUTTER_KINDS = ("box", "cylinder", "sphere")


def _primitive(rng: np.random.Generator, lo: float, hi: float) -> tuple[str, list]:
    """A random clutter primitive: its kind and extents [x, y, z] mm drawn in [lo, hi] (a sphere's all equal)."""
    kind = CLUTTER_KINDS[int(rng.integers(len(CLUTTER_KINDS)))]
    size = rng.uniform(lo, hi, 3)
    if kind == "sphere":
        size[:] = size[0]
    return kind, size.tolist()


def frame_spec(conf: dict, models: dict, i: int, attempt: int = 0, extra: dict | None = None) -> dict:
    """Choose and place the objects, the camera and the lights of frame ``i`` (no bpy).

    models: {obj_id: {'vertices': (N, 3) mm, ...}}; extra: {name: same} distractor meshes for the
    domain randomisation. Returns a dict with 'targets' (list of {obj_id, R_m2w, t_m2w}),
    'distractors' (same, not annotated), 'clutter' (list of {kind, size (3,), color, R_m2w, t_m2w},
    with a 'texture' for the randomisation's), 'extras' (list of {name, R_m2w, t_m2w, texture: used
    when the mesh has no colours}), 'domain'
    (:func:`gen.domain.sample`, or None), 'R_w2c', 't_w2c', 'lights', 'table_seed', 'tries'.
    """
    lay = conf["layout"]
    rng = np.random.default_rng([int(conf["seed"]), int(conf["scene_id"]), int(i), int(attempt)])
    ids = sorted(models)
    K = np.asarray(conf["K"], np.float64)
    n_t = min(int(lay["targets"]), len(ids))
    start = (i * n_t) % len(ids)
    target_ids = [ids[(start + k) % len(ids)] for k in range(n_t)]
    target_list = [oid for oid in target_ids for _ in range(int(lay["instances"]))]
    others = [oid for oid in ids if oid not in target_ids]
    n_d = min(int(lay["distractors"]), len(others))
    distract = list(rng.choice(others, n_d, replace=False)) if n_d else []
    clutter = []
    for _ in range(int(lay["clutter"])):
        kind, size = _primitive(rng, 20, 90)
        clutter.append({"kind": kind, "size": size, "color": rng.uniform(0.05, 0.9, 3).tolist()})
    dom = conf.get("domain", {}).get("enabled", False)
    rng_d = domain.rng_for(conf, i, attempt) if dom else None
    extra = extra or {}
    extra_names, extra_tex = [], []
    if dom:
        n_mesh, n_prim = domain.distractor_count(conf, rng_d, len(extra))
        names = sorted(extra)
        extra_names = [names[int(k)] for k in rng_d.integers(0, len(names), n_mesh)] if n_mesh else []
        extra_tex = [domain.texture(rng_d) for _ in extra_names]  # for meshes without colours
        for _ in range(n_prim):
            kind, size = _primitive(rng_d, 15, 120)
            clutter.append({"kind": kind, "size": size, "color": [0.5, 0.5, 0.5], "texture": domain.texture(rng_d)})
    feet = [upright_footprint(models[o]["vertices"]) for o in target_list + distract]
    feet += [upright_footprint(extra[n]["vertices"]) for n in extra_names]
    clutter_v = [clutter_mesh(c["kind"], np.asarray(c["size"]))[0] for c in clutter]
    feet += [upright_footprint(v) for v in clutter_v]
    n_e = len(extra_names)
    n_base = len(target_list) + len(distract)
    n_own = n_base + n_e + int(lay["clutter"])  # feet: targets + distractors | extras | layout clutter | the rest
    own_feet = feet[:n_base] + feet[n_base + n_e:n_own]              # placed by place()
    more_feet = feet[n_base:n_base + n_e] + feet[n_own:]             # scattered around them (randomisation)
    extra_idx = np.r_[n_base:n_base + n_e, n_own:len(feet)].astype(int)
    # footprints may overlap under the randomisation: real objects stand in piles, touching and leaning
    gap = -float(rng_d.uniform(*conf["domain"]["overlap"])) if dom else 3.0
    why = ""
    vis = np.zeros(len(target_list))
    # with overlap: a first half of the tries fading it out, then twice the usual tries without it (the
    # distractors and the piles make a hidden target likelier; a plain frame keeps its tries)
    fade = int(conf["retries"]) // 2 if gap < 0 else 0
    for tries in range(1, int(conf["retries"]) * (2 if dom else 1) + fade + 1):
        try:
            # an overlap that keeps hiding targets shrinks over the first tries; then the usual gap
            g = gap * (1.0 - (tries - 1) / fade) if tries <= fade else 3.0
            poses = place(own_feet, float(lay["area"]), rng, gap=g)
        except LayoutError as exc:
            why = str(exc)
            continue
        if dom:
            spots = [((R @ np.r_[f[2], 0.0] + t)[:2], f[0]) for (R, t), f in zip(poses, own_feet)]
            more = scatter(more_feet, float(lay["area"]) * float(conf["domain"]["spread"]), rng_d, spots)
            poses = poses[:n_base] + more[:n_e] + poses[n_base:] + more[n_e:]
        tpos = np.array([p[1] for p in poses[:len(target_list)]])
        centre = tpos.mean(0) * [1, 1, 0] + [0, 0, 40.0] + rng.normal(0, 20, 3) * [1, 1, 0]
        R_w2c, t_w2c = sample_camera(centre, rng, lay["distance"], lay["elevation"],
                                     conf["domain"]["roll"] if dom else (-5.0, 5.0))
        sph = []
        shapes = ([models[o]["vertices"] for o in target_list + distract] + [extra[n]["vertices"] for n in extra_names]
                  + [v if "texture" in c else None for c, v in zip(clutter, clutter_v)])
        for pose, v in zip(poses, shapes):
            if pose is None:  # a randomisation distractor with no free spot
                sph.append(np.r_[0.0, 0.0, -1.0, 1.0])
                continue
            R, t = pose
            if v is not None:
                c = (v.min(0) + v.max(0)) / 2
                r = float(np.linalg.norm(np.ptp(v, axis=0)) / 2)
            else:  # the layout's own clutter: a fixed 40 mm sphere, as the frames made before gen.domain
                c, r = np.zeros(3), 40.0
            cw = R @ c + t
            sph.append(np.r_[R_w2c @ cw + t_w2c, r])
        sph = np.array(sph)
        if dom:  # a randomisation distractor may hide a little of a target, not most of it
            cover = disc_cover(sph[extra_idx], sph[:len(target_list)], K).max(1, initial=0.0)
            for k in extra_idx[cover > float(conf["domain"]["max_cover"])]:
                poses[k], sph[k] = None, [0.0, 0.0, -1.0, 1.0]
        vis = visibility_estimate(sph, K, conf["width"], conf["height"])[:len(target_list)]
        uv = project(sph[:len(target_list), :3], K)
        inside = ((uv > 0) & (uv < [conf["width"], conf["height"]])).all(1)
        if (vis >= lay["min_visib"]).all() and inside.all():
            break
    else:
        if why and not vis.any():
            raise LayoutError(f"frame {i}: {why}")
        raise LayoutError(
            f"frame {i}: after {tries} layouts some of the {len(target_list)} target instances stay "
            f"below the visible fraction {lay['min_visib']} (estimated {np.round(vis, 2).tolist()}); "
            f"use fewer instances, a lower min_visib or a larger area")
    n1 = len(target_list)
    eye = -R_w2c.T @ t_w2c
    out = {"targets": [{"obj_id": int(o), "R_m2w": p[0], "t_m2w": p[1]} for o, p in zip(target_list, poses[:n1])],
           "distractors": [{"obj_id": int(o), "R_m2w": p[0], "t_m2w": p[1]}
                           for o, p in zip(distract, poses[n1:n1 + n_d])],
           "extras": [{"name": n, "R_m2w": p[0], "t_m2w": p[1], "texture": tx}
                      for n, p, tx in zip(extra_names, poses[n_base:n_base + n_e], extra_tex) if p is not None],
           "clutter": [dict(c, R_m2w=p[0], t_m2w=p[1]) for c, p in zip(clutter, poses[n_base + n_e:]) if p is not None],
           "domain": domain.sample(conf, rng_d, centre, eye, len(target_list)) if dom else None,
           "R_w2c": R_w2c, "t_w2c": t_w2c, "lights": sample_lights(rng, centre),
           "table_seed": int(rng.integers(2**31)), "sensor_seed": int(rng.integers(2**31)), "tries": tries,
           "min_visib": float(lay["min_visib"])}
    return out


def m2c(spec, R_m2w, t_m2w):
    R = spec["R_w2c"] @ R_m2w
    return R, spec["R_w2c"] @ t_m2w + spec["t_w2c"]
