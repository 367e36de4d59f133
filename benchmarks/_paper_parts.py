"""The measurements of ``benchmarks/paper_tables.py``, one function per part of the report.

Every part takes the run's :class:`Inputs` and returns a JSON-able dict of what it measured
(rates as fractions, times in seconds or ms as named); :mod:`benchmarks.paper_tables` caches it,
times it and writes the report. Detections go through the project's own stages
(:func:`detect.run.main`, :func:`detect.run.linemod`, :func:`detect.eval.main`), each into its own
folder under ``work/``, so a stopped report resumes frame by frame.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

from benchmarks.sets import EXTRA_IDS, LMO_IDS, MARKER

ALL_IDS = tuple(sorted(LMO_IDS + EXTRA_IDS))   # lm13's: the 8 LM-O objects and 5 of lm_extra_models
NAMES = {1: "ape", 2: "benchvise", 4: "camera", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox",
         11: "glue", 12: "holepuncher", 13: "iron", 14: "lamp", 15: "phone"}
# The paper's Table 4 (detection rate, LineMOD protocol, km 0.1, real LineMOD), rows "Us" and
# LINEMOD [Hinterstoisser 2012]; Table 5 (F1, the Tejani protocol), the same rows.
PAPER_RATE = {1: 96.9, 2: 94.1, 4: 97.7, 5: 95.2, 6: 97.4, 8: 96.2, 9: 97.3, 10: 99.9, 11: 78.6, 12: 96.8,
              13: 98.7, 14: 96.2, 15: 92.8}
PAPER_LINEMOD_RATE = {1: 95.8, 2: 98.7, 4: 97.5, 5: 95.4, 6: 99.3, 8: 93.6, 9: 95.9, 10: 99.8, 11: 91.8,
                      12: 95.9, 13: 97.5, 14: 97.7, 15: 93.3}
PAPER_F1 = {1: 98.1, 2: 94.8, 4: 93.4, 5: 82.6, 6: 98.1, 8: 96.5, 9: 97.9, 10: 100.0, 11: 74.1, 12: 97.9,
            13: 91.0, 14: 98.2, 15: 84.9}
PAPER_LINEMOD_F1 = {1: 53.3, 2: 84.6, 4: 64.0, 5: 51.2, 6: 65.6, 8: 69.1, 9: 58.0, 10: 86.0, 11: 43.8, 12: 51.6,
                    13: 68.3, 14: 67.5, 15: 56.3}
# Table 1 (F1 on the real Tejani set, tau = infinity, k = 3) and Table 3 (its total F1).
PAPER_DESCRIPTORS = {"pca": {32: 0.33, 64: 0.43, 128: 0.46, 256: 0.47}, "ae": {32: 0.43, 64: 0.63, 128: 0.65, 256: 0.66},
                     "cae": {32: 0.32, 64: 0.58, 128: 0.70, 256: 0.69}}
PAPER_TEJANI_F1 = {"ours": 0.747, "linemod": 0.740}
KM_LINEMOD, KM_TEJANI = 0.1, 0.15   # the paper's error factors: LineMOD protocol, Tejani protocol
TAU_INF = 2.0                        # unit features lie within distance 2 of each other: every vote kept
# our detector's preset on lm13 (detect.pipeline.PRESETS), chosen on lm13-val (benchmarks/sets.py), never
# on lm13: there "single-protocol" (the paper's 100 votes a target) got 44 of 52 right, "default" 47
LM13_PRESET = "default"
PAPER_LM_PRESET = "single-protocol"   # the paper's procedure for the single (LineMOD) protocol, reported beside it
SWEEPS = {"tau": [0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 2.0], "k": [1, 2, 3, 5, 8], "step": [4, 6, 8, 12, 16]}


class MissingInput(Exception):
    """An input the report needs is not there; the message says which and how to make it."""


@dataclass
class Inputs:
    """What a report run reads: ``sets`` (benchmarks/sets.py's folder), ``views`` (one views folder
    ``obj_<id:06d>`` per object), ``weights`` (scripts/train_descriptors.sh's folder), ``work``
    (intermediate outputs), ``frames`` (at most this many frames of each set, None: all),
    ``subset`` (frames of ``tejani`` for the descriptor table and the sweeps), ``tiny`` (the CI sets)."""
    sets: Path
    views: Path
    weights: Path
    work: Path
    frames: int | None = None
    subset: int = 25
    tiny: bool = False
    codebook: Path | None = None
    log: object = field(default=sys.stderr)
    # rows of the descriptor table measured before with the same frames ({tag: row}, :func:`prior_rows`):
    # a row is measured again only when its descriptor's training recipe changed
    prior: dict = field(default_factory=dict)

    def set_root(self, name: str) -> Path:
        root = self.sets / (name + ("-tiny" if self.tiny else ""))
        if not (root / MARKER).is_file():
            raise MissingInput(f"benchmark set {name!r} is missing ({root}/{MARKER} not found); make it with "
                               f"`.venv/bin/python benchmarks/sets.py --out {self.sets} --sets {name}"
                               f"{' --tiny' if self.tiny else ''}` and run the report again")
        return root

    def record(self, name: str) -> dict:
        return json.loads((self.set_root(name) / MARKER).read_text())

    def images(self, name: str, n: int | None) -> list[int] | None:
        """The first ``n`` image ids of set ``name`` (None: all of them)."""
        from gen.formats.bopscene import find_scenes

        if n is None:
            return None
        ids = sorted(int(k) for s in find_scenes(self.set_root(name))
                     for k in json.loads((s / "scene_gt.json").read_text()))
        return ids[:n]

    def view_folders(self, objects) -> dict:
        out = {}
        for o in objects:
            d = self.views / f"obj_{o:06d}"
            if not (d / "views.json").is_file():
                src = "lmo/models" if o in LMO_IDS else "lm_extra_models"
                raise MissingInput(f"no views of object {o} ({d}/views.json not found); render them with `.venv/bin/gen "
                                   f"render-views --model ../shared/data/{src}/obj_{o:06d}.ply --out {d} --level 2`")
            out[o] = d
        return out

    def book(self, objects, descriptor=None, tag: str = "cb13") -> Path:
        """The codebook of ``objects``' views (built under ``work/`` unless given as ``codebook``)."""
        from codebook.build import main as build

        if tag == "cb13" and self.codebook is not None:
            return self.codebook
        out = self.work / "codebooks" / tag
        return build(None, self.view_folders(objects), out, descriptor=descriptor, log=self.log)


def detect(inp: Inputs, name: str, tag: str, conf=None, objects=None, protocol="single", images=None,
           codebook=None, preset="default") -> Path:
    """Our detector on set ``name`` into ``work/detect/<tag>``; returns its results.csv. objects: the
    ones looked for (default the set's; ``"all"``: every object of the codebook, none named); preset:
    :data:`detect.pipeline.PRESETS`."""
    from detect.run import main as run

    rec = inp.record(name)
    objs = None if objects == "all" else list(objects or rec.get("objects") or LMO_IDS)
    inputs = {"dataset": str(inp.set_root(name)), "codebook": str(codebook or inp.book(ALL_IDS)),
              "objects": objs, "protocol": protocol, "images": images if images is not None else inp.images(name, inp.frames)}
    return run(conf or {}, inputs, inp.work / "detect" / tag, overwrite=True, preset=preset, pictures=False,
               log=inp.log)


def linemod(inp: Inputs, name: str, tag: str, preset: str = "default") -> Path:
    """OpenCV's LINEMOD through our verification on set ``name`` (its frames' targets only), with the
    keys it shares with our detector from ``preset`` (:data:`detect.linemod.SHARED`)."""
    from detect.run import linemod as run

    rec = inp.record(name)
    objs = list(rec.get("objects") or LMO_IDS)
    inputs = {"dataset": str(inp.set_root(name)), "views": inp.view_folders(ALL_IDS), "objects": objs,
              "model": str(inp.work / "linemod_model"), "protocol": "single", "images": inp.images(name, inp.frames)}
    return run({}, inputs, inp.work / "detect" / tag, overwrite=True, preset=preset, log=inp.log)


def score(results: Path, dataset: Path, protocol: str, km: float) -> dict:
    from detect.eval import main as ev

    return ev(results, dataset, protocol=protocol, km=km)


def frame_stats(results: Path) -> dict:
    """Per-stage median ms and the median seconds per frame of a detection folder."""
    import numpy as np

    from detect.run import read_frame_record

    recs = [r for r in map(read_frame_record, sorted((results.parent / "frames").rglob("*.json")))
            if r["status"] == "detected"]     # frames/<split>/; missing frames have no timings
    if not recs:
        return {"frames": 0}
    stages = sorted({k for r in recs for k in r["timings_ms"]})
    return {"frames": len(recs), "median_s": float(np.median([r["seconds"] for r in recs])),
            "stages_ms": {k: float(np.median([r["timings_ms"].get(k, 0.0) for r in recs])) for k in stages}}


def _per_object(rep: dict, keys) -> dict:
    return {k: {kk: v[kk] for kk in keys} for k, v in rep["per_object"].items()}


def part_lm13(inp: Inputs) -> dict:
    """LineMOD protocol on lm13 (one target per frame, km 0.1, ADI for the symmetric): ours (preset
    :data:`LM13_PRESET`) and LINEMOD (the keys it shares with that preset), per object; ours with
    the paper's procedure for this protocol too (preset :data:`PAPER_LM_PRESET`, as 'ours_paper');
    and F1 under the Tejani protocol (km 0.15) on the same runs."""
    root = inp.set_root("lm13")
    out = {"preset": LM13_PRESET, "paper_preset": PAPER_LM_PRESET}
    tag = "" if LM13_PRESET == "default" else "_" + LM13_PRESET
    for method, res in (("ours", detect(inp, "lm13", "lm13_ours" + tag, preset=LM13_PRESET)),
                        ("linemod", linemod(inp, "lm13", "lm13_linemod" + tag, preset=LM13_PRESET)),
                        ("ours_paper", detect(inp, "lm13", "lm13_ours_" + PAPER_LM_PRESET, preset=PAPER_LM_PRESET))):
        rate = score(res, root, "single", KM_LINEMOD)
        f1 = score(res, root, "instances", KM_TEJANI)
        out[method] = {"rate": rate["rate"], "targets": rate["targets"], "frames": rate["frames"],
                       "per_object": _per_object(rate, ("targets", "correct", "rate")),
                       "f1": f1["f1"], "precision": f1["precision"], "recall": f1["recall"],
                       "f1_per_object": _per_object(f1, ("precision", "recall", "f1")), "speed": frame_stats(res)}
        out[method]["mean_rate"] = sum(p["rate"] for p in out[method]["per_object"].values()) / len(rate["per_object"])
    return out


def part_tejani(inp: Inputs) -> dict:
    """Multi-instance F1 on tejani (the Tejani protocol: km 0.15; each frame's object looked for):
    ours and LINEMOD, per object."""
    root = inp.set_root("tejani")
    out = {}
    for method, res in (("ours", detect(inp, "tejani", "tejani_ours")), ("linemod", linemod(inp, "tejani", "tejani_linemod"))):
        rep = score(res, root, "instances", KM_TEJANI)
        out[method] = {k: rep[k] for k in ("tp", "fp", "fn", "precision", "recall", "f1", "frames")}
        out[method]["per_object"] = _per_object(rep, ("tp", "fp", "fn", "precision", "recall", "f1"))
        out[method]["speed"] = frame_stats(res)
    return out


def part_bop(inp: Inputs) -> dict:
    """BOP AR (VSD, MSSD, MSPD) on occlusion (generated) and lmo-semireal (real RGB), with precision /
    recall / F1 at ADD(-S) < 0.1 d (instances with visib_fract >= 0.1), in two settings: ``known``,
    the 8 LM-O objects named as the frame's targets (as BOP 2019 gives each image's objects: each
    one's best pose is reported, accepted or not), and ``open``, nothing named (a codebook of the 8
    objects searched whole; only accepted detections)."""
    out = {}
    for name in ("occlusion", "lmo-semireal"):
        root = inp.set_root(name)
        for setting, tag, kw in (("known", "ours", {"objects": LMO_IDS}),
                                 ("open", "open", {"objects": "all", "codebook": inp.book(LMO_IDS, tag="cb8")})):
            res = detect(inp, name, f"{name}_{tag}", protocol="instances", **kw)
            bop = score(res, root, "bop", KM_LINEMOD)
            inst = score(res, root, "instances", KM_LINEMOD)
            out.setdefault(name, {})[setting] = {
                **{k: bop[k] for k in ("AR", "AR_VSD", "AR_MSSD", "AR_MSPD", "frames", "targets")},
                "per_object_AR": {k: v["AR"] for k, v in bop["per_object"].items()},
                **{k: inst[k] for k in ("precision", "recall", "f1")}, "speed": frame_stats(res)}
    return out


def recipe(weights: Path | None) -> dict:
    """What a descriptor's row depends on: a trained one's ``train.json`` conf, less how the run went
    (device, threads, logging, checkpoints); the shipped one's file checksum."""
    from codebook.descriptors import DEFAULT_WEIGHTS
    from gen.formats.fileio import sha256_file

    if weights is None:
        return {"sha256": sha256_file(DEFAULT_WEIGHTS)}
    rec = Path(weights).parent / "train.json"
    conf = json.loads(rec.read_text()).get("conf", {}) if rec.is_file() else {}
    return {k: v for k, v in conf.items() if k not in ("device", "threads", "log_every", "checkpoint_every")}


def descriptor_weights(inp: Inputs) -> dict:
    """{tag: weights file or None (the shipped CAE-128)} of the descriptors present."""
    from benchmarks._descriptors import available

    have = {f"{a}{f}": p for (a, f), p in sorted(available(inp.weights).items())}
    have["shipped_cae128"] = None
    return have


def ground_truth_sha256(root: Path) -> str:
    """sha256 over the ``scene_gt.json`` files of a set (sorted scenes): what its frames show; a set
    made again by the same recipe has the same poses, a set made by another recipe has not."""
    import hashlib

    from gen.formats.bopscene import find_scenes

    h = hashlib.sha256()
    for s in find_scenes(root):
        h.update((s / "scene_gt.json").read_bytes())
    return h.hexdigest()


def prior_rows(olds: list, same: dict) -> dict:
    """The descriptor rows of earlier results (``olds``: cached part records, newest first) made with
    the settings ``same`` (frames, subset, tiny, codebook) and holding their recipe; the newest wins."""
    rows: dict = {}
    for old in reversed(olds):
        st = old.get("settings") or {}
        if "result" in old and all(st.get(k) == v for k, v in same.items()):
            rows.update({t: r for t, r in old["result"].get("rows", {}).items() if "recipe" in r})
    return rows


def part_descriptors(inp: Inputs) -> dict:
    """F1 on the first ``subset`` frames of tejani (Tejani protocol) with each trained descriptor
    (PCA, AE, CAE at F = 32..256, scripts/train_descriptors.sh) and the shipped CAE-128, tau =
    infinity, k = 3, each through a codebook of the 8 LM-O objects' views built with it. A row of
    ``inp.prior`` is kept (with the machine and date it was measured on) unless its descriptor is
    present here with another recipe; so the table fills up over runs on different machines."""
    import time

    from benchmarks._machine import describe

    root = inp.set_root("tejani")
    have = descriptor_weights(inp)
    images = inp.images("tejani", inp.subset)
    gt = ground_truth_sha256(root)
    out = {"images": images, "rows": {}, "set_gt_sha256": gt}
    # a kept row must come from the same frames: rows recording their set's ground truth are kept
    # only with this one (rows of 2026-12-17 predate the record)
    prior = {t: r for t, r in inp.prior.items() if r.get("set_gt_sha256", gt) == gt}
    for tag, w in have.items():
        rec = recipe(w)
        old = prior.get(tag)
        if old is not None and old["recipe"] == rec:
            out["rows"][tag] = old
            continue
        book = inp.book(LMO_IDS, descriptor=w, tag=f"desc_{tag}")
        res = detect(inp, "tejani", f"desc_{tag}", conf={"tau": TAU_INF, "k": 3}, images=images, codebook=book)
        rep = score(res, root, "instances", KM_TEJANI)
        out["rows"][tag] = {**{k: rep[k] for k in ("precision", "recall", "f1")}, "recipe": rec, "set_gt_sha256": gt,
                            "machine": describe(), "measured": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    for tag, row in prior.items():          # measured elsewhere, its weights not here
        out["rows"].setdefault(tag, row)
    out["missing"] = sorted({f"{a}{f}" for a in ("pca", "ae", "cae") for f in (32, 64, 128, 256)} - set(out["rows"]))
    return out


def part_sweeps(inp: Inputs) -> dict:
    """F1 and seconds per frame on the first ``subset`` frames of tejani against tau, k and the
    sampling step, one varied at a time from the default preset (the paper's parameter figure)."""
    root = inp.set_root("tejani")
    images = inp.images("tejani", inp.subset)
    out = {"images": images}
    for key, values in SWEEPS.items():
        rows = []
        for v in values:
            res = detect(inp, "tejani", f"sweep_{key}_{v}", conf={key: v}, images=images)
            rep = score(res, root, "instances", KM_TEJANI)
            rows.append({"value": v, **{k: rep[k] for k in ("precision", "recall", "f1")},
                         "median_s": frame_stats(res)["median_s"]})
        out[key] = rows
    return out


def part_retrieval(inp: Inputs) -> dict:
    """Share of scene patches whose nearest own-object view patch (exact, unit features) lies within
    10 mm of the same surface point and 30 degrees of the viewpoint, k = 1 and 3: on occlusion
    (generated) and lmo-semireal (real RGB), the shipped CAE-128 and PCA/AE-128 where trained."""
    import faiss
    import numpy as np

    from benchmarks._descriptors import available
    from benchmarks.retrieval import hits, scene_side, view_side
    from codebook.descriptors import load_descriptor
    from gen.formats.bopscene import find_scenes

    models = {"CAE-128 (shipped)": load_descriptor(None)}
    for (a, f), p in sorted(available(inp.weights).items()):
        if f == 128 and a in ("pca", "ae"):
            models[f"{a.upper()}-128"] = load_descriptor(p)
    sets = ("occlusion", "lmo-semireal")
    queries, images = {}, {}
    for name in sets:
        q: dict = {}
        images[name] = inp.images(name, inp.subset)
        for s in find_scenes(inp.set_root(name)):
            for oid, d in scene_side(s, 8, images=images[name]).items():
                for k, v in d.items():
                    q.setdefault(oid, {}).setdefault(k, []).append(v)
        queries[name] = {o: {k: np.concatenate(v) for k, v in d.items()} for o, d in q.items()}
    counts = {(n, m): np.zeros(2) for n in sets for m in models}
    for oid in sorted({o for q in queries.values() for o in q}):   # each object's views cut and encoded once
        cP, cX, cD = view_side(inp.view_folders([oid])[oid], 8)
        for m, model in models.items():
            index = faiss.IndexFlatL2(model.feature_dim)
            index.add(model.normalise(model.encode(cP)))
            for name in sets:
                d = queries[name].get(oid)
                if d is not None:
                    _, idx = index.search(model.normalise(model.encode(d["P"])), 3)
                    h = hits(d["X"], d["D"], cX, cD, idx)
                    counts[(name, m)] += [h[:, :1].any(1).sum(), h.any(1).sum()]
    out = {}
    for name in sets:
        total = sum(len(d["P"]) for d in queries[name].values())
        out[name] = {"queries": total, "frames": len(images[name] or []),
                     **{m: {"k1": counts[(name, m)][0] / max(total, 1), "k3": counts[(name, m)][1] / max(total, 1)}
                        for m in models}}
    return out


def part_runtime(inp: Inputs, n: int = 20) -> dict:
    """Per-stage medians (ms) of ours and LINEMOD, back to back in one process on the first ``n``
    frames of tejani (all 8 objects looked for, and each frame's object) and of lm13 (LineMOD
    protocol; left out, and named in 'missing', where that set is not made), after a warm-up frame and
    with the object models loaded (as benchmarks/runtime.py)."""
    from benchmarks.runtime import timings
    from codebook.search import Codebook
    from detect import linemod as lmod
    from detect.pipeline import Detector
    from gen.formats.bopscene import BopScene, find_scenes

    cb = Codebook.open(inp.book(ALL_IDS))
    ours = {p: Detector(cb, preset=p) for p in sorted({"default", LM13_PRESET})}
    lm = lmod.LinemodDetector(lmod.trained(inp.view_folders(ALL_IDS), lmod.resolve_train(),
                                           inp.work / "linemod_model", True, inp.log), lmod.resolve())
    for o in ALL_IDS:
        lm.model(o)
        for d in ours.values():
            d.model(o)
    out = {}
    for name, look_all in (("tejani", True), ("tejani", False), ("lm13", False)):
        try:
            root = inp.set_root(name)
        except MissingInput:
            if name == "tejani":
                raise
            out.setdefault("missing", []).append(name)   # lm13 timed where that set exists
            continue
        sc = BopScene(find_scenes(root)[0])
        fr = [(sc.frame(im), None if look_all else sorted({g["obj_id"] for g in sc.gt.get(im, [])}))
              for im in sc.image_ids()[:n]]
        if look_all:
            fr = [(f, list(LMO_IDS)) for f, _ in fr]
        preset = LM13_PRESET if name == "lm13" else "default"      # as the lm13 part runs it
        key = f"{name}, {'the 8 LM-O objects' if look_all else 'its objects'}"
        out[key] = {"frames": len(fr), "preset": preset, "ours": timings(ours[preset], fr), "linemod": timings(lm, fr)}
    return out


def settings(part: str, inp: Inputs) -> dict:
    """What else a part's cached result depends on: the descriptor table on the weights trained, the
    retrieval figure on the 128-dimensional ones, the runtime table on whether lm13 is made."""
    if part == "descriptors":    # the rows it would hold (those measured before, the descriptors present), and the frames
        root = inp.sets / ("tejani" + ("-tiny" if inp.tiny else ""))
        return {"weights": sorted(set(descriptor_weights(inp)) | set(inp.prior)),
                "tejani_gt_sha256": ground_truth_sha256(root) if (root / MARKER).is_file() else None}
    if part == "runtime":        # lm13 timed where it is made
        return {"lm13": (inp.sets / ("lm13" + ("-tiny" if inp.tiny else "")) / MARKER).is_file(),
                "lm13_preset": LM13_PRESET}
    if part != "retrieval":
        return {}
    from benchmarks._descriptors import available

    return {"weights": sorted(f"{a}{f}" for a, f in available(inp.weights) if f == 128)}


PARTS = {"retrieval": part_retrieval, "lm13": part_lm13, "tejani": part_tejani, "bop": part_bop,
         "descriptors": part_descriptors, "sweeps": part_sweeps, "runtime": part_runtime}
SOURCES = {"retrieval": "generated (occlusion) and real RGB (lmo-semireal)", "lm13": "generated", "tejani": "generated",
           "bop": "generated (occlusion) and real RGB (lmo-semireal)", "descriptors": "generated",
           "sweeps": "generated", "runtime": "generated"}
