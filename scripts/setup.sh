#!/usr/bin/env bash
# Create .venv with exactly the locked packages (exact versions, sha256 hashes required), then siu3r itself
# (editable, no dependencies).
# Usage: bash scripts/setup.sh            runtime (requirements/cpu.lock): the README's quick start
#        bash scripts/setup.sh test       + the test tools, viewer and video extras (requirements/test.lock): CI
#        bash scripts/setup.sh --latest   .venv-latest: the newest releases pyproject.toml allows (see test.sh)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
PIP_FLAGS=(install -q --disable-pip-version-check)

if [ "${1:-}" = "--latest" ]; then
    VENV=${2:-.venv-latest}
    [ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
    # torch stays the pinned CPU build (PyPI's plain torch is a multi-GB CUDA build); all else is the newest
    "$VENV/bin/pip" "${PIP_FLAGS[@]}" -r requirements/torch-cpu.txt
    "$VENV/bin/pip" "${PIP_FLAGS[@]}" --no-deps --upgrade -r requirements/nodeps.in
    "$VENV/bin/pip" "${PIP_FLAGS[@]}" --upgrade --upgrade-strategy eager -c requirements/torch-cpu.txt -e ".[test]"
    "$VENV/bin/pip" freeze --exclude-editable > "$VENV/versions.txt"
    echo "$VENV: the newest allowed versions (list in $VENV/versions.txt)"
    exit 0
fi

LOCK=requirements/cpu.lock
[ $# -gt 0 ] && LOCK=requirements/test.lock
want=$(sed -n 's/.*Python \([0-9.]*\),.*/\1/p' "$LOCK" | head -1)
have=$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
if [ "$have" != "$want" ]; then
    echo "error: $LOCK is for Python $want, but $PY is Python $have: install Python $want (or set PYTHON=...)," \
         "or build from the newest allowed versions instead: bash scripts/setup.sh --latest" >&2
    exit 2
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/pip "${PIP_FLAGS[@]}" --require-hashes --no-deps -r "$LOCK"
.venv/bin/pip "${PIP_FLAGS[@]}" --no-deps --no-build-isolation -e .
# exactly the lock: what an earlier lock (or a hand install) left is removed
.venv/bin/python scripts/check_lock.py "$LOCK" --sync
