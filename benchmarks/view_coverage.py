"""Do a codebook's views cover the object poses of a dataset?

    python benchmarks/view_coverage.py --scenes ../shared/data/lmo/test/000002 --split eval \
        [--views out/data/views] [--level 2] [--inplane 0 ...]

For every annotated instance of the scenes (only ``scene_gt.json`` is read, so real scenes without
depth do), the rotation the object shows the camera, corrected for the viewing ray (the rotation
taking the ray to the object's origin onto the optical axis, applied to the pose: what a view
rendered along its optical axis would have to show, as the detector's ray correction assumes), is
compared with every view of a view plan; the geodesic angle to the nearest view is what no patch
of the codebook can show better. Printed per object: instances, median / 90th percentile / max
of that angle in degrees, and, for plans with in-plane rotations, how often each in-plane angle
is the nearest. The plan is the views' own (``--views``: each object's ``views.json``) or one
sampled here (``--level``, ``--inplane``: :func:`gen.viewsampling.sample_views`, no rendering), so
a plan can be judged before it is rendered. Symmetries are ignored, as the retrieval benchmark's
success test ignores them. ``--split``: only the frames of ``gen semireal``'s split (train, eval).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from detect.voting import ray_rotations  # noqa: E402
from gen.formats import bop  # noqa: E402
from gen.formats.bopscene import find_scenes  # noqa: E402
from gen.rotations import angle_deg  # noqa: E402


def axis_poses(scenes, split: str | None) -> dict:
    """{obj_id: (n, 3, 3) float64}: each instance's rotation as seen along the optical axis."""
    from gen.semireal import split_ids

    out: dict = {}
    for s in scenes:
        gts = bop.read_scene_gt(Path(s) / "scene_gt.json")
        for im in (split_ids(gts, split) if split else sorted(gts)):
            for g in gts[im]:
                R, t = np.asarray(g["R"], np.float64), np.asarray(g["t"], np.float64)
                Rc = ray_rotations(t[None], np.array([[0.0, 0.0, 1.0]]))[0]
                out.setdefault(int(g["obj_id"]), []).append(Rc @ R)
    return {o: np.stack(v) for o, v in out.items()}


def nearest_view(Rs, Rv) -> tuple[np.ndarray, np.ndarray]:
    """For rotations Rs (n, 3, 3) and views Rv (m, 3, 3): (n,) degrees to the nearest view, (n,) its index."""
    ang = angle_deg(Rs[:, None], Rv[None])           # (n, m)
    j = ang.argmin(1)
    return ang[np.arange(len(Rs)), j], j


def plan_of(views: Path | None, oid: int, level: int, inplane) -> tuple[np.ndarray, np.ndarray]:
    """(Rv (m, 3, 3), in-plane angles (m,) degrees) of object ``oid``'s views or of a sampled plan."""
    if views is not None:
        from gen.formats.viewfile import read_views_index

        idx = read_views_index(views / f"obj_{oid:06d}")
        Rv = np.array([np.asarray(v["R"], np.float64).reshape(3, 3) for v in idx["views"]])
        return Rv, np.array([float(v.get("inplane", 0.0)) for v in idx["views"]])
    from gen.viewsampling import sample_views

    s = sample_views(level, inplane_deg=inplane)
    return s["R"], s["inplane"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", required=True, help="a BOP scene or dataset (scene_gt.json is all it reads)")
    ap.add_argument("--split", choices=("train", "eval"), help="only this split of gen semireal's rule")
    ap.add_argument("--views", help="folder of obj_<id:06d> view folders (their views.json); else a sampled plan")
    ap.add_argument("--level", type=int, default=2, help="sampled plan: icosahedron level (2: 162 vertices)")
    ap.add_argument("--inplane", type=float, nargs="+", default=[0.0], help="sampled plan: in-plane angles, deg")
    a = ap.parse_args()
    scenes = find_scenes(a.scenes)
    if not scenes:
        sys.exit(f"benchmarks/view_coverage.py: no BOP scene at or below {a.scenes}")
    poses = axis_poses(scenes, a.split)
    views = Path(a.views) if a.views else None
    plan = f"views of {views}" if views else f"level {a.level}, in-plane {a.inplane} deg (sampled, not rendered)"
    print(f"scenes: {[str(s) for s in scenes]}{', split ' + a.split if a.split else ''}; plan: {plan}")
    print(f"{'object':>7s} {'instances':>9s} {'median':>7s} {'p90':>6s} {'max':>6s}  degrees to the nearest view"
          f"{'; nearest in-plane angle: count' if len(a.inplane) > 1 or views else ''}")
    allang = []
    for oid, Rs in sorted(poses.items()):
        Rv, ip = plan_of(views, oid, a.level, a.inplane)
        ang, j = nearest_view(Rs, Rv)
        allang.append(ang)
        used = np.unique(ip[j], return_counts=True)
        extra = "  " + ", ".join(f"{u:g}: {c}" for u, c in zip(*used)) if len(np.unique(ip)) > 1 else ""
        print(f"{oid:>7d} {len(Rs):>9d} {np.median(ang):>7.1f} {np.percentile(ang, 90):>6.1f} {ang.max():>6.1f}{extra}")
    allang = np.concatenate(allang)
    print(f"{'all':>7s} {len(allang):>9d} {np.median(allang):>7.1f} {np.percentile(allang, 90):>6.1f} "
          f"{allang.max():>6.1f}")
    print(json.dumps({"median_deg": round(float(np.median(allang)), 2)}))


if __name__ == "__main__":
    main()
