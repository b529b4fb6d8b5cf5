"""Labels HDF5: round trip through the one writer, in the app's export layout."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from core.learning.labels import (
    CandidateRecord,
    FailureRecord,
    LabelledRun,
    LabelledStep,
    LabelSet,
    read_labels,
    write_labels,
)

VERDICT = '{"goal": "overhand", "passed": true}'


def _step(rng: np.random.Generator, action: str, knot: bool) -> LabelledStep:
    return LabelledStep(rng.normal(size=(5, 13)), rng.normal(size=(7, 3)), action, knot,
                        candidates=(CandidateRecord(action, 0, 0.5, "done", "unknot", 1, ""),
                                    CandidateRecord("demo9-seg02", 1, 0.7, "done", "overhand", 3, "", VERDICT)),
                        labeler="oracle")


def test_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    fail = FailureRecord(rng.normal(size=(5, 13)), rng.normal(size=(6, 3)), "overhand", execution_id=3)
    loose = FailureRecord(rng.normal(size=(5, 13)), rng.normal(size=(6, 3)), "overhand")
    runs = (LabelledRun(3, "overhand", 11, (_step(rng, "demo0-seg00", False), _step(rng, "demo0-seg01", True)),
                        (fail,)),
            LabelledRun(4, "overhand", None, (_step(rng, "demo1-seg00", False),), status="failed"))
    path = write_labels(LabelSet(runs, (loose,), "overhand"), tmp_path / "labels.h5")
    with h5py.File(path) as h5:
        assert set(h5) == {"3-00", "3-01", "4-00", "f0", "f1"}
        assert h5["3-01"]["pred"].asstr()[()] == "3-00"
        assert h5["3-01"]["knot"][()] == 1
        assert h5.attrs["n_steps"] == 3 and h5.attrs["n_failures"] == 2
    back = read_labels(path)
    assert [r.execution_id for r in back.runs] == [3, 4]
    assert back.runs[0].reached_goal and not back.runs[1].reached_goal
    assert back.runs[1].seed is None and back.runs[0].seed == 11
    np.testing.assert_array_equal(back.runs[0].steps[1].cloud_n3, runs[0].steps[1].cloud_n3)
    np.testing.assert_array_equal(back.runs[0].steps[0].state_l13, runs[0].steps[0].state_l13)
    assert back.runs[0].steps[0].candidates == runs[0].steps[0].candidates
    assert len(back.runs[0].failure_states) == 1 and len(back.failures) == 1
    np.testing.assert_array_equal(back.failures[0].cloud_n3, loose.cloud_n3)
    assert back.subset([1]).n_steps == 1
    assert back.runs[0].steps[0].candidates[1].pull_verdict == VERDICT


def test_files_written_before_the_pull_test_read_with_no_verdict(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    run = LabelledRun(0, "overhand", 1, (_step(rng, "demo0-seg00", True),))
    path = write_labels(LabelSet((run,), (), "overhand"), tmp_path / "labels.h5")
    with h5py.File(path, "a") as h5:
        del h5["0-00"]["candidates"]["pull_verdict"]
    assert [c.pull_verdict for c in read_labels(path).runs[0].steps[0].candidates] == ["", ""]


def test_an_unsure_step_round_trips_and_older_files_read_as_sure(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    sure, unsure = _step(rng, "demo0-seg00", False), _step(rng, "demo0-seg01", True)
    unsure = LabelledStep(unsure.state_l13, unsure.cloud_n3, unsure.action, True, unsure.candidates, unsure=True)
    path = write_labels(LabelSet((LabelledRun(0, "overhand", 1, (sure, unsure)),), (), "overhand"),
                        tmp_path / "labels.h5")
    assert [s.unsure for s in read_labels(path).runs[0].steps] == [False, True]
    with h5py.File(path, "a") as h5:
        del h5["0-01"].attrs["unsure"]
    assert [s.unsure for s in read_labels(path).runs[0].steps] == [False, False]


def test_review_states_round_trip_and_older_files_read_as_unreviewed(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    steps = [_step(rng, f"demo0-seg0{k}", k == 2) for k in range(3)]
    reviewed = [LabelledStep(s.state_l13, s.cloud_n3, s.action, s.knot_after, s.candidates, review=review)
                for s, review in zip(steps, ("accepted", "rejected", ""), strict=True)]
    path = write_labels(LabelSet((LabelledRun(0, "overhand", 1, tuple(reviewed)),), (), "overhand"),
                        tmp_path / "labels.h5")
    assert [s.review for s in read_labels(path).runs[0].steps] == ["accepted", "rejected", ""]
    with h5py.File(path, "a") as h5:
        for name in ("0-00", "0-01"):
            del h5[name].attrs["review"]
    assert [s.review for s in read_labels(path).runs[0].steps] == ["", "", ""]
