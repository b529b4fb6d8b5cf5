"""`knotlab report`: the Markdown and plots it writes from evaluation results, and its input errors.
(The evaluations themselves are tested in tests/core/benchmark/test_evaluate.py; docs/results is the real run.)"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cli.main import main
from cli.report import cached_evaluation, eval_path, render_report
from cli.report_plots import plot_tables
from core.benchmark.evaluate import EpisodeResult, EvaluationResult, read_result, write_result


def _result(policy: str, wins: list[bool]) -> dict:
    episodes = tuple(EpisodeResult(index=i, actions=("demo0-seg00",) * (2 if ok else 5), success=ok,
                                   failure=None if ok else "step_limit", final_knot="overhand" if ok else "unknot",
                                   wall_seconds=3.0, loose_success=True) for i, ok in enumerate(wins))
    return EvaluationResult(policy=policy, task="overhand", states="eval", episodes=episodes, wall_seconds=9.0,
                            model_path=None if policy == "nn" else "runs/overhand/models/m.json").to_dict()


def test_report_tables_numbers_and_provenance(tmp_path: Path) -> None:
    table1 = {"overhand": {"nn": _result("nn", [True, False, False, False]),
                           "reactive": _result("reactive", [True, True, True, False])}}
    table2 = {"overhand": {"40": [_result("reactive", [True, False]), _result("reactive", [True, True])],
                           "all": [table1["overhand"]["reactive"]]}}
    md = render_report(["overhand"], table1, table2, ["overhand reactive: C=100, D=1 are the paper's values"],
                       command="knotlab report --task overhand", sources=["overhand: labels `l.h5`"],
                       revision="abc123")
    assert "| Nearest neighbour | 25% [5, 70] (n=4); loose 100% | 70% |" in md  # every one tied loosely
    assert "| Reactive | 75% [30, 95] (n=4); loose 100% | 82% |" in md
    assert "| Lookahead (width 3, depth 3) | not run | 88% |" in md  # never a number that was not measured
    assert "| 40 | 75.0% (50, 100) | 77.0% |" in md
    assert "| overhand | Reactive vs nearest neighbour | 2 | 0 | 0.5 (not significant) |" in md  # 2 of 2 discordant
    assert "2.00 actions per success" in md and "model `runs/overhand/models/m.json`" in md
    assert "knotlab report --task overhand" in md and "Git revision abc123" in md and "labels `l.h5`" in md
    assert "C=100, D=1 are the paper's values" in md
    plot_tables(tmp_path, ["overhand"], table1, table2, {"overhand": 91})
    assert (tmp_path / "table1.png").stat().st_size > 1000 and (tmp_path / "table2.png").stat().st_size > 1000


def test_an_evaluation_is_cut_from_a_larger_one_or_extends_a_smaller_one(tmp_path: Path) -> None:
    assert eval_path(tmp_path, "nn", None, 4) == tmp_path / "eval" / "nn_eval4.json"
    big = eval_path(tmp_path, "reactive", "runs/overhand/models/bias_cost_C100_D1.json", 4)
    assert big.name == "reactive_bias_cost_C100_D1_eval4.json"  # another model is another evaluation
    big.parent.mkdir()
    key = {"model_sha256": "m1", "library_sha256": "l1", "code_sha256": "c1"}
    big.write_text(json.dumps({**_result("reactive", [True, False, True, True]), "extra": {"key": key}}))
    calls: list[list[int]] = []

    def evaluate_states(states: list, indices: list[int], name: str, out: Path) -> EvaluationResult:
        calls.append(indices)
        episodes = tuple(EpisodeResult(index=i, actions=("demo0-seg00",), success=True, failure=None,
                                       final_knot="overhand", wall_seconds=1.0) for i in indices)
        result = EvaluationResult(policy={"kind": "reactive"}, task="overhand", states=name, episodes=episodes,
                                  wall_seconds=1.0, extra={"key": current})
        write_result(result, out)
        return result

    current = key

    states = ["s0", "s1", "s2", "s3", "s4", "s5"]
    cached_evaluation(big, states[:4], [0, 1, 2, 3], evaluate_states, key=key)
    assert not calls  # exists, with this key
    small_path = eval_path(tmp_path, "reactive", "bias_cost_C100_D1.json", 2)
    cached_evaluation(small_path, states[:2], [0, 1], evaluate_states, key=key)
    small = read_result(small_path)
    assert not calls and [e.index for e in small.episodes] == [0, 1] and small.summary.successes == 1
    assert small.extra["first_episodes_of"] == big.name and small.wall_seconds == 6.0
    larger_path = eval_path(tmp_path, "reactive", "bias_cost_C100_D1.json", 6)
    cached_evaluation(larger_path, states, list(range(6)), evaluate_states, key=key)
    larger = read_result(larger_path)
    assert calls == [[4, 5]]  # only the states the 4-state run did not cover
    assert [e.index for e in larger.episodes] == list(range(6)) and larger.summary.successes == 5
    assert larger.extra["extends"] == big.name and sorted(p.name for p in big.parent.iterdir()) == sorted(
        [big.name, small_path.name, larger_path.name])  # the partial file is gone
    cached_evaluation(eval_path(tmp_path, "nn", None, 2), states[:2], [0, 1], evaluate_states, key=key)
    assert calls[-1] == [0, 1]  # another row: evaluated afresh
    current = {**key, "model_sha256": "m2"}  # the same file name, another model (labels, code, ...)
    cached_evaluation(big, states[:4], [0, 1, 2, 3], evaluate_states, key=current)
    assert calls[-1] == [0, 1, 2, 3] and read_result(big).extra["key"] == current  # re-evaluated, not re-published
    cached_evaluation(small_path, states[:2], [0, 1], evaluate_states, key=current)
    assert calls[-1] == [0, 1, 2, 3]  # cut from the new 4-state run, not the old 2-state file
    assert read_result(small_path).extra["key"] == current


def test_report_without_labels_names_the_command_to_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", "--task", "overhand", "--runs-dir", str(tmp_path), "--out", str(tmp_path / "r")]) == 2
    assert "knotlab label --auto --task overhand" in capsys.readouterr().err


@pytest.mark.slow  # 30 s: two labelling runs (the default suite's 15-minute budget)
def test_label_resumes_the_same_executions_and_refuses_another_seed(
        tiny_library_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from core.benchmark.tasks import draw_seeds
    from core.learning.labels import read_labels

    out = tmp_path / "labels.h5"
    label = ["label", "--auto", "--labeler", "oracle", "--task", "overhand", "--library", str(tiny_library_path),
             "--workers", "1", "--n-candidates", "2", "--max-simulations", "2", "--out", str(out)]
    assert main([*label, "--n", "1"]) == 0
    first = read_labels(out)
    assert main([*label, "--n", "2", "--resume"]) == 0  # labels execution 1 only
    assert "resumed: 1 executions were already labelled" in capsys.readouterr().out
    written = out.stat().st_mtime_ns
    assert main([*label, "--n", "2", "--resume"]) == 0
    assert "all 2 executions are labelled already" in capsys.readouterr().out and out.stat().st_mtime_ns == written
    both = read_labels(out)
    ids = {r.execution_id for r in both.runs} | {f.execution_id for f in both.failures}
    assert ids == {0, 1}
    assert {r.seed for r in both.runs} <= set(draw_seeds(3000, 2))
    kept = [r for r in both.runs if r.execution_id == 0]
    assert [s.action for r in kept for s in r.steps] == [s.action for r in first.runs for s in r.steps]
    assert main([*label, "--n", "2", "--resume", "--seed", "7"]) == 2  # other starts: never mixed in
    assert "cannot resume into it" in capsys.readouterr().err
    assert main([*label, "--n", "2", "--resume", "--append"]) == 2
    assert main([*label, "--n", "2", "--resume", "--broaden", "1"]) == 2  # another search: not mixed in
    assert "oracle_broaden '' (asked: '1')" in capsys.readouterr().err
    assert main([*label, "--n", "2", "--resume", "--bootstrap", "1"]) == 2  # rounds of guided search: another one
    assert "oracle_bootstrap 0 (asked: 1)" in capsys.readouterr().err
    assert main([*label, "--n", "2", "--resume", "--bootstrap", "-1"]) == 2
    assert "--bootstrap -1: give a round size >= 1" in capsys.readouterr().err
    assert main([*label, "--n", "2", "--resume", "--bootstrap", "0"]) == 0  # 0: no rounds, as the file was made
    assert "all 2 executions are labelled already" in capsys.readouterr().out
    assert main([*label, "--n", "2", "--resume", "--rounds", "1"]) == 2
    assert "--rounds, --rollouts: options of --labeler expert" in capsys.readouterr().err
    expert = ["label", "--auto", "--task", "overhand", "--library", str(tiny_library_path), "--out", str(out)]
    assert main([*expert, "--n", "2", "--resume"]) == 2  # the oracle's file: another labeler
    assert "labeler 'oracle' (asked: 'expert')" in capsys.readouterr().err
    assert read_labels(out).n_steps == both.n_steps  # refusals leave the file as it was


def test_a_cached_model_fitted_to_other_labels_is_refused(tmp_path: Path) -> None:
    from cli.main import CliError
    from cli.report import trained_on
    from core.learning.labels import LabelSet

    model = tmp_path / "models" / "bias_cost_C100_D1.json"
    assert not trained_on(model, LabelSet(()))
    model.parent.mkdir()
    model.write_text(json.dumps({"provenance": {"n_runs": 0, "n_steps": 0, "n_failure_states": 0}}))
    assert trained_on(model, LabelSet(()))
    model.write_text(json.dumps({"provenance": {"n_runs": 19, "n_steps": 67, "n_failure_states": 45}}))
    with pytest.raises(CliError, match="fitted to 19 executions, the labels now hold 0"):
        trained_on(model, LabelSet(()))


def test_label_guide_must_be_a_q_model_of_the_library(
        tiny_library_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import numpy as np

    from core.learning.mmqe import MMQEParams
    from core.learning.qmodel import QModel

    label = ["label", "--auto", "--labeler", "oracle", "--task", "overhand", "--library", str(tiny_library_path),
             "--n", "1", "--out", str(tmp_path / "labels.h5")]
    (tmp_path / "junk.json").write_text("{}")
    assert main([*label, "--guide", str(tmp_path / "junk.json")]) == 2
    assert "not a readable Q-model" in capsys.readouterr().err
    other = QModel(np.ones(2), None, MMQEParams(), provenance={"features": {"library_names": ["a", "b"]}})
    (tmp_path / "other.json").write_text(other.to_json())
    assert main([*label, "--guide", str(tmp_path / "other.json")]) == 2
    assert "not trained on the library" in capsys.readouterr().err
    assert not (tmp_path / "labels.h5").exists()


def test_committed_figure_eight_oracle_labels_are_what_the_task_defaults_make(
        capsys: pytest.CaptureFixture[str]) -> None:
    """`knotlab label --auto --labeler oracle --task figure_eight` searches as the oracle's committed labels
    were made (the bootstrapped oracle): resuming them to their 130 executions has nothing left to do."""
    labels = Path(__file__).resolve().parents[1] / "docs/results/figure_eight/labels_oracle.h5"
    oracle = ["label", "--auto", "--labeler", "oracle", "--task", "figure_eight", "--n", "130", "--resume",
              "--out", str(labels)]
    assert main(oracle) == 0
    assert "all 130 executions are labelled already" in capsys.readouterr().out
    assert main([*oracle, "--bootstrap", "0"]) == 2
    assert "oracle_bootstrap 30 (asked: 0)" in capsys.readouterr().err


def test_label_with_the_expert_by_default(
        tiny_library_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from core.learning.labels import read_label_attrs
    from core.provenance import sha256_file

    out = tmp_path / "labels.h5"
    label = ["label", "--auto", "--task", "overhand", "--library", str(tiny_library_path), "--workers", "1",
             "--n-candidates", "1", "--rollouts", "0", "--rounds", "0", "--out", str(out), "--n", "1"]
    assert main([*label, "--max-simulations", "3"]) == 2
    assert "--max-simulations: not options of the expert" in capsys.readouterr().err
    assert main(label) == 0
    assert "round 0: executions 0-0, nearest-neighbour rollouts" in capsys.readouterr().out
    attrs = read_label_attrs(out)
    assert attrs["labeler"] == "expert" and attrs["expert_n_candidates"] == 1 and attrs["expert_rounds"] == 0
    assert main([*label, "--resume"]) == 0
    assert "all 1 executions are labelled already" in capsys.readouterr().out
    assert main([*label, "--resume", "--rollouts", "2"]) == 2
    assert "expert_n_rollouts 0 (asked: 2)" in capsys.readouterr().err
    # the labels record their library: training them on another (the shipped one) is refused
    assert attrs["library_sha256"] == sha256_file(tiny_library_path)
    assert main(["train", "--task", "overhand", "--labels", str(out), "--out", str(tmp_path / "m.json")]) == 2
    assert "was labelled on the library with sha256" in capsys.readouterr().err
    assert not (tmp_path / "m.json").exists()
    shipped = str(Path(__file__).resolve().parents[1] / "core/data/overhand_library.h5")
    assert main([shipped if a == str(tiny_library_path) else a for a in label] + ["--resume"]) == 2
    assert "library_sha256" in capsys.readouterr().err


def test_label_with_the_search_teacher(tiny_library_path: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    from core.demos.library import read_library
    from core.learning.labels import read_label_attrs, read_labels
    from core.learning.training import TrainConfig, train_model
    from tests.core.benchmark.test_policies import demo_labels

    library = read_library(tiny_library_path)
    model = tmp_path / "model.json"
    model.write_text(train_model(library, demo_labels(library), TrainConfig("bias_cost"), task="overhand").to_json())
    out = tmp_path / "labels.h5"
    base = ["label", "--auto", "--task", "overhand", "--library", str(tiny_library_path), "--workers", "1",
            "--out", str(out), "--n", "1"]
    search = [*base, "--labeler", "search", "--model", str(model), "--width", "1", "--depth", "1"]
    assert main([*base, "--labeler", "search"]) == 2
    assert "--labeler search needs --model" in capsys.readouterr().err
    assert main([*search, "--rollouts", "2"]) == 2
    assert "--rollouts: not options of --labeler search" in capsys.readouterr().err
    assert main([*base, "--width", "2"]) == 2
    assert "--width: not options of the expert" in capsys.readouterr().err
    assert main([*base, "--labeler", "oracle", "--model", str(model)]) == 2
    assert "--model: options of --labeler search" in capsys.readouterr().err
    assert main([*base, "--labeler", "search", "--model", str(tmp_path / "none.json")]) == 2
    assert "--model" in capsys.readouterr().err and not out.exists()
    assert main(search) == 0
    attrs = read_label_attrs(out)
    assert attrs["labeler"] == "search" and (attrs["search_width"], attrs["search_depth"]) == (1, 1)
    assert all(s.labeler == "search teacher" for r in read_labels(out).runs for s in r.steps)
    assert main([*search[:-4], "--width", "2", "--depth", "1", "--resume"]) == 2  # another search: not mixed in
    assert "search_width 1 (asked: 2)" in capsys.readouterr().err
    # DAgger rounds: the one-round file is round 0 of rounds of 1 (where round 1 starts is tested in
    # tests/core/learning/test_search_teacher.py)
    assert main([*search, "--rounds", "-1"]) == 2
    assert "--rounds -1: give a round size >= 1" in capsys.readouterr().err
    assert main([*search, "--n", "2", "--rounds", "1", "--resume"]) == 0  # (the last --n counts)
    assert "round 1: executions 1-1, " in capsys.readouterr().out
    assert read_label_attrs(out)["search_rounds"] == 1
    assert main([*search, "--n", "3", "--resume"]) == 2  # one round: not the same labels
    assert "search_rounds 1 (asked: 0)" in capsys.readouterr().err
    assert main([*search, "--n", "2", "--out", str(tmp_path / "two.h5")]) == 0
    assert main([*search, "--n", "3", "--out", str(tmp_path / "two.h5"), "--rounds", "1", "--resume"]) == 2
    assert "beyond the first round of --rounds 1" in capsys.readouterr().err


def test_committed_overhand_labels_are_what_the_search_teacher_makes(capsys: pytest.CaptureFixture[str]) -> None:
    """`knotlab label --auto --labeler search` with the committed teacher model (trained on the expert's
    labels, sha256 f3e360b909..., now `labels_expert_round2.h5`) made the committed overhand labels:
    resuming them to their 130 executions has nothing left to do, and another model is refused."""
    results = Path(__file__).resolve().parents[1] / "docs/results/overhand"
    model = results / "search_teacher_model.json"
    assert json.loads(model.read_text())["provenance"]["labels_sha256"].startswith("f3e360b909")
    search = ["label", "--auto", "--labeler", "search", "--task", "overhand", "--n", "130", "--resume",
              "--out", str(results / "labels.h5")]
    assert main([*search, "--model", str(model)]) == 0
    assert "all 130 executions are labelled already" in capsys.readouterr().out
    assert main([*search, "--model", str(model), "--depth", "2"]) == 2
    assert "search_depth 3 (asked: 2)" in capsys.readouterr().err


def test_committed_figure_eight_labels_are_what_the_search_teacher_makes(
        capsys: pytest.CaptureFixture[str]) -> None:
    """The committed figure-eight labels are the search teacher's, guided by the committed model (trained on
    the oracle's labels, sha256 cff4faa54d..., `labels_oracle.h5`; all three made on the generator-3
    library): resuming them to their 80 executions has nothing left to do."""
    results = Path(__file__).resolve().parents[1] / "docs/results/figure_eight"
    model = results / "search_teacher_model.json"
    assert json.loads(model.read_text())["provenance"]["labels_sha256"].startswith("cff4faa54d")
    search = ["label", "--auto", "--labeler", "search", "--task", "figure_eight", "--n", "80", "--resume",
              "--model", str(model), "--out", str(results / "labels.h5")]
    assert main(search) == 0
    assert "all 80 executions are labelled already" in capsys.readouterr().out


def test_replay_rates_refuse_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "r.json")
    assert main(["library", "replay-rates", "--task", "overhand", "--copies", "0", "--out", out]) == 2
    assert "--copies must be >= 1" in capsys.readouterr().err
    assert main(["library", "replay-rates", "--task", "overhand", "--out", str(tmp_path / "no" / "r.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["library", "replay-rates", "--task", "overhand", "--library", str(tmp_path / "x.h5"),
                 "--out", out]) == 2
    assert "no library file" in capsys.readouterr().err


@pytest.mark.parametrize(("feature_set", "starts"), [("bias_cost_replay", "own"), ("bias_cost_cross_start", "others")])
def test_training_on_replay_rates_of_another_library_is_refused(tiny_library_path: Path, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str],
                                                                feature_set: str, starts: str) -> None:
    labels = Path(__file__).resolve().parents[1] / "docs/results/overhand/labels.h5"
    code = main(["train", "--task", "overhand", "--library", str(tiny_library_path), "--features", feature_set,
                 "--labels", str(labels), "--out", str(tmp_path / "m.json")])
    assert code == 2
    err = capsys.readouterr().err
    assert f"{feature_set} needs the library's replay rates" in err and f"--starts {starts}" in err
    assert not (tmp_path / "m.json").exists()
