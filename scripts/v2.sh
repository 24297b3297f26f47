#!/bin/bash
# The re-budgeted recipe of issue 34 (docs/training.md "A re-budgeted recipe"), CMU train split
# only, both cores (two shards), from scratch into runs/v2 (every stage resumes with --resume):
#   VQ-VAEs   4000 × 128 each (twice v1's: their rotation loss was still falling)
#   diffusion 2400 × 128 each, constant learning rate with a final tenth at ×0.1 (E4)
#   decoder   16000 × 64 (twice v1's: at this scale the decoder is where accuracy comes from, E3)
#   finetune  1500 × 64 (v1: 450 × 32; E1, E2: short helps the other studio, long helps CMU)
#   refiner   v1's 480 × 300 frames
# then the test-split evaluations (CMU and, when data/bandai2.sagedata exists, Bandai-2; with
# and without the refiner) into runs/v2/eval-*.json.
# Variants (issue 34, 2026-12-24): OUT=runs/v2b DECODER="" FINETUNE="" keeps v2's VQ-VAE and
# diffusion stages but trains the decoder and fine-tuning at v1's schedules (8000 × 64, 450 × 32).
# VQVAE="" (v1's 2000 × 128) and DIFFUSION="" (v1's official drops) do the same for those stages:
# v2c = OUT=runs/v2c VQVAE="" DECODER="" FINETUNE="" (v1 with E4's diffusion schedule),
# v2d = OUT=runs/v2d DIFFUSION="" DECODER="" FINETUNE="" (v1 with v2's VQ-VAEs).
# SEED=N trains every stage with `--seed N` (default: sage train's, 10).
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  cd "$(dirname "$0")/.." || return 1
  local S=${SAGE:-sage} out=${OUT:-runs/v2}
  local vqvae=${VQVAE---epochs 16} diffusion=${DIFFUSION---lr-schedule final-decay}
  local decoder=${DECODER---epochs 16} finetune=${FINETUNE---epochs 3 --steps-per-epoch 500 --batch 64}
  unset RAYON_NUM_THREADS
  local seed=${SEED:+--seed $SEED}
  $S train vqvae-upper --preset cpu-64 --out $out $seed $vqvae --resume || return 1
  $S train vqvae-lower --out $out $seed $vqvae --resume || return 1
  $S train diffusion-upper --out $out $seed $diffusion --resume || return 1
  $S train diffusion-lower --out $out $seed $diffusion --resume || return 1
  $S train decoder --out $out $seed $decoder --resume || return 1
  $S train finetune --out $out $seed $finetune --resume || return 1
  $S train refiner --out $out $seed --resume || return 1
  local n r
  for r in "" "--no-refiner"; do
    $S eval --weights $out/weights.safetensors --split test $r --json "$out/eval-cmu${r:+-noref}.json" || return 1
    $S eval --weights $out/weights.safetensors --split test $r --noise --json "$out/eval-cmu-noise${r:+-noref}.json" || return 1
    if [ -f data/bandai2.sagedata ]; then
      $S eval --weights $out/weights.safetensors --split test $r --data data/bandai2.sagedata \
        --split-file data/bandai2-split.toml --json "$out/eval-bandai2${r:+-noref}.json" || return 1
    fi
  done
}
main "$@"; exit
