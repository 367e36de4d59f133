"""The fixed benchmark sets: made by this one script, with fixed seeds, never trained on.

    python benchmarks/sets.py --out out/sets [--sets lm13 tejani occlusion lmo-semireal] [--tiny]
        [--plain] [--blender PATH]

Each set is a BOP dataset ``<out>/<set>/`` (``<out>/<set>-tiny/`` with ``--tiny``):

* ``lm13``: the 13 LineMOD objects of ``../shared/data`` (the 8 LM-O meshes and objects 2, 4, 13,
  14, 15 of ``lm_extra_models``), preset ``lm``: one annotated target per frame, cycling through
  the objects, 50 frames each (650; tiny: 1 each);
* ``tejani``: preset ``tejani``, four instances of one LM-O object per frame, 100 frames (tiny: 3);
* ``occlusion``: the 8 LM-O objects together, preset ``occlusion``, 100 frames (tiny: 2);
* ``lmo-semireal``: the real RGB frames of ``lmo/test/000002`` with depth rendered from their ground
  truth, the table plane and the sensor model (``gen semireal``), the *evaluation* split (the
  second half of the sorted image ids, 49 frames; tiny: 3);
* ``lm13-val`` (made only when named): ``lm13``'s recipe with its own seed, 4 frames an object
  (52), the frames detector settings are chosen on, so that no reported set is tuned on.

The generated sets use the sensor model and the domain randomisation (``--randomise``: walls,
markers, 10-30 distractors: the LineMOD meshes that are not targets, plus textured primitives),
unless ``--plain``; the tiny ones are 320 x 240 at 2 Cycles samples, for CI.

**Never used in training**, by construction, not by convention: every set root holds
``benchmark_set.json``, and ``codebook pool`` (the only way patches reach ``codebook train``)
refuses any input at or below a folder holding one, and any semi-real dataset whose
``split.json`` is not the training split (:func:`codebook.pool.refuse_benchmark`). The seeds
(``SETS[...]['seed']``) are this script's own. ``benchmark_set.json`` is written last, so a set
without it is unfinished: run the script again and it resumes.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import describe  # noqa: E402
from gen.formats.fileio import atomic_write_bytes  # noqa: E402

DATA = Path(os.environ.get("PATCHVOTE_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
LMO_IDS = (1, 5, 6, 8, 9, 10, 11, 12)
EXTRA_IDS = (2, 4, 13, 14, 15)  # lm_extra_models in lm13; its object 7 stays a distractor
MARKER = "benchmark_set.json"

# The sets' camera roll, degrees: the randomisation's range when the sets were defined and measured
# (the report's figures); the randomisation's own default rolls wider since (gen.presets.DOMAIN), and a
# set made with it would be another set, so its recipe keeps this one.
SET_ROLL = (-5.0, 5.0)

SETS = {
    "lm13": {"preset": "lm", "objects": LMO_IDS + EXTRA_IDS, "frames": 650, "tiny_frames": 13, "seed": 1301,
             "scene_id": 1},
    "tejani": {"preset": "tejani", "objects": LMO_IDS, "frames": 100, "tiny_frames": 3, "seed": 1302, "scene_id": 2},
    "occlusion": {"preset": "occlusion", "objects": LMO_IDS, "frames": 100, "tiny_frames": 2, "seed": 1303,
                  "scene_id": 3},
    "lmo-semireal": {"frames": 49, "tiny_frames": 3, "seed": 1304, "source": "lmo/test/000002"},
    # for choosing detector settings, so that lm13 is never tuned on: made only when asked for
    "lm13-val": {"preset": "lm", "objects": LMO_IDS + EXTRA_IDS, "frames": 52, "tiny_frames": 13, "seed": 1311,
                 "scene_id": 1},
}
BENCHMARKS = ("lm13", "tejani", "occlusion", "lmo-semireal")   # what --sets makes by default
TINY = {"width": 320, "height": 240, "samples": 2}


def model_file(oid: int) -> Path:
    """The mesh of LineMOD object ``oid`` in ``../shared/data``."""
    p = DATA / ("lmo/models" if oid in LMO_IDS else "lm_extra_models") / f"obj_{oid:06d}.ply"
    if not p.is_file():
        sys.exit(f"sets.py: {p} is missing; the benchmark sets need the shared LineMOD data in {DATA}")
    return p


def distractors(objects) -> list[Path]:
    """The LineMOD meshes of ``../shared/data`` that are not among ``objects``."""
    all_ids = sorted(set(LMO_IDS) | {int(p.stem[4:]) for p in (DATA / "lm_extra_models").glob("obj_*.ply")})
    return [model_file(o) for o in all_ids if o not in objects]


def make_set(name: str, root: Path, tiny: bool, plain: bool, blender, log) -> dict:
    """Make (or finish) set ``name`` in ``root``; returns its record (written to ``root/benchmark_set.json``)."""
    from gen import presets, scenes, semireal

    s = SETS[name]
    frames = s["tiny_frames"] if tiny else s["frames"]
    rec = {"name": name, "tiny": tiny, "seed": s["seed"], "frames": frames, "made_by": "benchmarks/sets.py",
           "never_trained_on": "codebook pool refuses this folder (benchmark_set.json)"}
    if name == "lmo-semireal":
        conf = {"split": "eval", "seed": s["seed"], "frames": frames}
        semireal.main(conf, DATA / s["source"], DATA / "lmo" / "models", root, log=log)
        rec.update(source=s["source"], split="eval")
        return rec
    over = dict(TINY if tiny else {}, frames=frames, scene_id=s["scene_id"], seed=s["seed"],
                domain=None if plain else {"enabled": True, "roll": list(SET_ROLL)})
    conf = scenes.resolve(preset=s["preset"], **over)
    models = presets.scene_models([str(model_file(o)) for o in s["objects"]], list(s["objects"]))
    extra = [] if plain else distractors(s["objects"])
    scene = root / "test" / f"{s['scene_id']:06d}"
    mode = "resume" if (scene / "scene_meta.json").is_file() else "new"
    scenes.main(conf, models, root, mode=mode, blender=blender, log=log, distractors=extra)
    rec.update(preset=s["preset"], objects=list(s["objects"]), randomise=not plain,
               distractors=[p.name for p in extra], scene_id=s["scene_id"])
    return rec


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out/sets")
    ap.add_argument("--sets", nargs="+", choices=sorted(SETS), default=list(BENCHMARKS))
    ap.add_argument("--tiny", action="store_true", help="the small CI versions")
    ap.add_argument("--plain", action="store_true", help="no domain randomisation")
    ap.add_argument("--blender")
    a = ap.parse_args()
    print(describe())
    for name in a.sets:
        root = Path(a.out) / (name + ("-tiny" if a.tiny else ""))
        if (root / MARKER).is_file():
            print(f"{name}: done already in {root}")
            continue
        t0 = time.time()
        rec = make_set(name, root, a.tiny, a.plain, a.blender, sys.stderr)
        rec["seconds"] = round(time.time() - t0, 1)
        atomic_write_bytes(root / MARKER, json.dumps(rec, indent=1).encode())
        print(f"{name}: {rec['frames']} frames in {root} ({rec['seconds']} s)")


if __name__ == "__main__":
    main()
