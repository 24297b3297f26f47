#!/bin/bash
# Training speed and loss curves of `sage` builds or settings, stage by stage.
# Usage: scripts/train-speed.sh 'LABEL|BINARY|ARGS' 'LABEL|BINARY|ARGS' ...
#   e.g. 'before|/tmp/sage-before|--threads 2' 'after|target/release/sage|'
# 1. Rates: each stage REPS times (default 3) per configuration, interleaved (A, B, …, A, B, …)
#    so drift of this shared machine hits all alike; STEPS steps each (default 30), every run
#    from the shipped v1 weights with the stage's own parameters re-initialised (`--fresh`;
#    fine-tuning continues v1); the median windows/s after the first 5 steps of each run, then
#    the mean over repetitions → runs/speed/rates.md.
#    REPS=0 skips them.
# 2. Curves (CURVE_STEPS, default 600 = 3 epochs × 200, so the learning-rate drops happen): the
#    same from-v1 start per stage and configuration, one run each, overlaid with `sage losses`
#    → runs/speed/<stage>.png. CURVE_STEPS=0 skips them.
# docs/training.md "Training faster" has the numbers.
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  cd "$(dirname "$0")/.." || return 1
  local steps=${STEPS:-30} reps=${REPS:-3} curve=${CURVE_STEPS:-600} st cfg k
  local stages=${STAGES:-"vqvae-upper vqvae-lower diffusion-upper diffusion-lower decoder finetune refiner"}
  mkdir -p runs/speed
  [ "$reps" -gt 0 ] && : > runs/speed/rates.tsv
  one() { # one LABEL BIN ARGS STAGE DIR EPOCHS STEPS_PER_EPOCH
    local label=$1 bin=$2 args=$3 st=$4 d=$5 fresh=--fresh
    rm -rf "$d" && mkdir -p "$d" && cp assets/models/sage-cpu64-v1.safetensors "$d/weights.safetensors"
    [ "$st" = finetune ] && fresh=
    # shellcheck disable=SC2086
    $bin train "$st" --out "$d" --epochs "$6" --steps-per-epoch "$7" $fresh $args > "$d/log.txt" 2>&1 || { cat "$d/log.txt"; return 1; }
  }
  for st in $stages; do
    for k in $(seq "$reps"); do
      for cfg in "$@"; do
        IFS='|' read -r label bin args <<< "$cfg"
        local d=runs/speed/rate-$label-$st-$k
        one "$label" "$bin" "$args" "$st" "$d" 1 "$steps" || return 1
        python3 -c "
import csv, statistics
r = list(csv.DictReader(open('$d/$st.csv')))[5:]
print('$st\t$label\t%.1f' % statistics.median(float(x['windows_per_s']) for x in r))
" >> runs/speed/rates.tsv
      done
    done
  done
  [ "$reps" -gt 0 ] && python3 - "$@" <<'PY' | tee runs/speed/rates.md
import collections, statistics, sys
labels = [a.split("|")[0] for a in sys.argv[1:]]
rates = collections.defaultdict(list)
for line in open("runs/speed/rates.tsv"):
    st, lab, r = line.rstrip("\n").split("\t")
    rates[(st, lab)].append(float(r))
head = " | ".join(f"{l} (windows/s)" for l in labels)
ratios = " | ".join(f"{l} / {labels[0]}" for l in labels[1:])
print(f"| stage | {head} | {ratios} |")
print("|---" * (1 + 2 * len(labels) - 1) + "|")
for st in dict.fromkeys(k[0] for k in rates):
    m = [statistics.mean(rates[(st, l)]) for l in labels]
    rng = [f"{x:.0f} ({min(rates[(st, l)]):.0f}–{max(rates[(st, l)]):.0f})" for x, l in zip(m, labels)]
    print(f"| {st} | " + " | ".join(rng) + " | " + " | ".join(f"{x / m[0]:.2f}×" for x in m[1:]) + " |")
PY
  [ "$curve" -gt 0 ] || return 0
  local S=${SAGE:-target/release/sage}
  for st in $stages; do
    [ "$st" = refiner ] && continue # not sharded and unchanged by the speed work: rates only
    local runs=()
    for cfg in "$@"; do
      IFS='|' read -r label bin args <<< "$cfg"
      local d=runs/speed/curve-$label-$st
      one "$label" "$bin" "$args" "$st" "$d" 3 $((curve / 3)) || return 1
      runs+=(--run "$label=$d/$st.csv")
    done
    $S losses "${runs[@]}" --title "$st, $curve steps from v1" --out "runs/speed/$st.png" || return 1
  done
}
main "$@"; exit
