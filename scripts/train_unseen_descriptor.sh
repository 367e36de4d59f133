#!/usr/bin/env bash
# The unseen-object descriptor (issue 26, deliverable 4): a CAE-128 trained, like the LM-O one's
# first stage (scripts/train_descriptors.sh), on random patches of synthetic scenes, but with none
# of the eight LM-O objects in them (scripts/make_unseen_training_data.sh: LineMOD's six other
# meshes, painted, and the built-in objects). 140,000 patches from 80 frames (1,750 a frame);
# ITERS Adam steps of 128 (default 18,000, the shipped first stage: lr 1e-3, warm-up and cosine
# decay, seed 0, 2 threads: ~40 minutes on 2 cores), then re-issued with colour weight 0.25 as the
# LM-O one is (0 steps). Writes OUT (default out/weights_unseen/cae128) and OUT_cw, whose
# descriptor.safetensors is the one to use: the shipped default since 2026-12-24 (INSTALL=1 installs it).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
D=${DATA:-out/data}
OUT=${OUT:-out/weights_unseen/cae128}
ITERS=${ITERS:-18000}
[ -f $D/unseen/train_patches.npy ] || \
$PY -m codebook.cli pool --inputs $D/unseen/train $D/train_builtin --out $D/unseen/train_patches.npy \
    --set patches_per_frame=1750 seed=0
$PY -m codebook.cli train --inputs $D/unseen/train_patches.npy --out $OUT \
    --set architecture='"cae"' feature_dim=128 feature_activation='"tanh"' iterations=$ITERS \
          batch_size=128 lr=0.001 seed=0 threads=2 log_every=1000 checkpoint_every=1000
$PY -m codebook.cli train --inputs $D/unseen/train_patches.npy --out ${OUT}_cw \
    --set architecture='"cae"' feature_dim=128 feature_activation='"tanh"' iterations=0 warmup=0 \
          colour_weight=0.25 threads=2 init_weights="\"$OUT/descriptor.safetensors\""
# INSTALL=1: install the result as the shipped default (codebook/weights/cae128_unseen.safetensors).
if [ "${INSTALL:-0}" = 1 ]; then
  mkdir -p codebook/weights
  cp ${OUT}_cw/descriptor.safetensors codebook/weights/cae128_unseen.safetensors
  echo "installed codebook/weights/cae128_unseen.safetensors"
fi
