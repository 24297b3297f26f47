#!/bin/bash
# shipped model: one `sage train all` with the default (shipped) schedule, one thread
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  cd "$(dirname "$0")/.."
  S=${SAGE:-sage}   # the sage binary (cargo build --release -p sage_cli)
  export RAYON_NUM_THREADS=1
  out=runs/ship
  echo "=== start $(date)"
  /usr/bin/time -v $S train all --preset cpu-64 --out $out --resume
  echo "=== trained $(date)"
  for n in "" "--noise"; do $S eval --weights $out/weights.safetensors --split test $n --json $out/eval${n:+-noise}.json; done
  $S eval --weights $out/weights.safetensors --split test --no-refiner --json $out/eval-norefiner.json
  $S eval --weights $out/weights.safetensors --split test --no-refiner --noise --json $out/eval-norefiner-noise.json
  echo "=== done $(date)"
}
main "$@"; exit
