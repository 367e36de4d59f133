"""The appearance check of verification (:mod:`detect.appearance`): how well each measure tells
right detections from wrong ones, and precision / recall at each threshold, on a BOP dataset.

    python -m benchmarks.appearance --codebook CB --dataset DS [--descriptor W] [--frames N] \
        [--preset default] [--thresholds 0 0.1 0.2 0.3] [--out DIR]

Runs the detector once per frame with the appearance check off (nothing named), then measures
every appearance (``hue``, ``colour``, ``edges``) of every verified hypothesis at its refined pose
(timing verification's check of the frame's hypotheses without and with each), and replays the
acceptance as :func:`detect.hypotheses.verify` does it (refused below the threshold, NaN never;
then duplicate suppression and the per-frame limits) for each threshold: the detections a run
with that ``verification.min_appearance`` gives, without running the detector again. Prints,
per measure, the AUC of its value over the detections the check-off run gives (right ones,
matched with ADD(-S) < 0.1 d as ``detect eval`` matches, against wrong ones: the probability that
a right one scores above a wrong one) and the table of precision / recall per threshold, overall
and per object. With ``--out``, also the replayed detections as BOP 2019 results CSVs,
``results_off.csv`` and ``results_<measure>_<threshold>.csv``, for ``detect eval --protocol bop``
(their time column: the frame's detection time with the check off).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks._machine import describe
from detect.appearance import MEASURES


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """The probability that a random right hypothesis scores above a random wrong one (ties: half)."""
    pos, neg = pos[np.isfinite(pos)], neg[np.isfinite(neg)]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    d = pos[:, None] - neg[None, :]
    return float((d > 0).mean() + 0.5 * (d == 0).mean())


def collect(det, dataset, frames: int | None) -> list[dict]:
    """Per frame {'scene_id', 'im_id', 'seconds' (detection, appearance off), 'check_ms' {measure or 'off':
    ms of verification's check of the frame's hypotheses}, 'hyps': [{obj_id, R, t, score, visible, support,
    accepted, and each measure's value}]}."""
    from detect import verification
    from detect.appearance import object_colours
    from gen.formats.bopscene import BopScene, find_scenes

    colours = {int(o): object_colours(det.codebook, int(o), det.model(int(o))) for o in det.codebook.manifest["objects"]}
    out = []
    todo = [(int(sc.dir.name), sc, im) for sc in (BopScene(s) for s in find_scenes(dataset)) for im in sc.image_ids()]
    for n, (sid, sc, im) in enumerate(todo[:frames], 1):
        fr = sc.frame(im)
        info: dict = {}
        t0 = time.perf_counter()
        det(fr["rgb"], fr["depth"], fr["K"], objects=None, info=info)
        took = time.perf_counter() - t0
        hyps = info["hypotheses"]
        frame = verification.prepare_frame(fr["depth"], fr["K"], fr["rgb"])
        models = [det.model(h["obj_id"]) for h in hyps]
        look = [colours[h["obj_id"]] for h in hyps]
        measured, ms = {}, {}
        for m in ("off", *MEASURES):
            conf = dict(det.conf["verification"], appearance=m)
            t1 = time.perf_counter()
            measured[m] = [c.appearance for c in verification.check_many(
                models, [h["R"] for h in hyps], [h["t"] for h in hyps], frame, conf, None if m == "off" else look)]
            ms[m] = 1000 * (time.perf_counter() - t1)
        del measured["off"]
        out.append({"scene_id": sid, "im_id": im, "seconds": took, "check_ms": ms, "hyps": [
            {k: h[k] for k in ("obj_id", "R", "t", "score", "visible", "support", "accepted")}
            | {m: float(measured[m][j]) for m in measured} for j, h in enumerate(hyps)]})
        print(f"[{n}/{min(len(todo), frames or len(todo))}] scene {sid} image {im}: {len(hyps)} hypotheses, "
              f"{took:.2f} s", flush=True)
    return out


def replay(frames: list[dict], conf: dict, measure: str, threshold: float | None, diameters: dict) -> list[dict]:
    """The detections rows (scene_id, im_id, obj_id, score, R, t, and each measure's value) of the
    collected ``frames`` with hypotheses refused below ``threshold`` of ``measure`` (None: none refused), as
    :func:`detect.hypotheses.verify` accepts, suppresses and limits them."""
    from detect.hypotheses import Detection, per_object, suppress

    rows = []
    for f in frames:
        kept = [h for h in f["hyps"] if h["accepted"] and not (threshold is not None and h[measure] < threshold)]
        found = [Detection(h["obj_id"], np.asarray(h["R"]), np.asarray(h["t"]), h["score"], h["support"],
                           h["visible"], None, None) for h in kept]
        of = {id(d): h for d, h in zip(found, kept)}
        found = suppress(found, diameters, conf["nms_fraction"])
        found = per_object(found, conf["max_per_object"])[: conf["max_detections"]]
        rows += [{"scene_id": f["scene_id"], "im_id": f["im_id"], "obj_id": d.obj_id, "score": d.score, "R": d.R,
                  "t": d.t} | {m: of[id(d)][m] for m in MEASURES} for d in found]
    return rows


def main(conf: dict, inputs: dict, output=None, overwrite: bool = False) -> dict:
    """Collect (:func:`collect`) ``conf['frames']`` frames of ``inputs['dataset']`` with the detector
    of ``inputs['codebook']`` (``inputs['descriptor']``, ``conf['preset']``), then score every
    measure at every ``conf['thresholds']``; with ``output``, write appearance.json there (an
    existing one refused unless ``overwrite``). Returns the report."""
    from detect import Detector
    from detect.eval import greedy_match, ground_truth, score_instances, write_results

    out = None if output is None else Path(output)
    if out is not None and (out / "appearance.json").exists() and not overwrite:
        sys.exit(f"{out / 'appearance.json'}: exists; give --overwrite or another --out")
    det = Detector(inputs["codebook"], inputs.get("descriptor"), conf={"verification": {"appearance": "off"}},
                   preset=conf.get("preset", "default"))
    gt, points, diameters, symmetric = ground_truth(inputs["dataset"])
    frames = collect(det, inputs["dataset"], conf.get("frames"))
    rep = {"command": conf.get("command"), "machine": describe(),
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "frames": len(frames), "median_frame_s": float(np.median([f["seconds"] for f in frames])),
           "median_check_ms": {m: float(np.median([f["check_ms"][m] for f in frames])) for m in frames[0]["check_ms"]},
           "measures": {}}
    gt = {k: v for k, v in gt.items() if k in {(f["scene_id"], f["im_id"]) for f in frames}}
    took = {(f["scene_id"], f["im_id"]): f["seconds"] for f in frames}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    base = replay(frames, det.conf, MEASURES[0], None, diameters)
    # right and wrong among the detections with the check off, matched as detect eval matches them
    right = np.zeros(len(base), bool)
    for key in {(r["scene_id"], r["im_id"]) for r in base}:
        mine = sorted([i for i, r in enumerate(base) if (r["scene_id"], r["im_id"]) == key],
                      key=lambda i: -base[i]["score"])
        hits = greedy_match([base[i] for i in mine], gt.get(key, []), points, diameters, symmetric)
        right[[i for i, hit in zip(mine, hits) if hit is not None]] = True
    for m in MEASURES:
        value = np.array([r[m] for r in base], np.float64)
        row = {"auc": auc(value[right], value[~right]), "right": int(right.sum()), "wrong": int((~right).sum()),
               "nan": int(np.isnan(value).sum()), "thresholds": {}}
        for th in [None, *conf["thresholds"]]:
            rows = replay(frames, det.conf, m, th, diameters) if th is not None else base
            if out is not None:
                write_results(out / (f"results_{m}_{th:g}.csv" if th is not None else "results_off.csv"),
                              [r | {"time": took[(r["scene_id"], r["im_id"])]} for r in rows])
            s = score_instances(rows, gt, points, diameters, symmetric)
            row["thresholds"][str(th)] = {k: s[k] for k in ("tp", "fp", "fn", "precision", "recall")} | {
                "per_object": {str(o): {k: p[k] for k in ("tp", "fp", "fn", "precision", "recall")}
                               for o, p in sorted(s["per_object"].items())}}
        rep["measures"][m] = row
    print(markdown(rep, det.names))
    if out is not None:
        (out / "appearance.json").write_text(json.dumps(rep, indent=1))
        print(f"written: {out / 'appearance.json'}")
    return rep


def markdown(rep: dict, names: dict) -> str:
    """The report as Markdown: per measure its AUC and the precision / recall per threshold (overall,
    then per object recall and precision)."""
    lines = [f"{rep['frames']} frames; {rep['machine']}; {rep['date']}; median detection {rep['median_frame_s']:.2f} s "
             f"a frame (appearance off); verification's check of a frame's hypotheses, median: " + ", ".join(
                 f"{m} {v:.1f} ms" for m, v in rep["median_check_ms"].items()), ""]
    for m, row in rep["measures"].items():
        lines += [f"**{m}**: AUC {row['auc']:.3f} over the detections with the check off ({row['right']} right, "
                  f"{row['wrong']} wrong, {row['nan']} without a value)", ""]
        objs = sorted({int(o) for t in row["thresholds"].values() for o in t["per_object"]})
        lines += ["| min_appearance | P | R | tp | fp | " + " | ".join(
            f"{names.get(o, o)} P/R" for o in objs) + " |", "|---" * (5 + len(objs)) + "|"]
        for th, s in row["thresholds"].items():
            per = [s["per_object"].get(str(o)) for o in objs]
            lines.append(f"| {'off' if th == 'None' else th} | {s['precision']:.3f} | {s['recall']:.3f} | {s['tp']} | "
                         f"{s['fp']} | " + " | ".join(f"{p['precision']:.2f}/{p['recall']:.2f}" if p else "-"
                                                      for p in per) + " |")
        lines.append("")
    return "\n".join(lines)


def cli(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.appearance", description=__doc__.split("\n")[0])
    ap.add_argument("--codebook", required=True, help="codebook folder")
    ap.add_argument("--dataset", required=True, help="BOP dataset with ground truth and models")
    ap.add_argument("--descriptor", help="descriptor weights (default: the one the codebook records)")
    ap.add_argument("--frames", type=int, help="at most this many frames, in order")
    ap.add_argument("--preset", default="default", help="detector preset (default: default)")
    ap.add_argument("--thresholds", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5],
                    help="values of verification.min_appearance to replay")
    ap.add_argument("--out", help="folder for appearance.json")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing appearance.json in --out")
    a = ap.parse_args(argv)
    print(f"machine: {describe()}")
    main({"frames": a.frames, "preset": a.preset, "thresholds": a.thresholds,
          "command": " ".join(["python -m benchmarks.appearance", *(argv or sys.argv[1:])])},
         {"codebook": a.codebook, "dataset": a.dataset, "descriptor": a.descriptor}, a.out, a.overwrite)
    return 0


if __name__ == "__main__":
    sys.exit(cli())
