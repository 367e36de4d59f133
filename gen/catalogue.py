"""A seeded catalogue of distinct procedural objects, to learn how the codebook and the detector
behave with hundreds of objects (``gen catalogue``).

    gen catalogue --count 200 --out out/catalogue [--models ../shared/data/lmo/models ...] [--seed 0]

Writes a BOP models folder: ``models/obj_<id>.ply`` (binary PLY, mm, vertex colours),
``models/models_info.json`` and ``catalogue.json`` (the resolved configuration and each object's
recipe: where it came from, its family, size and texture). Meshes given with ``--models`` (e.g. the
14 LineMOD meshes) come first under their own ids; the procedural objects fill the catalogue up to
``count`` with the ids after the largest given one.

Each procedural object is one of :data:`FAMILIES` (box, cylinder, ellipsoid, torus, capsule, a body
of revolution with a random profile, a box with a knob, an L of two boxes), bent and tapered a
little, 40 to 250 mm across (log-uniform), and painted with vertex colours at the detail of a 5 cm
patch: one of :data:`TEXTURES` (stripes, a 3D checker, a hue gradient, dots, bands with a label)
over a palette of two to four colours, plus a smooth random colour field that no rotation maps
onto itself, so no object has a symmetry its texture hides. Object ``i`` of seed ``s`` is drawn
from its own random stream (``numpy.random.default_rng([s, i])``): the same seed gives the same
files, and a larger count adds objects without changing the first ones.

Conventions: mm, object centred at its bounding-box centre, +z up (:mod:`gen.conventions`).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .conventions import hsv_to_rgb
from .errors import ConfError, InputError
from .formats.bop import model_file_id, models_info_entry, read_models_info
from .formats.fileio import atomic_write_bytes
from .formats.jsonfile import parse_json
from .models import Model, load_model, save_ply

FAMILIES = ("box", "cylinder", "ellipsoid", "torus", "capsule", "revolved", "knob", "ell")
TEXTURES = ("stripes", "checker", "gradient", "dots", "label")
DEFAULTS = {"count": 50, "seed": 0, "min_size": 40.0, "max_size": 250.0, "max_edge": 4.0}
# max_edge: mm, the longest edge of a mesh, so that its vertex colours vary within a 5 cm patch
MAX_COUNT = 100_000


def check_conf(conf: dict) -> dict:
    """DEFAULTS filled in and checked (ConfError naming the key and what is expected)."""
    c = dict(DEFAULTS, **conf)
    unknown = sorted(set(c) - set(DEFAULTS))
    if unknown:
        raise ConfError(f"catalogue settings {unknown} are unknown; expected some of {sorted(DEFAULTS)}")
    if isinstance(c["count"], bool) or not isinstance(c["count"], int) or not 1 <= c["count"] <= MAX_COUNT:
        raise ConfError(f"catalogue setting count={c['count']!r}: expected an integer in 1..{MAX_COUNT}")
    if isinstance(c["max_edge"], bool) or not isinstance(c["max_edge"], (int, float)) or not 0.5 <= c["max_edge"] <= 50:
        raise ConfError(f"catalogue setting max_edge={c['max_edge']!r}: expected a length in mm, 0.5 to 50")
    if isinstance(c["seed"], bool) or not isinstance(c["seed"], int) or c["seed"] < 0:
        raise ConfError(f"catalogue setting seed={c['seed']!r}: expected an integer >= 0")
    for k in ("min_size", "max_size"):
        if isinstance(c[k], bool) or not isinstance(c[k], (int, float)) or not 5.0 <= c[k] <= 5000.0:
            raise ConfError(f"catalogue setting {k}={c[k]!r}: expected a size in mm, 5 to 5000")
    if c["min_size"] > c["max_size"]:
        raise ConfError(f"catalogue settings min_size={c['min_size']} > max_size={c['max_size']}: expected min <= max")
    return c


def _dense(v: np.ndarray, f: np.ndarray, max_edge: float) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with every edge longer than ``max_edge`` bisected (watertight stays watertight)."""
    import trimesh.remesh

    v, f = trimesh.remesh.subdivide_to_size(v, f, max_edge, max_iter=20)
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


def _mesh(tm) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(tm.vertices, np.float64), np.asarray(tm.faces, np.int64)


def _join(*parts) -> tuple[np.ndarray, np.ndarray]:
    offs = np.cumsum([0] + [len(p[0]) for p in parts])
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] + o for p, o in zip(parts, offs)])


