"""The classical baseline (issue 13, item 3): OpenCV's LINEMOD (Hinterstoisser et al., ACCV 2012)
on the views our codebook is built from, its matches turned into poses and passed through our
verification, so that it differs from our detector only in how the hypotheses are made.

    from detect import linemod
    model = linemod.train({1: "views/obj_000001", 5: "views/obj_000005"})   # LinemodModel
    model.save("out/lm"); model = linemod.load("out/lm")
    found = linemod.detect_linemod(rgb, depth, K, model, objects=[5])        # list[pipeline.Detection]

Templates (:func:`train`): colour gradients and depth normals (``cv2.linemod.getDefaultLINEMOD``'s
modalities) of every view of ``gen render-views``, inside its mask. The views look at the object
from one distance with no in-plane turn, and LINEMOD is neither scale- nor rotation-invariant, so
each view is also warped in 2D: turned about the principal point by ``inplane`` steps of the full
turn (exact: the camera turned about its optical axis) and scaled by d / d' about it with its depth
moved by d' - d (a view at distance d taken for one at d': exact for the object's centre plane, a
few per cent off in perspective), for every d' of ``distances_mm``. No view is rendered again.

A match (x, y, template, similarity in percent) becomes a pose (:func:`hypotheses`): the template's
object centre lies at a known offset from its top left corner; its planar depth is that of a
cluster (within ``depth_tol_mm``) of the scene depth under the template's mask samples, each
moved by that sample's depth offset from the centre: the nearest cluster holding ``front_share``
as many samples as the densest (a template half on the object, half on the table behind, placed
it in the table, where the check cannot refuse it); the template's rotation is then turned by
the smallest rotation taking the optical axis onto the centre's viewing ray (the template looked
along the axis: the same correction as our votes', :mod:`detect.voting`). Matches at or above
``linemod.threshold`` (80 %, as the paper ran it) are taken by similarity, per object as many as
our detector's vote filtering gives it modes (:func:`detect.pipeline.candidates`); one within
``nms_fraction`` of the diameter of a taken one is taken only if its rotation is ``distinct_deg``
from theirs (and, with ``per_place``, while fewer than that many are there). Then
:func:`detect.pipeline.choose` and :func:`detect.pipeline.verify`, with our detector's values
(``hypotheses``, ``verification``, ``nms_fraction`` ...): ICP, the depth and normal check,
acceptance, duplicate suppression. A detection's ``support`` is its similarity / 100.

On disk (:meth:`LinemodModel.save`, read back without pickle): ``linemod.json`` (format, the
training conf, per object its views folder, class id and template count), OpenCV's
``templates_<class>.yml.gz`` (``Detector.writeClasses``) and ``poses.npz`` (per template its pose,
centre offset, distance and depth samples).
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gen.conf import merge
from gen.errors import ConfError, FormatError, InputError, OutputError
from gen.formats.viewfile import INDEX

from . import pipeline, verification
from .filtering import Mode
from .voting import ray_rotations

FORMAT = "patchvote-linemod/1"
PIN = "opencv-contrib-python-headless==5.1.0.95"
TRAIN_DEFAULTS = {
    "distances_mm": [600.0, 800.0, 1000.0, 1250.0, 1500.0],   # template distances (views rescaled to them)
    "inplane": 12,             # in-plane turns per view, evenly over 360 degrees
    "pyramid_T": [5, 8],       # LINEMOD's spreading T per pyramid level (getDefaultLINEMOD's)
    "colour": {"weak_threshold": 10.0, "num_features": 63, "strong_threshold": 55.0},
    "depth": {"distance_threshold": 2000, "difference_threshold": 50, "num_features": 63, "extract_threshold": 2},
    "depth_samples": 64,       # mask pixels per template whose depth offsets place a match in depth
    "margin_px": 16,           # around the warped view (the quantisation looks a few pixels beyond the mask)
    "seed": 0,
}
# what the baseline shares with our detector: the same keys, defaults and presets (detect.pipeline)
SHARED = ("hypotheses", "round_robin", "hypotheses_per_target", "best_per_target", "verification", "nms_fraction",
          "max_detections")
DEFAULTS = {**{k: pipeline.DEFAULTS[k] for k in SHARED}, "linemod": {
    "threshold": 80.0,         # LINEMOD similarity, percent: matches below it are dropped (the paper: 80)
    "max_candidates": None,    # hypotheses per object before choosing (None: as pipeline.candidates)
    "per_place": None,         # rotations kept at one place (None: any number; LINEMOD's ranking of them is weak)
    "distinct_deg": 20.0,      # ... at least this far apart
    "depth_tol_mm": 10.0,      # the depth cluster's half width
    "front_share": 0.5,        # the nearest cluster with this share of the densest one's samples (1: the densest)
    "min_depth_samples": 8,    # a match with fewer depth samples in its cluster makes no hypothesis
    "chunk": 256,              # matches placed in depth at a time
}}


def _cv2():
    """cv2 with its linemod module, else InputError naming the extra to install."""
    try:
        import cv2
    except ImportError:
        cv2 = None
    if cv2 is None or not hasattr(cv2, "linemod"):
        got = "cv2 is not installed" if cv2 is None else f"cv2 {cv2.__version__} has no linemod module"
        raise InputError(f"the LINEMOD baseline needs OpenCV's contrib modules ({got}): pip install -e '.[linemod]' "
                         f"(or pip install {PIN}; no other opencv package in the same environment)")
    return cv2


def resolve_train(**overrides) -> dict:
    return merge(TRAIN_DEFAULTS, overrides, "linemod training")


def resolve(preset: str = "default", **overrides) -> dict:
    """DEFAULTS, then the shared keys of our detector's preset (:data:`detect.pipeline.PRESETS`), then overrides."""
    if preset not in pipeline.PRESETS:
        raise ConfError(f"preset {preset!r} is unknown; expected one of {sorted(pipeline.PRESETS)}")
    shared = {k: v for k, v in pipeline.PRESETS[preset].items() if k in SHARED}
    return merge(merge(DEFAULTS, shared, "detect linemod"), overrides, "detect linemod")


