#!/usr/bin/env bash
# The same benchmark natively and in headless Chromium, in interleaved rounds: controller
# step times (median, p99) and whole spiral runs, with their ratios. Figures for BENCHMARKS.md.
# The page's build (simd128, .cargo/config.toml) and, beside it, the core built without simd128
# (web/pkg-nosimd/, git-ignored; its own target directory), so the gain of SIMD is measured too.
# `bash scripts/bench-wasm.sh [ROUNDS]` (default 3).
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
# Rounds, each native then Chromium then Chromium without simd128, one repeat apiece: a minute
# in which the machine runs slow (a shared VM's neighbours) then lands on every side alike,
# and the fastest of the rounds (noise only ever adds time) is what is compared.
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
for round in $(seq "$repeat"); do
  ./target/release/cdcr bench --json --repeat 1 > "$dir/native-$round.json"
  node web/bench/bench-chromium.mjs 1 > "$dir/browser-$round.json"
  node web/bench/bench-chromium.mjs 1 pkg-nosimd > "$dir/plain-$round.json"
done
python3 - "$dir" "$repeat" <<'PY'
import json, sys
dir, rounds = sys.argv[1], int(sys.argv[2])
def fastest(kind):
    docs = [json.load(open(f"{dir}/{kind}-{r}.json")) for r in range(1, rounds + 1)]
    out = dict(docs[0])
    for part, field in (("steps", "median_us"), ("runs", "median_ms")):
        out[part] = {key: {field: min(d[part][key][field] for d in docs)} for key in docs[0][part]}
    return out
native, browser, plain = fastest("native"), fastest("browser"), fastest("plain")
print(f"fastest of {rounds} interleaved rounds")
print(f"| measure | native | Chromium {browser['browser']} (isolated: {browser.get('crossOriginIsolated')}) | ratio | without simd128 | ratio |")
print("|---|---|---|---|---|---|")
for key, n in native["steps"].items():
    b, p = browser["steps"][key], plain["steps"][key]
    print(f"| step median, {key} | {n['median_us']:.1f} µs | {b['median_us']:.1f} µs | {b['median_us'] / n['median_us']:.2f} | {p['median_us']:.1f} µs | {p['median_us'] / n['median_us']:.2f} |")
for key, n in native["runs"].items():
    b, p = browser["runs"][key], plain["runs"][key]
    print(f"| whole run, {key} (628 steps) | {n['median_ms']:.1f} ms | {b['median_ms']:.1f} ms | {b['median_ms'] / n['median_ms']:.2f} | {p['median_ms']:.1f} ms | {p['median_ms'] / n['median_ms']:.2f} |")
PY
