"""Lint and types are part of the test command: ruff over the repository, mypy over core/, server/, db/ and
cli/ (pyproject.toml's [tool.mypy] files)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_ruff_is_clean():
    result = _run("ruff", "check", ".")
    assert result.returncode == 0, result.stdout + result.stderr


def test_mypy_is_clean():
    result = _run("mypy")  # the files pyproject.toml names
    assert result.returncode == 0, result.stdout + result.stderr
