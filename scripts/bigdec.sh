#!/bin/bash
# decoder-capacity experiment: a finished run's VQ-VAEs and (pre-finetune) diffusion models,
# decoder resized to the baseline's transformer (width 128, 4 layers), then the shipped
# finetune and refiner schedules:
#   bigdec.sh                          -> runs/bigdec: runs/ship's stages, decoder 4 epochs
#                                         (4000 steps, the first half of the shipped schedule:
#                                         constant learning rate, same step seeds)
#   bigdec.sh SRC OUT EPOCHS           -> e.g. bigdec.sh runs/vqlong runs/vqlong-bigdec 8
# it waits for SRC's decoder stage and copies SRC's weights before its fine-tuning changes them
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  local src=${1:-runs/ship} out=${2:-runs/bigdec} epochs=${3:-4}
  until [ -f $src/decoder.done.json ]; do sleep 10; done
  if [ ! -d $out ]; then
    mkdir -p $out
    cp $src/weights.safetensors $out/
    for s in vqvae-upper vqvae-lower diffusion-upper diffusion-lower; do cp $src/$s.* $out/; done
  fi
  echo "=== start $(date)"
  $S train decoder --out $out --decoder-size 128,4 --epochs $epochs --resume || exit 1
  $S train finetune --out $out --resume || exit 1
  $S train refiner --out $out --resume || exit 1
  echo "=== trained $(date)"
  ev $out; EXT=-norefiner ev $out --no-refiner
  echo "=== done $(date)"
}
main "$@"; exit
