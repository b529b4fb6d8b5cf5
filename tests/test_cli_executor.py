"""The commands' --executor / --ray-address options (cli/common.py): choices, errors, and the hint when
Ray is not installed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cli.main import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = [
    ["eval", "--task", "overhand", "--policy", "nn", "--json", "x.json"],
    ["tune", "--task", "overhand"],
    ["label", "--task", "overhand", "--auto", "--n", "1"],
    ["library", "build", "--task", "overhand", "--seed", "1", "--out", "x.h5"],
    ["library", "replay-rates", "--task", "overhand", "--out", "x.json"],
    ["report"],
    ["study"],
]


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: c[0] if c[0] != "library" else f"library-{c[1]}")
def test_every_simulating_command_takes_the_executor_options(command: list[str]) -> None:
    args = build_parser().parse_args(command)
    assert (args.executor, args.ray_address) == ("local", None)  # the default: the local pool of --workers
    args = build_parser().parse_args([*command, "--executor", "ray", "--ray-address", "auto", "--workers", "3"])
    assert (args.executor, args.ray_address, args.workers) == ("ray", "auto", 3)
    with pytest.raises(SystemExit):
        build_parser().parse_args([*command, "--executor", "dask"])


def test_a_ray_address_needs_the_ray_executor(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["eval", "--task", "overhand", "--policy", "nn", "--n", "1", "--json", str(tmp_path / "x.json"),
                 "--ray-address", "auto"])
    assert code == 2 and "Ray address is for the ray executor" in capsys.readouterr().err


def test_without_ray_the_ray_executor_says_how_to_install_it(tmp_path: Path) -> None:
    # ray made unimportable in a fresh interpreter (sys.modules[name] = None makes `import ray` fail)
    code = ("import sys; sys.modules['ray'] = None; from cli.main import main; "
            f"sys.exit(main(['eval', '--task', 'overhand', '--policy', 'nn', '--n', '1', '--json', "
            f"{str(tmp_path / 'x.json')!r}, '--executor', 'ray']))")
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stderr
    assert "needs Ray, which is not installed" in result.stderr and "pip install -e '.[ray]'" in result.stderr
    assert not (tmp_path / "x.json").exists()
