#!/usr/bin/env bash
# A myomesh worker pool of N MPI ranks on compute nodes, pointing at the server.
#
#   MYOMESH_SERVER=http://meshserver:8080 MYOMESH_TOKEN_FILE=$HOME/.config/myomesh/worker.token \
#     sbatch --ntasks=64 deploy/slurm/myomesh-pool.sbatch
#
# One Slurm job = one MPI world = one pool: rank 0 talks to the server (lease, heartbeat,
# upload), all ranks compute. A pool of N ranks takes jobs that need at most N ranks (8^level
# for the parallel algorithm). It runs until the Slurm time limit; Slurm's SIGTERM ends it and
# the server requeues the job it held (its lease expires).
#
# Environment:
#   MYOMESH_SERVER      the server's base URL (required; reachable from the compute nodes)
#   MYOMESH_TOKEN_FILE  a file with a worker token (default ~/.config/myomesh/worker.token)
#   MYOMESH_WORKER      the myomesh-worker binary (default: myomesh-worker on PATH)
#   MYOMESH_LAUNCHER    srun (default; needs an MPI built with Slurm/PMIx support) or mpirun
#                       (Open MPI reads the allocation from Slurm itself)
#   MYOMESH_HOSTFILE    with mpirun outside Slurm: an Open MPI hostfile (deploy/slurm/hostfile.example)
#   MYOMESH_POOL_ARGS   more options of `myomesh-worker pool` (e.g. "--max-jobs 10 --work-dir /scratch")
#
#SBATCH --job-name=myomesh-pool
#SBATCH --ntasks=8
#SBATCH --cpus-per-task=1
#SBATCH --mem-per-cpu=2G
#SBATCH --time=12:00:00
#SBATCH --output=myomesh-pool-%j.log
#SBATCH --signal=TERM@60
set -euo pipefail

server=${MYOMESH_SERVER:?set MYOMESH_SERVER to the server URL, e.g. http://meshserver:8080}
token=${MYOMESH_TOKEN_FILE:-$HOME/.config/myomesh/worker.token}
worker=${MYOMESH_WORKER:-myomesh-worker}
launcher=${MYOMESH_LAUNCHER:-srun}
ranks=${SLURM_NTASKS:-${MYOMESH_RANKS:-8}}
read -r -a extra <<< "${MYOMESH_POOL_ARGS:-}"

[ -r "$token" ] || { echo "myomesh-pool: cannot read the token file $token" >&2; exit 2; }
echo "myomesh-pool: $ranks ranks via $launcher on ${SLURM_JOB_NODELIST:-$(hostname)}, server $server" >&2

case $launcher in
  srun)
    exec srun --kill-on-bad-exit=1 --ntasks="$ranks" \
      "$worker" pool --server "$server" --token-file "$token" "${extra[@]}"
    ;;
  mpirun)
    hostfile=()
    [ -n "${MYOMESH_HOSTFILE:-}" ] && hostfile=(--hostfile "$MYOMESH_HOSTFILE")
    exec mpirun "${hostfile[@]}" -n "$ranks" \
      "$worker" pool --server "$server" --token-file "$token" "${extra[@]}"
    ;;
  *)
    echo "myomesh-pool: MYOMESH_LAUNCHER must be srun or mpirun, not $launcher" >&2
    exit 2
    ;;
esac
