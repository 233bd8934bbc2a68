#!/usr/bin/env bash
# Sim2sim: a warl policy (trained in rapier) in MuJoCo, on the scene `warl scene` writes (the
# robot MJCF, gains, limits, terrain boxes and task rules as warl runs them). MuJoCo,
# onnxruntime and the rest are pinned in scripts/python/requirements-sim2sim.txt and installed
# once into target/sim2sim-venv (again whenever that file changes). See sim2sim.py for what is
# replicated and what differs between the engines.
#
#   scripts/sim2sim.sh --policy P.onnx --scene S.json --episodes N [--seed S] [--json]
#                      [--video out.mp4] [--filmstrip out.png] [--envs-note]
#                      [--trace first-episode.jsonl] [--episodes-out per-episode.jsonl]
#                      [--teacher pi_j.onnx]  (a student beside its teacher: imitation error)
#                      [--noslip-iterations N] [--contact-timeconst S]
#                      [--substeps K] [--armature A]
#   scripts/sim2sim.sh --policy P.onnx --task hurdle-jump --robot go2 --episodes N
#   (P.onnx: a student, or a run's joint policy pi_j: a teacher, on goal tasks, fed the
#   privileged o_priv MuJoCo's state gives: a diagnosis, not a deployable policy)
#   scripts/sim2sim.sh --scene S.json --cross-check [--json]   # exit 1: base heights differ
#   scripts/sim2sim.sh --task T --robot R --cross-check --replay trace.jsonl [--json]
#   (a `warl eval --trace` episode from rest, its q_ref replayed open loop in MuJoCo)
#
# Without --scene, `--task T --robot R` run `${WARL_BIN:-target/release/warl} scene --task T
# --robot R --open-loop` into a temporary file. Relative paths are the caller's.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv=$root/target/sim2sim-venv
# shellcheck source=lib/pinned-venv.sh
source "$root/scripts/lib/pinned-venv.sh"
pinned_venv "$venv" "$root/scripts/python/requirements-sim2sim.txt" sim2sim
py=$venv/bin/python

# --task / --robot are for this script only (sim2sim.py reads the scene); pass the rest on.
scene='' task='' robot=''
args=()
while [[ $# -gt 0 ]]; do
    case $1 in
        --scene) scene=${2:?--scene needs a file}; args+=("$1" "$2"); shift 2 ;;
        --scene=*) scene=${1#*=}; args+=("$1"); shift ;;
        --task) task=${2:?--task needs a name}; shift 2 ;;
        --task=*) task=${1#*=}; shift ;;
        --robot) robot=${2:?--robot needs a name}; shift 2 ;;
        --robot=*) robot=${1#*=}; shift ;;
        *) args+=("$1"); shift ;;
    esac
done
if [[ -z $scene ]]; then
    if [[ -z $task || -z $robot ]]; then
        echo "sim2sim: give --scene S.json, or --task T and --robot R to write one with warl" >&2
        exit 2
    fi
    warl=${WARL_BIN:-$root/target/release/warl}
    if [[ ! -x $warl ]]; then
        echo "sim2sim: no warl binary at $warl (cargo build --release -p warl, or set WARL_BIN)" >&2
        exit 2
    fi
    tmp=$(mktemp -d "${TMPDIR:-/tmp}/warl-sim2sim.XXXXXX")
    trap 'rm -rf "$tmp"' EXIT
    "$warl" scene --task "$task" --robot "$robot" --open-loop > "$tmp/scene.json"
    args+=(--scene "$tmp/scene.json")
elif [[ -n $task || -n $robot ]]; then
    echo "sim2sim: --task/--robot are ignored: the scene $scene says which task and robot" >&2
fi
# Not exec: the EXIT trap removes the temporary scene afterwards.
status=0
"$py" "$root/scripts/python/sim2sim.py" "${args[@]}" || status=$?
exit $status
