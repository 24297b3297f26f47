#!/bin/bash
# Issue 34's cheap experiments (docs/training.md "What each part is worth at this scale"), each
# from a copy of the shipped v1 in runs/<name>, one thread (two experiments can run side by
# side), then the test-split evaluations without the refiner (CMU, and Bandai-2 when
# data/bandai2.sagedata exists) into runs/<name>/eval-*.json:
#   e1   the decoder stage again on v1's diffusion models (v1 before its fine-tuning), then v1's
#        450 × 32 fine-tuning on it
#   e3   the no-latent control: the same decoder stage with both latents times 0
#   e4   both diffusion stages again with a constant learning rate and a final tenth at ×0.1,
#        then `sage diagnose` (the sampled latents' distances) against v1's
#   e5   both diffusion stages again with the official N(0, 0.02) stack init, then diagnose
#   e0   the control of e4 and e5: both diffusion stages again as v1's recipe (official drops,
#        PyTorch init), then diagnose
#   v2e  v2c's VQ-VAEs and diffusion models (v1's VQ-VAE length, E4's diffusion schedule; after
#        v2c's 450 × 32 fine-tuning, as E1's decoder was on v1's) with v2's decoder (16000 × 64,
#        fresh), fine-tuning (1500 × 64) and a fresh refiner, both cores; needs runs/v2c
#        (OUT=runs/v2c VQVAE="" DECODER="" FINETUNE="" scripts/v2.sh); evaluated with and
#        without the refiner
# Usage: scripts/recipe.sh e0|e1|e3|e4|e5|v2e|v1-diagnose
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  local e=$1 out=runs/$1
  evals() { # evals RUN TAG
    $S eval --weights "$1/weights.safetensors" --split test --no-refiner --json "$1/eval-cmu$2.json" || return 1
    if [ -f data/bandai2.sagedata ]; then
      $S eval --weights "$1/weights.safetensors" --split test --no-refiner \
        --data data/bandai2.sagedata --split-file data/bandai2-split.toml --json "$1/eval-bandai2$2.json" || return 1
    fi
  }
  fresh_copy() { mkdir -p "$out" && [ -f "$out/weights.safetensors" ] || cp assets/models/sage-cpu64-v1.safetensors "$out/weights.safetensors"; }
  case $e in
    e1)
      fresh_copy
      $S train decoder --out "$out" --fresh --resume || return 1
      evals "$out" -prefinetune || return 1
      $S train finetune --out "$out" --resume || return 1
      evals "$out" "" ;;
    e3)
      fresh_copy
      $S train decoder --out "$out" --fresh --zero-latents --resume || return 1
      evals "$out" "" ;;
    e0|e4|e5)
      fresh_copy
      local opt=(--lr-schedule final-decay)
      [ "$e" = e5 ] && opt=(--init official)
      [ "$e" = e0 ] && opt=()
      $S train diffusion-upper --out "$out" --fresh --resume "${opt[@]}" || return 1
      $S train diffusion-lower --out "$out" --fresh --resume "${opt[@]}" || return 1
      $S diagnose --weights "$out/weights.safetensors" --json "$out/diagnose.json" || return 1 ;;
    v2e)
      mkdir -p "$out"
      if [ ! -f "$out/weights.safetensors" ]; then
        cp runs/v2c/weights.safetensors "$out/" || return 1
        cp runs/v2c/vqvae-* runs/v2c/diffusion-* "$out/" || return 1
      fi
      (
        unset RAYON_NUM_THREADS
        $S train decoder --out "$out" --fresh --epochs 16 --resume || exit 1
        $S train finetune --out "$out" --epochs 3 --steps-per-epoch 500 --batch 64 --resume || exit 1
        $S train refiner --out "$out" --fresh --resume || exit 1
      ) || return 1
      evals "$out" "" || return 1
      local r
      for r in cmu bandai2; do mv "$out/eval-$r.json" "$out/eval-$r-noref.json" 2>/dev/null; done
      $S eval --weights "$out/weights.safetensors" --split test --json "$out/eval-cmu.json" || return 1
      $S eval --weights "$out/weights.safetensors" --split test --data data/bandai2.sagedata \
        --split-file data/bandai2-split.toml --json-means-only --json "$out/eval-bandai2.json" || return 1 ;;
    v1-diagnose)
      mkdir -p runs/v1 && $S diagnose --weights assets/models/sage-cpu64-v1.safetensors --json runs/v1/diagnose.json ;;
    *) echo "usage: $0 e0|e1|e3|e4|e5|v2e|v1-diagnose"; return 1 ;;
  esac
}
main "$@"; exit
