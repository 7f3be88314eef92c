#!/usr/bin/env bash
# Runs every command line that the docs show in ```sh blocks (README.md, bridge/README.md,
# docs/*.md, or the Markdown files given as arguments) and checks it, so that the docs cannot
# drift from the code. The blocks are parsed at run time: a command added to a README is tested
# without editing this script. Each command is one of:
#
# - `cargo run FLAGS -- ARGS` or a workspace binary by name (`cdcr-bridge ARGS`, as installed):
#   the executable `cargo build FLAGS` names, run with ARGS through bash (redirections work) in
#   a temporary directory per block, the block's lines in order (so `> spiral.json` feeds the
#   next line). It must exit 0.
# - a server (cdcr-socketcand, cdcr-bridge): started in the background on a free port, waited
#   for until it answers (socketcand: the `< hi >` greeting; the bridge: GET / and GET /runs),
#   then stopped with SIGTERM at the end of its block; it must exit cleanly. Later lines of the
#   block that name its documented port get the real one.
# - `bash scripts/NAME.sh`: checked only (it exists and `bash -n` parses it), each with the
#   reason it is not run here (see `script_reason`).
# - `cargo test ...`: covered by scripts/check.sh's `cargo test --workspace`; its packages must
#   exist.
# - a Slurm batch script (a block with #SBATCH lines): its commands as above, run as task 1 of
#   a 1000-task array (SLURM_ARRAY_TASK_ID=1, SLURM_ARRAY_TASK_COUNT=1000, SLURM_CPUS_PER_TASK
#   the cores here), so that a sharded sweep's slice is a handful of runs.
# - a line that needs CAN hardware (`ip link` on can0, linux-can's socketcand, a bridge on a
#   real bus or a remote socketcand host): documentation only, said so.
# - anything else fails, so a new kind of command cannot go untested silently.
#
# README_WAIT_S (60) bounds each wait for a server, README_TIMEOUT_S (600) each command.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
root=$PWD
wait_s=${README_WAIT_S:-60}
cmd_timeout=${README_TIMEOUT_S:-600}
stop_s=10 # a server must exit this soon after SIGTERM
cores=$(nproc)

