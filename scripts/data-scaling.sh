#!/bin/bash
# docs/data-scaling.md: SAGE (cpu-64) and the regression baseline trained on CMU plus 25, 50 and
# 100 % of the Bandai-Namco-2 train split (CC BY-NC 4.0: these runs are studies, never the bundled
# weights), each evaluated on the CMU and the Bandai-2 test splits, clean, with the headset model,
# and solved. The CMU-only points are the shipped v1 and runs/baseline (scripts/baseline.sh).
# Needs data/cmu.sagedata and data/bandai2.sagedata (scripts/bandai2.sh). THREADS per run
# (default 2, the faster for one job; two jobs of THREADS=1 side by side do 1.6× the work: docs/training.md); `--resume` everywhere, so rerunning continues where a stopped session
# left off (within one machine: runs/ does not outlive it). RUNS="sage-b25 base-b100" picks runs;
# mixsage-b100 / mixbase-b100 train with the stated mix `--mix cmu=1,bandai2=1`; v2csage-bNN with
# the v2c recipe (E4's diffusion schedule).
# SCALE (default 1) is --max-data-scale (a SCALE other than 1 writes runs/scale-<run>-x<SCALE> and
# docs/data-scaling/<run>-x<SCALE>*): 1 trains every size for exactly the shipped schedule's
# steps (equal compute, about 1.5-1.75 h per run on one thread, so two runs fit beside each other
# in one session and the CMU-only points are the shipped v1 and runs/baseline); 4 lets the
# schedule grow with the data (up to 7 h per run).
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  export RAYON_NUM_THREADS=${THREADS:-2}
  local scale="--max-data-scale ${SCALE:-1}"
  local data="--data data/cmu.sagedata --data data/bandai2.sagedata --split data/split.toml --split data/bandai2-split.toml"
  local runs=${RUNS:-"base-b100 sage-b100 base-b25 sage-b25 base-b50 sage-b50"} r out f
  for r in $runs; do
    out=runs/scale-$r
    # a longer schedule is a different run: its own folder, so --resume never mixes the two
    [ "${SCALE:-1}" != 1 ] && out=$out-x$SCALE
    f=${r#*-b}
    f=$(python3 -c "print($f / 100)")
    echo "=== $r: start $(date)"
    case $r in
      sage-*) $S train all --preset cpu-64 $data --subset bandai2=$f $scale --out $out --resume || return 1 ;;
      base-*) $S train baseline $data --subset bandai2=$f $scale --out $out --resume || return 1 ;;
      # claim 1 at this size: the stratified run's VQ-VAEs and upper diffusion (which do not
      # depend on stratification), then the lower diffusion unconditioned on the upper latent and
      # the stages after it trained from fresh parameters (its weight file holds the stratified ones)
      par-*)
        # the stratified run of the same size and schedule
        local src=runs/scale-sage-b${r#*-b}
        [ "${SCALE:-1}" != 1 ] && src=$src-x$SCALE
        parallel $src $out "$data --subset bandai2=$f $scale" || return 1 ;;
      # a stated mix: half of the windows from CMU, half from Bandai-2 (not in proportion to size)
      mixsage-*) $S train all --preset cpu-64 $data --subset bandai2=$f --mix cmu=1,bandai2=1 $scale --out $out --resume || return 1 ;;
      mixbase-*) $S train baseline $data --subset bandai2=$f --mix cmu=1,bandai2=1 $scale --out $out --resume || return 1 ;;
      # the v2c recipe (docs/training.md, "Separating the two latent stages"): v1's stages with
      # E4's diffusion schedule (constant rate, the final tenth at x0.1), the same steps
      v2csage-*) v2c $out "$data --subset bandai2=$f $scale" || return 1 ;;
      # claim 3: one full-body VQ-VAE and one diffusion model
      nodis-*) $S train all --preset cpu-64 --no-disentanglement $data --subset bandai2=$f $scale --out $out --resume || return 1 ;;
    esac
    echo "=== $r: trained $(date)"
    local doc=docs/data-scaling/${out#runs/scale-}
    mkdir -p $doc && cp $out/*.png $doc/   # loss curves
    evals $out $doc
    case $r in base-* | mixbase-*) ;; *) norefiner $out $doc ;; esac
  done
  [ -n "$NO_CMU_ONLY" ] && return 0
  evals assets/models/sage-cpu64-v1.safetensors docs/data-scaling/sage-b0
  if [ -d runs/baseline ]; then evals runs/baseline docs/data-scaling/base-b0; fi
}
# v2c OUT "DATA ARGS": every stage in order as `train all` does, the diffusion stages with
# `--lr-schedule final-decay`
v2c() {
  local out=$1 d=$2 st extra
  for st in vqvae-upper vqvae-lower diffusion-upper diffusion-lower decoder finetune refiner; do
    case $st in
      vqvae-upper) extra="--preset cpu-64" ;;
      diffusion-*) extra="--lr-schedule final-decay" ;;
      *) extra="" ;;
    esac
    $S train $st $d $extra --out $out --resume || return 1
  done
}
# parallel SRC OUT "DATA ARGS": the parallel-diffusion ablation from SRC's first three stages
parallel() {
  local src=$1 out=$2 d=$3 st
  [ -f $src/diffusion-upper.done.json ] || { echo "$src: no trained upper diffusion"; return 1; }
  if [ ! -d $out ]; then
    mkdir -p $out
    cp $src/weights.safetensors $out/
    for st in vqvae-upper vqvae-lower diffusion-upper; do cp $src/$st.* $out/; done
  fi
  for st in diffusion-lower decoder finetune refiner; do
    [ -f $out/$st.done.json ] && continue
    local fresh=--fresh
    [ $st = finetune ] && fresh=""
    $S train $st --parallel-diffusion $fresh $d --out $out --resume || return 1
  done
}
# evals WEIGHTS [PREFIX]: CMU and Bandai-2 test splits, clean / noise / solved, JSON per eval
evals() {
  local w=$1 p=${2:-$1/eval} d
  [ -d "$w" ] && w=$w/weights.safetensors
  for d in cmu bandai2; do
    local split=data/split.toml m=""
    # Bandai-2 is CC BY-NC: only its means are committed, no per-clip rows
    [ $d = bandai2 ] && split=data/bandai2-split.toml m=--json-means-only
    [ -f "$p-$d.json" ] || $S eval --weights "$w" --data data/$d.sagedata --split-file $split --split test $m --json "$p-$d.json"
    [ -f "$p-$d-noise.json" ] || $S eval --weights "$w" --data data/$d.sagedata --split-file $split --split test --noise $m --json "$p-$d-noise.json"
    [ -f "$p-$d-solve.json" ] || $S eval --weights "$w" --data data/$d.sagedata --split-file $split --split test --solve $m --json "$p-$d-solve.json"
  done
}
# norefiner WEIGHTS PREFIX: the paper's refiner claim, clean, both test splits
norefiner() {
  local d split
  for d in cmu bandai2; do
    split=data/split.toml m=""
    [ $d = bandai2 ] && split=data/bandai2-split.toml m=--json-means-only
    [ -f "$2-$d-norefiner.json" ] || $S eval --weights "$1/weights.safetensors" --data data/$d.sagedata --split-file $split --split test --no-refiner $m --json "$2-$d-norefiner.json"
  done
}
main "$@"; exit
