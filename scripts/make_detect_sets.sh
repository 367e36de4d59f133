#!/usr/bin/env bash
# Generated evaluation sets for the detector, reproducibly, never used in training:
# training data is scenes 10-13 drawn with seed 0 (scripts/make_training_data.sh); these are
# other scene ids drawn with seed 2, in their own dataset root.
#   out/data/detect/test/000092   lm preset, 56 frames, one target per frame (LineMOD protocol)
#   out/data/detect/test/000093   occlusion preset, 24 frames, the 8 LM-O objects together
# Needs ../shared/data (the LM-O meshes). About 6 minutes on 2 cores; --resume finishes a killed run.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_lmo.sh
$GEN render-scenes --out out/data/detect --resume --preset lm        --scene-id 92 --frames 56 --seed 2 --models "${M[@]}" --ids "${IDS[@]}"
$GEN render-scenes --out out/data/detect --resume --preset occlusion --scene-id 93 --frames 24 --seed 2 --models "${M[@]}" --ids "${IDS[@]}"
