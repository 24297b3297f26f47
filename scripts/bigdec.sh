#!/bin/bash
# decoder-capacity experiment: the shipped run's VQ-VAEs and (pre-finetune) diffusion models,
# decoder resized to the baseline's transformer (width 128, 4 layers); decoder 4000 steps (the
# first half of the shipped schedule: constant learning rate, same step seeds), then the
# shipped finetune and refiner schedules
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  out=runs/bigdec
  until [ -f runs/ship/decoder.done.json ]; do sleep 10; done
  if [ ! -d $out ]; then
    mkdir -p $out
    cp runs/ship/weights.safetensors $out/
    for s in vqvae-upper vqvae-lower diffusion-upper diffusion-lower; do cp runs/ship/$s.* $out/; done
  fi
  echo "=== start $(date)"
  $S train decoder --out $out --decoder-size 128,4 --epochs 4 --resume
  $S train finetune --out $out --resume
  $S train refiner --out $out --resume
  echo "=== trained $(date)"
  ev $out; EXT=-norefiner ev $out --no-refiner
  echo "=== done $(date)"
}
main "$@"; exit
