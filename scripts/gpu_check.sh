#!/usr/bin/env bash
# The GPU check of issue #17 in one call (docs/GPU.md): golden on CUDA, gsplat parity and speed, large infer timing,
# tiny training throughput. Writes OUTDIR/gpu_check.json and OUTDIR/gpu_check.log.
#
#   scripts/gpu_check.sh OUTDIR [--dry-run] [--wheels DIR] [--fixture DIR]
#
# --wheels DIR installs the carried wheels first (scripts/gpu_wheels.txt; offline: --no-index --no-deps).
# --dry-run runs the same code on the CPU at tiny sizes (CI).
set -euo pipefail
if [ $# -lt 1 ] || [[ "$1" == -* ]]; then
  echo "usage: scripts/gpu_check.sh OUTDIR [--dry-run] [--wheels DIR] [--fixture DIR]" >&2
  exit 2
fi
OUT="$1"; shift
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-python3}"
ARGS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --dry-run) ARGS+=(--dry-run); shift ;;
    --wheels) WHEELS="$2"; shift 2 ;;
    --fixture) ARGS+=(--fixture "$2"); shift 2 ;;
    *) echo "error: unknown option $1" >&2; exit 2 ;;
  esac
done
source "$HERE/scripts/gpu_env.sh"
exec "$PY" "$HERE/benchmarks/gpu_check.py" "$OUT" "${ARGS[@]}"
