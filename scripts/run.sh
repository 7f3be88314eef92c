#!/usr/bin/env bash
# Sets up a fresh machine and runs the main job: the paper's Table 2 reproduced on the simulated
# lab robot and its circle simulation on the ideal one, over 10 seeds, beside the paper's
# figures, under both readings of the control horizon. Builds the
# teaching page too (the wasm bundle and web/'s npm packages) and says how to serve it.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
bash scripts/setup.sh
bash scripts/wasm-bundle.sh
(cd web && npm ci --no-audit --no-fund --silent)
cdcr() { cargo run --release --locked --quiet --bin cdcr -- "$@"; }
echo "## Table 2, our reading of the control horizon (Md = 1 control move)"
echo
cdcr table --plant lab --seeds 10 "$@"
echo
echo "## Table 2, the paper's literal reading (ΔW = [Δw(t|t) … Δw(t+Md|t)]: Md + 1 = 2 moves)"
echo
cdcr table --plant lab --seeds 10 --set controller.horizon.reading=paper "$@"
echo
echo "Both on the lab rig with its servo as specified (200 rpm at the output: cable speed ≤ 20.9 cm/s);"
echo "the sweeps behind the reading are in docs/reproduction.md (bash scripts/sweeps.sh)."
echo
echo "The teaching page is built in web/; serve it on localhost with: bash scripts/serve-web.sh"
