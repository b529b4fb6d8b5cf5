"""An evaluation of a few episodes end to end; serial and process-pool runs agree."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from core.benchmark.evaluate import (
    EpisodeConfig,
    EvaluationResult,
    PolicySpec,
    evaluate,
    read_result,
    write_result,
)
from core.demos.library import DemoLibrary
from core.parallel.local import LocalExecutor
from core.parallel.serial import SerialExecutor
from tests.core.tiny_library import shifted, start_of, tiny_library  # noqa: F401


@pytest.mark.slow  # ~70 s; the Ray test checks every executor too
def test_nn_evaluation_serial_and_pool_agree(tiny_library: DemoLibrary, tiny_library_path: Path,  # noqa: F811
                                             tmp_path: Path) -> None:
    config = EpisodeConfig.for_task("overhand")
    states = [start_of(tiny_library, 2), shifted(start_of(tiny_library, 2), 0.02, 0.0)]
    spec = PolicySpec("nn", str(tiny_library_path))
    seen: list[int] = []
    serial = evaluate(spec, states, config=config, executor=SerialExecutor(), progress=lambda r: seen.append(r.index),
                      indices=[5, 7], states_name="test")
    assert sorted(seen) == [5, 7]
    with LocalExecutor(workers=2) as pool:
        pooled = evaluate(spec, states, config=config, executor=pool, indices=[5, 7])
    for a, b in zip(serial.episodes, pooled.episodes, strict=True):
        assert (a.index, a.actions, a.success, a.failure, a.final_knot) == (b.index, b.actions, b.success, b.failure,
                                                                            b.final_knot)
        assert [s.registration_cost for s in a.steps] == [s.registration_cost for s in b.steps]
    first = serial.episodes[0]
    assert first.success and first.actions == ("demo0-seg02",) and first.failure is None
    # judged by the pull test, with the loose verdict kept beside it
    pulled = first.steps[-1].pulled
    assert pulled is not None and pulled.passed and first.loose_success and first.judged_by == "pull"
    assert serial.summary.n == 2
    write_result(serial, tmp_path / "r.json")
    back = read_result(tmp_path / "r.json")
    assert isinstance(back, EvaluationResult) and back.summary == serial.summary
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["summary"]["n"] == 2 and len(d["episodes"]) == 2
    assert d["loose_summary"]["successes"] >= d["summary"]["successes"] and d["judged_by"] == "pull"
    assert d["episodes"][0]["steps"][-1]["pulled"]["passed"] is True
