#!/usr/bin/env bash
# Creates .venv and installs knotlab into it. With --test also the test extras and Debian's
# chromium (the browser the end-to-end tests drive). Safe to run again: it only adds what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
want_test=0
[[ "${1:-}" == "--test" ]] && want_test=1

[[ -x .venv/bin/python ]] || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
if (( want_test )); then
  .venv/bin/python -m pip install -q -e '.[test]'
  if [[ ! -x /usr/bin/chromium ]]; then
    echo "installing Debian's chromium for the browser tests"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  fi
else
  .venv/bin/python -m pip install -q -e .
fi
