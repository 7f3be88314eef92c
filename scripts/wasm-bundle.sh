#!/usr/bin/env bash
# Builds the browser bundle: cdcr-wasm in the size-tuned `wasm-release` profile, bound by
# wasm-bindgen (`--target web`) into web/pkg/ (git-ignored) and optimised by wasm-opt, the
# page's npm packages if they are missing or older than web/package-lock.json, then
# web/build.mjs: the page's modules bundled with three and uPlot (minified, web/dist/,
# git-ignored), web/manifest.json, the list of files the page
# loads (the bridge serves those and nothing else), and a brotli and a gzip copy beside each of
# them. Prints the .wasm size, raw and gzipped, and the page's, raw and compressed.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
cargo build -p cdcr-wasm --target wasm32-unknown-unknown --profile wasm-release --locked
wasm="${CARGO_TARGET_DIR:-target}"/wasm32-unknown-unknown/wasm-release/cdcr_wasm.wasm
# binaryen's optimiser (scripts/setup.sh installs it), for speed (-O2, no fast-math: the page's
# numbers stay bit for bit the native core's, which the page tests check), with the features
# Rust's wasm32 target emits; before wasm-bindgen (binaryen 108 run after it breaks the glue's
# externref table). Without it, the unoptimised module (14 % larger) is served.
if command -v wasm-opt >/dev/null; then
    wasm-opt -O2 --enable-bulk-memory --enable-sign-ext --enable-mutable-globals \
        --enable-nontrapping-float-to-int --enable-reference-types --enable-multivalue \
        "$wasm" -o "${wasm%.wasm}.opt.wasm"
    wasm="${wasm%.wasm}.opt.wasm"
else
    echo "bundle: wasm-opt not found (scripts/setup.sh installs binaryen): the wasm is not optimised" >&2
fi
wasm-bindgen --target web --out-dir web/pkg --out-name cdcr_wasm "$wasm"
raw=$(wc -c < web/pkg/cdcr_wasm_bg.wasm)
gz=$(gzip -9 -c web/pkg/cdcr_wasm_bg.wasm | wc -c)
echo "bundle: web/pkg/cdcr_wasm_bg.wasm $raw bytes raw, $gz bytes gzipped"
if [ ! -e web/node_modules/.package-lock.json ] || [ web/package-lock.json -nt web/node_modules/.package-lock.json ]; then
    (cd web && npm ci --no-audit --no-fund --silent)
fi
node web/build.mjs
