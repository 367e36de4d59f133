#!/usr/bin/env bash
# Training data for the unseen-object descriptor (issue 26, deliverable 4): the same kind of
# synthetic RGB-D scenes the shipped descriptor is trained on (scripts/make_training_data.sh),
# with none of the eight LM-O objects anywhere: LineMOD's six other meshes (geometry only in
# ../shared/data/lm_extra_models), painted with seeded procedural colours
# (scripts/paint_meshes.py), and the built-in objects.
#   out/data/unseen/painted        the six meshes with colours (ids 2 4 7 13 14 15)
#   out/data/unseen/train          scenes 20-23 (seed 0): occlusion, lm, tejani, randomised
#   out/data/train_builtin         scene 13 (seed 0), shared with make_training_data.sh
# and, for the metric fine-tune (the second stage of scripts/train_unseen_descriptor.sh):
#   out/data/unseen/views          the six painted meshes' views as codebook build renders them
#                                  (gen render-views --preset codebook: 162 directions at 800 and 1,200 mm)
#   out/data/unseen/pair_scenes    scenes 30-32 (seed 7), randomised as the benchmark sets are (camera roll
#                                  -5 to 5 degrees): occlusion at 750-1,200 mm, occlusion at 1,000-1,400 mm,
#                                  tejani; their patches are paired with the views' (codebook pairs)
#   out/data/unseen/flat/{painted,views,pair_scenes}
#                                  the same six meshes, views and pair scenes with one flat colour a mesh
#                                  (paint_meshes.py --style flat --seed 99): the pairs of the default
#                                  descriptor, cae128_unseen_metric_flat (scripts/train_unseen_descriptor.sh)
# About 25 minutes on 2 cores. OUT picks another root for out/data.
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
# the metric fine-tune's views and paired scenes: the painted meshes above (the weights
# cae128_unseen_metric) and flat-coloured copies (the default, cae128_unseen_metric_flat)
$PY scripts/paint_meshes.py --models ../shared/data/lm_extra_models/obj_0000{02,04,07,13,14,15}.ply \
    --out $D/unseen/flat/painted --seed 99 --style flat
pair_data() {  # pair_data ROOT MESHES...: the views and the pair scenes of the six meshes under ROOT
  local R=$1; shift
  local M=("$@")
  for i in 0 1 2 3 4 5; do
    O=$R/views/$(printf "obj_%06d" ${IDS[$i]})
    [ -f $O/views.json ] || $GEN render-views --model ${M[$i]} --out $O --preset codebook --obj-id ${IDS[$i]}
  done
  P=$R/pair_scenes
  $GEN render-scenes --out $P --resume --preset occlusion --scene-id 30 --frames 16 --seed 7 --models "${M[@]}" --ids "${IDS[@]}" --randomise --roll -5 5
  $GEN render-scenes --out $P --resume --preset occlusion --scene-id 31 --frames 12 --seed 7 --models "${M[@]}" --ids "${IDS[@]}" --randomise --roll -5 5 \
      --set layout.distance='[1000.0,1400.0]'
  $GEN render-scenes --out $P --resume --preset tejani    --scene-id 32 --frames 12 --seed 7 --models "${M[@]}" --ids "${IDS[@]}" --randomise --roll -5 5
}
pair_data $D/unseen "${M[@]}"
pair_data $D/unseen/flat $D/unseen/flat/painted/obj_0000{02,04,07,13,14,15}.ply