def _shape(family: str, rng) -> tuple[np.ndarray, np.ndarray, dict]:
    """Vertices (V, 3) float64 and faces (F, 3) int64 of a unit-ish shape of ``family`` (about 1 across)."""
    import trimesh.creation as tc

    u = lambda a, b: float(rng.uniform(a, b))   # noqa: E731
    if family == "box":
        dims = [u(0.3, 1.0), u(0.3, 1.0), u(0.3, 1.0)]
        return (*_mesh(tc.box(dims)), {"dims": dims})
    if family == "cylinder":
        r, h = u(0.15, 0.5), u(0.3, 1.0)
        return (*_mesh(tc.cylinder(radius=r, height=h, sections=64)), {"radius": r, "height": h})
    if family == "ellipsoid":
        v, f = _mesh(tc.icosphere(subdivisions=3))
        axes = [u(0.2, 0.5), u(0.2, 0.5), u(0.2, 0.5)]
        return v * axes, f, {"axes": axes}
    if family == "torus":
        R, r = u(0.25, 0.4), u(0.06, 0.15)
        return (*_mesh(tc.torus(major_radius=R, minor_radius=r, major_sections=64, minor_sections=24)),
                {"major": R, "minor": r})
    if family == "capsule":
        r, h = u(0.12, 0.3), u(0.2, 0.6)
        return (*_mesh(tc.capsule(height=h, radius=r, count=[32, 32])), {"radius": r, "height": h})
    if family == "revolved":   # a bottle, vase or cup: a random smooth profile r(z), closed at both ends
        z = np.linspace(0, 1, 24)
        k = rng.uniform(-1, 1, 3)
        r = 0.2 + 0.12 * (k[0] * np.sin(np.pi * z) + k[1] * np.sin(2 * np.pi * z) + 0.5 * k[2] * np.sin(3 * np.pi * z))
        r = np.clip(r, 0.05, 0.45)
        prof = np.concatenate([[[0.0, 0.0]], np.stack([r, z], 1), [[0.0, 1.0]]])
        v, f = _mesh(tc.revolve(prof, sections=64))
        return v - (0, 0, 0.5), f, {"profile": [round(float(x), 4) for x in k]}
    if family == "knob":       # a box with a cylinder standing off-centre on its top
        dims = [u(0.5, 1.0), u(0.4, 0.9), u(0.25, 0.5)]
        r, h = u(0.08, 0.2), u(0.15, 0.4)
        cyl = tc.cylinder(radius=r, height=h, sections=48)
        cyl.apply_translation((u(-0.2, 0.2) * dims[0], u(-0.2, 0.2) * dims[1], dims[2] / 2 + h / 2))
        return (*_join(_mesh(tc.box(dims)), _mesh(cyl)), {"dims": dims, "knob": [r, h]})
    if family == "ell":        # an L of two boxes
        a, b, t = u(0.6, 1.0), u(0.4, 0.8), u(0.15, 0.35)
        base = tc.box((a, t, t))
        arm = tc.box((t, t, b))
        arm.apply_translation((a / 2 - t / 2, 0, b / 2 + t / 2))
        return (*_join(_mesh(base), _mesh(arm)), {"long": a, "arm": b, "thick": t})
    raise InputError(f"unknown shape family {family!r}; expected one of {FAMILIES}")


def _deform(v: np.ndarray, rng) -> tuple[np.ndarray, dict]:
    """A gentle taper along z and a bend about y (at most a few tenths of the size)."""
    z = v[:, 2] - v[:, 2].mean()
    taper, bend = float(rng.uniform(-0.3, 0.3)), float(rng.uniform(-0.25, 0.25))
    out = v.copy()
    out[:, :2] *= (1 + taper * z / max(np.ptp(v[:, 2]), 1e-9))[:, None]
    out[:, 0] += bend * z ** 2
    return out, {"taper": taper, "bend": bend}