def _detector(cv2, conf: dict):
    c, d = conf["colour"], conf["depth"]
    mods = [cv2.linemod.ColorGradient_create(float(c["weak_threshold"]), int(c["num_features"]),
                                             float(c["strong_threshold"])),
            cv2.linemod.DepthNormal_create(int(d["distance_threshold"]), int(d["difference_threshold"]),
                                           int(d["num_features"]), int(d["extract_threshold"]))]
    return cv2.linemod.Detector(mods, [int(t) for t in conf["pyramid_T"]])


@dataclass
class LinemodModel:
    """LINEMOD's detector (cv2) and per object: 'class_id', 'views' (folder), 'centre' (3,) mm (the
    views' look-at point, model frame) and per template 'R' (n, 3, 3) model -> template camera,
    'offset' (n, 2) px (the centre's pixel from the template's top left), 'distance' (n,) mm,
    'samples' (n, S, 3) (dx px, dy px, centre depth - pixel depth mm; NaN rows unused)."""
    detector: object
    conf: dict
    objects: dict
    _surfaces: dict = field(default_factory=dict, repr=False)

    def surface(self, oid: int):
        """The object's :class:`detect.surface.SurfaceModel` from its views folder's model.npz (loaded once)."""
        if oid not in self._surfaces:
            from gen.viewplan import load_model

            from .surface import sample_surface
            p = Path(self.objects[oid]["views"]) / "model.npz"
            if not p.is_file():
                raise InputError(f"object {oid}: {p} is not found; the views folder the LINEMOD model was trained "
                                 f"on must stay where it was (its mesh is what verification renders)")
            m = load_model(p)
            self._surfaces[oid] = sample_surface(m["vertices"], m["faces"])
        return self._surfaces[oid]

    def record(self) -> dict:
        return {"format": FORMAT, "conf": self.conf, "objects": {str(o): {
            "class_id": r["class_id"], "views": r["views"], "views_sha256": r["views_sha256"],
            "centre": [float(x) for x in r["centre"]], "templates": int(len(r["R"]))} for o, r in self.objects.items()}}

    def save(self, folder) -> Path:
        from gen.formats.fileio import atomic_write_bytes, ensure_writable_dir

        folder = Path(folder).resolve()
        ensure_writable_dir(folder)
        (folder / "linemod.json").unlink(missing_ok=True)   # written last: a folder without it is unfinished
        self.detector.writeClasses(_pattern(folder))
        np.savez(folder / "poses.npz", **{f"{o}.{k}": r[k] for o, r in self.objects.items()
                                          for k in ("R", "offset", "distance", "samples")})
        atomic_write_bytes(folder / "linemod.json", json.dumps(self.record(), indent=1).encode())
        return folder


