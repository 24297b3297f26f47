#!/bin/bash
# issue-5 ablations at the shipped schedule, one thread each
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  case $1 in
  nodis)
    out=runs/nodis
    echo "=== nodis start $(date)"
    /usr/bin/time -v $S train all --preset cpu-64 --no-disentanglement --out $out --resume
    echo "=== nodis trained $(date)"
    ev $out; EXT=-norefiner ev $out --no-refiner
    echo "=== nodis done $(date)";;
  cvq)
    # the official code's CVQ-VAE quantizer extras (dead-code re-initialisation, contrastive
    # term), everything else the shipped run's
    out=runs/cvq
    echo "=== cvq start $(date)"
    /usr/bin/time -v $S train all --preset cpu-64 --cvq --out $out --resume
    echo "=== cvq trained $(date)"
    ev $out; EXT=-norefiner ev $out --no-refiner
    echo "=== cvq done $(date)";;
  parallel)
    out=runs/parallel
    until [ -f runs/ship/diffusion-upper.done.json ]; do sleep 30; done
    if [ ! -d $out ]; then
      mkdir -p $out
      cp runs/ship/weights.safetensors $out/
      for s in vqvae-upper vqvae-lower diffusion-upper; do cp runs/ship/$s.* $out/; done
    fi
    echo "=== parallel start $(date)"
    /usr/bin/time -v $S train all --preset cpu-64 --parallel-diffusion --out $out --resume
    echo "=== parallel trained $(date)"
    ev $out; EXT=-norefiner ev $out --no-refiner
    echo "=== parallel done $(date)";;
  *) echo "usage: ablations.sh nodis|cvq|parallel"; exit 2;;
  esac
}
main "$@"; exit
