#!/usr/bin/env bash
# The same benchmark natively and then in headless Chromium, one after the other: controller
# step times (median, p99) and whole spiral runs, with their ratios. Figures for BENCHMARKS.md.
# The page's build (simd128, .cargo/config.toml) and, beside it, the core built without simd128
# (web/pkg-nosimd/, git-ignored; its own target directory), so the gain of SIMD is measured too.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
repeat="${1:-3}"
bash scripts/wasm-bundle.sh
(cd web && npm ci --no-audit --no-fund --silent)
nosimd="${CARGO_TARGET_DIR:-target}/nosimd"
RUSTFLAGS="-C target-feature=-simd128" CARGO_TARGET_DIR="$nosimd" \
    cargo build -p cdcr-wasm --target wasm32-unknown-unknown --profile wasm-release --locked
wasm-bindgen --target web --out-dir web/pkg-nosimd --out-name cdcr_wasm \
    "$nosimd/wasm32-unknown-unknown/wasm-release/cdcr_wasm.wasm"
cargo build --release --locked --bin cdcr
native=$(./target/release/cdcr bench --json --repeat "$repeat")
browser=$(node web/bench/bench-chromium.mjs "$repeat")
plain=$(node web/bench/bench-chromium.mjs "$repeat" pkg-nosimd)
python3 - "$native" "$browser" "$plain" <<'PY'
import json, sys
native, browser, plain = (json.loads(a) for a in sys.argv[1:4])
print(f"| measure | native | Chromium {browser['browser']} (isolated: {browser.get('crossOriginIsolated')}) | ratio | without simd128 | ratio |")
print("|---|---|---|---|---|---|")
for key, n in native["steps"].items():
    b, p = browser["steps"][key], plain["steps"][key]
    print(f"| step median, {key} | {n['median_us']:.1f} µs | {b['median_us']:.1f} µs | {b['median_us'] / n['median_us']:.2f} | {p['median_us']:.1f} µs | {p['median_us'] / n['median_us']:.2f} |")
for key, n in native["runs"].items():
    b, p = browser["runs"][key], plain["runs"][key]
    print(f"| whole run, {key} (628 steps) | {n['median_ms']:.1f} ms | {b['median_ms']:.1f} ms | {b['median_ms'] / n['median_ms']:.2f} | {p['median_ms']:.1f} ms | {p['median_ms'] / n['median_ms']:.2f} |")
PY