if [ "$#" -gt 0 ]; then docs=("$@"); else docs=(README.md bridge/README.md docs/*.md); fi

# The servers: the flag that sets the address, the address it listens on without it, how its
# start-up line names the real address (a sed script), and the exit statuses that count as a
# clean stop. cdcr-socketcand has no signal handler: SIGTERM's default action (status 143) is its
# normal way out. The bridge promises to stop the rig, close the run log and exit 0.
declare -A server_flag=([cdcr-socketcand]=--listen [cdcr-bridge]=--bind)
declare -A server_default=([cdcr-socketcand]=127.0.0.1:29536 [cdcr-bridge]=127.0.0.1:8080)
declare -A server_ready=(
    [cdcr-socketcand]='s/^listening \(.*\)$/\1/p'
    [cdcr-bridge]='s|.* on http://\([^/]*\)/ .*|\1|p'
)
declare -A server_exit=([cdcr-socketcand]="0 143" [cdcr-bridge]="0")

# Why a script the docs show is not run here. A script missing from this list fails the test.
script_reason() {
    case "$1" in
    scripts/test.sh) echo "run by CI itself (set-up, then scripts/check.sh, which runs this test)" ;;
    scripts/check.sh) echo "run by CI itself (it runs this test)" ;;
    scripts/run.sh) echo "the main job: set-up, the bundle, Table 2 on the lab robot over 10 seeds, then (without --no-serve) the page served until Ctrl-C; scripts/test-run.sh runs it with one seed" ;;
    scripts/setup.sh) echo "installs packages (apt-get, cargo install); run by test.sh and run.sh" ;;
    scripts/serve-web.sh) echo "a server, but it first builds the bundle and runs npm ci (minutes); its page server, web/tests/serve.mjs, serves every test of test-web.sh" ;;
    scripts/wasm-bundle.sh) echo "a WebAssembly build (minutes); check.sh runs it through test-web.sh" ;;
    scripts/bench-wasm.sh) echo "a benchmark: minutes, natively and in headless Chromium" ;;
    scripts/test-web.sh) echo "run by check.sh" ;;
    scripts/figures.sh | scripts/sweeps.sh) echo "regenerates files under docs/ (minutes)" ;;
    scripts/test-readme.sh) echo "this test" ;;
    *) return 1 ;;
    esac
}

# Prints a record per command line of the ```sh (or ```bash) blocks of the Markdown files:
# FILE <tab> BLOCK <tab> LINE <tab> KIND <tab> COMMAND, KIND `sbatch` after a #SBATCH line (a
# Slurm batch script), else `shell`. A line ending in \ continues on the next; a # that starts
# a word outside quotes starts a comment; blank lines and comments are dropped.
extract() {
    awk '
        function strip(s,   i, c, q, n) {
            q = ""; n = length(s)
            for (i = 1; i <= n; i++) {
                c = substr(s, i, 1)
                if (q == "") {
                    if (c == "\\") i++
                    else if (c == "\047" || c == "\"") q = c
                    else if (c == "#" && (i == 1 || substr(s, i - 1, 1) ~ /[ \t]/)) {
                        s = substr(s, 1, i - 1); break
                    }
                } else if (c == q) q = ""
                else if (q == "\"" && c == "\\") i++
            }
            sub(/^[ \t]+/, "", s); sub(/[ \t]+$/, "", s)
            return s
        }
        function emit(text,   cmd) {
            cmd = strip(text)
            if (cmd != "") printf "%s\t%d\t%d\t%s\t%s\n", FILENAME, block, start, kind, cmd
        }
        FNR == 1 { fence = ""; block = 0; pending = "" }
        /^[ \t]*```/ {
            if (fence == "") {
                fence = ($0 ~ /^[ \t]*```(sh|bash|shell)[ \t]*$/) ? "sh" : "other"
                if (fence == "sh") { block++; kind = "shell" }
            } else {
                if (fence == "sh" && pending != "") emit(pending)
                fence = ""; pending = ""
            }
            next
        }
        fence == "sh" && /^[ \t]*#SBATCH/ { kind = "sbatch" }
        fence == "sh" {
            line = $0
            if (pending == "") start = FNR
            else sub(/^[ \t]+/, "", line)
            if (line ~ /\\$/) { pending = pending substr(line, 1, length(line) - 1); next }
            emit(pending line); pending = ""
        }
    ' "$@"
}

# Seconds since $1 (an $EPOCHREALTIME), as S.SS.
since() {
    local us=$((${EPOCHREALTIME//[.,]/} - ${1//[.,]/}))
    printf '%d.%02d' $((us / 1000000)) $((us % 1000000 / 10000))
}

# The counts: commands run, servers that answered and then stopped cleanly, commands checked
# without running them (hardware ones among them), failures.
ran=0 served=0 checked=0 failed=0 hardware=0
report() { # STATUS TIME COMMAND [DETAIL]
    printf '  %-8s %7s s  %s\n' "$1" "$2" "$3"
    if [ -n "${4:-}" ]; then printf '           %s\n' "$4"; fi
}
fail() { # TIME COMMAND WHY [LOG]: a failed command, with the tail of its stderr
    failed=$((failed + 1))
    report FAIL "$1" "$2" "$where: $3"
    if [ -n "${4:-}" ] && [ -s "$4" ]; then tail -n 15 "$4" | sed 's/^/           | /'; fi
}

work=$(mktemp -d "${TMPDIR:-/tmp}/cdcr-readme.XXXXXX")
logn=0
srv_pid=() srv_name=() srv_where=()
cleanup() {
    local pid
    for pid in "${srv_pid[@]}"; do kill -KILL "$pid" 2>/dev/null || true; done
    if [ "$failed" -eq 0 ]; then rm -rf "$work"; else echo "logs kept in $work"; fi
}
trap cleanup EXIT

# The workspace's binaries, built once; `cargo run` lines below name theirs through
# `cargo build` with the same flags (a no-op when these are fresh).
printf '== cargo build --release --locked --bins\n'
t0=$EPOCHREALTIME
declare -A bins
cargo build --release --locked --bins --message-format=json-render-diagnostics >"$work/bins.json"
while read -r exe; do bins[${exe##*/}]=$exe; done < <(
    sed -n 's/.*"executable":"\([^"]*\)".*/\1/p' "$work/bins.json"
)
printf '   %s s: %s\n' "$(since "$t0")" "${!bins[*]}"

# Sets exe to the executable `cargo run FLAGS` runs: the one `cargo build FLAGS` builds (cached
# by FLAGS). Its complaints go to $work/cargo.err.
declare -A exe_of
cargo_exe() { # FLAGS
    local flags=$1 exes words
    if [ -z "${exe_of[$flags]+set}" ]; then
        read -ra words <<<"$flags"
        exes=$(cargo build "${words[@]}" --quiet --message-format=json-render-diagnostics \
            2>"$work/cargo.err" | sed -n 's/.*"executable":"\([^"]*\)".*/\1/p') || return 1
        if [ "$(wc -w <<<"$exes")" -ne 1 ]; then
            echo "it builds ${exes:-no executable}: cargo run would not know which to run" >>"$work/cargo.err"
            return 1
        fi
        exe_of[$flags]=$exes
    fi
    exe=${exe_of[$flags]}
}

