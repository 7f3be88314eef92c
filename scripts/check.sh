#!/usr/bin/env bash
# The one check script: what CI runs. Formatting, lints, every test, and a WebAssembly build of
# the core (which must stay free of platform code).
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n== %s\n' "$*"; }

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy --all-targets -D warnings"
cargo clippy --workspace --all-targets --locked -- -D warnings

step "cargo test (release: the closed-loop and optimality tests run whole experiments)"
cargo test --workspace --release --locked

step "cargo build --target wasm32-unknown-unknown (the core)"
cargo build -p cdcr-core --target wasm32-unknown-unknown --release --locked

step "all checks passed"