def _paint(v: np.ndarray, size: float, texture: str, rng) -> tuple[np.ndarray, dict]:
    """(V, 3) float32 colours in [0, 1] of vertices ``v`` (mm) of an object ``size`` mm across."""
    n = int(rng.integers(2, 5))
    hues = (rng.uniform() + np.arange(n) / n + rng.uniform(-0.08, 0.08, n)) % 1.0
    palette = hsv_to_rgb(hues, rng.uniform(0.4, 0.95, n), rng.uniform(0.35, 0.95, n))
    period = float(rng.uniform(12, 40))   # mm: detail at the scale of a 5 cm patch
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    if texture == "stripes":
        idx = np.floor(v @ d / period).astype(np.int64) % n
        c = palette[idx]
    elif texture == "checker":
        idx = np.floor(v / period).astype(np.int64).sum(1) % n
        c = palette[idx]
    elif texture == "gradient":
        s = (v @ d - (v @ d).min()) / max(np.ptp(v @ d), 1e-9)
        c = hsv_to_rgb((hues[0] + 0.6 * s) % 1.0, 0.75, 0.5 + 0.45 * (np.sin(v @ d / period * 2 * np.pi) > 0))
    elif texture == "dots":
        centres = v[rng.integers(0, len(v), max(8, int(3 * (size / period) ** 2)))]
        near = np.full(len(v), np.inf)
        for p in centres:
            near = np.minimum(near, np.linalg.norm(v - p, axis=1))
        c = np.where((near < period / 2.5)[:, None], palette[1], palette[0])
    elif texture == "label":
        band = np.floor((v[:, 2] - v[:, 2].min()) / period).astype(np.int64) % n
        c = palette[band]
        ang = np.arctan2(v[:, 1], v[:, 0])
        on = (np.abs(ang - rng.uniform(-np.pi, np.pi)) < 0.8) & (np.abs(v[:, 2] - v[:, 2].mean()) < size / 5)
        c[on] = hsv_to_rgb(np.full(on.sum(), (hues[0] + 0.5) % 1), 0.3, 0.95) * (
            0.75 + 0.25 * np.cos(v[on, 2] / period * 9))[:, None]
    else:
        raise InputError(f"unknown texture {texture!r}; expected one of {TEXTURES}")
    # a smooth colour field of random 3D waves: breaks every rotational symmetry of shape and pattern
    w = rng.normal(size=(3, 3)) / (size / 3)
    field = np.stack([np.sin(v @ w[i] + rng.uniform(0, 2 * np.pi)) for i in range(3)], 1)
    c = np.clip(c * (0.8 + 0.2 * field), 0, 1)
    return c.astype(np.float32), {"colours": n, "period_mm": round(period, 2)}


def procedural(index: int, seed: int, conf: dict) -> tuple[Model, dict]:
    """Procedural object ``index`` (0-based) of catalogue ``seed``: (Model in mm with colours, recipe)."""
    c = check_conf(conf)
    rng = np.random.default_rng([int(seed), int(index)])
    family = FAMILIES[int(rng.integers(len(FAMILIES)))]
    texture = TEXTURES[int(rng.integers(len(TEXTURES)))]
    size = float(math.exp(rng.uniform(math.log(c["min_size"]), math.log(c["max_size"]))))
    v, f, shape = _shape(family, rng)
    v, bent = _deform(v, rng)
    v = v - (v.min(0) + v.max(0)) / 2
    v *= size / np.linalg.norm(np.ptp(v, axis=0))   # the bounding box's diagonal is `size`
    v, f = _dense(v, f, float(c["max_edge"]))
    colours, paint = _paint(v, size, texture, rng)
    recipe = {"kind": "procedural", "index": int(index), "family": family, "texture": texture,
              "size_mm": round(size, 3), "shape": shape, "deform": bent, "paint": paint}
    return Model(v, f, colours, source=f"catalogue:{seed}:{index}", units_in_file="mm",
                 report=[f"procedural catalogue object {index} of seed {seed}: {family}, {texture}"]), recipe


def given_meshes(folders) -> list[tuple[int, Path]]:
    """(obj_id, path) of the ``obj_<id>.ply`` meshes in ``folders`` (BOP models folders), by id;
    InputError naming the folder when one holds none, or naming an id two folders share."""
    out: dict[int, Path] = {}
    for d in folders:
        d = Path(d)
        found = sorted(d.glob("obj_*.ply")) if d.is_dir() else []
        if not found:
            raise InputError(f"{d}: no obj_<id>.ply meshes (expected a BOP models folder)")
        for p in found:
            oid = model_file_id(p)   # the project's one rule for an id in a BOP model file name
            if oid is None:
                raise InputError(f"{p}: expected a BOP model name obj_NNNNNN.ply (6 digits, id > 0); rename it")
            if oid in out:
                raise InputError(f"object {oid} is in {out[oid].parent} and in {d}; give each id once")
            out[oid] = p
    return sorted(out.items())


