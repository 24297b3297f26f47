#!/bin/bash
# The locomotion state's measurements (docs/solve.md, "Locomotion"): the ground-truth tables
# behind its thresholds (CMU and Bandai-Namco-2 train splits), then the shipped model on both
# test splits, raw and solved, with and without the locomotion state, clean and with the
# headset model. Bandai-2 JSONs hold means only (CC BY-NC data). Needs data/cmu.sagedata and,
# for the Bandai-2 rows, data/bandai2.sagedata (scripts/bandai2.sh).
main() {
  . "$(dirname "$0")/common.sh"
  local W=assets/models/sage-cpu64-v1.safetensors out=docs/solve/locomotion n
  # the defaults of 2026-12-21 (before far_model and the wider lean and heel raise of
  # 2026-12-24; bit-identical to that code's defaults), and planted walking feet
  # (LocomotionSettings::planted_walk())
  local OLD=max_lean=0.12,heel_raise=0.3,far_model=false,stand_pelvis_drop=0,reach_contacts=false,stride_warp=false,walk_ease_out=0.15,walk_max_drift=0.6,walk_drift_ease=0
  local PW=reach_contacts=true,stride_warp=true,walk_ease_out=0.3,walk_max_drift=0.3,walk_drift_ease=0.3
  mkdir -p $out
  $S data locomotion --data data/cmu.sagedata > $out/study-cmu.txt
  [ -f data/bandai2.sagedata ] && $S data locomotion --data data/bandai2.sagedata \
    --split data/bandai2-split.toml > $out/study-bandai2.txt
  $S eval --weights $W --split test --solve --sheet 02_04 --sheet-out $out/sheet-02_04.png
  for n in "" "--noise"; do
    local x=${n:+-noise}
    $S eval --weights $W --split test $n --json $out/cmu-raw$x.json
    $S eval --weights $W --split test $n --solve --solve-without locomotion --json $out/cmu-before$x.json
    $S eval --weights $W --split test $n --solve --json $out/cmu-solved$x.json
    $S eval --weights $W --split test $n --solve --solve-locomotion $OLD --json $out/cmu-solved-1221$x.json
    $S eval --weights $W --split test $n --solve --solve-without +grounding --solve-locomotion $OLD --json $out/cmu-game-1221$x.json
    $S eval --weights $W --split test $n --solve --solve-locomotion $PW --json $out/cmu-plantedwalk$x.json
    $S eval --weights $W --split test $n --solve --solve-without +grounding --solve-locomotion $PW --json $out/cmu-plantedwalk-game$x.json
    $S eval --weights $W --split test $n --solve --solve-without +grounding --json $out/cmu-game$x.json
    $S eval --weights $W --split test $n --solve --solve-without locomotion,+grounding --json $out/cmu-before-game$x.json
    $S eval --weights $W --split test $n --solve --solve-without +phase --json $out/cmu-phase$x.json
    $S eval --weights $W --split test $n --solve --solve-locomotion max_lean=0 --json $out/cmu-nolean$x.json
    $S eval --weights $W --split test $n --solve --solve-without +gait --json $out/cmu-gait$x.json
    if [ -f data/bandai2.sagedata ]; then
      local B="--data data/bandai2.sagedata --split-file data/bandai2-split.toml --json-means-only"
      $S eval --weights $W --split test $n $B --json $out/bandai2-raw$x.json
      $S eval --weights $W --split test $n $B --solve --solve-without locomotion --json $out/bandai2-before$x.json
      $S eval --weights $W --split test $n $B --solve --json $out/bandai2-solved$x.json
      $S eval --weights $W --split test $n $B --solve --solve-locomotion $OLD --json $out/bandai2-solved-1221$x.json
      $S eval --weights $W --split test $n $B --solve --solve-without +grounding --solve-locomotion $OLD --json $out/bandai2-game-1221$x.json
      $S eval --weights $W --split test $n $B --solve --solve-locomotion $PW --json $out/bandai2-plantedwalk$x.json
      $S eval --weights $W --split test $n $B --solve --solve-without +grounding --solve-locomotion $PW --json $out/bandai2-plantedwalk-game$x.json
      $S eval --weights $W --split test $n $B --solve --solve-without +grounding --json $out/bandai2-game$x.json
      $S eval --weights $W --split test $n $B --solve --solve-without locomotion,+grounding --json $out/bandai2-before-game$x.json
      $S eval --weights $W --split test $n $B --solve --solve-without +phase --json $out/bandai2-phase$x.json
      $S eval --weights $W --split test $n $B --solve --solve-locomotion max_lean=0 --json $out/bandai2-nolean$x.json
      $S eval --weights $W --split test $n $B --solve --solve-without +gait --json $out/bandai2-gait$x.json
    fi
  done
}
main "$@"; exit
