#!/usr/bin/env bash
# Side-by-side figures against the peer benchmarks in ../shared/bench (issue targets):
#   sim:  warl bench sim (Go2, 1 thread; and 2 threads) vs shared/bench/mujoco-go2 (1 core)
#   ppo:  one PPO minibatch step, batch 4096, 1 thread, vs shared/bench/torch-ppo-step, in
#         torch's shape (obs 48, 12 actions, 2 MLPs) and for WARL's default network
#         (obs 227, 3 MLPs) against torch with --obs 227 --actions 19
# Runs alternate (ours, peer, ours, peer, ...) ROUNDS times so slow drifts hit both; prints
# one JSON line per round and a final line with the median ratios. Needs a release build
# (`cargo build --release -p warl --examples -p warl-learner`) and the peer scripts' venvs
# (they install themselves on first use).
# Usage: scripts/peer-bench.sh [ROUNDS] [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}
secs=${2:-4}
bench=${WARL_PEER_BENCH:-../shared/bench}
warl=target/release/warl
ppo=target/release/examples/bench_ppo_step
num() { python3 -c "import json,sys; print(json.loads(sys.stdin.read())['$1'])"; }
sim1=(); sim2=(); mj=(); ours48=(); torch48=(); ours227=(); torch227=()
for r in $(seq "$rounds"); do
  s1=$($warl bench sim --robot go2 --envs 64 --threads 1 --seconds "$secs" --json | num policy_steps_per_s)
  m=$("$bench/mujoco-go2" --seconds "$secs" | num policy_steps_per_s)
  s2=$($warl bench sim --robot go2 --envs 64 --threads 2 --seconds "$secs" --json | num policy_steps_per_s)
  o48=$($ppo 4096 1 48 0 | num ppo_step_ms)
  t48=$("$bench/torch-ppo-step" --batch 4096 --threads 1 | num ppo_step_ms)
  o227=$($warl bench ppo --batch 4096 --threads 1 --json | num ppo_step_ms)
  t227=$("$bench/torch-ppo-step" --batch 4096 --threads 1 --obs 227 --actions 19 | num ppo_step_ms)
  sim1+=("$s1"); sim2+=("$s2"); mj+=("$m"); ours48+=("$o48"); torch48+=("$t48"); ours227+=("$o227"); torch227+=("$t227")
  echo "{\"round\":$r,\"warl_sim_1t\":$s1,\"warl_sim_2t\":$s2,\"mujoco_1core\":$m,\"warl_ppo_obs48_ms\":$o48,\"torch_ppo_obs48_ms\":$t48,\"warl_ppo_default_ms\":$o227,\"torch_ppo_obs227_ms\":$t227}"
done
python3 - "${sim1[*]}" "${sim2[*]}" "${mj[*]}" "${ours48[*]}" "${torch48[*]}" "${ours227[*]}" "${torch227[*]}" <<'EOF'
import json, statistics, sys
s1, s2, mj, o48, t48, o227, t227 = ([float(x) for x in a.split()] for a in sys.argv[1:])
med = statistics.median
print(json.dumps({
    "sim_ratio_vs_mujoco_per_core": round(med([a / b for a, b in zip(s1, mj)]), 3),
    "sim_scaling_1_to_2_threads": round(med([b / a for a, b in zip(s1, s2)]), 3),
    "ppo_ratio_torch_over_warl_obs48": round(med([t / o for o, t in zip(o48, t48)]), 3),
    "ppo_ratio_torch_over_warl_default": round(med([t / o for o, t in zip(o227, t227)]), 3),
    "note": "ratios > 1 mean warl is faster; per-round pairs were measured back to back",
}))
EOF
