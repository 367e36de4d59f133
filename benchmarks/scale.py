"""How the codebook behaves as the catalogue grows: build time, disk, memory, search and detection.

    .venv/bin/python -m benchmarks.scale --codebooks CB8 CB50 [CB200 ...] --queries DATASET
        [--frames 4] [--detect NAME=DATASET ...] [--plot scale.png]

Each ``--codebooks`` folder is one catalogue size (``gen catalogue``, then ``codebook build
--models``; the scene's objects among them: ``benchmarks/report/scale.md`` gives the commands). For
each the benchmark prints the machine and:

* objects, entries, entries an object; build seconds an object (the build's own ``build_log.json``,
  when there is one: render + cut + encode, summed over objects, divided by them); disk bytes of
  the shards and of the index, and per entry;
* resident memory: the process's anonymous memory (RssAnon) after opening, in a fresh process,
  minus that of the same process before, per entry; and its file-backed memory (RssFile, the
  shards' pages a search touched, which the system may drop) after the searches;
* search: a frame's worth of queries (grid patches, every 8 px, of the first ``--frames`` frames of
  ``--queries``, encoded with the codebook's descriptor; 4,500 of them), k = 3, all objects: the best
  of 7 rounds, ms; recall@3 against exact search (the share of the exact three ids found, over 500
  of the queries; exact search by a torch matmul over the memory-mapped features, block by block);
* detection (``--detect NAME=DATASET``): ``detect run`` then ``detect eval`` (instances, ADD(-S)
  < 0.1 d) of that set, every object of the codebook searched and nothing named, so a detection of
  an object that is not in the scene counts against precision (``detect eval`` refuses objects its
  dataset has not, so those rows are counted apart: ``_foreign``), except a detection of one of the
  objects a generated set placed unannotated in its frames (its ``distractors``, present in the
  frames: neither right nor wrong, counted as ``_distractors``); precision, recall and the median of the frames' times in ``results.csv``
  (frames without a detection have no row and are not counted), ms.

The growth of each figure from the first codebook to the last is printed last. Memory is measured
in a fresh Python process per codebook, so one codebook's pages do not count against the next.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import describe  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
QUERIES = 4_500
ENV = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}   # the subprocesses' environment
RECALL_QUERIES = 500

_MEMORY_PROBE = r"""
import json, sys
import numpy as np
def rss():
    out = {}
    for line in open('/proc/self/status'):
        k, _, v = line.partition(':')
        if k in ('RssAnon', 'RssFile'):
            out[k] = int(v.split()[0]) * 1024
    return out
from codebook.search import Codebook   # imported first: its libraries count as the process's, not the codebook's
import faiss, numba, torch  # noqa
before = rss()
cb = Codebook.open(sys.argv[1], verify=False, log=None)
opened = rss()
q = np.load(sys.argv[2])
for _ in range(3):
    cb.search(q, 3)
after = rss()
print(json.dumps({"entries": len(cb), "anon_open": opened['RssAnon'] - before['RssAnon'],
                  "anon_search": after['RssAnon'] - before['RssAnon'], "file_search": after['RssFile'] - before['RssFile']}))
