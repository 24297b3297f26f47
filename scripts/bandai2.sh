#!/bin/bash
# Bandai-Namco Research Motion dataset 2 (CC BY-NC 4.0, ../shared/data/bandai2): unpack it into
# data/bandai2/ (git-ignored), import it (data/bandai2.sagedata, git-ignored: never commit data
# converted from it), and make the retarget report of one clip per content × style
# (aggregate tables in docs/retarget-bandai2/; pictures in data/bandai2/retarget-report/). The split manifest data/bandai2-split.toml is committed (clip names
# only); `--split` makes it again.
# (the body is one function, read whole before it runs: editing this file during a run is safe)
main() {
  . "$(dirname "$0")/common.sh"
  local src=${BANDAI2:-../shared/data/bandai2}
  if [ ! -d data/bandai2/bvh ]; then
    mkdir -p data/bandai2 && tar -xJf "$src/bandai2-bvh.tar.xz" -C data/bandai2
  fi
  $S data prepare --input data/bandai2/bvh --out data/bandai2.sagedata --tag bandai2 \
    --split data/bandai2-split.toml
  if [ "$1" = "--split" ]; then
    $S data split --data data/bandai2.sagedata --out data/bandai2-split.toml --by name-stem --fraction 0.1
  fi
  # the report: the first clip (by id) of each of the 70 content × style groups
  rm -rf data/bandai2/report && mkdir -p data/bandai2/report
  local g
  for g in $(ls data/bandai2/bvh | sed 's/_[0-9]*\.bvh$//' | sort -u); do
    ln -s "../bvh/$(ls data/bandai2/bvh | grep "^${g}_[0-9]*\.bvh$" | head -1)" data/bandai2/report/
  done
  # the report with its pictures stays in data/ (the pictures draw the CC BY-NC motion); only
  # its aggregate tables go to docs/retarget-bandai2/ (the pictures section replaced by a note)
  rm -rf data/bandai2/retarget-report
  $S data retarget-report --input data/bandai2/report --out data/bandai2/retarget-report --stride 2 \
    --picture dataset-2_walk_normal_001.bvh --picture dataset-2_run_elderly_001.bvh \
    --picture dataset-2_walk-turn-left_feminine_001.bvh || return 1
  mkdir -p docs/retarget-bandai2
  python3 - <<'PY'
s = open("data/bandai2/retarget-report/README.md").read()
s = s[: s.index("## Pictures")] + open("docs/retarget-bandai2/pictures-note.md").read()
open("docs/retarget-bandai2/README.md", "w").write(s)
PY
}
main "$@"; exit
