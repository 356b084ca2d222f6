#!/usr/bin/env bash
# The README's first command: from a fresh checkout to a meshed muscle, through the service.
#
#   deploy/quickstart.sh [OUTPUT_DIR]        (default results/demo)
#
# Installs what is missing (deploy/install-deps.sh), builds the server, the worker and the
# client, generates a fusiform muscle surface, starts the embedded server with a local MPI pool
# of 8 ranks on a free loopback port, submits the muscle with the `myomesh` CLI (progress
# shown) for the parallel algorithm at ℓ = 1 (17 × 17 fibers on 8 ranks), downloads every
# result into OUTPUT_DIR, says where they are, and stops the server (also on Ctrl-C or an
# error). Environment: MYOMESH_FIBERS=N runs the serial algorithm with N×N fibers instead;
# MYOMESH_SKIP_BUILD=1 uses the binaries already in target/release.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-results/demo}
if [ -n "${MYOMESH_FIBERS:-}" ]; then
  ranks=1 job=(--fibers "$MYOMESH_FIBERS")
else
  ranks=8 job=(--fibers 17 --algorithm parallel --level 1)
fi

if [ "${MYOMESH_SKIP_BUILD:-0}" != 1 ]; then
  deploy/install-deps.sh
  echo "building myomesh-server, myomesh-worker and myomesh (cargo build --release) ..." >&2
  cargo build --release -q -p myomesh-server -p myomesh-worker -p myomesh-client
fi
bin=$PWD/target/release

# mpirun as root (containers) and more ranks than cores must be allowed for the local pool.
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1

work=$(mktemp -d "${TMPDIR:-/tmp}/myomesh-quickstart.XXXXXX")
server_pid=
stop_server() {
  if [ -n "$server_pid" ] && kill -0 "$server_pid" 2>/dev/null; then
    kill -TERM "$server_pid" 2>/dev/null || true          # graceful: requests finish, pool stops
    for _ in $(seq 100); do kill -0 "$server_pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$server_pid" 2>/dev/null || true
    wait "$server_pid" 2>/dev/null || true
  fi
  server_pid=
}
cleanup() { stop_server; rm -rf "$work"; }
trap cleanup EXIT
trap 'exit 130' INT TERM

mkdir -p "$out"
"$bin/myomesh-worker" -q synth --shape fusiform --out "$out/muscle.stl"
echo "generated a fusiform muscle surface: $out/muscle.stl" >&2

# Port 0: the kernel picks a free port; the server prints the address it listens on.
"$bin/myomesh-server" --listen 127.0.0.1:0 --data "$work/data" --local-pool "$ranks" \
  >"$work/server.out" 2>"$work/server.log" &
server_pid=$!
url=
for _ in $(seq 300); do
  url=$(grep -o 'http://127\.0\.0\.1:[0-9]*' "$work/server.out" 2>/dev/null | head -n 1 || true)
  [ -n "$url" ] && break
  kill -0 "$server_pid" 2>/dev/null || break
  sleep 0.1
done
if [ -z "$url" ]; then
  echo "the server did not start; its log:" >&2
  cat "$work/server.log" >&2
  exit 3
fi
if command -v curl >/dev/null; then
  for _ in $(seq 100); do curl -fsS "$url/healthz" >/dev/null 2>&1 && break; sleep 0.1; done
fi
echo "server on $url (data in $work/data, local MPI pool of $ranks rank(s))" >&2

status=0
"$bin/myomesh" --server "$url" --token-file "$work/data/admin.token" \
  submit "$out/muscle.stl" --improve "${job[@]}" --wait --out "$out" || status=$?
if [ "$status" -ne 0 ]; then
  echo "the job did not succeed (exit $status); the server's log:" >&2
  tail -n 40 "$work/server.log" >&2
  exit "$status"
fi
stop_server
echo "done: the results are in $out (quality.json has the quality report; open the .vtp/.vts files in ParaView)"
