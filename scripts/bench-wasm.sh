#!/usr/bin/env bash
# The same benchmark natively and then in headless Chromium, one after the other: controller
# step times (median, p99) and whole spiral runs, with their ratios. Figures for BENCHMARKS.md.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
repeat="${1:-3}"
bash scripts/wasm-bundle.sh
(cd web && npm ci --no-audit --no-fund --silent)
cargo build --release --locked --bin cdcr
native=$(./target/release/cdcr bench --json --repeat "$repeat")
browser=$(node web/bench/bench-chromium.mjs "$repeat")
python3 - "$native" "$browser" <<'PY'
import json, sys
native, browser = json.loads(sys.argv[1]), json.loads(sys.argv[2])
print(f"| measure | native | Chromium {browser['browser']} (isolated: {browser.get('crossOriginIsolated')}) | ratio |")
print("|---|---|---|---|")
for key, n in native["steps"].items():
    b = browser["steps"][key]
    print(f"| step median, {key} | {n['median_us']:.1f} µs | {b['median_us']:.1f} µs | {b['median_us'] / n['median_us']:.2f} |")
for key, n in native["runs"].items():
    b = browser["runs"][key]
    print(f"| whole run, {key} (628 steps) | {n['median_ms']:.1f} ms | {b['median_ms']:.1f} ms | {b['median_ms'] / n['median_ms']:.2f} |")
PY
