#!/bin/bash
# docs/data-scaling.md "Noisy training targets": the shipped recipe (cpu-64, shipped schedule) trained
# on CMU low-passed at 10 Hz, evaluated on the CMU test split against the raw and the smoothed
# ground truth, clean and with the headset model; JSON in docs/smoothing/. HZ (default 10);
# MODEL=base does the same for the regression baseline (beside runs/baseline, scripts/baseline.sh).
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  local hz=${HZ:-10} m=${MODEL:-sage} out d n ref
  out=runs/smooth$hz-$m
  d=data/cmu-smooth$hz.sagedata
  [ -f data/cmu.sagedata ] || $S data prepare --input ../shared/data/cmu --out data/cmu.sagedata || return 1
  [ -f $d ] || $S data prepare --input ../shared/data/cmu --out $d --tag cmu --smooth $hz || return 1
  echo "=== smooth$hz start $(date)"
  case $m in
    sage) ref=assets/models/sage-cpu64-v1.safetensors; ref_name=v1
          $S train all --preset cpu-64 --data $d --split data/split.toml --out $out --resume || return 1 ;;
    base) ref=runs/baseline/weights.safetensors; ref_name=baseline
          $S train baseline --data $d --split data/split.toml --out $out --resume || return 1 ;;
    *) echo "MODEL is sage or base"; return 2 ;;
  esac
  echo "=== smooth$hz trained $(date)"
  mkdir -p docs/smoothing/train-smooth$hz-$m && cp $out/*.png docs/smoothing/train-smooth$hz-$m/
  for t in raw smooth$hz; do
    local data=data/cmu.sagedata
    [ $t = raw ] || data=$d
    for n in "" "--noise"; do
      local j=docs/smoothing/train-smooth$hz-$m-on-$t${n:+-noise}.json
      [ -f $j ] || $S eval --weights $out/weights.safetensors --data $data --split test $n --json $j || return 1
    done
  done
  # the same model trained on raw CMU beside it, on the same two test sets
  [ -f $ref ] || { echo "$ref missing (scripts/baseline.sh)"; return 1; }
  for n in "" "--noise"; do
    [ -f docs/smoothing/$ref_name-on-raw${n:+-noise}.json ] || $S eval --weights $ref --data data/cmu.sagedata --split test $n --json docs/smoothing/$ref_name-on-raw${n:+-noise}.json
    [ -f docs/smoothing/$ref_name-on-smooth$hz${n:+-noise}.json ] || $S eval --weights $ref --data $d --split test $n --json docs/smoothing/$ref_name-on-smooth$hz${n:+-noise}.json
  done
  echo "=== smooth$hz done $(date)"
}
main "$@"; exit