def _pattern(folder: Path) -> str:
    if "%" in str(folder):
        raise InputError(f"{folder}: OpenCV names the template files by a printf pattern; choose a folder "
                         f"without '%' in its path")
    return str(folder / "templates_%s.yml.gz")


def load(folder) -> LinemodModel:
    """A model saved by :meth:`LinemodModel.save` (JSON, OpenCV YAML and an npz without pickles)."""
    cv2 = _cv2()
    folder = Path(folder)
    path = folder / "linemod.json"
    try:
        rec = json.loads(path.read_text())
        if rec.get("format") != FORMAT:
            raise ValueError(f"format {rec.get('format')!r}, expected {FORMAT!r}")
        objs = {int(o): dict(r) for o, r in rec["objects"].items()}
        det = _detector(cv2, resolve_train(**rec["conf"]))
        det.readClasses([r["class_id"] for r in objs.values()], _pattern(folder.resolve()))
        with np.load(folder / "poses.npz", allow_pickle=False) as z:
            for o, r in objs.items():
                r.update({k: z[f"{o}.{k}"] for k in ("R", "offset", "distance", "samples")})
                r["centre"] = np.asarray(r["centre"], np.float64)
                n = det.numTemplates(r["class_id"])
                if not len(r["R"]) == n == r["templates"]:
                    raise ValueError(f"object {o}: {len(r['R'])} poses and {n} templates read, "
                                     f"{r['templates']} recorded")
    except (OSError, ValueError, KeyError, TypeError, AttributeError, cv2.error) as exc:
        raise FormatError(f"{folder}: not a LINEMOD model ({type(exc).__name__}: {str(exc).strip()[:200]}); train "
                          f"it again (detect linemod --overwrite)") from None
    return LinemodModel(det, resolve_train(**rec["conf"]), objs)


def check_views(views_dirs: dict) -> dict:
    """{obj_id: resolved views folder}; InputError naming a folder that is missing or holds no views.json."""
    out = {}
    for oid, d in views_dirs.items():
        d = Path(d).resolve()
        if not d.is_dir():
            raise InputError(f"object {oid}: views folder {d} is not found; render it with gen render-views")
        if not (d / INDEX).is_file():
            raise InputError(f"object {oid}: {d} holds no {INDEX}; it is not a views folder (gen render-views)")
        out[int(oid)] = d
    return out


def trained(views_dirs: dict, conf: dict | None, folder, overwrite: bool = False, log=None) -> LinemodModel:
    """The model saved in ``folder`` if it was trained on these views (folders and the sha256 of their
    views.json) with this training conf, else one trained and saved there; OutputError where another
    model is there and ``overwrite`` is not given."""
    folder, dirs, c = Path(folder), check_views(views_dirs), resolve_train(**(conf or {}))
    if (folder / "linemod.json").is_file():
        try:
            rec = json.loads((folder / "linemod.json").read_text())
            have = {o: [r["views"], r["views_sha256"]] for o, r in rec["objects"].items()}
        except (ValueError, KeyError, TypeError, AttributeError):
            rec, have = {}, None
        want = {str(o): [str(d), hashlib.sha256((d / INDEX).read_bytes()).hexdigest()] for o, d in dirs.items()}
        if rec.get("conf") == c and have == want:
            return load(folder)
        if not overwrite:
            raise OutputError(f"{folder} holds a LINEMOD model trained on other views or with another training conf; "
                              f"pass --overwrite to train it again or choose another --model")
    model = train(dirs, c, log)
    model.save(folder)
    return model


