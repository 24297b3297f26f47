# sourced by the run scripts: the repository root, the binary, one thread, and `ev RUN [ARGS]`
# (test-split evaluation, clean and with the headset model, into RUN/eval[-noise]$EXT.json)
cd "$(dirname "$0")/.." || exit 1
S=${SAGE:-sage}   # the sage binary (cargo build --release -p sage_cli)
export RAYON_NUM_THREADS=1
ev() {
  local out=$1 n
  shift
  for n in "" "--noise"; do
    $S eval --weights "$out/weights.safetensors" --split test $n "$@" --json "$out/eval${n:+-noise}$EXT.json"
  done
}
