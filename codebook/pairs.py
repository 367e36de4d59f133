"""Training pairs for a metric loss: a scene patch and the view patch of the same surface point.

``main(conf, inputs, output, overwrite=False, views=..., eval_split=None) -> Path`` (hloc style;
skips work on disk). inputs: BOP scenes with ground truth and object coordinates (``xyz/``):
the project's generated scenes, or the ``train`` split of ``gen semireal`` (real colour). views:
the folder of the codebook's view folders, ``obj_<id:06d>`` (``gen render-views``: EXRs with
object coordinates).

Per annotated instance of a frame whose object has a views folder: the view whose viewing
direction (from the views' look-at centre to the camera, model frame) is nearest to the frame's,
and among those within ``direction_slack_deg`` of it the one whose in-plane roll about the optical
axis is nearest; then ``per_instance`` patch centres drawn at random among the instance's visible
pixels with depth and object coordinates, each matched to the view pixel whose object coordinates
are nearest. A centre whose nearest view point lies farther than ``tolerance_mm`` (the surface
point is hidden in that view, or off its edge) gives no pair: it is dropped and counted, per
frame and object, in the record.

Output ``<output>`` (.npz): ``scene`` and ``view`` (N, 4, 32, 32) float32 patches in [-1, 1]
(:func:`codebook.patches.extract_patches`; row i of both is one pair), ``scene_xyz`` and
``view_xyz`` (N, 3) float32 mm (model frame) of the two centres, ``obj_id``, ``image_id``,
``view_id`` (N,) int32, ``scene_uv`` and ``view_uv`` (N, 2) int32 pixels, ``direction_deg`` and
``roll_deg`` (N,) float32 (how far the chosen view's direction and roll are from the frame's).
``<output>.json`` records the inputs, the configuration, and per frame and object the pairs kept
and dropped.

Refused, naming the frames: a semi-real input whose ``split.json`` is not the ``train`` split;
with ``eval_split`` (an evaluation split's ``split.json`` or its dataset folder), an input of the
same source whose image ids overlap the evaluation ids; a benchmark set (:func:`codebook.pool.
refuse_benchmark`); inputs that give no pair at all.
"""
from __future__ import annotations

import io
import json
import math
import sys
from collections import OrderedDict
from pathlib import Path

import numpy as np

from gen.conf import merge
from gen.errors import ConfError, InputError
from gen.formats.bopscene import BopScene, find_scenes
from gen.formats.bopwrite import read_xyz
from gen.formats.fileio import atomic_write_bytes
from gen.formats.lock import output_lock
from gen.rotations import inplane_deg

from .patches import extract_patches
from .pool import refuse_benchmark, up_to_date

DEFAULTS = {"per_instance": 16, "tolerance_mm": 3.0, "direction_slack_deg": 2.0, "seed": 0,
            "metric_size_mm": 50.0}
VIEW_CACHE = 16   # full-size views kept in memory (consecutive frames mostly pick the same views)


def check_conf(c: dict) -> dict:
    """Refuse settings out of range (ConfError naming the key and value); returns ``c``."""
    def bad(k, want):
        raise ConfError(f"pairs setting {k}={json.dumps(c[k])}: expected {want}; fix --set {k}=...")

    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    if not isinstance(c["per_instance"], int) or isinstance(c["per_instance"], bool) or c["per_instance"] < 1:
        bad("per_instance", "a whole number >= 1 (patch centres drawn per annotated instance)")
    if not number(c["tolerance_mm"]) or not 0 < c["tolerance_mm"] <= 20:
        bad("tolerance_mm", "a distance in mm in (0, 20] between the two centres' object coordinates")
    if not number(c["direction_slack_deg"]) or not 0 <= c["direction_slack_deg"] <= 45:
        bad("direction_slack_deg", "degrees in [0, 45]")
    if not isinstance(c["seed"], int) or isinstance(c["seed"], bool) or c["seed"] < 0:
        bad("seed", "a whole number >= 0")
    if not number(c["metric_size_mm"]) or c["metric_size_mm"] <= 0:
        bad("metric_size_mm", "a patch size in mm > 0")
    return c