def train(views_dirs: dict, conf: dict | None = None, log=None) -> LinemodModel:
    """LINEMOD templates of every view of every object ({obj_id: views folder}; module docstring)."""
    from gen.formats.viewfile import read_view, read_views_index

    dirs = check_views(views_dirs)
    c = resolve_train(**(conf or {}))
    if int(c["inplane"]) < 1 or not c["distances_mm"] or min(c["distances_mm"]) <= 0:
        raise ConfError(f"linemod training: inplane {c['inplane']} and distances_mm {c['distances_mm']}: expected "
                        f"at least one in-plane turn and positive distances")
    cv2 = _cv2()
    det = _detector(cv2, c)
    S, pad = int(c["depth_samples"]), int(c["margin_px"])
    objects = {}
    for oid, d in dirs.items():
        t_start = time.perf_counter()
        idx = read_views_index(d)
        K = np.asarray(idx["K"], np.float64)
        centre = np.asarray(idx.get("centre", [0.0, 0.0, 0.0]), np.float64)
        cls = f"obj_{oid:06d}"
        rec = {"R": [], "offset": [], "distance": [], "samples": []}
        rng = np.random.default_rng(int(c["seed"]) + oid)
        for v in idx["views"]:
            V = read_view(d / v["file"], crop=True)
            Rv = np.reshape(v["R"], (3, 3))
            d0 = float((Rv @ centre + np.asarray(v["t"]))[2])
            x0, y0 = V["box"][:2]
            rgb = np.clip(V["rgb"] * 255 + 0.5, 0, 255).astype(np.uint8)
            msk = V["mask"].astype(np.uint8) * 255
            h, w = msk.shape
            corners = np.array([[0, 0, 1], [w, 0, 1], [0, h, 1], [w, h, 1]], np.float64)
            for dist in c["distances_mm"]:
                s = d0 / float(dist)
                for k in range(int(c["inplane"])):
                    A = cv2.getRotationMatrix2D((K[0, 2] - x0, K[1, 2] - y0), 360.0 * k / int(c["inplane"]), s)
                    cor = corners @ A.T
                    lo = np.floor(cor.min(0)) - pad
                    A[:, 2] -= lo
                    size = (int(np.ceil(cor[:, 0].max()) + pad - lo[0]), int(np.ceil(cor[:, 1].max()) + pad - lo[1]))
                    m2 = cv2.warpAffine(msk, A, size, flags=cv2.INTER_NEAREST)
                    z2 = cv2.warpAffine(V["depth"], A, size, flags=cv2.INTER_NEAREST) + np.float32(dist - d0)
                    z2 = np.where(m2 > 0, np.clip(np.rint(z2), 1, 65535), 0).astype(np.uint16)
                    tid, bb = det.addTemplate([cv2.warpAffine(rgb, A, size, flags=cv2.INTER_LINEAR), z2], cls, m2)
                    if tid < 0:
                        continue                      # too few features (a sliver of a view)
                    if tid != len(rec["R"]):
                        raise RuntimeError(f"LINEMOD template id {tid}, expected {len(rec['R'])}")
                    Rz = np.eye(3)
                    Rz[:2, :2] = A[:, :2] / s         # the image turn is the camera's turn about its axis
                    cx, cy = A @ [K[0, 2] - x0, K[1, 2] - y0, 1.0]
                    rows, cols = np.nonzero(m2)
                    pick = rng.choice(len(rows), min(S, len(rows)), replace=False)
                    smp = np.full((S, 3), np.nan, np.float32)
                    smp[: len(pick)] = np.stack([cols[pick] - bb[0], rows[pick] - bb[1],
                                                 dist - z2[rows[pick], cols[pick]].astype(np.float64)], 1)
                    rec["R"].append(Rz @ Rv)
                    rec["offset"].append((cx - bb[0], cy - bb[1]))
                    rec["distance"].append(dist)
                    rec["samples"].append(smp)
        if not rec["R"]:
            raise InputError(f"object {oid}: no view of {d} gave a LINEMOD template (too few gradients or normals)")
        objects[oid] = {"class_id": cls, "views": str(d), "centre": centre,
                        "views_sha256": hashlib.sha256((d / INDEX).read_bytes()).hexdigest(),
                        "R": np.asarray(rec["R"]), "offset": np.asarray(rec["offset"], np.float32),
                        "distance": np.asarray(rec["distance"], np.float32), "samples": np.asarray(rec["samples"])}
        if log is not None:
            print(f"linemod: object {oid}: {len(rec['R'])} templates from {len(idx['views'])} views "
                  f"({time.perf_counter() - t_start:.0f} s)", file=log, flush=True)
    return LinemodModel(det, c, objects)


