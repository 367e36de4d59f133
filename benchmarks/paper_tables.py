"""The paper's experiments regenerated on the project's benchmark sets, into one
Markdown report with PNG plots.

    .venv/bin/python benchmarks/paper_tables.py [--sets out/sets] [--views out/data/views]
        [--weights out/weights] [--work out/paper] [--report benchmarks/report]
        [--parts retrieval lm13 tejani bop descriptors sweeps runtime] [--frames N] [--subset 25]
        [--codebook CB] [--redo PART ...] [--tiny]

Needs the sets (``benchmarks/sets.py``), the views of the 13 objects (``gen render-views
--level 2`` into ``<views>/obj_<id:06d>``; a missing one is named with its command) and, for the
descriptor table, the trained descriptors (``scripts/train_descriptors.sh``; the shipped CAE-128
is always measured, the others where present). The codebook of the 13 objects is built from the
views under ``<work>/codebooks`` unless ``--codebook`` is given.

Parts (:mod:`benchmarks._paper_parts`; each's result cached in ``<work>/parts/<part>.json``
with the settings it was made with, re-measured when they change or with ``--redo``; every
detection run resumes frame by frame; ``--parts`` picks what is measured, and the report keeps
the other parts as it had them):

* ``retrieval``: how often the nearest own-object view patch of a scene patch lies within 10 mm
  of the same surface point (and 30 degrees of the viewpoint), generated vs real RGB;
* ``lm13``: the LineMOD-protocol detection rate per object, ours and LINEMOD's on the same
  frames, beside the paper's Table 4, and the F1 beside its Table 5;
* ``tejani``: the multi-instance F1 table (the paper's Table 3), ours and LINEMOD's;
* ``bop``: BOP AR (VSD, MSSD, MSPD) on ``occlusion`` and ``lmo-semireal``, with recall at
  ADD(-S) < 0.1 d;
* ``descriptors``: F1 of PCA, AE and CAE at F = 32..256 with tau = infinity, k = 3 (Table 1),
  row by row: a row measured once (on any machine) is kept while its descriptor's training recipe
  is the same, so the table fills up over sessions (``TRAIN_ONLY=1 bash scripts/train_descriptors.sh``);
* ``sweeps``: F1 and time against tau, k and the sampling step (the paper's parameter figure);
* ``runtime``: the per-stage runtime table (the paper's Table 2), ours and LINEMOD back to back on
  20 frames of tejani and lm13 (without it, the medians of the other parts' runs are shown).

Every part records the load average before and after it: timings taken beside other jobs say so. Writes
``<report>/paper_tables.md``, ``paper_tables.json`` (every figure) and the plots beside them;
``--frames N`` measures only the first N frames of each set (the report says so).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import _paper_parts as P  # noqa: E402
from benchmarks._machine import describe  # noqa: E402
from gen.formats.fileio import atomic_write_bytes  # noqa: E402
from gen.formats.markdown import md_table  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def run_part(name: str, inp: P.Inputs, redo: bool, earlier: dict) -> dict:
    """Part ``name``'s result: cached in ``work/parts``, or taken from the report's own JSON
    (``earlier``: a part measured by an earlier run, perhaps on another machine), while made with
    the same settings; else measured now."""
    same = {"frames": inp.frames, "subset": inp.subset, "tiny": inp.tiny,
            "codebook": str(inp.codebook) if inp.codebook else None}
    path = inp.work / "parts" / f"{name}.json"
    olds = ([json.loads(path.read_text())] if path.is_file() else []) + [earlier.get(name) or {}]
    if name == "descriptors" and not redo:
        inp.prior = P.prior_rows(olds, same)
    sig = {**same, **P.settings(name, inp)}
    weights = default_descriptor()
    if name != "descriptors":   # its rows name their own weights; every other part uses the default descriptor
        sig["descriptor"] = weights
    if not redo:
        for old in olds:
            if old.get("settings") == sig and "result" in old:
                return old
    t0, load0 = time.time(), os.getloadavg()[0]
    try:
        res = {"settings": sig, "result": P.PARTS[name](inp)}
    except P.MissingInput as exc:
        return {"settings": sig, "missing": str(exc)}
    res.update(seconds=round(time.time() - t0, 1), measured=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               machine=describe(), commit=commit(), load=[round(load0, 2), round(os.getloadavg()[0], 2)],
               descriptor=weights)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, json.dumps(res, indent=1).encode())
    return res


def default_descriptor() -> str:
    """The default descriptor's weights file name and the start of its sha256, e.g.
    ``cae128_unseen.safetensors (74d4b8433bc0)``: what a part measured with the default depends on."""
    from codebook.descriptors import DEFAULT_WEIGHTS
    from gen.formats.fileio import sha256_file

    return f"{DEFAULT_WEIGHTS.name} ({sha256_file(DEFAULT_WEIGHTS)[:12]})"


def weights_named(sha: str) -> str:
    """The shipped weights file (``codebook/weights``) whose sha256 is ``sha``, or the sha's start."""
    from gen.formats.fileio import sha256_file

    for f in sorted((ROOT / "codebook" / "weights").glob("*.safetensors")):
        if sha256_file(f) == sha:
            return f"`{f.name}`"
    return f"weights of sha256 {sha[:12]} (no longer shipped)"


