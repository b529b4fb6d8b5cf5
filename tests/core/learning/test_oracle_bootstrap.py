"""The bootstrapped oracle labels in rounds, each guided by a model of the rounds before."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.benchmark.evaluate import EpisodeConfig
from core.demos.library import DemoLibrary
from core.learning.labels import FailureRecord, LabelledRun, LabelledStep, LabelSet
from core.learning.oracle import OracleParams, label_many
from core.learning.oracle_bootstrap import label_bootstrapped, labels_below, rounds, train_guide
from tests.core.tiny_library import tiny_library  # noqa: F401


def _demo_run(library: DemoLibrary, execution_id: int) -> LabelledRun:
    """The tiny library's own demonstration as a labelled execution: seg00, seg01, seg02 tie the knot."""
    steps = tuple(LabelledStep(s.rope_state_l13, s.cloud_n3, s.name, knot_after=s.step == 2)
                  for s in library.segments[:3])
    return LabelledRun(execution_id, "overhand", None, steps)


def test_rounds_cover_every_execution_once() -> None:
    assert rounds(7, 3) == [range(0, 3), range(3, 6), range(6, 7)]
    assert rounds(3, 5) == [range(0, 3)]
    with pytest.raises(ValueError, match="round"):
        rounds(3, 0)


def test_labels_below_keeps_earlier_executions_in_order(tiny_library: DemoLibrary) -> None:  # noqa: F811
    s = tiny_library[0]
    loose = [FailureRecord(s.rope_state_l13, s.cloud_n3, "overhand", execution_id=i) for i in (4, 1)]
    labels = LabelSet((_demo_run(tiny_library, 3), _demo_run(tiny_library, 0)), tuple(loose), "overhand")
    below = labels_below(labels, 3)
    assert [r.execution_id for r in below.runs] == [0] and [f.execution_id for f in below.failures] == [1]
    assert not train_guide("unused.h5", labels_below(labels, 0), task="overhand")  # nothing to learn from: no guide


@pytest.mark.slow  # ~30 s; the older oracle
def test_a_round_is_guided_by_a_model_of_the_earlier_rounds(
        tiny_library: DemoLibrary, tiny_library_path: Path) -> None:  # noqa: F811
    config = EpisodeConfig.for_task("overhand")
    params = OracleParams(n_candidates=4, max_simulations=3)
    kept = LabelSet((_demo_run(tiny_library, 0),), (), "overhand")  # round 0, as if resumed from a file
    seen: list[tuple[int, range, bool]] = []
    results = label_bootstrapped(str(tiny_library_path), config, n=2, every=1, seed=3000, params=params, kept=kept,
                                 on_round=lambda *r: seen.append(r))
    assert seen == [(1, range(1, 2), True)]  # round 0 is done; round 1 has a guide
    guide = train_guide(str(tiny_library_path), kept, task="overhand")
    direct = label_many(str(tiny_library_path), config, n=2, seed=3000, params=OracleParams(
        n_candidates=4, max_simulations=3, guide=guide), skip={0})
    assert len(results) == 1 and results[0].run.execution_id == 1
    got, want = results[0], direct[0]
    assert (got.found, got.n_simulations) == (want.found, want.n_simulations)
    assert [c.segment for s in got.run.steps for c in s.candidates] == [
        c.segment for s in want.run.steps for c in s.candidates]
    assert len(got.run.failure_states) == len(want.run.failure_states)
