#!/usr/bin/env bash
# Telemetry for any Zenoh client, tested: host processes (no Docker) `warl router` on a free
# loopback port, curriculum, one actor and a 3-iteration learner; the Python client
# (scripts/telemetry-client.py, eclipse-zenoh) must `get` the latched curriculum state and
# W_saved (curriculum/wrench/json) and receive learner stats, each decoded and checked
# against the schema. Exit 0 on success.
#
#   scripts/telemetry-test.sh                    # builds target/release/warl if needed
#   WARL_BIN=/path/to/warl scripts/telemetry-test.sh
#   PYTHON=/path/to/python scripts/telemetry-test.sh   # an interpreter that has `zenoh`
#
# Python: uses $PYTHON, else python3 if it imports zenoh 1.10.x, else a venv at
# target/telemetry-venv with eclipse-zenoh==1.10.2 from PyPI (created once).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
t0=$(date +%s)

if [[ -z "${WARL_BIN:-}" ]]; then
    cargo build --release -p warl
    WARL_BIN=$root/target/release/warl
fi

zenoh_ok() { "$1" -c 'import zenoh, importlib.metadata as m, sys; sys.exit(0 if m.version("eclipse-zenoh").startswith("1.10.") else 1)' 2>/dev/null; }
if [[ -z "${PYTHON:-}" ]]; then
    if zenoh_ok python3; then
        PYTHON=python3
    else
        venv=$root/target/telemetry-venv
        if ! zenoh_ok "$venv/bin/python"; then
            echo "telemetry-test: installing eclipse-zenoh==1.10.2 into $venv"
            python3 -m venv "$venv"
            "$venv/bin/pip" install -q --disable-pip-version-check eclipse-zenoh==1.10.2
        fi
        PYTHON=$venv/bin/python
    fi
fi

tmp=$(mktemp -d "${TMPDIR:-/tmp}/warl-telemetry.XXXXXX")
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
    rm -rf "$tmp"
}
trap cleanup EXIT
fail() {
    echo "telemetry-test: FAIL: $*" >&2
    for f in "$tmp"/*.log; do echo "--- $(basename "$f") (tail)"; grep -av PROFILE "$f" | tail -n 15; done >&2
    exit 1
}

port=$("$PYTHON" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
ep=tcp/127.0.0.1:$port
run=telemetry
common=(--run "$run" --runs-dir "$tmp/runs" --task reach --robot go2 --envs 8 --connect "$ep")

"$WARL_BIN" router --listen "$ep" 2>"$tmp/router.log" & pids+=($!)
# The client starts before the learner: learner stats are not latched, and a 3-iteration
# run publishes them for only a moment. It waits for the router on its own.
"$PYTHON" scripts/telemetry-client.py --connect "$ep" --run "$run" --timeout 90 \
    >"$tmp/client.out" 2>"$tmp/client.log" & client=$!
"$WARL_BIN" curriculum "${common[@]}" 2>"$tmp/curriculum.log" & pids+=($!)
"$WARL_BIN" actor "${common[@]}" --id telemetry-actor 2>"$tmp/actor.log" & pids+=($!)
"$WARL_BIN" learner "${common[@]}" --iterations 3 2>"$tmp/learner.log" & learner=$!
pids+=("$learner")

status=0
wait "$client" || status=$?
cat "$tmp/client.out"
grep -a "telemetry-client" "$tmp/client.log" || true
[[ $status -eq 0 ]] || fail "telemetry client exited $status"
grep -q '^curriculum/state' "$tmp/client.out" || fail "no curriculum/state message"
grep -q '^learner/stats' "$tmp/client.out" || fail "no learner/stats message"
grep -q '^curriculum/wrench/json' "$tmp/client.out" || fail "no curriculum/wrench/json message"
# The learner finishes its 3 iterations and exits 0 on its own.
for _ in $(seq 60); do kill -0 "$learner" 2>/dev/null || break; sleep 0.5; done
wait "$learner" || fail "learner exited $?"
# A late joiner (the learner is gone, so nothing is published any more) still gets the
# curriculum state: it is latched, served to a `get` by the curriculum's queryable.
"$PYTHON" scripts/telemetry-client.py --connect "$ep" --run "$run" --timeout 20 \
    --topics curriculum/state,curriculum/wrench/json >"$tmp/late.out" 2>"$tmp/late.log" || fail "late client: no latched state"
cat "$tmp/late.out"
grep -q '^curriculum/state *\[get\]' "$tmp/late.out" || fail "late client did not get the latched state"
grep -q '^curriculum/wrench/json *\[get\]' "$tmp/late.out" || fail "late client did not get the latched W_saved"
lines=$(wc -l <"$tmp/runs/$run/metrics.jsonl")
[[ $lines -eq 3 ]] || fail "metrics.jsonl has $lines lines, expected 3"
echo "telemetry-test: PASS ($(( $(date +%s) - t0 )) s; router $ep, 3 iterations, the three topics decoded and valid)"
