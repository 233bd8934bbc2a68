#!/usr/bin/env bash
# sim2sim in CI: MuJoCo from PyPI (pinned, target/sim2sim-venv) must (1) give base heights within
# 5 cm of rapier's over 1 s of the open-loop scripts of `warl scene --open-loop` (the settled
# stand and a crouch-and-jump) on HurdleJump and LedgeJump, and (2) run the exported committed
# HurdleJump student for 20 episodes and report them. Success in MuJoCo is not asserted here
# (results/sim2sim/README.md has the comparison); the runner's working is.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
if [[ -z "${WARL_BIN:-}" ]]; then
    cargo build --release -p warl
    WARL_BIN=$root/target/release/warl
fi
export WARL_BIN
tmp=$(mktemp -d "${TMPDIR:-/tmp}/warl-sim2sim-test.XXXXXX")
trap 'rm -rf "$tmp"' EXIT
t0=$(date +%s)
for task in results/hurdle-jump-go2/task.toml ledge-jump; do
    bash scripts/sim2sim.sh --task "$task" --robot go2 --cross-check --json
done
run=results/hurdle-jump-go2
"$WARL_BIN" export --checkpoint "$run/student/cmd-r4task-h25" --task "$run/task.toml" \
    --out "$tmp/student.onnx" > /dev/null
bash scripts/sim2sim.sh --policy "$tmp/student.onnx" --task "$run/task.toml" --robot go2 \
    --episodes 20 --json | tee "$tmp/out.json"
python3 - "$tmp/out.json" <<'PY'
import json, sys
d = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
assert d["engine"].startswith("mujoco "), d
assert d["episodes"] == 20 and d["goal_episodes"] + d["stay_episodes"] == 20, d
assert 0.0 <= d["success_rate"] <= 1.0, d
PY
echo "sim2sim-test: PASS in $(( $(date +%s) - t0 )) s"
