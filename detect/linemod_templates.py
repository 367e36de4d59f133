"""The LINEMOD baseline's templates and their model on disk; :mod:`detect.linemod` detects with them
(and re-exports this module's public names: ``linemod.train``, ``linemod.load`` ...).

Templates (:func:`train`): colour gradients and depth normals (``cv2.linemod.getDefaultLINEMOD``'s
modalities) of every view of ``gen render-views``, inside its mask. The views look at the object
from one distance with no in-plane turn, and LINEMOD is neither scale- nor rotation-invariant, so
each view is also warped in 2D: turned about the principal point by ``inplane`` steps of the full
turn (exact: the camera turned about its optical axis) and scaled by d / d' about it with its depth
moved by d' - d (a view at distance d taken for one at d': exact for the object's centre plane, a
few per cent off in perspective), for every d' of ``distances_mm``. No view is rendered again.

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
        """The object's :class:`gen.surface.SurfaceModel` from its views folder's model.npz (loaded once)."""
        if oid not in self._surfaces:
            from gen.surface import sample_surface
            from gen.viewplan import read_mesh
            p = Path(self.objects[oid]["views"]) / "model.npz"
            if not p.is_file():
                raise InputError(f"object {oid}: {p} is not found; the views folder the LINEMOD model was trained "
                                 f"on must stay where it was (its mesh is what verification renders)")
            m = read_mesh(p)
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
