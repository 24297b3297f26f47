#!/bin/bash
# shipped model: one `sage train all` with the default (shipped) schedule, one thread
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  out=runs/ship
  echo "=== start $(date)"
  /usr/bin/time -v $S train all --preset cpu-64 --out $out --resume
  echo "=== trained $(date)"
  ev $out; EXT=-norefiner ev $out --no-refiner
  echo "=== done $(date)"
}
main "$@"; exit
