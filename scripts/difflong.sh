#!/bin/bash
# the diffusion schedule experiment: runs/vqlong's VQ-VAEs (CVQ, 2x steps), both diffusion
# models trained again from fresh parameters for twice the shipped steps (16 epochs x 300 x 128,
# learning-rate milestones at the same fractions), then `sage diagnose`: its paper-Table-6 row
# (the sampled lower latent decoded by the lower VQ-VAE) against runs/vqlong's 2400-step models.
# The decoder rows of that diagnosis are not meaningful (runs/vqlong's decoder, trained on the
# other diffusion models' samples).
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  local src=runs/vqlong out=runs/difflong s
  if [ ! -d $out ]; then
    mkdir -p $out
    cp $src/weights.safetensors $out/
    for s in vqvae-upper vqvae-lower; do cp $src/$s.* $out/; done
  fi
  echo "=== difflong start $(date)"
  for s in diffusion-upper diffusion-lower; do
    [ -f $out/$s.done.json ] || $S train $s --fresh --epochs 16 --out $out --resume || exit 1
  done
  $S diagnose --weights $out/weights.safetensors --json $out/diagnose.json
  echo "=== difflong done $(date)"
}
main "$@"; exit
