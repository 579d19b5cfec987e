#!/usr/bin/env bash
# The test command (README and .ci/run). Tiers:
#   bash scripts/test.sh            CI: ruff, the whole suite in .venv (exactly requirements/test.lock), then the
#                                   fast tier again in .venv-latest (the newest releases pyproject.toml allows)
#   bash scripts/test.sh --fast     ruff + the fast tier (pytest -m "not slow") in .venv: everyday work
#   bash scripts/test.sh --latest   the latest-versions tier alone
# Further arguments go to pytest (e.g. bash scripts/test.sh --fast tests/test_ply.py -x).
# Tests run in one pytest-xdist worker per core (each test is single-threaded: tests/conftest.py sets torch to one
# thread and OMP_NUM_THREADS=1 for the CLI it runs); SIU3R_TEST_WORKERS=0 runs them in the pytest process itself.
set -euo pipefail
cd "$(dirname "$0")/.."
tier=full
case "${1:-}" in --fast|--latest) tier=${1#--}; shift ;; esac
export OMP_WAIT_POLICY=PASSIVE
workers=(-n "${SIU3R_TEST_WORKERS:-auto}")

latest_tier() {
    echo "== latest-versions tier: the fast tests with the newest releases that pyproject.toml allows"
    bash scripts/setup.sh --latest .venv-latest
    # what differs from the lock: the releases this tier is trying out. The same versions as the lock have just
    # passed the whole suite, so then there is nothing new to run.
    if .venv-latest/bin/python scripts/check_lock.py requirements/test.lock >/dev/null 2>&1; then
        echo "latest-versions tier: the newest allowed releases are exactly requirements/test.lock; nothing newer to test"
        return 0
    fi
    .venv-latest/bin/python scripts/check_lock.py requirements/test.lock 2>&1 | sed 's/^error: this environment differs from/newer than/' || true
    .venv-latest/bin/python -m pytest -q "${workers[@]}" -m "not slow" -p no:cacheprovider "$@"
}

if [ "$tier" = latest ]; then latest_tier "$@"; exit; fi

bash scripts/setup.sh test
# The viewer test drives a real headless Chromium. CI runs as root on Debian/Ubuntu: install it from the system
# packages when it is missing (elsewhere the test skips and says why; nothing is installed without root + apt).
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1 \
        && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null \
        || echo "warning: could not install chromium; the browser test will skip" >&2
fi
# lint first: CI fails on a lint error (ruff comes with the test extra; rules in pyproject.toml [tool.ruff])
.venv/bin/ruff check src tests benchmarks scripts examples
# one code style, applied by `ruff format` (a file it would change fails CI; the generated stubs are left out)
.venv/bin/ruff format --check src tests benchmarks scripts examples
# the facade as tools see it: its stubs match the export tables, and basedpyright (basic mode, pyrightconfig.json:
# src/siu3r + tests/typing) resolves every public name against the core
.venv/bin/python scripts/gen_facade_stubs.py --check
.venv/bin/basedpyright --pythonpath .venv/bin/python
if [ "$tier" = fast ]; then exec .venv/bin/python -m pytest -q "${workers[@]}" -m "not slow" "$@"; fi
echo "== locked tier: the whole suite in .venv (requirements/test.lock)"
.venv/bin/python -m pytest -q "${workers[@]}" "$@"
latest_tier "$@"