def given_symmetries(given: list[tuple[int, Path]]) -> dict[int, dict]:
    """{obj_id: its BOP symmetry entries} of the given meshes, from each folder's models_info.json
    (read once a folder; :func:`gen.formats.bop.read_models_info` names a malformed one); {} entries
    where a folder has none."""
    infos: dict[Path, dict] = {}
    out = {}
    for oid, path in given:
        folder = Path(path).parent
        if folder not in infos:
            p = folder / "models_info.json"
            infos[folder] = read_models_info(p) if p.is_file() else {}
        rec = infos[folder].get(oid, {})
        out[oid] = {k: rec[k] for k in ("symmetries_discrete", "symmetries_continuous") if k in rec}
    return out


def _written(path: Path) -> dict:
    """{obj id: record} of an earlier run's catalogue.json ({} when there is none); InputError naming it
    when it is not one."""
    if not path.is_file():
        return {}
    try:
        objs = parse_json(path.read_bytes()).get("objects")
    except (ValueError, AttributeError):
        objs = None
    if not isinstance(objs, dict):
        raise InputError(f"{path}: not a catalogue record (expected JSON with an 'objects' table); remove it or "
                         f"run with --overwrite")
    return objs


def main(conf: dict, output, models=(), overwrite: bool = False, log=None) -> Path:
    """Write the catalogue (module docstring) to ``output``; returns ``output``. Objects whose mesh is
    already written (same recipe in catalogue.json) are kept, so a larger count or a resumed run
    only makes the missing ones; ``overwrite`` makes every one again."""
    c = check_conf(conf)
    output = Path(output)
    given = given_meshes(models)
    if len(given) > c["count"]:
        raise InputError(f"{len(given)} meshes given with --models, more than count={c['count']}; raise the count")
    mdir = output / "models"
    old_path = output / "catalogue.json"
    if output.is_dir() and any(output.iterdir()) and not old_path.is_file():   # a folder it did not make
        raise InputError(f"--out {output} holds files but no catalogue.json: gen catalogue writes only into a new or "
                         f"empty folder or one of its own catalogues (it never replaces a dataset's meshes); choose "
                         f"another --out")
    for d in models:
        if Path(d).resolve() == mdir.resolve():
            raise InputError(f"--models {d} is the catalogue's own models folder; give the meshes' source folder")
    symmetries = given_symmetries(given)
    mdir.mkdir(parents=True, exist_ok=True)
    old = _written(old_path) if not overwrite else {}
    objects: dict[str, dict] = {}
    info: dict[str, dict] = {}
    first = max([o for o, _ in given], default=0) + 1
    todo = [(o, p) for o, p in given] + [(first + i, None) for i in range(c["count"] - len(given))]
    for n, (oid, path) in enumerate(todo, 1):
        ply = mdir / f"obj_{oid:06d}.ply"
        if path is not None:
            model, recipe = load_model(path), {"kind": "mesh", "path": str(Path(path).resolve())}
        else:
            model, recipe = procedural(oid - first, c["seed"], c)
            recipe["max_edge"] = c["max_edge"]   # a finer mesh asked for is made again
        key = str(oid)
        if not (ply.is_file() and old.get(key, {}).get("recipe") == json.loads(json.dumps(recipe))):
            save_ply(model, ply)
        info[key] = dict(models_info_entry(model.vertices),
                         **(symmetries[oid] if path is not None else {}))
        objects[key] = {"file": ply.name, "recipe": recipe, "vertices": int(len(model.vertices)),
                        "faces": int(len(model.faces))}
        if log is not None and (n % 25 == 0 or n == len(todo)):
            print(f"catalogue: {n}/{len(todo)} objects", file=log, flush=True)
    for key, rec in old.items():   # objects of an earlier, larger catalogue: not left for a glob to find
        if key not in objects and isinstance(rec, dict) and isinstance(rec.get("file"), str):
            stale = mdir / Path(rec["file"]).name
            if stale.is_file():
                stale.unlink()
    atomic_write_bytes(mdir / "models_info.json", json.dumps(info, indent=1, sort_keys=True).encode())
    atomic_write_bytes(old_path, json.dumps({"config": c, "objects": objects}, indent=1, sort_keys=True).encode())
    return output
