#!/usr/bin/env bash
# Training data for the unseen-object descriptor (issue 26, deliverable 4): the same kind of
# synthetic RGB-D scenes the shipped descriptor is trained on (scripts/make_training_data.sh),
# with none of the eight LM-O objects anywhere: LineMOD's six other meshes (geometry only in
# ../shared/data/lm_extra_models), painted with seeded procedural colours
# (scripts/paint_meshes.py), and the built-in objects.
#   out/data/unseen/painted        the six meshes with colours (ids 2 4 7 13 14 15)
#   out/data/unseen/train          scenes 20-23 (seed 0): occlusion, lm, tejani, randomised
#   out/data/train_builtin         scene 13 (seed 0), shared with make_training_data.sh
# About 10 minutes on 2 cores. OUT picks another root for out/data.
set -euo pipefail
cd "$(dirname "$0")/.."
GEN=${GEN:-.venv/bin/gen}
PY=${PY:-.venv/bin/python}
D=${OUT:-out/data}
$PY scripts/paint_meshes.py --models ../shared/data/lm_extra_models/obj_0000{02,04,07,13,14,15}.ply \
    --out $D/unseen/painted --seed 0
M=($D/unseen/painted/obj_0000{02,04,07,13,14,15}.ply)
IDS=(2 4 7 13 14 15)
$GEN render-scenes --out $D/unseen/train --resume --preset occlusion --scene-id 20 --frames 20 --seed 0 --models "${M[@]}" --ids "${IDS[@]}"
$GEN render-scenes --out $D/unseen/train --resume --preset lm        --scene-id 21 --frames 24 --seed 0 --models "${M[@]}" --ids "${IDS[@]}"
$GEN render-scenes --out $D/unseen/train --resume --preset tejani    --scene-id 22 --frames 16 --seed 0 --models "${M[@]}" --ids "${IDS[@]}"
$GEN render-scenes --out $D/unseen/train --resume --preset occlusion --scene-id 23 --frames 10 --seed 0 --models "${M[@]}" --ids "${IDS[@]}" --randomise
$GEN render-scenes --out $D/train_builtin --resume --preset occlusion --scene-id 13 --frames 10 --seed 0
