#!/bin/bash
# The CMU split the data-scaling study's rows were measured on: data/cmu.sagedata as
# `sage data prepare` wrote it before 2026-12-18, i.e. without data/quirks.toml's 09_10 entry
# (the clip keeps its four all-zero frames) and with clips that fail the sanity check kept.
# The training split is the same either way (09_10 is a test clip); only the test means move.
# Check: `sage eval --weights assets/models/sage-cpu64-v1.safetensors --split test` on it gives
# MPJPE 9.05, Jitter 25.26, GT Jitter 15.66 (README "before"); on the corrected split
# (`data/cmu-fixed.sagedata` here, a plain `sage data prepare`) 8.98, 17.06, 12.97.
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  local src=${CMU:-../shared/data/cmu} q
  q=$(mktemp --suffix .toml) || return 1
  trap 'rm -f "$q"' RETURN
  # data/quirks.toml without the [[quirk]] block that names 09_10
  python3 - "$q" <<'PY' || return 1
import sys
s = open("data/quirks.toml").read()
blocks = s.split("[[quirk]]")
kept = [b for b in blocks[1:] if "09_10.bvh" not in b]
assert len(kept) == len(blocks) - 2, "data/quirks.toml: no (or more than one) 09_10 quirk"
open(sys.argv[1], "w").write(blocks[0] + "".join("[[quirk]]" + b for b in kept))
PY
  $S data prepare --input "$src" --out data/cmu.sagedata --tag cmu --quirks "$q" --keep-suspect || return 1
  $S data prepare --input "$src" --out data/cmu-fixed.sagedata --tag cmu || return 1
}
main "$@"; exit