def commit() -> str:
    """The checkout's commit, with ``+changes`` when its tracked files differ from it."""
    import subprocess

    def git(*a):
        return subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True, text=True).stdout.strip()
    head = git("rev-parse", "--short", "HEAD") or "unknown"
    return head + ("+changes" if git("status", "--porcelain", "--untracked-files=no") else "")


def pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def target(label: str, value, goal: float, fmt="{:.3f}") -> list:
    """A row of the targets table: ``value`` (None: not measured) met when at least ``goal``."""
    if value is None:
        return [label, "not measured", fmt.format(goal), "-"]
    return [label, fmt.format(value), fmt.format(goal),
            "met" if value >= goal else f"**missed by {fmt.format(goal - value)}**"]


def section_lm13(r: dict, plots: Path) -> str:
    o, lm, op = r["ours"], r["linemod"], r.get("ours_paper")
    keys = sorted(o["per_object"], key=int)
    rows = []
    for k in keys:
        oid = int(k)
        rows.append([f"{oid} {P.NAMES.get(oid, '')}", o["per_object"][k]["targets"], pct(o["per_object"][k]["rate"]),
                     pct(op["per_object"].get(k, {}).get("rate")) if op else "-",
                     pct(lm["per_object"].get(k, {}).get("rate")), P.PAPER_RATE.get(oid, "-"),
                     P.PAPER_LINEMOD_RATE.get(oid, "-"), pct(o["f1_per_object"][k]["f1"]),
                     pct(lm["f1_per_object"].get(k, {}).get("f1")), P.PAPER_F1.get(oid, "-"),
                     P.PAPER_LINEMOD_F1.get(oid, "-")])
    paper_mean = sum(P.PAPER_RATE.values()) / len(P.PAPER_RATE)   # 95.2, the paper's average
    rows.append(["mean", o["targets"], pct(o["mean_rate"]), pct(op["mean_rate"]) if op else "-", pct(lm["mean_rate"]),
                 f"{paper_mean:.1f}", "-", pct(o["f1"]), pct(lm["f1"]), "-", "-"])
    _bars(plots / "lm13.png", [r[0] for r in rows[:-1]],
          {"ours": [o["per_object"][k]["rate"] * 100 for k in keys],
           **({f"ours, {r['paper_preset']}": [op["per_object"][k]["rate"] * 100 for k in keys]} if op else {}),
           "LINEMOD (same frames)": [lm["per_object"].get(k, {}).get("rate", 0) * 100 for k in keys],
           "paper (real LineMOD)": [P.PAPER_RATE.get(int(k), 0) for k in keys]},
          "LineMOD-protocol detection rate (%)")
    return ("Detection rate (%) under the LineMOD protocol (one target per frame, its object looked for, correct "
            "when ADD, ADI for eggbox and glue, is below 0.1 d) and F1 (%) under the Tejani protocol (km 0.15) of the "
            f"same runs, {o['frames']} frames of `lm13` (generated). Ours with preset `{r.get('preset', 'default')}`; "
            + (f"the column `{r['paper_preset']}` is ours with the paper's procedure for this protocol (each target's "
               "100 most confident votes verified beside its modes, k = 1, one answer per target), which was designed "
               "on 20 frames of `lm13` and did worse than the default on the validation frames `lm13-val` (44 against "
               "47 of 52), so it is shown, not adopted ([detection.md](detection.md)). " if op else "")
            + "Paper columns: Tables 4 and 5 (real LineMOD). "
            f"Median seconds per frame: ours {o['speed'].get('median_s', 0):.2f}, LINEMOD "
            f"{lm['speed'].get('median_s', 0):.2f}.\n\n"
            + md_table(["object", "targets", "ours", r.get("paper_preset", "-"), "LINEMOD", "paper", "paper's LINEMOD",
                        "F1 ours", "F1 LINEMOD",
                        "paper F1", "paper's LINEMOD F1"], rows) + "\n![lm13](lm13.png)\n")


