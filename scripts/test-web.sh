#!/usr/bin/env bash
# Tests the teaching page end to end: builds the wasm bundle, the release cdcr (for the
# native comparison), the release cdcr-bridge (the Rig panel's test runs the page against
# it) and cdcr-socketcand (the simulated rig whose devices the device-fault test makes fail),
# installs web/'s npm packages from the lockfile, and runs web/tests/ in headless
# Chromium (/usr/bin/chromium, or $CHROMIUM).
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
bash scripts/wasm-bundle.sh
cargo build --release --locked --bin cdcr
export CDCR_BIN="${CARGO_TARGET_DIR:-target}/release/cdcr"
cargo build --release --locked -p cdcr-bridge
export CDCR_BRIDGE_BIN="${CARGO_TARGET_DIR:-target}/release/cdcr-bridge"
cargo build --release --locked -p cdcr-rig --bin cdcr-socketcand
export CDCR_SOCKETCAND_BIN="${CARGO_TARGET_DIR:-target}/release/cdcr-socketcand"
(cd web && npm ci --no-audit --no-fund)
node --test web/tests/
