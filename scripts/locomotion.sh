#!/bin/bash
# The locomotion state's measurements (docs/solve.md, "Locomotion"): the ground-truth tables
# behind its thresholds (CMU and Bandai-Namco-2 train splits), then the shipped model on both
# test splits, raw and solved, with and without the locomotion state, clean and with the
# headset model. Bandai-2 JSONs hold means only (CC BY-NC data). Needs data/cmu.sagedata and,
# for the Bandai-2 rows, data/bandai2.sagedata (scripts/bandai2.sh).
# `ONLY='solved|game'` (an extended regex of row names) measures only those rows; `STUDY=0`
# skips the ground-truth tables and the contact sheet.
main() {
  . "$(dirname "$0")/common.sh"
  local W=assets/models/sage-cpu64-v1.safetensors out=docs/solve/locomotion
  # the defaults of 2026-12-21 (before far_model, the wider and the still lean, the heel raise
  # and the planted walking feet of 2026-12-24; bit-identical to that code's defaults), and the
  # model's own walking steps (LocomotionSettings::model_walk(), the default walk until
  # 2026-12-24)
  local MW=reach_contacts=false,stride_warp=false,max_stride_scale=2,walk_ease_out=0.15,walk_max_drift=0.6,walk_drift_ease=0,walk_heel_raise=false,walk_ground_drag=false
  local OLD=max_lean=0.12,still_lean=0.12,still_lean_speed=0.6,heel_raise=0.3,far_model=false,stand_pelvis_drop=0,$MW
  local B="--data data/bandai2.sagedata --split-file data/bandai2-split.toml --json-means-only"
  mkdir -p $out
  if [ "${STUDY:-1}" != 0 ]; then
    $S data locomotion --data data/cmu.sagedata > $out/study-cmu.txt
    [ -f data/bandai2.sagedata ] && $S data locomotion --data data/bandai2.sagedata \
      --split data/bandai2-split.toml > $out/study-bandai2.txt
    $S eval --weights $W --split test --solve --sheet 02_04 --sheet-out $out/sheet-02_04.png
  fi
  # row NAME EVAL-ARGS...: CMU and Bandai-2, clean and with the headset model
  row() {
    local name=$1 n x; shift
    [ -n "$ONLY" ] && ! [[ $name =~ ^($ONLY)$ ]] && return 0
    for n in "" "--noise"; do
      x=${n:+-noise}
      $S eval --weights $W --split test $n "$@" --json $out/cmu-$name$x.json || return 1
      if [ -f data/bandai2.sagedata ]; then
        $S eval --weights $W --split test $n $B "$@" --json $out/bandai2-$name$x.json || return 1
      fi
    done
  }
  row raw
  row before --solve --solve-without locomotion
  row solved --solve
  row solved-1221 --solve --solve-locomotion $OLD
  row game-1221 --solve --solve-without +grounding --solve-locomotion $OLD
  row modelwalk --solve --solve-locomotion $MW
  row modelwalk-game --solve --solve-without +grounding --solve-locomotion $MW
  row game --solve --solve-without +grounding
  row before-game --solve --solve-without locomotion,+grounding
  row phase --solve --solve-without +phase
  row nolean --solve --solve-locomotion max_lean=0
  row gait --solve --solve-without +gait
}
main "$@"; exit
