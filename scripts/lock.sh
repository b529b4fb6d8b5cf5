#!/usr/bin/env bash
# Re-resolves the dependencies: installs knotlab (and, for the test lock, its test extras) into fresh
# throw-away venvs from pyproject.toml's ranges and writes the exact versions pip chose to
# requirements.lock (runtime) and requirements-test.lock (runtime + test tools + the ray extra). scripts/setup.sh
# installs from these files, so every machine gets what CI tested. Commit both files.
set -euo pipefail
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp" build' EXIT  # pip install . leaves build/ behind
lock() {  # lock OUT EXTRAS
  python3 -m venv "$tmp/$1.venv"
  "$tmp/$1.venv/bin/python" -m pip install -q --upgrade pip >/dev/null
  "$tmp/$1.venv/bin/python" -m pip install -q ".$2" >/dev/null
  {
    echo "# Exact versions for knotlab$2 (scripts/lock.sh wrote this; do not edit by hand)."
    "$tmp/$1.venv/bin/python" -m pip freeze --exclude knotlab | sort -f
  } > "$1"
  echo "wrote $1 ($(grep -vc '^#' "$1") packages)"
}
lock requirements.lock ""
lock requirements-test.lock "[test,ray]"  # CI runs the Ray tests; the default install gets no Ray
