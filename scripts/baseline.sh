#!/bin/bash
# regression baseline, default schedule (8 x 1000 x 64), one thread
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  out=runs/baseline
  echo "=== start $(date)"
  /usr/bin/time -v $S train baseline --out $out --resume
  echo "=== trained $(date)"
  ev $out
  echo "=== done $(date)"
}
main "$@"; exit
