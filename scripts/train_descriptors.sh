#!/usr/bin/env bash
# Train the descriptors (PCA, AE, CAE at F = 32, 64, 128, 256) on random patches of the synthetic
# training scenes, and install CAE-128 as codebook/weights/cae128.safetensors (the shipped default
# until 2026-12-24; since then the default is the unseen-object CAE-128, scripts/train_unseen_descriptor.sh).
# Run scripts/make_training_data.sh first. Everything is seeded (seed 0; the fine-tuning stage seed 1).
# Every comparison network gets the same schedule: ITERS Adam steps of 128 patches, lr 1e-3 with a 200-step
# warm-up and cosine decay (codebook/train.py defaults), gradients clipped to norm 1.
# ARCHS picks the families (default "pca ae cae"); DIMS the feature sizes (default "128 32 64 256");
# TRAIN_ONLY=1 trains the comparison networks only (for benchmarks/paper_tables.py's descriptor
# table), skipping any already trained, and leaves the shipped default alone; THREADS the torch threads per run. On 2 cores
# one CAE run takes ~20 minutes with 1 thread beside another run (~12 with 2 threads alone), an AE
# run ~11; the script runs them one after the other.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
ITERS=${ITERS:-6000}
OUT=${OUT:-out/weights}
ARCHS=${ARCHS:-pca ae cae}
THREADS=${THREADS:-2}
DIMS=${DIMS:-128 32 64 256}
TRAIN_ONLY=${TRAIN_ONLY:-0}
[ "$TRAIN_ONLY" = 1 ] && [ -f out/data/train_patches.npy ] || \
$PY -m codebook.cli pool --inputs out/data/train out/data/train_builtin --out out/data/train_patches.npy \
    --set patches_per_frame=2000 seed=0
for ARCH in $ARCHS; do
  for F in $DIMS; do
    if [ "$TRAIN_ONLY" = 1 ] && [ -f $OUT/$ARCH$F/descriptor.safetensors ]; then
      echo "$OUT/$ARCH$F: trained already"; continue
    fi
    if [ "$ARCH" = pca ]; then
      $PY -m codebook.cli train --inputs out/data/train_patches.npy --out $OUT/pca$F \
          --set architecture='"pca"' feature_dim=$F pca_patches=100000 seed=0
    else
      EXTRA=""  # the CAE's features go through tanh, like the AE's (benchmarks/report/descriptors.md)
      [ "$ARCH" = cae ] && EXTRA="feature_activation=\"tanh\""
      $PY -m codebook.cli train --inputs out/data/train_patches.npy --out $OUT/$ARCH$F \
          --set architecture="\"$ARCH\"" feature_dim=$F iterations=$ITERS batch_size=128 lr=0.001 seed=0 \
                threads=$THREADS log_every=500 checkpoint_every=500 $EXTRA
    fi
  done
done
# The LM-O-trained CAE-128 (codebook/weights/cae128.safetensors): the same CAE-128 trained 3x longer (18,000 steps, 2 threads: ~37 minutes),
# then fine-tuned from there with a fresh schedule (30,000 steps at lr 5e-4 with warm-up and cosine
# decay, seed 1 so it draws other batches: ~63 minutes), 48,000 steps in all.
if [ "$TRAIN_ONLY" != 1 ] && [[ " $ARCHS " == *" cae "* ]]; then
  $PY -m codebook.cli train --inputs out/data/train_patches.npy --out ${OUT}_default/cae128 \
      --set architecture='"cae"' feature_dim=128 feature_activation='"tanh"' iterations=18000 \
            batch_size=128 lr=0.001 seed=0 threads=2 log_every=1000 checkpoint_every=1000
  $PY -m codebook.cli train --inputs out/data/train_patches.npy --out ${OUT}_default/cae128_ft \
      --set architecture='"cae"' feature_dim=128 feature_activation='"tanh"' iterations=30000 \
            batch_size=128 lr=0.0005 seed=1 threads=2 log_every=500 checkpoint_every=1000 \
            init_weights="\"${OUT}_default/cae128/descriptor.safetensors\""
  # Real colour: the same network re-issued with its colour channels weighted 0.25 before
  # it reads a patch (0 steps: only the colour weight and the feature mean over the pool change;
  # benchmarks/report/real_rgb.md). Fine-tuning at that weight on real patches did worse, so nothing is trained.
  $PY -m codebook.cli train --inputs out/data/train_patches.npy --out ${OUT}_default/cae128_cw \
      --set architecture='"cae"' feature_dim=128 feature_activation='"tanh"' iterations=0 warmup=0 \
            colour_weight=0.25 threads=2 init_weights="\"${OUT}_default/cae128_ft/descriptor.safetensors\""
  mkdir -p codebook/weights
  cp ${OUT}_default/cae128_cw/descriptor.safetensors codebook/weights/cae128.safetensors
  echo "installed codebook/weights/cae128.safetensors"
fi
