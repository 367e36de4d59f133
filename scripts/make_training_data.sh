#!/usr/bin/env bash
# Synthetic RGB-D training and evaluation data for the descriptors, reproducibly.
#   out/data/train   scenes 10-13 (seed 0): what the descriptors are trained on
#   out/data/test    scenes 90-91 (seed 1): never seen in training (retrieval, reconstruction)
#   out/data/views   162 views of each LM-O mesh (codebook side of the retrieval benchmark)
# Needs ../shared/data (the LM-O meshes). About 10 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_lmo.sh
$GEN render-scenes --out out/data/train --resume --preset occlusion --scene-id 10 --frames 20 --seed 0 --models "${M[@]}" --ids "${IDS[@]}"
$GEN render-scenes --out out/data/train --resume --preset lm        --scene-id 11 --frames 24 --seed 0 --models "${M[@]}" --ids "${IDS[@]}"
$GEN render-scenes --out out/data/train --resume --preset tejani    --scene-id 12 --frames 16 --seed 0 --models "${M[@]}" --ids "${IDS[@]}"
$GEN render-scenes --out out/data/train_builtin --resume --preset occlusion --scene-id 13 --frames 10 --seed 0
$GEN render-scenes --out out/data/test  --resume --preset occlusion --scene-id 90 --frames 8 --seed 1 --models "${M[@]}" --ids "${IDS[@]}"
$GEN render-scenes --out out/data/test  --resume --preset lm        --scene-id 91 --frames 8 --seed 1 --models "${M[@]}" --ids "${IDS[@]}"
for i in "${IDS[@]}"; do
  $GEN render-views --model "$LMO/obj_$(printf %06d "$i").ply" --out "out/data/views/obj_$(printf %06d "$i")" --obj-id "$i" --level 2
done
