#!/usr/bin/env bash
# The project's test command (README "Run the tests"; CI runs exactly this).
# One profile (release) serves clippy's checks and the tests, so nothing builds twice.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --release -- -D warnings
cargo test --workspace --release
# Telemetry for any Zenoh client, over real processes and a Python subscriber (PyPI's
# eclipse-zenoh, installed once into target/telemetry-venv): the three JSON topics.
WARL_BIN=$PWD/target/release/warl bash scripts/telemetry-test.sh
