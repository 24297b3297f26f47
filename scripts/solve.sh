#!/bin/bash
# docs/solve.md: the shipped SAGE model and the regression baseline, raw vs solved, clean and
# with the headset model (one `sage compare`), then the per-part rows (`sage eval --solve-without`).
# Needs runs/baseline (scripts/baseline.sh). One thread.
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  local w=assets/models/sage-cpu64-v1.safetensors b=runs/baseline
  mkdir -p docs/solve
  $S compare --out docs/solve/compare \
    --entry "SAGE cpu-64 v1=$w" --entry "SAGE cpu-64 v1, solved=$w#solve" \
    --entry "regression baseline=$b" --entry "regression baseline, solved=$b#solve"
  for part in hands feet head collar; do
    for n in "" "--noise"; do
      $S eval --weights $w --split test --solve --solve-without $part $n \
        --json docs/solve/sage-without-$part${n:+-noise}.json
    done
  done
  $S eval --weights $b/weights.safetensors --split test --solve --noise \
    --solve-without hands,feet,head,collar --json docs/solve/baseline-placed-noise.json
}
main "$@"; exit
