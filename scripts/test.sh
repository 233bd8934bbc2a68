#!/usr/bin/env bash
# The project's test command (README "Run the tests"; CI runs exactly this).
# One profile (release) serves clippy's checks and the tests, so nothing builds twice.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --release -- -D warnings
cargo test --workspace --release
# Moving a run between runs/ and results/ (scripts/run-archive.sh): a committed run round trip.
WARL_BIN=$PWD/target/release/warl bash scripts/run-archive-test.sh
# Telemetry for any Zenoh client, over real processes and a Python subscriber (PyPI's
# eclipse-zenoh, installed once into target/telemetry-venv): the three JSON topics.
WARL_BIN=$PWD/target/release/warl bash scripts/telemetry-test.sh
# An exported policy in a second ONNX runtime (PyPI's onnxruntime, pinned, installed once into
# target/onnx-venv): the committed HurdleJump student and joint policy against warl's forward.
WARL_BIN=$PWD/target/release/warl bash scripts/onnx-check.sh
# sim2sim: MuJoCo (PyPI, pinned, target/sim2sim-venv) against rapier on open-loop scripts, and
# the exported student running in MuJoCo.
WARL_BIN=$PWD/target/release/warl bash scripts/sim2sim-test.sh
# Access control through `warl router` with deploy/zenoh/router-acl.json5 (Python clients).
WARL_BIN=$PWD/target/release/warl bash scripts/acl-test.sh
# TLS with mTLS through `warl router` with deploy/zenoh/router-tls.json5, certificates made by
# openssl: clients with the CA and a signed certificate train, the others are refused.
WARL_BIN=$PWD/target/release/warl bash scripts/tls-test.sh
# The chaos soak, short: kills and restarts of actors, learner and curriculum, a 30 s cut-off.
WARL_BIN=$PWD/target/release/warl bash scripts/soak-test.sh 2
# The docker-compose cluster for real (scratch image from target/release/warl): scale, kill,
# network cut, learner restart.
WARL_BIN=$PWD/target/release/warl bash scripts/cluster-test.sh
