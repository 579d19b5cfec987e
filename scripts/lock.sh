#!/usr/bin/env bash
# Regenerate requirements/cpu.lock, requirements/test.lock and scripts/gpu_wheels.txt from pyproject.toml (one
# resolution, exact versions + sha256 hashes). Moving the lock forward: CONTRIBUTING.md.
# Usage: bash scripts/lock.sh [--upgrade]   (without --upgrade every pin the ranges still allow is kept;
#        SIU3R_TORCH_WHEELS=DIR or SIU3R_TORCH_INDEX=URL: where the torch CPU wheel is)
set -euo pipefail
cd "$(dirname "$0")/.."
UV_VERSION=0.13.15
UV=$(command -v uv || true)
if [ -z "$UV" ] || [ "$("$UV" --version | cut -d' ' -f2)" != "$UV_VERSION" ]; then
    tools=${TMPDIR:-/tmp}/siu3r-lock-uv-$UV_VERSION
    [ -x "$tools/bin/uv" ] || { python3 -m venv "$tools" && "$tools/bin/pip" install -q "uv==$UV_VERSION"; }
    UV=$tools/bin/uv
fi
exec python3 scripts/lock.py --uv "$UV" "$@"
