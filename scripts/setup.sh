#!/usr/bin/env bash
# Creates .venv and installs knotlab into it, its dependencies at the exact versions of
# requirements.lock (with --test: requirements-test.lock, which adds the test tools, and Debian's
# chromium, the browser the end-to-end tests drive). Safe to run again: it only adds what is missing.
# scripts/lock.sh re-resolves the locks from pyproject.toml's ranges.
set -euo pipefail
cd "$(dirname "$0")/.."
want_test=0
[[ "${1:-}" == "--test" ]] && want_test=1

[[ -x .venv/bin/python ]] || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
if (( want_test )); then
  .venv/bin/python -m pip install -q -r requirements-test.lock
  .venv/bin/python -m pip install -q --no-deps -e '.[test,ray]'  # the lock has Ray: CI runs its tests
  if [[ ! -x /usr/bin/chromium ]]; then
    echo "installing Debian's chromium for the browser tests"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  fi
else
  .venv/bin/python -m pip install -q -r requirements.lock
  .venv/bin/python -m pip install -q --no-deps -e .
fi