# Runs an ordinary command in the block's directory; it must exit 0.
run_command() { # DISPLAY TEXT
    local t0=$EPOCHREALTIME rc=0 log="$work/log.$((++logn))"
    (cd "$dir" && exec timeout -k 10 "$cmd_timeout" bash -o pipefail -c "$2") \
        </dev/null >"$log.out" 2>"$log.err" || rc=$?
    if [ "$rc" -eq 0 ]; then
        ran=$((ran + 1))
        report ok "$(since "$t0")" "$1"
    elif [ "$rc" -eq 124 ]; then
        fail "$(since "$t0")" "$1" "no exit within $cmd_timeout s (a server? teach test-readme.sh to check it)" "$log.err"
        return 1
    else
        fail "$(since "$t0")" "$1" "exit $rc (ran: $2)" "$log.err"
        return 1
    fi
}

# Does the server at ADDR answer? socketcand greets every connection with `< hi >`; the bridge
# serves the page (web/index.html, through the block's web link) and its run list, marked as
# the bridge's.
probe() { # NAME ADDR
    local host=${2%:*} port=${2##*:}
    case "$1" in
    cdcr-socketcand) (
        exec 3<>"/dev/tcp/$host/$port" || exit 1
        greeting=""
        read -r -t 5 -N 6 greeting <&3 || true
        [ "$greeting" = "< hi >" ]
    ) 2>/dev/null ;;
    cdcr-bridge)
        curl -fsS --max-time 5 -o /dev/null -D "$work/headers" "http://$2/" 2>/dev/null &&
            grep -qi '^x-cdcr-bridge: 1' "$work/headers" &&
            curl -fsS --max-time 5 -o /dev/null "http://$2/runs" 2>/dev/null ;;
    esac
}
answer_of() {
    case "$1" in
    cdcr-socketcand) echo "greeted < hi >" ;;
    cdcr-bridge) echo "GET / 200 (x-cdcr-bridge: 1), GET /runs 200" ;;
    esac
}

# Starts a server on a free port and waits until it answers; it runs until the block ends.
start_server() { # NAME EXE ARGS DISPLAY
    local name=$1 exe=$2 args=$3 flag=${server_flag[$1]} orig addr="" pid rc
    local t0=$EPOCHREALTIME log="$work/log.$((++logn))"
    # Its documented address, then ours: port 0, a free one.
    if [[ " $args" =~ [[:space:]]${flag}[=[:space:]]+([^[:space:]]+) ]]; then
        orig=${BASH_REMATCH[1]}
        args=$(sed -E "s/(^|[[:space:]])${flag}[= ][^[:space:]]+/\\1$flag 127.0.0.1:0/" <<<"$args")
    else
        orig=${server_default[$name]}
        args="${args:+$args }$flag 127.0.0.1:0"
    fi
    (cd "$dir" && exec bash -c "exec $(printf %q "$exe") $args") </dev/null >"$log.out" 2>"$log.err" &
    pid=$!
    srv_pid+=("$pid") srv_name+=("$name") srv_where+=("$where")
    while [ "$(since "$t0" | cut -d. -f1)" -lt "$wait_s" ]; do
        if ! kill -0 "$pid" 2>/dev/null; then
            rc=0 && wait "$pid" || rc=$?
            unset 'srv_pid[-1]' 'srv_name[-1]' 'srv_where[-1]'
            fail "$(since "$t0")" "$4" "exited ($rc) before answering" "$log.err"
            return 1
        fi
        [ -n "$addr" ] || addr=$(sed -n "${server_ready[$name]}" "$log.out" | head -n 1)
        if [ -n "$addr" ] && probe "$name" "$addr"; then
            report server "$(since "$t0")" "$4" "answered on $addr: $(answer_of "$name") (ran: $name $args)"
            # Later lines of the block reach it at its real address.
            port_map["127.0.0.1:${orig##*:}"]=$addr
            port_map["localhost:${orig##*:}"]=$addr
            return 0
        fi
        sleep 0.1
    done
    kill -KILL "$pid" 2>/dev/null || true
    wait "$pid" 2>/dev/null || true
    unset 'srv_pid[-1]' 'srv_name[-1]' 'srv_where[-1]'
    fail "$(since "$t0")" "$4" "did not answer within $wait_s s${addr:+ on $addr} (README_WAIT_S; killed)" "$log.err"
    return 1
}

