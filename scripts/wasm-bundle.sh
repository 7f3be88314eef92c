#!/usr/bin/env bash
# Builds the browser bundle: cdcr-wasm in the size-tuned `wasm-release` profile, bound by
# wasm-bindgen (`--target web`) into web/pkg/ (git-ignored), the page's npm packages if they
# are missing or older than web/package-lock.json, then web/build.mjs: three and uPlot as
# minified ES modules in web/dist/ (git-ignored), web/manifest.json, the list of files the page
# loads (the bridge serves those and nothing else), and a brotli and a gzip copy beside each of
# them. Prints the .wasm size, raw and gzipped, and the page's, raw and compressed.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
cargo build -p cdcr-wasm --target wasm32-unknown-unknown --profile wasm-release --locked
wasm-bindgen --target web --out-dir web/pkg "${CARGO_TARGET_DIR:-target}"/wasm32-unknown-unknown/wasm-release/cdcr_wasm.wasm
raw=$(wc -c < web/pkg/cdcr_wasm_bg.wasm)
gz=$(gzip -9 -c web/pkg/cdcr_wasm_bg.wasm | wc -c)
echo "bundle: web/pkg/cdcr_wasm_bg.wasm $raw bytes raw, $gz bytes gzipped"
if [ ! -e web/node_modules/.package-lock.json ] || [ web/package-lock.json -nt web/node_modules/.package-lock.json ]; then
    (cd web && npm ci --no-audit --no-fund --silent)
fi
node web/build.mjs
