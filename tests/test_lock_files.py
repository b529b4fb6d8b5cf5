"""The lock files pin every dependency pyproject.toml names, at versions its ranges allow, and the
environment the tests run in is the locked one (scripts/setup.sh installs from requirements-test.lock)."""

from __future__ import annotations

import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]


def _lock(name: str) -> dict[str, str]:
    pins = {}
    for line in (ROOT / name).read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            package, pinned = line.split("==")
            pins[canonicalize_name(package)] = pinned.strip()
    return pins


def _requirements(*, test: bool) -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    names = project["dependencies"] + (extras["test"] + extras["ray"] if test else [])  # CI runs the Ray tests
    return [Requirement(r) for r in names]


@pytest.mark.parametrize(("lock", "test"), [("requirements.lock", False), ("requirements-test.lock", True)])
def test_lock_pins_every_dependency_within_its_range(lock: str, test: bool) -> None:
    pins = _lock(lock)
    for req in _requirements(test=test):
        name = canonicalize_name(req.name)
        assert name in pins, f"{lock} does not pin {req.name}: run scripts/lock.sh"
        assert req.specifier.contains(pins[name], prereleases=True), f"{lock}: {req.name}=={pins[name]} not in {req}"


def test_the_default_install_gets_no_ray() -> None:
    assert "ray" not in _lock("requirements.lock") and "ray" in _lock("requirements-test.lock")


def test_runtime_lock_agrees_with_the_test_lock() -> None:
    runtime, full = _lock("requirements.lock"), _lock("requirements-test.lock")
    assert {p: v for p, v in runtime.items() if full.get(p) != v} == {}


def test_installed_versions_are_the_locked_ones() -> None:
    pins = _lock("requirements-test.lock")
    for req in _requirements(test=True):
        name = canonicalize_name(req.name)
        assert version(req.name) == pins[name], f"{req.name}: installed {version(req.name)}, locked {pins[name]}"
