#!/bin/bash
# issue-5 presets at the shipped schedule (the default `--budget 1`), one thread each:
#   presets.sh cpu-128   -> runs/cpu128
#   presets.sh tiny      -> runs/tiny (head-relative-yaw input like the CPU presets, so only the
#                           size differs from the shipped cpu-64; the `tiny` preset itself keeps
#                           the world frame)
# every stage resumes from its checkpoint; the evaluations run when all stages are done
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  case $1 in
  cpu-128) out=runs/cpu128; extra=();;
  tiny) out=runs/tiny; extra=(--canonicalization head-relative-yaw);;
  *) echo "usage: presets.sh cpu-128|tiny"; exit 2;;
  esac
  echo "=== $1 start $(date)"
  /usr/bin/time -v $S train all --preset $1 "${extra[@]}" --out $out --resume || exit 1
  echo "=== $1 trained $(date)"
  ev $out; EXT=-norefiner ev $out --no-refiner
  echo "=== $1 done $(date)"
}
main "$@"; exit
