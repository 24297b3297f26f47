#!/bin/bash
# Training speed with one and two threads: every stage (and the regression baseline) for
# STEPS steps (default 25) in a scratch run folder per thread count, then the median windows/s
# of each stage's CSV after its first 5 steps. docs/training.md has the numbers.
# Run it alone on the machine (no build or other job beside it).
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  unset RAYON_NUM_THREADS
  local steps=${STEPS:-25} n st
  for n in 1 2; do
    rm -rf runs/threads-$n runs/threads-$n-baseline
    for st in vqvae-upper vqvae-lower diffusion-upper diffusion-lower decoder finetune refiner; do
      $S train $st --out runs/threads-$n --epochs 1 --steps-per-epoch "$steps" --threads $n > /dev/null || return 1
    done
    $S train baseline --out runs/threads-$n-baseline --epochs 1 --steps-per-epoch "$steps" --threads $n > /dev/null || return 1
  done
  python3 - <<'PY'
import csv, statistics
stages = ["vqvae-upper", "vqvae-lower", "diffusion-upper", "diffusion-lower", "decoder", "finetune", "refiner", "baseline"]
def rate(n, st):
    d = f"runs/threads-{n}-baseline" if st == "baseline" else f"runs/threads-{n}"
    rows = list(csv.DictReader(open(f"{d}/{st}.csv")))[5:]
    return statistics.median(float(r["windows_per_s"]) for r in rows)
print("| stage | 1 thread (windows/s) | 2 threads (windows/s) | 2 / 1 |")
print("|---|---|---|---|")
for st in stages:
    a, b = rate(1, st), rate(2, st)
    print(f"| {st} | {a:.0f} | {b:.0f} | {b / a:.2f}× |")
PY
}
main "$@"; exit
