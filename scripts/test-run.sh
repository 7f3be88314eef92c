#!/usr/bin/env bash
# Tests the main job, scripts/run.sh, with a table of one seed and one controller (the table
# itself is tested by the cli's tests):
#
# - `--no-serve`: both tables, then exit 0 without starting a server;
# - without it: both tables, then the page served by cdcr-bridge on the simulated rig. Run in
#   its own process group, as a shell runs a command in a terminal; once it prints the operator
#   URL, the page must come from the bridge (`x-cdcr-bridge: 1`, the Rig panel's markup) and
#   /ws must greet with a hello; then SIGINT to the group, as Ctrl-C sends, must stop it (the
#   bridge's clean stop, exit 0) within 10 s.
#
# run.sh sets up and builds what is missing first (nothing, after scripts/test-web.sh):
# RUN_WAIT_S (900) bounds the wait for the URL.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
wait_s=${RUN_WAIT_S:-900}
stop_s=10
args=(--seeds 1 --controllers mpc)
work=$(mktemp -d "${TMPDIR:-/tmp}/cdcr-run.XXXXXX")
pid=""
cleanup() {
    if [ -n "$pid" ]; then kill -KILL -- "-$pid" 2>/dev/null || true; fi
    rm -rf "$work"
}
trap cleanup EXIT

since() { # seconds since $1 (an $EPOCHREALTIME), as S.S
    local us=$((${EPOCHREALTIME//[.,]/} - ${1//[.,]/}))
    printf '%d.%d' $((us / 1000000)) $((us % 1000000 / 100000))
}
fail() { # WHY: the failure, with what run.sh printed
    echo "FAIL: $1" >&2
    for f in out err; do
        if [ -s "$work/$f" ]; then echo "--- run.sh's std$f (last 30 lines):" >&2; tail -n 30 "$work/$f" >&2; fi
    done
    exit 1
}
tables_printed() { # both readings' tables, with the one controller's row
    grep -q '^## Table 2, our reading' "$work/out" && grep -q "^## Table 2, the paper's literal reading" "$work/out" &&
        [ "$(grep -c '^| mpc |' "$work/out")" -eq 4 ] # each reading: Table 2 and the set-point
}

echo "== bash scripts/run.sh --no-serve ${args[*]}"
t0=$EPOCHREALTIME
rc=0
env -u CDCR_BRIDGE_TOKEN timeout -k 10 "$wait_s" bash scripts/run.sh --no-serve "${args[@]}" \
    </dev/null >"$work/out" 2>"$work/err" || rc=$?
[ "$rc" -eq 0 ] || fail "--no-serve exited $rc"
tables_printed || fail "--no-serve: the two tables are not printed"
if grep -q 'cdcr-bridge:' "$work/out"; then fail "--no-serve started the bridge"; fi
echo "   ok in $(since "$t0") s: both tables, no server"

echo "== bash scripts/run.sh ${args[*]} (serving, then SIGINT)"
t0=$EPOCHREALTIME
set -m # its own process group, whose id is its pid: the group a terminal's Ctrl-C signals
env -u CDCR_BRIDGE_TOKEN CDCR_RUN_BIND=127.0.0.1:0 CDCR_RUN_DB="$work/runs.sqlite" \
    bash scripts/run.sh "${args[@]}" </dev/null >"$work/out" 2>"$work/err" &
pid=$!
set +m
url=""
while [ -z "$url" ]; do
    kill -0 "$pid" 2>/dev/null || fail "run.sh exited before printing the operator URL"
    [ "$(since "$t0" | cut -d. -f1)" -lt "$wait_s" ] || fail "no operator URL within $wait_s s (RUN_WAIT_S)"
    url=$(sed -n 's|^operator URL: \(http://[^ ]*\)$|\1|p' "$work/out" | head -n 1)
    [ -n "$url" ] || sleep 0.1
done
echo "   the operator URL after $(since "$t0") s: $url"
tables_printed || fail "the tables were not printed before the URL"
addr=${url#http://} addr=${addr%%/*}
host=${addr%:*} port=${addr##*:}

# The page, from the bridge: its header, the Rig panel's section and the E-STOP bar.
curl -fsS --max-time 5 -D "$work/headers" -o "$work/page.html" "$url" || fail "GET $url failed"
grep -qi '^x-cdcr-bridge: 1' "$work/headers" || fail "GET $url: no x-cdcr-bridge: 1 header"
grep -q '<section id="rig"' "$work/page.html" || fail "GET $url: not the teaching page"
grep -q 'id="rig-bar"' "$work/page.html" || fail "GET $url: no E-STOP bar in the page"
echo "   GET / 200, x-cdcr-bridge: 1, the page with its Rig panel"

# The protocol: a WebSocket upgrade (no Origin, as a script sends), then the hello frame (a text
# frame; its JSON is read from the raw bytes).
hello=$(
    exec 3<>"/dev/tcp/$host/$port"
    printf 'GET /ws HTTP/1.1\r\nHost: %s\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n' "$addr" >&3
    timeout 5 head -c 4096 <&3 | tr -c '[:print:]\n' '.' || true
)
grep -q '^HTTP/1.1 101' <<<"$hello" || fail "GET /ws: no 101 Switching Protocols: $hello"
grep -q '"type":"hello"' <<<"$hello" || fail "GET /ws: no hello: $hello"
grep -q '"kind":"sim"' <<<"$hello" || fail "GET /ws: the hello is not the simulated rig's: $hello"
echo "   GET /ws 101, hello from the simulated rig"

# Ctrl-C: SIGINT to the process group.
t1=$EPOCHREALTIME
kill -INT -- "-$pid"
while kill -0 "$pid" 2>/dev/null; do
    [ "$(since "$t1" | cut -d. -f1)" -lt "$stop_s" ] || fail "still running $stop_s s after SIGINT"
    sleep 0.05
done
rc=0
wait "$pid" || rc=$?
pid=""
[ "$rc" -eq 0 ] || fail "exit $rc after SIGINT, not the bridge's clean stop (0)"
grep -q '^cdcr-bridge: SIGINT: stopping the rig' "$work/out" || fail "the bridge did not say it stopped on SIGINT"
echo "   SIGINT: exit 0 after $(since "$t1") s"
echo "run.sh: ok"