"""


def scene_queries(dataset: Path, codebook, frames: int) -> np.ndarray:
    """(QUERIES, F) float32 unit features of grid patches (every 8 px) of the first ``frames`` frames of
    the BOP ``dataset`` (its test split or itself), encoded with ``codebook``'s descriptor, seeded draw
    (:func:`benchmarks.codebook_size.frame_queries`)."""
    from benchmarks.codebook_size import frame_queries
    from codebook.descriptors import load_descriptor

    root = dataset / "test" if (dataset / "test").is_dir() else dataset
    desc = load_descriptor(codebook.manifest["descriptor"]["weights"])   # what the detector encodes with
    return frame_queries(root, desc, QUERIES, step=8, seed=0, frames=frames)


def exact_top3(cb, q: np.ndarray) -> np.ndarray:
    """(Q, 3) int64: the exact three nearest entries (largest inner products), all objects."""
    import torch

    best_v = torch.full((len(q), 3), -np.inf)
    best_i = torch.zeros((len(q), 3), dtype=torch.int64)
    qt = torch.from_numpy(q)
    e = cb.arrays
    for p, part in enumerate(e.parts):
        x, lo = part["features"], int(e.starts[p])
        for a in range(0, len(x), 200_000):
            xb = torch.from_numpy(np.array(x[a:a + 200_000], np.float32))   # a writable copy of the mapped rows
            v, i = torch.topk(qt @ xb.T, min(3, len(xb)), dim=1)
            allv, alli = torch.cat([best_v, v], 1), torch.cat([best_i, i + lo + a], 1)
            top = torch.topk(allv, 3, dim=1)
            best_v, best_i = top.values, torch.gather(alli, 1, top.indices)
    return best_i.numpy()


def search_figures(folder: Path, q: np.ndarray) -> dict:
    from codebook.search import Codebook

    cb = Codebook.open(folder, verify=False, log=None)
    cb.search(q, 3)
    best = float("inf")
    for _ in range(7):
        t = time.perf_counter()
        cb.search(q, 3)
        best = min(best, time.perf_counter() - t)
    sub = q[:RECALL_QUERIES]
    got = cb.search(sub, 3)
    want = exact_top3(cb, sub)
    recall = float(np.mean([len(set(g) & set(w)) / 3 for g, w in zip(got.entry_ids, want)]))
    # ann-benchmarks' distance recall: a returned entry counts when it is as near as the exact third (1e-3)
    x3 = cb.arrays.take("features", np.maximum(want[:, 2], 0)).astype(np.float32)
    third = np.einsum("qf,qf->q", sub, x3)
    gx = cb.arrays.take("features", np.maximum(got.entry_ids, 0)).astype(np.float32)
    ips = np.einsum("qf,qkf->qk", sub, gx)
    dist_recall = float(np.mean((ips >= third[:, None] - 1e-3) & (got.entry_ids >= 0)))
    return {"search_ms": 1000 * best, "recall3": recall, "dist_recall3": dist_recall,
            "index": (cb.manifest.get("index") or {}).get("type")}


def disk_figures(folder: Path) -> dict:
    m = json.loads((folder / "manifest.json").read_text())
    entries = sum(int(s["entries"]) for s in m["shards"])
    out = {"objects": len(m["objects"]), "entries": entries,
           "shard_bytes": sum(int(s["bytes"]) for s in m["shards"]),
           "index_bytes": int((m.get("index") or {}).get("bytes") or 0)}
    log = folder / "build_log.json"
    if log.is_file():
        objs = json.loads(log.read_text())["objects"]
        out["build_s_per_object"] = sum(o["total"] for o in objs) / max(1, len(objs))
        out["built_objects"] = len(objs)
    return out


def memory_figures(folder: Path, q: np.ndarray, work: Path) -> dict:
    qpath = work / "queries.npy"
    np.save(qpath, q)
    r = subprocess.run([sys.executable, "-c", _MEMORY_PROBE, str(folder), str(qpath)], capture_output=True, text=True,
                       env=ENV, cwd=REPO, timeout=3600)
    if r.returncode:
        raise SystemExit(f"memory probe of {folder} failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def detect_figures(folder: Path, name: str, dataset: Path, work: Path) -> dict:
    out = work / f"detect-{folder.name}-{name}"
    cmd = [sys.executable, "-m", "detect.cli", "run", "--codebook", str(folder), "--dataset", str(dataset),
           "--no-pictures", "--out", str(out), "--overwrite"]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=ENV)
    if r.returncode:
        raise SystemExit(f"detect run on {dataset} failed:\n{r.stderr[-2000:]}")
    times = {}   # the time column: a frame's wall-clock seconds, on each of its rows
    for line in (out / "results.csv").read_text().splitlines()[1:]:
        f = line.split(",")
        times[(f[0], f[1])] = float(f[-1])
    ms = [1000 * float(np.median(list(times.values())))] if times else []
    # detections of objects the dataset does not have (catalogue objects) are false by definition: detect eval
    # refuses them, so they are set apart and counted against precision here
    known = {int(k) for k in json.loads((dataset / "models" / "models_info.json").read_text())}
    present = distractors(dataset)   # in the frames but not annotated: a detection of one is neither right nor wrong
    lines = (out / "results.csv").read_text().splitlines()
    keep = [lines[0]] + [ln for ln in lines[1:] if int(ln.split(",")[2]) in known]
    ignored = sum(int(ln.split(",")[2]) in present for ln in lines[1:])
    foreign = len(lines) - len(keep) - ignored
    (out / "results_known.csv").write_text("\n".join(keep) + "\n")
    ev = [sys.executable, "-m", "detect.cli", "eval", "--results", str(out / "results_known.csv"), "--dataset",
          str(dataset)]
    e = subprocess.run(ev, capture_output=True, text=True, cwd=REPO, env=ENV)
    if e.returncode:
        raise SystemExit(f"detect eval of {out} failed:\n{e.stderr[-2000:]}")
    row = next((ln for ln in e.stdout.splitlines() if ln.strip().startswith("all")), "").split()
    if len(row) < 4:
        raise SystemExit(f"detect eval of {out}: no 'all' row in its output:\n{e.stdout[-2000:]}")
    tp, fp, fn = (int(x) for x in row[1:4])
    return {f"{name}_P": tp / max(1, tp + fp + foreign), f"{name}_R": tp / max(1, tp + fn),
            f"{name}_foreign": foreign, f"{name}_distractors": ignored, f"{name}_ms": ms[-1] if ms else float("nan")}


def distractors(dataset: Path) -> set[int]:
    """Ids of the objects a generated set (``benchmarks/sets.py``'s benchmark_set.json) placed in its frames
    without annotating them: its ``distractors`` (obj_<id>.ply names)."""
    p = dataset / "benchmark_set.json"
    if not p.is_file():
        return set()
    names = json.loads(p.read_text()).get("distractors") or []
    return {int(Path(n).stem.split("_")[1]) for n in names}


def describe_row(r: dict, queries: int) -> str:
    """One codebook's figures as one printed line."""
    n = r["entries"]
    out = [f"{r['codebook']}: {r['objects']} objects, {n} entries ({n / r['objects']:.0f} an object)",
           f"disk {r['shard_bytes'] / n:.0f} + {r['index_bytes'] / n:.0f} B an entry (shards + index)"]
    if "build_s_per_object" in r:
        out.append(f"build {r['build_s_per_object']:.1f} s an object ({r['built_objects']} built)")
    if "search_ms" in r:
        out += [f"index {r['index']}; RAM {r['anon_open'] / n:.1f} B an entry opened, {r['anon_search'] / n:.1f} after "
                f"searching, file pages {r['file_search'] / n:.1f}",
                f"search {r['search_ms']:.1f} ms for {queries} queries, recall@3 {r['recall3']:.3f} (ids), "
                f"{r['dist_recall3']:.3f} (distance)"]
    out += [f"{k} {r[k]:.3f}" if k.endswith(("_P", "_R")) else f"{k} {r[k]:.0f}"
            for k in r if k.endswith(("_P", "_R", "_ms", "_foreign", "_distractors")) and k != "search_ms"]
    return "; ".join(out)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--codebooks", nargs="+", type=Path, required=True)
    ap.add_argument("--queries", type=Path, required=True, help="BOP dataset whose frames give the queries")
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--detect", nargs="*", default=[], metavar="NAME=DATASET")
    ap.add_argument("--work", type=Path, default=REPO / "benchmarks" / "out" / "scale")
    ap.add_argument("--plot", type=Path)
    ap.add_argument("--detect-only", action="store_true", help="skip the memory and search figures (detect run "
                    "resumes the runs of an earlier call: their frame times are kept)")
    a = ap.parse_args(argv)
    from codebook.search import Codebook

    a.work.mkdir(parents=True, exist_ok=True)
    print(f"machine: {describe()}")
    q = scene_queries(a.queries, Codebook.open(a.codebooks[0], verify=False, log=None), a.frames)
    print(f"queries: {len(q)} grid patches of {a.frames} frames of {a.queries}")
    rows = []
    for folder in a.codebooks:
        r = {"codebook": str(folder), **disk_figures(folder)}
        if not a.detect_only:
            r.update(memory_figures(folder, q, a.work))
            r.update(search_figures(folder, q))
        for spec in a.detect:
            name, _, ds = spec.partition("=")
            r.update(detect_figures(folder, name, Path(ds), a.work))
        rows.append(r)
        print(describe_row(r, len(q)), flush=True)
    searched = [r for r in rows if "search_ms" in r]
    if len(searched) > 1:
        f, l_ = searched[0], searched[-1]
        print(f"growth {f['objects']} -> {l_['objects']} objects ({l_['entries'] / f['entries']:.1f}x the entries): "
              f"search x{l_['search_ms'] / f['search_ms']:.2f}, RAM an entry {f['anon_open'] / f['entries']:.1f} -> "
              f"{l_['anon_open'] / l_['entries']:.1f} B")
    name = "scale-detect.json" if a.detect_only else "scale.json"   # a detect-only call keeps the search figures
    (a.work / name).write_text(json.dumps({"machine": describe(), "rows": rows}, indent=1))
    if a.plot and searched:
        rows = searched
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        x = [r["objects"] for r in rows]
        fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
        ax[0].plot(x, [r["search_ms"] for r in rows], "o-")
        ax[0].set(xscale="log", xlabel="objects", ylabel=f"ms for {len(q)} queries", title="search, k = 3")
        ax[1].plot(x, [r["anon_open"] / r["entries"] for r in rows], "o-")
        ax[1].set(xscale="log", xlabel="objects", ylabel="bytes an entry", title="resident memory")
        for a_ in ax:
            a_.set_ylim(0, None)   # from zero: 87 -> 88 bytes is no growth
        fig.tight_layout()
        fig.savefig(a.plot, dpi=100)
        print(f"plot: {a.plot}")


if __name__ == "__main__":
    main()
