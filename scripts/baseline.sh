#!/bin/bash
# regression baseline, default schedule (8 x 1000 x 64), one thread
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  cd "$(dirname "$0")/.."
  S=${SAGE:-sage}   # the sage binary (cargo build --release -p sage_cli)
  export RAYON_NUM_THREADS=1
  out=runs/baseline
  echo "=== start $(date)"
  /usr/bin/time -v $S train baseline --out $out --resume
  echo "=== trained $(date)"
  for n in "" "--noise"; do $S eval --weights $out/weights.safetensors --split test $n --json $out/eval${n:+-noise}.json; done
  echo "=== done $(date)"
}
main "$@"; exit
