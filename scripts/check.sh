#!/usr/bin/env bash
# The one check script: what CI runs. Formatting, lints, every test natively, a WebAssembly
# build of the core (which must stay free of platform code), the same tests in headless
# Chromium, and the browser bundle.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"

step() { printf '\n== %s\n' "$*"; }

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy --all-targets -D warnings"
cargo clippy --workspace --all-targets --locked -- -D warnings

step "cargo doc -D warnings (every intra-doc link resolves)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked

step "cargo test (release: the closed-loop, optimality and parity tests run whole experiments)"
cargo test --workspace --release --locked

# Every command line the READMEs and docs/ show: run, or its server started and answering.
bash scripts/test-readme.sh

step "cargo build --target wasm32-unknown-unknown (the core)"
cargo build -p cdcr-core --target wasm32-unknown-unknown --release --locked

# wasm-pack's own downloads are not needed: the driver is Debian's, the bindgen CLI is the
# pinned one on PATH.
for crate in crates/cdcr-core crates/cdcr-wasm; do
  step "wasm-pack test --headless --chrome $crate (the same tests, in Chromium)"
  (cd "$crate" && wasm-pack test --headless --chrome --chromedriver "$(command -v chromedriver)" --release)
done

step "the teaching page end to end in Chromium (builds the bundle)"
bash scripts/test-web.sh

step "the main job, scripts/run.sh: the tables, then the page served by cdcr-bridge until Ctrl-C"
bash scripts/test-run.sh

step "all checks passed"
