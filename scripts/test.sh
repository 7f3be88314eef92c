#!/usr/bin/env bash
# Sets up a fresh machine and runs every check and test: the README's test command.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/check.sh
