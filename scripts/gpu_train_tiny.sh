#!/usr/bin/env bash
# Train a candidate `tiny` model on one GPU for MINUTES (recipe tiny-gpu), evaluate it and the bundled model on the
# held-out synthetic split, write candidate weights + eval JSON to OUT (docs/GPU.md).
#
#   scripts/gpu_train_tiny.sh MINUTES OUT [--dry-run] [--data DIR] [--wheels DIR]
set -euo pipefail
if [ $# -lt 2 ] || [[ "$1" == -* ]] || [[ "$2" == -* ]]; then
  echo "usage: scripts/gpu_train_tiny.sh MINUTES OUT [--dry-run] [--data DIR] [--wheels DIR]" >&2
  exit 2
fi
MINUTES="$1"; OUT="$2"; shift 2
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-python3}"
ARGS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --dry-run) ARGS+=(--dry-run); shift ;;
    --data) ARGS+=(--data "$2"); shift 2 ;;
    --wheels) WHEELS="$2"; shift 2 ;;
    *) echo "error: unknown option $1" >&2; exit 2 ;;
  esac
done
source "$HERE/scripts/gpu_env.sh"
exec "$PY" "$HERE/benchmarks/gpu_train_tiny.py" "$MINUTES" "$OUT" "${ARGS[@]}"
