#!/usr/bin/env bash
# Installs what building and testing cdcr needs on a fresh machine with rustup. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

rustup component add rustfmt clippy >/dev/null
rustup target add wasm32-unknown-unknown >/dev/null
echo "setup: rust $(rustc --version | cut -d' ' -f2), rustfmt, clippy, wasm32-unknown-unknown"
