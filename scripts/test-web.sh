#!/usr/bin/env bash
# Tests the teaching page end to end: builds the wasm bundle and the release cdcr (for the
# native comparison), installs web/'s npm packages from the lockfile, and runs web/tests/ in
# headless Chromium (/usr/bin/chromium, or $CHROMIUM).
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
bash scripts/wasm-bundle.sh
cargo build --release --locked --bin cdcr
export CDCR_BIN="${CARGO_TARGET_DIR:-target}/release/cdcr"
(cd web && npm ci --no-audit --no-fund)
node --test web/tests/
