#!/usr/bin/env bash
# Installs what building and testing cdcr needs on a fresh machine with rustup and Node.js.
# Idempotent: each step is skipped when its tool is already there.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"

# The wasm-bindgen version the lockfile pins; the CLI must match it exactly.
WASM_BINDGEN_VERSION=$(awk '/^name = "wasm-bindgen"$/ { getline; gsub(/[^0-9.]/, ""); print; exit }' Cargo.lock)

rustup component add rustfmt clippy >/dev/null
rustup target add wasm32-unknown-unknown >/dev/null

if ! command -v wasm-pack >/dev/null; then
  cargo install --locked wasm-pack
fi
if [ "$(wasm-bindgen --version 2>/dev/null | cut -d' ' -f2)" != "$WASM_BINDGEN_VERSION" ]; then
  # Not --locked: the CLI's own lockfile pins a webpki-roots release that is no longer served.
  cargo install --force wasm-bindgen-cli --version "=$WASM_BINDGEN_VERSION"
fi
# Chromium for the browser tests; binaryen's wasm-opt, which scripts/wasm-bundle.sh runs over
# the page's wasm (14 % smaller, faster to download and compile).
if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null || ! command -v wasm-opt >/dev/null; then
  if [ "$(id -u)" -eq 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver binaryen >/dev/null
  else
    sudo apt-get update -qq
    sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver binaryen >/dev/null
  fi
fi
echo "setup: rust $(rustc --version | cut -d' ' -f2), wasm-pack $(wasm-pack --version | cut -d' ' -f2)," \
  "wasm-bindgen $(wasm-bindgen --version | cut -d' ' -f2), $(chromium --version 2>/dev/null | head -1)," \
  "$(wasm-opt --version 2>/dev/null | head -1)"