def section_tejani(r: dict) -> str:
    o, lm = r["ours"], r["linemod"]
    rows = [[f"{k} {P.NAMES.get(int(k), '')}", *(f"{m['per_object'].get(k, {}).get(x, 0):.3f}" for m in (o, lm)
                                                   for x in ("precision", "recall", "f1"))]
            for k in sorted(o["per_object"], key=int)]
    rows.append(["all", *(f"{m[x]:.3f}" for m in (o, lm) for x in ("precision", "recall", "f1"))])
    return (f"Multi-instance detection on `tejani` (generated; {o['frames']} frames, several instances of one object "
            "per frame, its object looked for; correct when ADD(-S) < 0.15 d, the paper's Tejani protocol). The "
            f"paper's totals on the real Tejani set: ours {P.PAPER_TEJANI_F1['ours']:.3f}, LINEMOD "
            f"{P.PAPER_TEJANI_F1['linemod']:.3f} (Table 3).\n\n"
            + md_table(["object", "P ours", "R ours", "F1 ours", "P LINEMOD", "R LINEMOD", "F1 LINEMOD"], rows))


def section_runtime(parts: dict) -> str:
    from benchmarks.runtime import LABELS, PAPER_MS, STAGES

    rt = parts.get("runtime", {}).get("result")
    if rt:
        keys = [k for k in rt if k != "missing"]
        rows = [[LABELS[s], *(f"{rt[k]['ours'][s]:.1f}" for k in keys), PAPER_MS[s]] for s in STAGES]
        rows.append(["LINEMOD through our verification, total", *(f"{rt[k]['linemod']['total']:.1f}" for k in keys),
                     "-"])
        ld = parts["runtime"].get("load", ["-", "-"])
        heads = [k + (f" (preset `{rt[k]['preset']}`)" if rt[k].get("preset", "default") != "default" else "")
                 for k in keys]
        return (f"Median ms per frame and stage, ours then LINEMOD back to back in one process on the first "
                f"{rt[keys[0]]['frames']} frames of each set after a warm-up frame (this machine's CPU, 2 threads; "
                f"load average {ld[0]} before, {ld[1]} after), beside the paper's Table 2 (Titan X GPU for the CNN, "
                "on the real Tejani set)."
                + (f" Not timed: {', '.join(rt['missing'])} (set not made)." if rt.get("missing") else "")
                + "\n\n" + md_table(["stage", *heads, "paper"], rows))
    cols, runs = [], []
    for part, key, label in (("tejani", "ours", "tejani"), ("lm13", "ours", "lm13 (LineMOD protocol)"),
                             ("bop", "occlusion", "occlusion (8 objects)")):
        res = parts.get(part, {}).get("result")
        if res:
            cols.append(label)
            res = res[key]["open"] if part == "bop" else res[key]
            runs.append(res["speed"].get("stages_ms", {}))
    if not runs:
        return "Not measured: no detection part ran.\n"
    rows = [[LABELS[s], *(f"{r.get(s, 0):.1f}" for r in runs), PAPER_MS[s]] for s in STAGES]
    return ("Median ms per stage over each run's frames (this machine's CPU, 2 threads), beside the paper's "
            "Table 2 (Titan X GPU for the CNN, on the real Tejani set).\n\n"
            + md_table(["stage", *cols, "paper"], rows))