def _padded(img: np.ndarray, mult: int) -> np.ndarray:
    h, w = img.shape[:2]
    return np.pad(img, [(0, -h % mult), (0, -w % mult)] + [(0, 0)] * (img.ndim - 2))


def match(model: LinemodModel, rgb, depth, objects, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """LINEMOD's matches at or above the threshold: (n, 4) float64 (x, y, template id, similarity %)
    and (n,) int obj_ids, best first. The images are zero-padded to what its pyramid needs."""
    T = [int(t) * 2 ** i for i, t in enumerate(model.conf["pyramid_T"])]
    mult = int(np.lcm.reduce(T))
    z16 = np.clip(np.rint(depth), 0, 65535).astype(np.uint16)
    ids = {model.objects[o]["class_id"]: o for o in objects}
    found, _ = model.detector.match([_padded(rgb, mult), _padded(z16, mult)], float(threshold), list(ids))
    arr = np.array([(m.x, m.y, m.template_id, m.similarity) for m in found], np.float64).reshape(-1, 4)
    return arr, np.array([ids[m.class_id] for m in found], np.int64)


def place_in_depth(r: dict, m: np.ndarray, depth: np.ndarray, K: np.ndarray, tol: float, least: int,
                   share: float = 0.5):
    """Matches m (n, 4) of one object -> (centres (n, 3) mm camera frame, rotations (n, 3, 3)); a
    centre is NaN where fewer than ``least`` depth samples agree (module docstring)."""
    h, w = depth.shape
    tid = m[:, 2].astype(np.int64)
    smp = r["samples"][tid].astype(np.float64)
    px = np.rint(m[:, :1] + smp[..., 0])
    py = np.rint(m[:, 1:2] + smp[..., 1])
    ok = np.isfinite(px) & (px >= 0) & (px < w) & (py >= 0) & (py < h)
    z = np.where(ok, depth[np.where(ok, py, 0).astype(np.int64), np.where(ok, px, 0).astype(np.int64)], 0)
    cand = np.where(ok & (z > 0), z + smp[..., 2], np.nan)
    with np.errstate(invalid="ignore"):
        near = np.abs(cand[:, :, None] - cand[:, None, :]) <= tol          # NaN is near nothing
        cnt = near.sum(2)
        # the nearest cluster holding at least ``share`` as many samples as the densest: the object is in
        # front of what lies around it (a template spilling onto the table behind placed it in the table)
        front = np.where(cnt >= share * cnt.max(1, keepdims=True), np.nan_to_num(cand, nan=np.inf), np.inf)
        best = np.argmin(front, 1)
        inl = near[np.arange(len(m)), best]
    cnt = inl.sum(1)
    Z = np.array([np.median(c[i]) if n >= least else np.nan for c, i, n in zip(cand, inl, cnt)]).reshape(-1)
    uv = m[:, :2] + r["offset"][tid]
    ray = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(m))], 1)
    C = ray_rotations(np.tile([0.0, 0.0, 1.0], (len(m), 1)), ray)
    return ray * Z[:, None], C @ r["R"][tid]


