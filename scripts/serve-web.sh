#!/usr/bin/env bash
# Builds the teaching page (the wasm bundle and web/'s npm packages) and serves web/ on
# localhost until interrupted; open the URL it prints.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/wasm-bundle.sh
(cd web && npm ci --no-audit --no-fund --silent)
exec node web/tests/serve.mjs
