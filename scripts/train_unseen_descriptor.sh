#!/usr/bin/env bash
# The unseen-object descriptor (issue 26, deliverable 4): a CAE-128 trained, like the LM-O one's
# first stage (scripts/train_descriptors.sh), on random patches of synthetic scenes, but with none
# of the eight LM-O objects in them (scripts/make_unseen_training_data.sh: LineMOD's six other
# meshes, painted, and the built-in objects).
# Stage 1 (STAGE=all, the default): 140,000 patches from 80 frames (1,750 a frame); ITERS Adam steps
# of 128 (default 18,000, the shipped first stage: lr 1e-3, warm-up and cosine decay, seed 0, 2
# threads: ~40 minutes on 2 cores), then re-issued with colour weight 0.25 as the LM-O one is (0
# steps): OUT (default out/weights_unseen/cae128) and OUT_cw, codebook/weights/cae128_unseen.safetensors.
# Stage 2 (STAGE=all or metric): that file fine-tuned with the metric loss beside the reconstruction
# loss (docs/descriptors.md) on pairs of a scene patch and the view patch of the same surface point of
# the same six objects (codebook pairs: the randomised pair scenes against the views at 800 and 1,200
# mm), 1,800 steps of 64 pool patches and 128 pairs, metric weight 0.05, lr 2e-4, seed 0, 2 threads
# (~3 minutes on 2 cores), once with the meshes painted flat (the default weights,
# cae128_unseen_metric_flat) and once painted in regions (cae128_unseen_metric, the default of the
# morning of 2026-12-25). It starts from the shipped stage-1 file, so it can be made without stage 1.
# INSTALL=1 installs what was trained.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
D=${DATA:-out/data}
OUT=${OUT:-out/weights_unseen/cae128}
ITERS=${ITERS:-18000}
STAGE=${STAGE:-all}
[ -f $D/unseen/train_patches.npy ] || \
$PY -m codebook.cli pool --inputs $D/unseen/train $D/train_builtin --out $D/unseen/train_patches.npy \
    --set patches_per_frame=1750 seed=0
if [ "$STAGE" = all ]; then
$PY -m codebook.cli train --inputs $D/unseen/train_patches.npy --out $OUT \
    --set architecture='"cae"' feature_dim=128 feature_activation='"tanh"' iterations=$ITERS \
          batch_size=128 lr=0.001 seed=0 threads=2 log_every=1000 checkpoint_every=1000
$PY -m codebook.cli train --inputs $D/unseen/train_patches.npy --out ${OUT}_cw \
    --set architecture='"cae"' feature_dim=128 feature_activation='"tanh"' iterations=0 warmup=0 \
          colour_weight=0.25 threads=2 init_weights="\"$OUT/descriptor.safetensors\""
# INSTALL=1: install stage 1's result (codebook/weights/cae128_unseen.safetensors).
if [ "${INSTALL:-0}" = 1 ]; then
  mkdir -p codebook/weights
  cp ${OUT}_cw/descriptor.safetensors codebook/weights/cae128_unseen.safetensors
  echo "installed codebook/weights/cae128_unseen.safetensors"
fi
fi
# Stage 2: the metric fine-tune of the shipped stage-1 weights, once per set of pair data
# (METRIC, default "flat fields"): flat -> OUT_metric_flat, codebook/weights/cae128_unseen_metric_flat.safetensors
# (the default since 2026-12-25, second version); fields -> OUT_metric, cae128_unseen_metric.safetensors.
metric_stage() {  # metric_stage PAIR_ROOT OUT_DIR WEIGHTS_NAME
  local R=$1 O=$2 W=$3
  [ -f $R/pairs.npz ] || $PY -m codebook.cli pairs --inputs $R/pair_scenes --views $R/views --out $R/pairs.npz \
      --set per_instance=32
  [ -f $R/pool_pair_scenes.npy ] || $PY -m codebook.cli pool --inputs $R/pair_scenes --out $R/pool_pair_scenes.npy \
      --set patches_per_frame=200
  [ -f $R/pool_views.npy ] || $PY -m codebook.cli pool --inputs $R/views/obj_* --out $R/pool_views.npy \
      --set patches_per_frame=50 max_frames=300
  $PY -m codebook.cli train --inputs $D/unseen/train_patches.npy $R/pool_pair_scenes.npy $R/pool_views.npy --out $O \
      --set feature_activation='"tanh"' colour_weight=0.25 init_weights='"codebook/weights/cae128_unseen.safetensors"' \
            pairs="\"$R/pairs.npz\"" metric_weight=0.05 iterations=1800 batch_size=64 pair_batch=128 lr=0.0002 \
            warmup=100 threads=2 seed=0 log_every=200
  if [ "${INSTALL:-0}" = 1 ]; then
    cp $O/descriptor.safetensors codebook/weights/$W
    echo "installed codebook/weights/$W"
  fi
}
for M in ${METRIC:-flat fields}; do
  case $M in
    flat)   metric_stage $D/unseen/flat ${OUT}_metric_flat cae128_unseen_metric_flat.safetensors;;
    fields) metric_stage $D/unseen ${OUT}_metric cae128_unseen_metric.safetensors;;
    *) echo "METRIC: expected flat and/or fields, got '$M'" >&2; exit 2;;
  esac
done
