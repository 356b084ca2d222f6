#!/usr/bin/env bash
# One command from a fresh checkout to a meshed muscle: installs what is missing, builds,
# generates a synthetic muscle surface and runs the mesher on it, then prints where the
# results are. Usage: deploy/quickstart.sh [OUTPUT_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-results/demo}
deploy/install-deps.sh
cargo build --release -q -p myomesh-worker
target/release/myomesh-worker demo --out "$out"
