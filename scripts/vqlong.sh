#!/bin/bash
# the VQ-VAE schedule experiment: both VQ-VAEs with the CVQ extras for twice the shipped steps
# (16 epochs × 250 × 128; the learning-rate milestones at the same fractions), then their
# reconstruction ceiling (`sage diagnose`, first row) on the 2048 test windows
main() {
  . "$(dirname "$0")/common.sh"
  local out=runs/vqlong
  echo "=== vqlong start $(date)"
  $S train vqvae-upper --preset cpu-64 --cvq --epochs 16 --out $out --resume || exit 1
  $S train vqvae-lower --preset cpu-64 --cvq --epochs 16 --out $out --resume || exit 1
  $S diagnose --weights $out/weights.safetensors --json $out/diagnose-vq.json
  echo "=== vqlong done $(date)"
}
main "$@"; exit
