#!/usr/bin/env bash
# Moves a training run between runs/ (where `warl train` writes) and results/ (what git keeps).
#
#   scripts/run-archive.sh restore RUN            results/RUN -> runs/RUN (writable), for `warl train --resume RUN`
#   scripts/run-archive.sh commit RUN [--optimizer]  runs/RUN -> results/RUN: the latest checkpoint
#                                                     only (with Adam's state if --optimizer, for a
#                                                     run that will be resumed), configs, plots,
#                                                     evals*.txt, README.md, metrics.jsonl gzipped
#
# results/ keeps what reproduces and evaluates a run, not every checkpoint: one model (~2-3 MB),
# its normaliser (inside checkpoint_N.json) and, for a run still in progress, its optimiser
# (2x the model). `commit` re-draws the plots with `warl plot` first ($WARL_BIN, default
# target/release/warl). RUNS_DIR and RESULTS_DIR override the two directories.
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS_DIR=${RUNS_DIR:-runs}
RESULTS_DIR=${RESULTS_DIR:-results}
WARL_BIN=${WARL_BIN:-target/release/warl}

die() { echo "run-archive: $*" >&2; exit 2; }
usage() { sed -n 2,8p "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }

latest_iteration() {
  python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["iteration"])' "$1/checkpoints/latest.json" \
    || die "$1/checkpoints/latest.json: not a checkpoint index"
}

restore() {
  local run=$1 src="$RESULTS_DIR/$1" dst="$RUNS_DIR/$1"
  [ -f "$src/checkpoints/latest.json" ] || die "$src has no checkpoints/latest.json: nothing to resume"
  [ -e "$dst" ] && die "$dst exists: move it away first (restore never overwrites a run)"
  mkdir -p "$RUNS_DIR"
  cp -r "$src" "$dst"
  chmod -R u+w "$dst"
  local it
  it=$(latest_iteration "$dst")
  local opt="with its optimiser"
  [ -f "$dst/checkpoints/optimizer_$(printf '%06d' "$it").safetensors" ] \
    || opt="without its optimiser: resume it with --fine-tune (Adam starts afresh)"
  # metrics.jsonl.gz stays as it is: `warl train --resume` unpacks it before appending.
  echo "restored $dst at iteration $it ($opt)"
}

commit() {
  local run=$1 opt=${2:-} src="$RUNS_DIR/$1" dst="$RESULTS_DIR/$1"
  [ -z "$opt" ] || [ "$opt" = --optimizer ] || die "unknown option '$opt' (expected --optimizer)"
  [ -f "$src/checkpoints/latest.json" ] || die "$src has no checkpoints/latest.json"
  [ -f "$src/metrics.jsonl" ] || die "$src has no metrics.jsonl"
  local n
  n=$(printf '%06d' "$(latest_iteration "$src")")
  for f in "checkpoint_$n.json" "model_$n.safetensors"; do
    [ -f "$src/checkpoints/$f" ] || die "$src/checkpoints/$f is missing"
  done
  if [ -n "$opt" ] && [ ! -f "$src/checkpoints/optimizer_$n.safetensors" ]; then
    die "$src/checkpoints/optimizer_$n.safetensors is missing (--optimizer asked for it)"
  fi
  if [ -x "$WARL_BIN" ]; then "$WARL_BIN" plot "$src" >/dev/null; else echo "run-archive: $WARL_BIN not built: plots not redrawn" >&2; fi
  mkdir -p "$dst"
  # The old checkpoint goes: the index names one model, and git keeps the history.
  if git ls-files --error-unmatch "$dst/checkpoints" >/dev/null 2>&1; then
    git rm -r -q --cached "$dst/checkpoints"
  fi
  rm -rf "$dst/checkpoints"
  mkdir -p "$dst/checkpoints"
  cp "$src/checkpoints/latest.json" "$src/checkpoints/checkpoint_$n.json" "$src/checkpoints/model_$n.safetensors" "$dst/checkpoints/"
  [ -z "$opt" ] || cp "$src/checkpoints/optimizer_$n.safetensors" "$dst/checkpoints/"
  for f in config.toml curriculum.json run.json summary.json task.toml; do
    [ ! -f "$src/$f" ] || cp "$src/$f" "$dst/"
  done
  cp "$src"/*.png "$dst/" 2>/dev/null || true
  # Evals (`warl eval ... > runs/RUN/evals_N.txt`) and the run's README travel with it.
  cp "$src"/evals*.txt "$dst/" 2>/dev/null || true
  [ ! -f "$src/README.md" ] || cp "$src/README.md" "$dst/"
  gzip -9c "$src/metrics.jsonl" > "$dst/metrics.jsonl.gz"
  chmod -R u+w,a+r "$dst"
  echo "committed $src -> $dst at iteration $((10#$n))${opt:+ with its optimiser} ($(du -sh "$dst" | cut -f1)); git add $dst to stage it"
}

[ $# -ge 2 ] || usage
case $1 in
  restore) [ $# -eq 2 ] || usage; restore "$2" ;;
  commit) [ $# -le 3 ] || usage; commit "$2" "${3:-}" ;;
  *) usage ;;
esac
