"""`knotlab study`: the learning study's table, plot, caching and input errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from cli.main import main
from cli.study import StudyRow, TaskStudy, plot_learning_curves, render_study
from core.benchmark.evaluate import EpisodeResult, EvaluationResult
from core.provenance import sha256_file


def _result(policy: str, wins: list[bool]) -> dict:
    episodes = tuple(EpisodeResult(index=i, actions=("demo0-seg00",), success=ok, failure=None if ok else "step_limit",
                                   final_knot="overhand" if ok else "unknot", wall_seconds=1.0, loose_success=ok)
                     for i, ok in enumerate(wins))
    return EvaluationResult(policy=policy, task="overhand", states="holdout", episodes=episodes,
                            wall_seconds=1.0).to_dict()


def test_study_table_pairs_every_row_with_nearest_neighbour(tmp_path: Path) -> None:
    nn = _result("nn", [True, False, False, False, True, False])
    oracle = StudyRow("oracle", Path("a.h5"), "ab" * 32, 40, 0, "bias_cost")
    expert = StudyRow("expert", Path("b.h5"), "cd" * 32, None, 0, "bias_cost")
    rows = [(oracle, _result("reactive", [True] * 6), 40, "`cmd a`"),
            (expert, _result("reactive", [False] * 6), 130, "`cmd b`")]
    study = TaskStudy("overhand", "holdout", nn, rows, ["expert: 20 executions reached the knot, size 80 skipped"])
    md = render_study([study], command="knotlab study --task overhand", revision="abc", C=100, D=1,
                      margins="trajectory")
    assert "## overhand, 6 `holdout` states" in md and "Nearest neighbour: 33% [10, 70]." in md
    # 4 states only the row solved, none only NN: p = 2 / 2^4
    assert "| oracle | 40 (subset 0) | bias_cost | 100% [61, 100] | 4 | 0 | 0.12 (not significant) | `cmd a` |" in md
    assert "| expert | 130 | bias_cost | 0% [0, 39] | 0 | 2 | 0.5 (not significant) | `cmd b` |" in md
    assert "size 80 skipped" in md and "knotlab study --task overhand" in md and "Git revision abc" in md
    plot_learning_curves(tmp_path / "learning.png", [study])
    assert (tmp_path / "learning.png").stat().st_size > 1000


@pytest.mark.parametrize(("extra", "message"), [
    (["--states", "eval"], "never uses the evaluation split"),
    (["--labels", "no-equals-sign"], "--labels takes NAME=PATH"),
    (["--labels", "x=/nonexistent/labels.h5"], "--labels x: no labels file at /nonexistent/labels.h5"),
    (["--sizes", "40,zero"], "--sizes takes positive integers and 'all'"),
    (["--features", "bias_cost,colour"], "--features: unknown feature set 'colour'"),
])
def test_study_input_errors_name_the_problem(extra: list[str], message: str, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["study", "--task", "overhand", "--runs-dir", str(tmp_path), "--out", str(tmp_path / "l.md"), *extra]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "l.md").exists()


@pytest.mark.slow  # ~2 min: two one-state episodes of up to 5 simulations
def test_study_trains_evaluates_and_reuses_its_cache(
        tiny_library_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A real run on the tiny library: one labelled execution, one drawn state; run again, nothing is
    trained or evaluated anew."""
    from core.demos.library import read_library
    from core.learning.labels import LabelledRun, LabelledStep, LabelSet, write_labels

    # the labels: the tiny library's own demonstration from seg01's recorded start
    segs = [s for s in read_library(tiny_library_path) if 1 <= s.step <= 2]  # the overhand appears after seg02
    steps = tuple(LabelledStep(s.rope_state_l13, s.cloud_n3.astype(float), s.name, i == len(segs) - 1)
                  for i, s in enumerate(segs))
    labels = write_labels(LabelSet((LabelledRun(0, "overhand", None, steps),), (), "overhand"), tmp_path / "labels.h5")
    out = tmp_path / "learning.md"
    study = ["study", "--task", "overhand", "--library", str(tiny_library_path), "--runs-dir", str(tmp_path),
             "--workers", "1", "--labels", f"tiny={labels}", "--sizes", "all", "--states", "seed:5", "--n", "1",
             "--out", str(out)]
    capsys.readouterr()
    assert main(study) == 0
    first = capsys.readouterr().out
    assert "nn on overhand seed:5 (1 episodes)" in first and "reactive on overhand seed:5 (1 episodes)" in first
    md = out.read_text()
    assert "## overhand, 1 `seed:5` states" in md and "| tiny | 1 | bias_cost |" in md
    assert "--states seed:5" in md and out.with_suffix(".png").is_file()
    models = sorted((tmp_path / "overhand" / "study" / "models").iterdir())
    assert [m.name for m in models] == [f"tiny-{sha256_file(labels)[:10]}_bias_cost_C100_D1.json"]
    assert main(study) == 0
    again = capsys.readouterr().out
    assert "episodes)" not in again and "wrote " in again  # cached: no episode was run
    assert out.read_text().split("## How this was made")[0] == md.split("## How this was made")[0]
