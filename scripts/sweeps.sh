#!/usr/bin/env bash
# Runs every sweep that docs/reproduction.md quotes, into docs/sweeps/NAME/ (summary.md, the
# Markdown table of means ± std; runs.csv, one row per run; timing.csv, the wall and solver
# times), and prints how long each took. All runs of a sweep go in parallel over every core.
#
#   bash scripts/sweeps.sh              # all of them
#   bash scripts/sweeps.sh period md-lab  # only those named
#
# OUT=DIR writes elsewhere. The outputs are generated files: regenerate them, don't edit them.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
out="${OUT:-docs/sweeps}"

cargo build --release --locked --quiet --bin cdcr
cdcr="$(cargo metadata --format-version 1 --no-deps --locked |
    sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')/release/cdcr"

linear=controller=qpso-mpc,pso-mpc,mpc
budgets=budget=3x3,5x5,10x10,20x20,50x50  # 50x50: Table 1
metrics=mean_error_cm,response_time_s,response_time_band_s,fallbacks

# name, then the sweep's arguments. The controller axis comes first: naming a controller sets
# it at Table 1 settings, which the axes after it (md, budget) then change.
sweeps=(
    "md-ideal --task circle --plant ideal --axis $linear --axis md=1,2,5 --axis $budgets --axis seeds=10 --metrics $metrics"
    "md-lab --plant lab --axis task=cardioid,polyline,spiral --axis $linear --axis md=1,2,5 --axis $budgets --axis seeds=10 --metrics mean_error_cm,fallbacks"
    "period --task circle --plant ideal --axis $linear --axis period=0.01,0.02,0.05,0.1 --axis seeds=10 --metrics $metrics"
    "estimator --axis task=circle,cardioid,polyline,spiral --axis plant=lab,lab-ekf --axis controller=qpso-mpc,pso-mpc,mpc,qpso-nmpc --axis seeds=10 --metrics mean_error_cm,final_error_cm"
    "increment-weight --task circle --plant ideal --axis controller=mpc,qpso-mpc --axis controller.weights.increment=[0.1,0.1],[10,10],[1000,1000],[100000,100000] --axis seeds=3 --metrics mean_error_cm,response_time_s"
    "bounds --plant lab --axis task=circle,cardioid,polyline,spiral --axis controller=qpso-mpc,mpc --axis controller.bounds={\"control_min\":[-2,-4],\"control_max\":[2,4],\"cable_speed_max\":null},{\"control_min\":[-10,-10],\"control_max\":[10,10],\"cable_speed_max\":null},{\"control_min\":[-10,-10],\"control_max\":[10,10],\"cable_speed_max\":20.943951023931955} --axis seeds=10 --metrics mean_error_cm,max_error_cm"
    "horizon-lab --plant lab --axis task=circle,spiral --axis controller=mpc --axis mq=10,20,40 --axis seeds=10 --metrics $metrics"
)

for entry in "${sweeps[@]}"; do
    read -r name args <<<"$entry"
    if [ "$#" -gt 0 ] && [[ " $* " != *" $name "* ]]; then continue; fi
    start=$(date +%s.%N)
    # shellcheck disable=SC2086 # the arguments are words on purpose
    "$cdcr" sweep $args --out "$out/$name" >/dev/null
    end=$(date +%s.%N)
    runs=$(($(wc -l <"$out/$name/runs.csv") - 1))
    rm -f "$out/$name/runs.json" # the CSV holds the same rows; the JSON is for scripts
    printf '%-18s %5d runs in %6.1f s on %d cores\n' "$name" "$runs" "$(echo "$end - $start" | bc)" "$(nproc)"
done