def section_descriptors(r: dict, plots: Path) -> str:
    rows = []
    for a in ("pca", "ae", "cae"):
        rows.append([a.upper(), *(f"{r['rows'][f'{a}{f}']['f1']:.3f}" if f"{a}{f}" in r["rows"] else "not trained"
                                  for f in (32, 64, 128, 256)),
                     " / ".join(f"{P.PAPER_DESCRIPTORS[a][f]:.2f}" for f in (32, 64, 128, 256))])
    s = r["rows"].get("shipped_cae128")
    text = (f"F1 (Tejani protocol) on the first {len(r['images'])} frames of `tejani` (generated), tau = infinity "
            f"(every vote kept), k = 3, each descriptor through its own codebook of the 8 LM-O objects' views. Paper: "
            f"Table 1 (real Tejani set), F = 32 / 64 / 128 / 256.\n\n"
            + md_table(["", "F=32", "F=64", "F=128", "F=256", "paper"], rows)
            + (f"\nThe default CAE-128 of the day it was measured ({weights_named(s['recipe']['sha256'])}): F1 "
               f"{s['f1']:.3f} (P {s['precision']:.3f}, R {s['recall']:.3f}).\n" if s else ""))
    where: dict = {}     # (machine, day) -> the rows measured there
    for t, v in r["rows"].items():
        if "machine" in v:
            where.setdefault((v["machine"], v["measured"][:10]), []).append(t)
    if len(where) > 1:
        text += "\nRows measured on: " + "; ".join(f"{m}, {d} ({', '.join(ts)})"
                                                  for (m, d), ts in sorted(where.items())) + ".\n"
    if r["missing"]:
        text += (f"\nNot trained yet: {', '.join(r['missing'])} (`TRAIN_ONLY=1 THREADS=2 bash scripts/train_descriptors.sh` "
                 "after `bash scripts/make_training_data.sh`; a row measured once is kept by later runs while its "
                 "descriptor's recipe is the same).\n")
    series = {a.upper(): [(f, r["rows"][f"{a}{f}"]["f1"]) for f in (32, 64, 128, 256) if f"{a}{f}" in r["rows"]]
              for a in ("pca", "ae", "cae")}
    if any(series.values()):
        _lines(plots / "descriptors.png", {k: v for k, v in series.items() if v}, "F", "F1",
               {f"paper {a.upper()}": sorted(P.PAPER_DESCRIPTORS[a].items()) for a in ("pca", "ae", "cae")})
        text += "\n![descriptors](descriptors.png)\n"
    return text


def section_sweeps(r: dict, plots: Path) -> str:
    text = (f"One parameter varied at a time from the default preset, on the first {len(r['images'])} frames of "
            "`tejani` (generated), Tejani protocol.\n\n")
    for key in P.SWEEPS:
        text += f"\n{key}:\n\n" + md_table([key, "precision", "recall", "F1", "s/frame"], [
            [x["value"], f"{x['precision']:.3f}", f"{x['recall']:.3f}", f"{x['f1']:.3f}", f"{x['median_s']:.2f}"]
            for x in r[key]])
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for ax, key in zip(axes, P.SWEEPS):
        xs = [x["value"] for x in r[key]]
        ax.plot(xs, [x["f1"] for x in r[key]], "o-", label="F1")
        ax.set_xlabel(key), ax.set_ylabel("F1"), ax.set_ylim(0, 1), ax.grid(alpha=.3)
        tw = ax.twinx()
        tw.plot(xs, [x["median_s"] for x in r[key]], "s--", color="tab:red")
        tw.set_ylabel("s / frame", color="tab:red")
    fig.tight_layout()
    fig.savefig(plots / "sweeps.png", dpi=110)
    plt.close(fig)
    return text + "\n![sweeps](sweeps.png)\n"


def section_bop(r: dict) -> str:
    label = {"known": "objects named (BOP 2019)", "open": "nothing named"}
    rows = [[f"`{n}`" + (" (real RGB)" if n == "lmo-semireal" else " (generated)"), label[m], v["frames"], v["targets"],
             f"{v['AR']:.3f}", f"{v['AR_VSD']:.3f}", f"{v['AR_MSSD']:.3f}", f"{v['AR_MSPD']:.3f}",
             f"{v['precision']:.3f}", f"{v['recall']:.3f}", f"{v['f1']:.3f}"] for n, d in r.items() for m, v in d.items()]
    per = sorted({k for d in r.values() for v in d.values() for k in v["per_object_AR"]}, key=int)
    return ("BOP 2019 average recall (bop_toolkit's definitions: VSD tau 5..50 mm, delta 15 mm, MSSD and MSPD "
            "thresholds 0.05..0.5; instances with visib_fract >= 0.1) and P / R / F1 at ADD(-S) < 0.1 d, in two "
            "settings: the 8 LM-O objects named as each frame's targets, as BOP 2019 gives each image's objects (each "
            "one's best pose reported, accepted by the verification or not), and nothing named (a codebook of the 8 "
            "objects searched whole, accepted detections only).\n\n"
            + md_table(["set", "setting", "frames", "targets", "AR", "AR VSD", "AR MSSD", "AR MSPD", "P", "R", "F1"], rows)
            + "\nAR per object:\n\n" + md_table(["set", "setting", *(f"{k} {P.NAMES.get(int(k), '')}" for k in per)], [
                [n, label[m], *(f"{v['per_object_AR'].get(k, 0):.3f}" for k in per)] for n, d in r.items()
                for m, v in d.items()]))


