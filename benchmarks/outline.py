"""Depth at the outline of each detection of a run: does the scene's surface stop where the
model's silhouette does (a right detection), or go on (a false one fitted onto a larger surface)?

    python -m benchmarks.outline --results RUN/results.csv --dataset DS [--inner 2] [--outer 8] [--tol 15]

Per detection: its model rendered at its pose (the dataset's ``models/obj_NNNNNN.ply``), the ring of
pixels between ``inner`` and ``outer`` px outside its silhouette, and there the scene depth against
the model's depth at the nearest silhouette pixel: farther by more than ``tol`` mm is a *jump* (the
object's edge), nearer is an occluder, within ``tol`` the surface *continues*. Printed per object,
for right and false detections (``detect eval``'s instances matching, ADD(-S) < 0.1 d) apart: the
quartiles of continues / (jump + continues), and what refusing above a threshold would cost in
right detections and gain in false ones. A diagnostic: no detector setting uses it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import describe  # noqa: E402


def outline_shares(results, dataset, inner: int = 2, outer: int = 8, tol: float = 15.0) -> list[dict]:
    """One dict per detection of ``results`` (a results CSV): scene_id, im_id, obj_id, score, right
    (bool), jump, near, continues (ring pixel counts, module docstring)."""
    from scipy import ndimage

    from codebook.verify import load_mesh
    from detect.eval import greedy_match, ground_truth, read_results
    from gen.formats.bopscene import BopScene
    from gen.raster import render_many
    from gen.surface import sample_surface

    dataset = Path(dataset)
    gt, points, diameters, symmetric = ground_truth(dataset)
    by_frame: dict = {}
    for r in read_results(results):
        by_frame.setdefault((r["scene_id"], r["im_id"]), []).append(r)
    models, scenes, out = {}, {}, []
    for (sid, im), dets in sorted(by_frame.items()):
        if sid not in scenes:
            scenes[sid] = BopScene(dataset / "test" / f"{sid:06d}")
        frame = scenes[sid].frame(im)
        depth, K = frame["depth"].astype(np.float32), frame["K"]
        dets = sorted(dets, key=lambda r: -r["score"])
        hits = greedy_match(dets, gt.get((sid, im), []), points, diameters, symmetric, 0.1)
        for d in dets:
            if d["obj_id"] not in models:
                models[d["obj_id"]] = sample_surface(*load_mesh(dataset / "models" / f"obj_{d['obj_id']:06d}.ply"))
        meshes = [(models[d["obj_id"]].coarse_vertices, models[d["obj_id"]].coarse_faces) for d in dets]
        rendered, _ = render_many(meshes, [d["R"] for d in dets], [d["t"] for d in dets], K, depth.shape)
        for d, hit, z in zip(dets, hits, rendered):
            sil = z > 0
            if not sil.any():
                continue
            ring = ndimage.binary_dilation(sil, iterations=outer) & ~ndimage.binary_dilation(sil, iterations=inner)
            _, (iy, ix) = ndimage.distance_transform_edt(~sil, return_indices=True)
            v, u = np.nonzero(ring)
            seen = depth[v, u]
            diff = seen - z[iy[v, u], ix[v, u]]
            known = seen > 0
            jump, near = known & (diff > tol), known & (diff < -tol)
            out.append({"scene_id": sid, "im_id": im, "obj_id": d["obj_id"], "score": d["score"],
                        "right": hit is not None, "jump": int(jump.sum()), "near": int(near.sum()),
                        "continues": int((known & ~jump & ~near).sum())})
    return out


def share(row: dict) -> float:
    return row["continues"] / max(row["jump"] + row["continues"], 1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", required=True, help="a run's results CSV (detect run)")
    ap.add_argument("--dataset", required=True, help="the BOP dataset it ran on (its models/ and ground truth)")
    ap.add_argument("--inner", type=int, default=2, help="ring's inner edge, px outside the silhouette (default 2)")
    ap.add_argument("--outer", type=int, default=8, help="ring's outer edge, px (default 8)")
    ap.add_argument("--tol", type=float, default=15.0, help="depth tolerance, mm (default 15)")
    a = ap.parse_args(argv)
    rows = outline_shares(a.results, a.dataset, a.inner, a.outer, a.tol)
    print(describe())
    print(f"{len(rows)} detections of {a.results}; ring {a.inner}-{a.outer} px, tolerance {a.tol:g} mm")
    print("continues / (jump + continues), quartiles:")
    for o in sorted({r["obj_id"] for r in rows}):
        for right in (True, False):
            s = [share(r) for r in rows if r["obj_id"] == o and r["right"] == right]
            if s:
                q = np.round(np.percentile(s, [25, 50, 75]), 2).tolist()
                print(f"  object {o:3d} {'right' if right else 'false'}: {len(s):3d} detections, {q}")
    print("refused above a threshold: right detections lost, false ones removed")
    for th in (0.4, 0.5, 0.6, 0.7):
        lost = sum(1 for r in rows if r["right"] and share(r) > th)
        gone = sum(1 for r in rows if not r["right"] and share(r) > th)
        print(f"  {th:.1f}: {lost} right lost, {gone} false removed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
