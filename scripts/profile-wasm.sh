#!/usr/bin/env bash
# Where the core's time goes in Chromium, per WebAssembly function: the page's build
# (scripts/wasm-bundle.sh) optimised again with its names kept (wasm-opt -g) into web/pkg-named/
# (git-ignored), then web/bench/profile-chromium.mjs: V8's sampling profile of five spiral runs.
# `bash scripts/profile-wasm.sh [CONTROLLER] [PLANT]` (default qpso-mpc ideal).
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
bash scripts/wasm-bundle.sh > /dev/null
wasm="${CARGO_TARGET_DIR:-target}"/wasm32-unknown-unknown/wasm-release/cdcr_wasm.wasm
named=$(mktemp --suffix=.wasm)
trap 'rm -f "$named"' EXIT
wasm-opt -O2 -g --enable-bulk-memory --enable-sign-ext --enable-mutable-globals \
    --enable-nontrapping-float-to-int --enable-reference-types --enable-multivalue \
    "$wasm" -o "$named"
wasm-bindgen --target web --out-dir web/pkg-named --out-name cdcr_wasm "$named"
node web/bench/profile-chromium.mjs "${1:-qpso-mpc}" pkg-named "${2:-ideal}"