# Stops the block's servers, last started first: SIGTERM, then a clean exit within stop_s.
stop_servers() {
    local i pid name t0 rc
    for ((i = ${#srv_pid[@]} - 1; i >= 0; i--)); do
        pid=${srv_pid[i]} name=${srv_name[i]} where=${srv_where[i]} t0=$EPOCHREALTIME
        kill -TERM "$pid" 2>/dev/null || true
        while kill -0 "$pid" 2>/dev/null && [ "$(since "$t0" | cut -d. -f1)" -lt "$stop_s" ]; do
            sleep 0.05
        done
        if kill -0 "$pid" 2>/dev/null; then
            kill -KILL "$pid" 2>/dev/null || true
            wait "$pid" 2>/dev/null || true
            fail "$(since "$t0")" "$name" "still running $stop_s s after SIGTERM (killed)"
        else
            rc=0 && wait "$pid" || rc=$?
            if [[ " ${server_exit[$name]} " == *" $rc "* ]]; then
                served=$((served + 1))
                report stopped "$(since "$t0")" "$name" "SIGTERM: exit $rc"
            else
                fail "$(since "$t0")" "$name" "SIGTERM: exit $rc, not a clean stop (${server_exit[$name]// / or })"
            fi
        fi
    done
    srv_pid=() srv_name=() srv_where=()
}

# Is this a line that needs CAN hardware? ip on a CAN interface, linux-can's tools, or a
# bridge on a real bus or a remote socketcand host.
needs_hardware() {
    local seg=$1
    [[ $seg =~ ^(sudo[[:space:]]+)?ip[[:space:]].*[[:space:]]can[0-9] ]] && return 0
    [[ $seg =~ ^(socketcand|candump|cansend|cangen)([[:space:]]|$) ]] && return 0
    [[ $seg =~ --rig[=[:space:]]+socketcan: ]] && return 0
    if [[ $seg =~ --rig[=[:space:]]+socketcand:([^:[:space:]]+): ]]; then
        case "${BASH_REMATCH[1]}" in 127.0.0.1 | localhost) return 1 ;; *) return 0 ;; esac
    fi
    return 1
}

# One command (a part of a line between &&): classify it, run or check it. Fails (1) when it
# fails, so that the rest of an && list is skipped as the shell would.
segment() { # SEG
    local seg=$1 display=$1 key name args t0=$EPOCHREALTIME script reason pkg words i
    # A placeholder host (https://…/) becomes a real one: replay accepts any host.
    seg=${seg//:\/\/…\//://cdcr.example/}
    for key in "${!port_map[@]}"; do seg=${seg//"$key"/"${port_map[$key]}"}; done
    if [[ $seg == *…* ]]; then
        fail "$(since "$t0")" "$display" "a placeholder (…) this test cannot fill in"
        return 1
    fi
    if needs_hardware "$seg"; then
        checked=$((checked + 1)) hardware=$((hardware + 1))
        report hardware "$(since "$t0")" "$display" "not run: needs CAN hardware (documentation only)"
        return 0
    fi
    # What executable, with what arguments (text: bash applies the redirections)?
    exe="" args=""
    if [[ $seg =~ ^cargo[[:space:]]+run([[:space:]]|$) ]]; then
        # cargo run FLAGS [-- ARGS]: FLAGS select the executable, ARGS are its arguments.
        local flags="${seg#cargo run} "
        if [[ $flags == *" -- "* ]]; then args=${flags#* -- } flags=${flags%% -- *}; fi
        cargo_exe "$flags" || {
            fail "$(since "$t0")" "$display" "cargo build$flags fails" "$work/cargo.err"
            return 1
        }
    elif [[ $seg =~ ^([^[:space:]]+)(.*)$ ]] && [ -n "${bins[${BASH_REMATCH[1]}]+set}" ]; then
        exe=${bins[${BASH_REMATCH[1]}]} args=${BASH_REMATCH[2]}
    fi
    if [ -n "$exe" ]; then
        name=${exe##*/}
        args="${args#"${args%%[![:space:]]*}"}" args="${args%"${args##*[![:space:]]}"}"
        if [ -n "${server_flag[$name]+set}" ]; then
            start_server "$name" "$exe" "$args" "$display"
        else
            run_command "$display" "$(printf %q "$exe") $args"
        fi
        return
    fi
    # bash scripts/NAME.sh: checked, not run.
    if [[ $seg =~ ^bash[[:space:]]+(scripts/[^[:space:]]+)([[:space:]]|$) ]]; then
        script=${BASH_REMATCH[1]}
        if ! reason=$(script_reason "$script"); then
            fail "$(since "$t0")" "$display" "a script test-readme.sh does not know: add it to script_reason (or run it)"
            return 1
        elif [ ! -f "$script" ]; then
            fail "$(since "$t0")" "$display" "no such script"
            return 1
        elif ! bash -n "$script" 2>"$work/syntax.err"; then
            fail "$(since "$t0")" "$display" "bash -n: a syntax error" "$work/syntax.err"
            return 1
        fi
        checked=$((checked + 1))
        report checked "$(since "$t0")" "$display" "parses (bash -n); not run: $reason"
        return 0
    fi
    # python3 scripts/reproduction-tables.py rewrites docs/reproduction.md's tables: run here as
    # --check, which fails if they are not what the sweeps' data and today's `cdcr table` give.
    if [[ $seg =~ ^python3[[:space:]]+scripts/reproduction-tables\.py([[:space:]]|$) ]]; then
        run_command "$display (as --check: the tables are current)" \
            "python3 $(printf %q "$root/scripts/reproduction-tables.py") --check"
        return
    fi
    # cargo test: the workspace tests, which check.sh runs; the packages named must exist.
    if [[ $seg =~ ^cargo[[:space:]]+test([[:space:]]|$) ]]; then
        read -ra words <<<"$seg"
        for ((i = 2; i < ${#words[@]}; i++)); do
            case "${words[i]}" in
            -p | --package) pkg=${words[++i]:-} ;;
            --package=*) pkg=${words[i]#--package=} ;;
            *) continue ;;
            esac
            if ! cargo pkgid --quiet "$pkg" >/dev/null 2>"$work/pkgid.err"; then
                fail "$(since "$t0")" "$display" "no package $pkg" "$work/pkgid.err"
                return 1
            fi
        done
        checked=$((checked + 1))
        report covered "$(since "$t0")" "$display" "not re-run: scripts/check.sh runs cargo test --workspace --release"
        return 0
    fi
    fail "$(since "$t0")" "$display" "a kind of command test-readme.sh does not know: teach it to run or check it"
    return 1
}

# The blocks, in order: each in a fresh directory (with web/ linked, for the bridge's default
# --web-dir), its lines one after the other.
extract "${docs[@]}" >"$work/commands.tsv"
mapfile -t records <"$work/commands.tsv"
if [ "${#records[@]}" -eq 0 ]; then
    echo "no command lines in ${docs[*]}" >&2
    exit 1
fi
declare -A port_map
current="" dir=""
for record in "${records[@]}"; do
    IFS=$'\t' read -r file block line kind cmd <<<"$record"
    if [ "$file:$block" != "$current" ]; then
        stop_servers
        current="$file:$block" port_map=()
        dir="$work/$(tr / _ <<<"$file").$block"
        mkdir -p "$dir"
        ln -s "$root/web" "$dir/web"
        unset SLURM_ARRAY_TASK_ID SLURM_ARRAY_TASK_COUNT SLURM_ARRAY_TASK_MIN SLURM_ARRAY_TASK_MAX \
            SLURM_CPUS_PER_TASK
        if [ "$kind" = sbatch ]; then
            export SLURM_ARRAY_TASK_ID=1 SLURM_ARRAY_TASK_COUNT=1000 SLURM_ARRAY_TASK_MIN=1 \
                SLURM_ARRAY_TASK_MAX=1000 SLURM_CPUS_PER_TASK=$cores
            printf '\n== %s, the block at line %s: a Slurm batch script, as task 1 of 1000 on %s cores\n' \
                "$file" "$line" "$SLURM_CPUS_PER_TASK"
        else
            printf '\n== %s, the block at line %s\n' "$file" "$line"
        fi
    fi
    where="$file:$line"
    # The parts of an && list, in order, until one fails.
    rest=$cmd
    while :; do
        part=${rest%% && *}
        if ! segment "$part"; then
            if [ "$part" != "$rest" ]; then report skipped - "${rest#* && }" "after a failure"; fi
            break
        fi
        [ "$part" != "$rest" ] || break
        rest=${rest#* && }
    done
done
stop_servers

echo
if [ "$hardware" -gt 0 ]; then echo "($hardware of the checked only need CAN hardware: documentation only)"; fi
echo "README commands: $ran run, $served servers answered, $checked checked only, $failed failed"
[ "$failed" -eq 0 ]
