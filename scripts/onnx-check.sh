#!/usr/bin/env bash
# An exported policy in a second ONNX runtime: `warl export` writes four committed HurdleJump
# policies (s4's student and joint policy, the drca student with a velocity estimator, odometry and
# observation noise, and the drc student that reads the measured base velocity) with 1000
# random inputs and warl's own outputs for them, and
# onnxruntime (PyPI, pinned in scripts/python/requirements-onnx.txt, installed once into
# target/onnx-venv) must give the same numbers. One JSON line per file; exit 0 when all match.
#
#   scripts/onnx-check.sh                      # builds target/release/warl if needed
#   WARL_BIN=/path/to/warl scripts/onnx-check.sh
#   scripts/onnx-check.sh POLICY.onnx SAMPLES.json   # check one file you exported
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
venv=$root/target/onnx-venv
# shellcheck source=lib/pinned-venv.sh
source "$root/scripts/lib/pinned-venv.sh"
pinned_venv "$venv" "$root/scripts/python/requirements-onnx.txt" onnx-check
py=$venv/bin/python
if [[ $# -eq 2 ]]; then
    exec "$py" scripts/python/onnx_check.py "$1" "$2"
fi
if [[ -z "${WARL_BIN:-}" ]]; then
    cargo build --release -p warl
    WARL_BIN=$root/target/release/warl
fi
tmp=$(mktemp -d "${TMPDIR:-/tmp}/warl-onnx.XXXXXX")
trap 'rm -rf "$tmp"' EXIT
run=results/hurdle-jump-go2-s4
status=0
for c in "$run/student:student" "$run:joint_policy" \
    "results/hurdle-jump-go2-s4-drca/student-noise2:student_noise2" \
    "results/hurdle-jump-go2-s4-drc/student-velocity:student_velocity"; do
    ckpt=${c%%:*} name=${c##*:}
    "$WARL_BIN" export --checkpoint "$ckpt" --task "$run/task.toml" --out "$tmp/$name.onnx" \
        --samples 1000 --samples-out "$tmp/$name.json" > /dev/null
    "$py" scripts/python/onnx_check.py "$tmp/$name.onnx" "$tmp/$name.json" || status=1
done
exit $status
