"""The analysis scripts under scripts/: paired comparison of two evaluations, label cost ranks, step chains,
the learnt weight of a rate column; what the rebuild after a new library refuses."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

from core.benchmark.evaluate import EpisodeResult, EvaluationResult, write_result
from core.demos.library import DemoLibrary
from core.learning.features import FeatureExtractor
from core.learning.labels import write_labels
from tests.core.benchmark.test_policies import demo_labels
from tests.core.tiny_library import tiny_library  # noqa: F401

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def _script(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _evaluation(path: Path, wins: list[bool], states: str = "eval") -> str:
    episodes = tuple(EpisodeResult(index=i, actions=("demo0-seg00",), success=ok, failure=None if ok else "step_limit",
                                   final_knot="overhand" if ok else "unknot", wall_seconds=1.0)
                     for i, ok in enumerate(wins))
    write_result(EvaluationResult(policy="nn", task="overhand", states=states, episodes=episodes, wall_seconds=1.0),
                 path)
    return str(path)


def test_compare_episodes_pairs_states_and_refuses_other_sets(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    compare = _script("compare_episodes")
    a = _evaluation(tmp_path / "a.json", [True, False, False, False, True, False])
    b = _evaluation(tmp_path / "b.json", [True, True, True, True, False, False])
    monkeypatch.setattr(sys, "argv", ["compare_episodes", a, b])
    assert compare.main() == 0
    out = capsys.readouterr().out
    assert "(2/6, 95% Wilson)" in out and "(4/6, 95% Wilson)" in out
    assert "only the second: 3, only the first: 1, p = 0.62" in out
    other = _evaluation(tmp_path / "c.json", [True] * 6, states="holdout")
    monkeypatch.setattr(sys, "argv", ["compare_episodes", a, other])
    assert compare.main() == 2
    assert "not the same states" in capsys.readouterr().err


def test_label_cost_ranks_of_the_demonstrations_own_steps(tiny_library: DemoLibrary, tmp_path: Path) -> None:  # noqa: F811
    """A demonstration's own state registers best onto itself: its labels are all rank 0."""
    ranks_script = _script("label_cost_ranks")
    write_labels(demo_labels(tiny_library), tmp_path / "labels.h5")
    ranks, n_runs = ranks_script.cost_ranks(FeatureExtractor(tiny_library, "bias_cost"), str(tmp_path / "labels.h5"),
                                            "overhand")
    assert (ranks, n_runs) == ([0, 0, 0], 1)


def test_step_chain_follows_episodes_while_they_do_the_steps_in_order() -> None:
    chain = _script("step_chain")

    def episode(*steps: tuple[str, int, str, str | None]) -> dict[str, object]:
        return {"success": steps[-1][2] == "figure_eight",
                "steps": [{"action": a, "n_crossings": n, "knot": k, "failure": f} for a, n, k, f in steps]}

    episodes = [
        episode(("demo1-seg00", 1, "unknot", None), ("demo2-seg01", 2, "unknot", None),
                ("demo3-seg02", 4, "figure_eight", None)),                            # the whole chain
        episode(("demo1-seg00", 1, "unknot", None), ("demo2-seg02", 3, "unknot", None)),  # skips the wrap
        episode(("demo1-seg00", 1, "unknot", "misgrasp"), ("demo2-seg01", 2, "unknot", None)),  # the loop failed
        episode(("demo1-seg00", 1, "unknot", None), ("demo2-seg01", 2, "unknot", None),
                ("demo3-seg02", 3, "unknot", None)),                                   # the thread did not tie
    ]
    assert chain.chain_counts(episodes, "figure_eight") == [(4, 4, 3), (3, 2, 2), (2, 2, 1)]


@pytest.mark.slow
def test_rate_weight_reads_the_learnt_weight_and_moves_choices_towards_the_rate(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import re

    module = _script("rate_weight")
    monkeypatch.setattr(sys, "argv", ["rate_weight.py", "--task", "figure_eight", "--n", "5", "--scales", "1,30",
                                      "--extra", "0,5"])
    module.main()
    out = capsys.readouterr().out
    assert re.search(r"scale 1: weight -?\d\.\d{3}, effective", out) and "scale 30:" in out
    # for one Q-function, more weight on the rate can only pick actions with a higher rate
    rates = [float(r) for r in re.findall(r"mean centred rate of the first action ([+-]\d\.\d{3})", out)]
    assert len(rates) == 2 and rates[1] >= rates[0]
    monkeypatch.setattr(sys, "argv", ["rate_weight.py", "--features", "bias_cost"])
    with pytest.raises(SystemExit, match="has no rate column"):
        module.main()


def test_rebuild_from_library_names_a_missing_argument_or_library(tmp_path: Path) -> None:
    script = str(SCRIPTS / "rebuild_from_library.sh")
    usage = subprocess.run([script, "figure_eight"], capture_output=True, text=True)
    missing = subprocess.run([script, "figure_eight", str(tmp_path / "none.h5")], capture_output=True, text=True)
    assert usage.returncode == 2 and "usage:" in usage.stderr
    assert missing.returncode == 2 and "no library file" in missing.stderr and "none.h5" in missing.stderr
