#!/usr/bin/env bash
# Regenerates every figure the docs use into docs/figures/ from the code, and prints what it
# wrote: the set-point and the circle on the `ideal` plant (the paper's simulations, its Figs
# 4–6), the cardioid, polyline and spiral on the `lab` plant (the paper's experiments, Figs
# 8–13), each comparing QPSO-MPC, PSO-MPC and MPC, as SVG and PNG.
#
#   bash scripts/figures.sh                 # the five tasks
#   bash scripts/figures.sh --seed 3        # any flag goes to every `cdcr figure`
#
# OUT=DIR writes elsewhere. The figures are generated files: regenerate them, don't edit them.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
out="${OUT:-docs/figures}"
flags=("$@")

cargo build --release --locked --quiet --bin cdcr
cdcr="$(cargo metadata --format-version 1 --no-deps --locked |
    sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')/release/cdcr"

jobs=("setpoint ideal" "circle ideal" "cardioid lab" "polyline lab" "spiral lab")
mkdir -p "$out"
for job in "${jobs[@]}"; do
    read -r task plant <<<"$job"
    "$cdcr" figure --task "$task" --plant "$plant" --out "$out" ${flags[@]+"${flags[@]}"}
done