def _ids_text(ids) -> str:
    ids = sorted(int(i) for i in ids)
    return ", ".join(map(str, ids[:12])) + (f" ... ({len(ids)} in all)" if len(ids) > 12 else "")


def read_split(path) -> dict:
    """The ``split.json`` at ``path`` (the file or its dataset folder): {'split', 'source',
    'image_ids'}; InputError naming the file when it is absent or malformed."""
    p = Path(path)
    p = p / "split.json" if p.is_dir() else p
    try:
        s = json.loads(p.read_text())
        ids = [int(i) for i in s["image_ids"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{p}: not a readable split.json of gen semireal ({exc}); give the evaluation "
                         f"split's split.json or its dataset folder") from None
    return {"split": s.get("split"), "source": s.get("source"), "image_ids": ids, "path": str(p)}


def _split_of(folder: Path) -> dict | None:
    for q in [folder, *folder.parents]:
        if (q / "split.json").is_file():
            return read_split(q / "split.json")
    return None


def check_split(scene: Path, image_ids, eval_split: dict | None) -> None:
    """Refuse frames ``image_ids`` of ``scene`` that are not training frames, InputError naming them:
    a semi-real split (``split.json`` at or above ``scene``) other than 'train'; ids also in
    ``eval_split`` (:func:`read_split`) for a split of the same source; a benchmark set."""
    refuse_benchmark(scene, frames=_ids_text(image_ids))
    own = _split_of(scene)
    # ids are comparable only between splits of one source scene (or where a source is not recorded)
    related = (own is not None and eval_split is not None
               and (None in (own["source"], eval_split["source"]) or own["source"] == eval_split["source"]))
    clash = sorted(set(int(i) for i in image_ids) & set(eval_split["image_ids"])) if related else []
    if clash:
        raise InputError(f"{scene}: frames {_ids_text(clash)} are also in the evaluation split "
                         f"{eval_split['path']} (source {eval_split['source']}); evaluation frames stay unseen: "
                         f"mine pairs from frames of the train split that the evaluation split does not hold")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


class ObjectViews:
    """One object's views folder: directions and rotations of its views, and a small cache of
    the views' images with a k-d tree of their object coordinates."""

    def __init__(self, folder: Path, cache: OrderedDict):
        from .entries import read_views
        self.dir = folder
        self.index = read_views(folder)
        self.K = np.asarray(self.index["K"], np.float64)
        self.centre = np.asarray(self.index["centre"], np.float64)
        self.R = np.stack([np.asarray(v["R"], np.float64).reshape(3, 3) for v in self.index["views"]])
        t = np.stack([np.asarray(v["t"], np.float64) for v in self.index["views"]])
        pos = -np.einsum("vji,vj->vi", self.R, t)          # camera centres, model frame
        self.dirs = (pos - self.centre) / np.linalg.norm(pos - self.centre, axis=1, keepdims=True)
        self.cache = cache

    def choose(self, R: np.ndarray, t: np.ndarray, slack_deg: float) -> tuple[int, float, float]:
        """(view index, direction angle deg, roll deg) of the view nearest to pose (R, t)."""
        d = _unit(-R.T @ t - self.centre)
        ang = np.degrees(np.arccos(np.clip(self.dirs @ d, -1, 1)))
        cand = np.nonzero(ang <= ang.min() + slack_deg)[0]
        rolls = inplane_deg(R[None], self.R[cand])   # the view camera's turn to the scene's
        k = int(np.argmin(np.abs(rolls)))
        return int(cand[k]), float(ang[cand[k]]), float(rolls[k])

    def view(self, i: int) -> dict:
        """View i: its read_view dict plus ``tree`` (scipy cKDTree of its object points) and
        ``uv`` (M, 2) the pixels of those points."""
        from scipy.spatial import cKDTree

        from gen.formats.viewfile import read_view
        key = (str(self.dir), i)
        if key in self.cache:
            self.cache.move_to_end(key)
            return self.cache[key]
        r = read_view(self.dir / self.index["views"][i]["file"])
        ok = r["mask"] & np.isfinite(r["xyz"]).all(2)
        vv, uu = np.nonzero(ok)
        r["uv"] = np.stack([uu, vv], 1).astype(np.int64)
        r["tree"] = cKDTree(r["xyz"][vv, uu].astype(np.float64))
        self.cache[key] = r
        if len(self.cache) > VIEW_CACHE:
            self.cache.popitem(last=False)
        return r


def mine_instance(frame: dict, xyz: np.ndarray, inst: np.ndarray, j: int, views: ObjectViews, c: dict,
                  rng: np.random.Generator) -> tuple[dict | None, int, int]:
    """Pairs of gt instance j of a frame: (columns or None, centres tried, centres dropped)."""
    e = frame["gt"][j]
    ok = (inst == j + 1) & (frame["depth"] > 0) & np.isfinite(xyz).all(2)
    vv, uu = np.nonzero(ok)
    if not len(vv):
        return None, 0, 0
    pick = rng.choice(len(vv), min(int(c["per_instance"]), len(vv)), replace=False)
    suv = np.stack([uu[pick], vv[pick]], 1).astype(np.int64)
    sxyz = xyz[suv[:, 1], suv[:, 0]].astype(np.float64)
    vi, ang, roll = views.choose(e["R"], e["t"], float(c["direction_slack_deg"]))
    v = views.view(vi)
    dist, nn = v["tree"].query(sxyz)
    keep = dist <= float(c["tolerance_mm"])
    suv, sxyz, vuv = suv[keep], sxyz[keep], v["uv"][nn[keep]]
    sp, sk = extract_patches(frame["rgb"], frame["depth"], frame["K"], suv, c["metric_size_mm"])
    suv, sxyz, vuv = suv[sk], sxyz[sk], vuv[sk]
    vp, vk = extract_patches(v["rgb"], v["depth"], views.K, vuv, c["metric_size_mm"])
    sp, suv, sxyz, vuv = sp[vk], suv[vk], sxyz[vk], vuv[vk]
    tried, n = len(pick), len(vk)
    if not n:
        return None, tried, tried
    cols = {"scene": sp, "view": vp, "scene_xyz": sxyz.astype(np.float32),
            "view_xyz": v["xyz"][vuv[:, 1], vuv[:, 0]].astype(np.float32),
            "obj_id": np.full(n, int(e["obj_id"]), np.int32), "image_id": np.full(n, int(frame["im_id"]), np.int32),
            "view_id": np.full(n, int(views.index["views"][vi]["id"]), np.int32),
            "scene_uv": suv.astype(np.int32), "view_uv": vuv.astype(np.int32),
            "direction_deg": np.full(n, ang, np.float32), "roll_deg": np.full(n, roll, np.float32)}
    return cols, tried, tried - n


def find_pair_scenes(inputs, eval_split: dict | None) -> list[Path]:
    """The scene folders below ``inputs``, each checked by :func:`check_split` (before any work)."""
    scenes = []
    for inp in inputs:
        found = find_scenes(Path(inp))
        if not found:
            raise InputError(f"{inp}: no BOP scene folder (scene_camera.json, rgb/, depth/) at or below it; give "
                             f"the train split of gen semireal or generated scenes")
        for s in found:
            sc = BopScene(s)
            check_split(Path(s), sc.image_ids(), eval_split)
            if not (Path(s) / "xyz").is_dir():
                raise InputError(f"{s}: no xyz/ object coordinates; pairs need them (gen render-scenes and gen "
                                 f"semireal write them)")
        scenes += [Path(s) for s in found]
    return scenes


def main(conf: dict, inputs, output, overwrite: bool = False, views=None, eval_split=None, log=None) -> Path:
    """Mine the pairs; returns the .npz path (resolved). Skips the work if ``output`` exists with
    the same record. Everything is checked before anything is written."""
    log = sys.stderr if log is None else log
    c = check_conf(merge(DEFAULTS, conf, "pairs"))
    if views is None or not Path(views).is_dir():
        raise InputError(f"views={views}: expected the folder of the codebook's view folders (obj_<id:06d>, "
                         f"gen render-views)")
    views = Path(views).resolve()
    output = Path(output).resolve()
    inputs = [Path(inputs).resolve()] if isinstance(inputs, (str, Path)) else [Path(p).resolve() for p in inputs]
    ev = read_split(eval_split) if eval_split is not None else None
    scenes = find_pair_scenes(inputs, ev)
    output.parent.mkdir(parents=True, exist_ok=True)
    record = {"conf": c, "inputs": [str(p) for p in inputs], "views": str(views),
              "eval_split": None if ev is None else ev["path"]}
    with output_lock(output, "codebook pairs", is_file=True, log=log):
        rec_path = output.with_suffix(".json")
        if up_to_date(output, record, overwrite, "pairs", "mined", log):
            return output
        cols, per = _mine(c, scenes, views, log)
        buf = io.BytesIO()
        np.savez(buf, **cols)
        atomic_write_bytes(output, buf.getvalue())
        summary = {"pairs": int(len(cols["obj_id"])), "dropped": sum(r["dropped"] for r in per),
                   "direction_deg_median": float(np.median(cols["direction_deg"])),
                   "roll_deg_abs_median": float(np.median(np.abs(cols["roll_deg"])))}
        atomic_write_bytes(rec_path, json.dumps(dict(record, **summary, per_frame=per), indent=1).encode())
        print(f"pairs: wrote {output}: {summary['pairs']} pairs, {summary['dropped']} centres without a match "
              f"within {c['tolerance_mm']} mm dropped", file=log)
    return output


def _mine(c: dict, scenes: list[Path], views: Path, log) -> tuple[dict, list]:
    objects: dict = {}
    cache: OrderedDict = OrderedDict()
    parts, per, tried_names = [], [], set()
    n_frames = 0
    for s in scenes:
        sc = BopScene(s)
        for im in sc.image_ids():
            f = sc.frame(im)
            if not f["gt"]:
                continue
            xyz, inst = read_xyz(sc.path("xyz", im))
            n_frames += 1
            for j, e in enumerate(f["gt"]):
                oid = int(e["obj_id"])
                folder = views / f"obj_{oid:06d}"
                row = {"scene": str(s), "image_id": int(im), "obj_id": oid}
                if not (folder / "views.json").is_file():
                    per.append(dict(row, kept=0, dropped=0, note="no views folder"))
                    continue
                if oid not in objects:
                    objects[oid] = ObjectViews(folder, cache)
                tried_names.add(oid)
                rng = np.random.default_rng([int(c["seed"]), int(im), j])
                got, tried, dropped = mine_instance(f, xyz, inst, j, objects[oid], c, rng)
                per.append(dict(row, kept=tried - dropped, dropped=dropped))
                if got is not None:
                    parts.append(got)
            if n_frames % 10 == 0:
                print(f"pairs: {n_frames} frames, {sum(len(p['obj_id']) for p in parts)} pairs", file=log, flush=True)
    if not parts:
        frames = sorted({(r["scene"], r["image_id"]) for r in per})
        where = "; ".join(f"{Path(sc).name} image {im}" for sc, im in frames[:12]) or "none with ground truth"
        objs = sorted({r["obj_id"] for r in per})
        why = (f"none has a views folder in {views}" if not tried_names else
               f"no patch centre has a view point within {c['tolerance_mm']} mm of its surface point")
        raise InputError(f"no pair: of frames [{where}{' ...' if len(frames) > 12 else ''}] and objects {objs}, "
                         f"{why}; check that the views are of these objects' meshes (same model frame) or raise "
                         f"tolerance_mm")
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}, per


if __name__ == "__main__":   # the command line is codebook/cli.py's
    sys.exit("python -m codebook.pairs: run 'codebook pairs' instead (codebook pairs --help)")