def section_retrieval(r: dict, plots: Path) -> str:
    models = [m for m in r["occlusion"] if isinstance(r["occlusion"][m], dict)]
    rows = [[m, *(f"{pct(r[n][m]['k1'])} / {pct(r[n][m]['k3'])}" for n in ("occlusion", "lmo-semireal"))] for m in models]
    _bars(plots / "retrieval.png", models, {f"{n} k=1": [100 * r[n][m]["k1"] for m in models]
                                            for n in ("occlusion", "lmo-semireal")}, "right surface at k=1 (%)")
    return (f"Scene patches on an annotated object (first {r['occlusion']['frames']} frames of each set; "
            f"{r['occlusion']['queries']} generated, {r['lmo-semireal']['queries']} real-RGB queries) searched exactly "
            "among their object's view patches (162 views, step 8, unit features); success = a neighbour within 10 mm of "
            "the same surface point and 30 degrees of the viewpoint, k = 1 / k = 3 (%).\n\n"
            + md_table(["descriptor", "`occlusion` (generated)", "`lmo-semireal` (real RGB)"], rows)
            + "\n![retrieval](retrieval.png)\n")


def _pyplot():
    """matplotlib's pyplot on its file backend (no screen needed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _bars(path: Path, labels: list, series: dict, ylabel: str):
    import numpy as np

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(6, 0.8 * len(labels)), 3.6))
    w = 0.8 / len(series)
    for i, (name, vals) in enumerate(series.items()):
        ax.bar(np.arange(len(labels)) + i * w, vals, w, label=name)
    ax.set_xticks(np.arange(len(labels)) + 0.4 - w / 2, labels, rotation=30, ha="right", fontsize=8)
    top = max([v for vals in series.values() for v in vals] + [1e-9])
    ax.set_ylim(0, 1.2 * top)
    ax.set_ylabel(ylabel), ax.legend(fontsize=8, ncol=len(series), loc="upper center"), ax.grid(axis="y", alpha=.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _lines(path: Path, series: dict, xlabel: str, ylabel: str, dashed: dict):
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for name, pts in series.items():
        ax.plot(*zip(*pts), "o-", label=name)
    for name, pts in dashed.items():
        ax.plot(*zip(*pts), ":", alpha=.6, label=name)
    ax.set_xscale("log", base=2), ax.set_xlabel(xlabel), ax.set_ylabel(ylabel), ax.legend(fontsize=7), ax.grid(alpha=.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def targets(parts: dict) -> str:
    g = {k: v.get("result") for k, v in parts.items()}
    lm, tj, bop = g.get("lm13"), g.get("tejani"), g.get("bop")
    rows = [target("lm13 LineMOD-protocol rate, mean over the objects (%)", lm and 100 * lm["ours"]["mean_rate"], 95.0,
                   fmt="{:.1f}"),
            target("tejani F1", tj and tj["ours"]["f1"], 0.75)]
    if lm and lm.get("ours_paper"):
        rows.insert(1, target(f"... with the paper's procedure for it (preset `{lm['paper_preset']}`, shown, not adopted)",
                              100 * lm["ours_paper"]["mean_rate"], 95.0, fmt="{:.1f}"))
    for name, r in (("lm13", lm), ("tejani", tj)):
        for k in ("f1", "recall"):
            rows.append(target(f"{name} {k}: ours minus LINEMOD's", r and r["ours"][k] - r["linemod"][k], 0.0))
    for m, label in (("open", "nothing named"), ("known", "objects named")):
        rows.append(target(f"lmo-semireal recall, ADD(-S) < 0.1 d, {label}", bop and bop["lmo-semireal"][m]["recall"],
                           0.5))
    return md_table(["target", "measured", "goal", ""], rows)


SECTIONS = [("Retrieval: generated against real RGB", "retrieval", section_retrieval, True),
            ("LineMOD protocol on `lm13`, beside the paper and LINEMOD", "lm13", section_lm13, True),
            ("Multi-instance F1 on `tejani`", "tejani", section_tejani, False),
            ("BOP average recall", "bop", section_bop, False),
            ("Descriptors: PCA, AE and CAE at F = 32 .. 256", "descriptors", section_descriptors, True),
            ("Parameter sweeps: tau, k, sampling step", "sweeps", section_sweeps, True),
            ("Runtime per stage", "runtime", None, False)]


def report(parts: dict, argv: list, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    text = ["# The paper's experiments on patchvote's benchmark sets", "",
            f"Made by `.venv/bin/python {' '.join(['benchmarks/paper_tables.py', *argv])}`.", "",
            "Every number here was measured by that command (or read from a cached part it made; the date is per part). "
            "`lm13`, `tejani`, `occlusion` are generated (Blender, sensor model, domain randomisation); `lmo-semireal` "
            "is real RGB (LM-O scene 2, evaluation split) with depth rendered from its ground truth. The paper's "
            "numbers are on real LineMOD and the real Tejani set, so they are context, not the same test.", "",
            "## Targets", "", targets(parts), "## Parts", "",
            md_table(["part", "data", "seconds", "load before / after", "measured", "commit", "machine", "descriptor"],
                     [[k, P.SOURCES[k], v.get("seconds", "-"), " / ".join(map(str, v.get("load", ["-"]))),
                       v.get("measured", "-"), v.get("commit", "-"), v.get("machine", v.get("missing", "-")),
                       "each row its own" if k == "descriptors" else
                       v.get("descriptor", "-" if "result" not in v else "`cae128.safetensors` as it was that day")]
                      for k, v in parts.items()]),
            "The descriptor column names the default weights each part was measured with: until 2026-12-24 the "
            "LM-O-trained CAE-128 (`cae128.safetensors`), since then the unseen-object one "
            "(`cae128_unseen.safetensors`), since 2026-12-25 its metric fine-tune (`cae128_unseen_metric.safetensors`, "
            "and since the afternoon of that day `cae128_unseen_metric_flat.safetensors`); "
            "a part measured with other default weights than today's is measured "
            "again when its part is run.", "",
            "The load average (1 min) before and after each part says how busy the machine was: on its 2 cores, "
            "above ~2 means other jobs shared them, and the times of that part are slower than an idle machine's.", ""]
    for title, key, fn, with_plots in SECTIONS:
        if key == "runtime" and parts.keys() & {"runtime", "tejani", "lm13", "bop"}:
            text += [f"## {title}", "", section_runtime(parts), ""]
            continue
        if key not in parts:
            continue
        text += [f"## {title}", ""]
        res = parts[key].get("result")
        if res is None:
            text += [f"Not measured: {parts[key].get('missing')}", ""]
        else:
            text += [fn(res, out) if with_plots else fn(res), ""]
    path = out / "paper_tables.md"
    atomic_write_bytes(out / "paper_tables.json", json.dumps(parts, indent=1).encode())
    atomic_write_bytes(path, "\n".join(text).encode())
    return path


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", default="out/sets")
    ap.add_argument("--views", default="out/data/views")
    ap.add_argument("--weights", default="out/weights")
    ap.add_argument("--work", default="out/paper")
    ap.add_argument("--report", default=str(ROOT / "benchmarks" / "report"))
    ap.add_argument("--parts", nargs="+", choices=list(P.PARTS), default=list(P.PARTS))
    ap.add_argument("--frames", type=int, help="only the first N frames of each set")
    ap.add_argument("--subset", type=int, default=25, help="tejani frames for the descriptor table and the sweeps")
    ap.add_argument("--codebook", help="the 13 objects' codebook (default: built under WORK/codebooks)")
    ap.add_argument("--redo", nargs="*", default=[], choices=list(P.PARTS), help="measure these parts again")
    ap.add_argument("--tiny", action="store_true", help="the CI sets (benchmarks/sets.py --tiny)")
    a = ap.parse_args(argv)
    inp = P.Inputs(sets=Path(a.sets), views=Path(a.views), weights=Path(a.weights), work=Path(a.work),
                   frames=a.frames, subset=a.subset, tiny=a.tiny, codebook=Path(a.codebook) if a.codebook else None)
    print(describe())
    old = Path(a.report) / "paper_tables.json"
    earlier = json.loads(old.read_text()) if old.is_file() else {}
    parts = {}
    for name in a.parts:
        print(f"paper_tables: {name} ...", file=sys.stderr, flush=True)
        parts[name] = run_part(name, inp, name in a.redo, earlier)
        print(f"paper_tables: {name}: " + (f"{parts[name].get('seconds')} s" if "result" in parts[name]
                                           else f"not measured: {parts[name]['missing']}"), flush=True)
    # the report holds every part: those not asked for this time as the report had them
    path = report({k: parts.get(k) or earlier[k] for k in P.PARTS if k in parts or k in earlier}, argv,
                  Path(a.report))
    print(f"report: {path}")
    return 0 if all("result" in v for v in parts.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
