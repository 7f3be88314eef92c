#!/usr/bin/env bash
# Sets up a fresh machine and runs the main job: the paper's Table 2 and circle simulation,
# reproduced on the simulated lab robot over 10 seeds, beside the paper's figures. Builds the
# teaching page too (the wasm bundle and web/'s npm packages) and says how to serve it.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
bash scripts/setup.sh
bash scripts/wasm-bundle.sh
(cd web && npm ci --no-audit --no-fund --silent)
cargo run --release --locked --bin cdcr -- table --plant lab --seeds 10 "$@"
echo
echo "The teaching page is built in web/; serve it on localhost with: bash scripts/serve-web.sh"
