#!/usr/bin/env bash
# Sets up a fresh machine and runs the main job: the paper's Table 2 reproduced on the simulated
# lab robot and its circle simulation on the ideal one, over 10 seeds, beside the paper's
# figures, under both readings of the control horizon. Then serves the teaching page from
# cdcr-bridge on the simulated rig (so the page has its Rig panel) until Ctrl-C: it prints the
# URL to open.
#
#   bash scripts/run.sh [--no-serve] [cdcr table options]
#
# --no-serve (taken out wherever it is) stops after the tables, for scripts and tests. The other
# arguments go to both `cdcr table` runs (`--plant lab` and `--seeds 10` unless they say
# otherwise). The bridge listens on $CDCR_RUN_BIND (default 127.0.0.1:8080, or a free port when
# 8080 is taken) and logs the rig's runs to $CDCR_RUN_DB (default cdcr-runs.sqlite, git-ignored).
# The operator token is $CDCR_BRIDGE_TOKEN if set, else the bridge generates one and prints an
# operator URL with it.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"

serve=1
table=()
for arg in "$@"; do
    if [ "$arg" = --no-serve ]; then serve=0; else table+=("$arg"); fi
done
given() { # FLAG: is FLAG among the table's arguments?
    local arg
    for arg in "${table[@]}"; do [[ $arg == "$1" || $arg == "$1="* ]] && return 0; done
    return 1
}
given --seeds || table=(--seeds 10 "${table[@]}")
given --plant || table=(--plant lab "${table[@]}")

bash scripts/setup.sh
bash scripts/wasm-bundle.sh
# web/'s npm packages, from the lockfile when they are missing or older than it.
if [ ! -f web/node_modules/.package-lock.json ] || [ web/package-lock.json -nt web/node_modules/.package-lock.json ]; then
    (cd web && npm ci --no-audit --no-fund --silent)
fi
if [ "$serve" = 1 ]; then cargo build --release --locked --quiet -p cdcr-bridge; fi
cdcr() { cargo run --release --locked --quiet --bin cdcr -- "$@"; }
echo "## Table 2, our reading of the control horizon (Md = 1 control move)"
echo
cdcr table "${table[@]}"
echo
echo "## Table 2, the paper's literal reading (ΔW = [Δw(t|t) … Δw(t+Md|t)]: Md + 1 = 2 moves)"
echo
cdcr table --set controller.horizon.reading=paper "${table[@]}"
echo
echo "Both on the lab rig with its servo as specified (200 rpm at the output: cable speed ≤ 20.9 cm/s);"
echo "the sweeps behind the reading are in docs/reproduction.md (bash scripts/sweeps.sh)."
echo
if [ "$serve" = 0 ]; then
    echo "The teaching page is built in web/; bash scripts/run.sh without --no-serve serves it with the"
    echo "Rig panel (cdcr-bridge on the simulated rig), bash scripts/serve-web.sh without it."
    exit 0
fi

# The page, from the bridge on the simulated rig. 8080 unless it is taken (then a free port):
# the bridge prints the address it got.
bind=${CDCR_RUN_BIND:-127.0.0.1:8080}
if [ -z "${CDCR_RUN_BIND:-}" ] && (exec 3<>/dev/tcp/127.0.0.1/8080) 2>/dev/null; then
    echo "(port 8080 is taken: the bridge picks a free one)"
    bind=127.0.0.1:0
fi
echo "## The teaching page, served by cdcr-bridge on the simulated rig (the Rig panel, E-STOP included)"
echo
if [ -n "${CDCR_BRIDGE_TOKEN:-}" ]; then
    echo "Open the address printed below; to drive the rig, add ?token= and your \$CDCR_BRIDGE_TOKEN,"
    echo "or type the token into the Rig panel. Ctrl-C stops the rig and the bridge."
else
    echo "Open the operator URL printed below, and Take control in its Rig panel to drive the rig (the"
    echo "URL carries the operator token: keep it private). Ctrl-C stops the rig and the bridge."
fi
echo
exec "${CARGO_TARGET_DIR:-target}/release/cdcr-bridge" --rig sim --bind "$bind" \
    --web-dir web --db "${CDCR_RUN_DB:-cdcr-runs.sqlite}"
