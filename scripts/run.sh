#!/usr/bin/env bash
# Sets up a fresh machine and runs the main job: the paper's Table 2 and circle simulation,
# reproduced on the simulated lab robot over 10 seeds, beside the paper's figures.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo run --release --locked --bin cdcr -- table --plant lab --seeds 10 "$@"