def hypotheses(model: LinemodModel, arr, obj_ids, depth, K, objects, per_object: int, c: dict) -> tuple[list, list]:
    """The matches as :class:`detect.filtering.Mode` (support: similarity / 100; votes: none), per
    object at most ``per_object``, best first, and per mode its (template id, x, y)."""
    L = c["linemod"]
    modes, where = [], []
    for o in objects:
        r = model.objects[o]
        mine = np.flatnonzero(obj_ids == o)
        reach = c["nms_fraction"] * model.surface(o).diameter
        places: list = []               # [(centre, [rotations])]
        taken = 0
        for lo in range(0, len(mine), int(L["chunk"])):
            part = arr[mine[lo: lo + int(L["chunk"])]]
            P, R = place_in_depth(r, part, depth, K, float(L["depth_tol_mm"]), int(L["min_depth_samples"]),
                                  float(L["front_share"]))
            for j in np.flatnonzero(np.isfinite(P).all(1)):
                pl = next((p for p in places if np.linalg.norm(p[0] - P[j]) < reach), None)
                if pl is None:
                    places.append((P[j], [R[j]]))
                elif (L["per_place"] is None or len(pl[1]) < int(L["per_place"])) and all(
                        np.arccos(np.clip((np.trace(q.T @ R[j]) - 1) / 2, -1, 1)) > np.radians(L["distinct_deg"])
                        for q in pl[1]):
                    pl[1].append(R[j])
                else:
                    continue
                modes.append(Mode(o, P[j], R[j], float(part[j, 3]) / 100, np.zeros(0, np.int64), float(part[j, 3])))
                where.append((int(part[j, 2]), int(part[j, 0]), int(part[j, 1])))
                taken += 1
                if taken >= per_object:
                    break
            if taken >= per_object:
                break
    order = sorted(range(len(modes)), key=lambda i: -modes[i].support)
    return [modes[i] for i in order], [where[i] for i in order]


class LinemodDetector:
    """A :class:`LinemodModel` and the resolved conf, called like :class:`detect.pipeline.Detector`."""

    def __init__(self, model: LinemodModel, conf: dict | None = None, preset: str = "default"):
        self.lm = model
        self.conf = resolve(preset, **(conf or {}))

    def model(self, oid: int):
        return self.lm.surface(oid)

    def __call__(self, rgb, depth, K, objects=None, info: dict | None = None) -> list:
        return run(self, rgb, depth, K, objects, info)


def run(det: LinemodDetector, rgb, depth, K, objects=None, info: dict | None = None) -> list:
    """One frame: LINEMOD's matches -> poses -> our verification (module docstring). ``info``, if
    given, receives 'timings' (ms: matching, pose, verification, total), 'matches' (n, 5): x, y,
    template id, similarity, obj_id, 'modes' (the hypotheses) and 'hypotheses' (every verified pose
    with its check, its 'template' id and match 'xy')."""
    c, lm = det.conf, det.lm
    rgb, depth, K = pipeline.check_frame(rgb, depth, K)
    if objects is not None:
        objects = sorted({int(o) for o in objects})
        unknown = [o for o in objects if o not in lm.objects]
        if unknown:
            raise InputError(f"objects {unknown} are not in the LINEMOD model (it holds {sorted(lm.objects)})")
    looked = objects or sorted(lm.objects)
    tm = {}
    t0 = time.perf_counter()
    arr, oids = match(lm, rgb, depth, looked, c["linemod"]["threshold"])
    tm["matching"] = 1000 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    per = pipeline.candidates(dict(c, filtering={"max_candidates": c["linemod"]["max_candidates"]}), len(looked),
                              bool(objects))
    modes, where = hypotheses(lm, arr, oids, depth, K, looked, per, c)
    tm["pose"] = 1000 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    frame = verification.prepare_frame(depth, K)
    chosen = pipeline.choose(modes, objects, c)
    index = {id(m): w for m, w in zip(modes, where)}
    starts = [m.centroid - m.R @ lm.objects[m.obj_id]["centre"] for m in chosen]
    found, hyps = pipeline.verify(det.model, chosen, starts, frame, objects, c)
    for h, m in zip(hyps, chosen):
        h["template"], h["xy"] = index[id(m)][0], list(index[id(m)][1:])
    tm["verification"] = 1000 * (time.perf_counter() - t0)
    tm["total"] = sum(tm.values())
    if info is not None:
        info.update(timings=tm, matches=np.concatenate([arr, oids[:, None]], 1), modes=modes, hypotheses=hyps)
    return found


def detect_linemod(rgb, depth, K, model: LinemodModel, objects=None, info: dict | None = None,
                   preset: str = "default", **conf) -> list:
    """One frame through a fresh :class:`LinemodDetector` (for many frames make one and call it)."""
    return LinemodDetector(model, conf, preset)(rgb, depth, K, objects, info)
