#!/usr/bin/env bash
# scripts/run-archive.sh round trip on a committed run: restore into a scratch runs/, commit it
# back into a scratch results/; the metrics, model, checkpoint index, evals and README must come
# back byte for byte, and the refusals (an existing run, a missing run, a missing optimiser) must fire.
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${1:-island-traverse-go2-n05}
T=$(mktemp -d); trap 'rm -rf "$T"' EXIT
export RUNS_DIR=$T/runs RESULTS_DIR=$T/results WARL_BIN=${WARL_BIN:-target/release/warl}
mkdir -p "$RESULTS_DIR" && cp -r "results/$RUN" "$RESULTS_DIR/"
fail() { echo "run-archive-test: FAIL: $*" >&2; exit 1; }

bash scripts/run-archive.sh restore "$RUN"
cmp -s "$RUNS_DIR/$RUN/metrics.jsonl.gz" "results/$RUN/metrics.jsonl.gz" || fail "metrics changed on restore"
[ -w "$RUNS_DIR/$RUN/checkpoints/latest.json" ] || fail "restored run is not writable"
# As `warl train --resume` finds it: the record unpacked (learner/src/metrics.rs unarchive).
gzip -dc "$RUNS_DIR/$RUN/metrics.jsonl.gz" > "$RUNS_DIR/$RUN/metrics.jsonl" && rm "$RUNS_DIR/$RUN/metrics.jsonl.gz"
if bash scripts/run-archive.sh restore "$RUN" 2>/dev/null; then fail "restore overwrote an existing run"; fi
if bash scripts/run-archive.sh restore no-such-run 2>/dev/null; then fail "restored a run that does not exist"; fi

rm -rf "${RESULTS_DIR:?}/$RUN"
bash scripts/run-archive.sh commit "$RUN"
for f in $(cd "results/$RUN/checkpoints" && ls); do
  cmp -s "results/$RUN/checkpoints/$f" "$RESULTS_DIR/$RUN/checkpoints/$f" || fail "checkpoints/$f differs after the round trip"
done
cmp -s <(gzip -dc "results/$RUN/metrics.jsonl.gz") <(gzip -dc "$RESULTS_DIR/$RUN/metrics.jsonl.gz") || fail "metrics differ after the round trip"
[ "$(ls "$RESULTS_DIR/$RUN/checkpoints" | grep -c model_)" = 1 ] || fail "more than one model committed"
# The evals and the README travel with the run (both written in runs/ while it trains).
for f in $(cd "results/$RUN" && ls evals*.txt README.md 2>/dev/null); do
  cmp -s "results/$RUN/$f" "$RESULTS_DIR/$RUN/$f" || fail "$f did not come back after the round trip"
done
if [ ! -e "$RUNS_DIR/$RUN/checkpoints/optimizer_"*.safetensors ] && bash scripts/run-archive.sh commit "$RUN" --optimizer 2>/dev/null; then
  fail "--optimizer committed a run without its optimiser"
fi
echo "run-archive-test: ok ($RUN)"
