"""HDF5 label export: the original layout plus the richer fields, read back with h5py."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload, sessionmaker

from db.export import FORMAT_VERSION, export_labels
from db.models import Execution, FailureState, Step
from tests.db.sample_data import PULL_VERDICT, populate


def test_export_all_tasks(session_factory: sessionmaker[Session], tmp_path: Path) -> None:
    out = tmp_path / "labels.h5"
    with session_factory() as session:
        ids = populate(session)
        summary = export_labels(session, out)
        query = select(Execution).options(
            selectinload(Execution.steps).selectinload(Step.candidates), selectinload(Execution.labeler)
        )
        executions = {e.id: e for e in session.scalars(query)}
        failures = list(session.scalars(select(FailureState).order_by(FailureState.id)))
    e1, e2, e3 = ids.executions
    assert (summary.n_executions, summary.n_steps, summary.n_failures) == (3, 3 + 2 + 4, 2)
    assert not list(tmp_path.glob(".*.tmp"))
    with h5py.File(out, "r") as h5:
        assert h5.attrs["format"] == "knotlab-labels"
        assert h5.attrs["format_version"] == FORMAT_VERSION
        assert h5.attrs["task_filter"] == ""
        assert h5.attrs["n_steps"] == 9
        assert h5.attrs["library_sha256"] == "0" * 64  # every sample execution used the one library
        expected_groups = (
            {f"{e1}-{k:02d}" for k in range(3)}
            | {f"{e2}-{k:02d}" for k in range(2)}
            | {f"{e3}-{k:02d}" for k in range(4)}
            | {"f0", "f1"}
        )
        assert set(h5.keys()) == expected_groups
        for execution_id in (e1, e2, e3):
            execution = executions[execution_id]
            for step in execution.steps:
                if step.action is None:
                    assert f"{execution_id}-{step.index:02d}" not in h5
                    continue
                group = h5[f"{execution_id}-{step.index:02d}"]
                np.testing.assert_array_equal(group["cloud_xyz"][()], step.cloud_xyz)
                np.testing.assert_array_equal(group["rope_state"][()], step.state)
                assert group["action"].asstr()[()] == step.action
                assert group["knot"][()] == int(bool(step.result_is_knot))
                assert group["pred"].asstr()[()] == ("" if step.index == 0 else f"{execution_id}-{step.index - 1:02d}")
                assert group.attrs["task"] == execution.task
                assert group.attrs["seed"] == execution.seed
                assert group.attrs["labeler"] == execution.labeler.name
                assert group.attrs["execution_status"] == execution.status.value
                assert group.attrs["library"] == "overhand-v1"
                candidates = group["candidates"]
                assert list(candidates["segment"].asstr()[()]) == [c.segment_name for c in step.candidates]
                np.testing.assert_array_equal(
                    candidates["registration_cost"][()], [c.registration_cost for c in step.candidates]
                )
                assert list(candidates["n_crossings"][()]) == [3, 3, -1, -1]
                assert list(candidates["failure_cause"].asstr()[()]) == ["", "misgrasp", "", ""]
                verdicts = list(candidates["pull_verdict"].asstr()[()])
                assert json.loads(verdicts[0]) == PULL_VERDICT and verdicts[1:] == ["", "", ""]
        assert h5[f"{e1}-02"]["knot"][()] == 1 and h5[f"{e1}-01"]["knot"][()] == 0
        assert h5[f"{e2}-01"]["knot"][()] == 0
        for k, failure in enumerate(failures):
            group = h5[f"f{k}"]
            np.testing.assert_array_equal(group["cloud_xyz"][()], failure.cloud_xyz)
            np.testing.assert_array_equal(group["rope_state"][()], failure.state)
            assert group.attrs["failure_id"] == failure.id
        assert h5["f0"].attrs["step"] == 2 and h5["f0"].attrs["execution_id"] == e2
        assert h5["f1"].attrs["step"] == -1 and h5["f1"].attrs["execution_id"] == -1


def test_export_task_filter_and_complete_only(session_factory: sessionmaker[Session], tmp_path: Path) -> None:
    with session_factory() as session:
        ids = populate(session)
        summary = export_labels(session, tmp_path / "o.h5", task="overhand", include_incomplete=False)
        empty = export_labels(session, tmp_path / "none.h5", task="no-such-task")
    e1 = ids.executions[0]
    assert (summary.n_executions, summary.n_steps, summary.n_failures) == (1, 3, 1)
    with h5py.File(tmp_path / "o.h5", "r") as h5:
        assert h5.attrs["task_filter"] == "overhand"
        assert set(h5.keys()) == {f"{e1}-00", f"{e1}-01", f"{e1}-02", "f0"}
        assert h5["f0"].attrs["task"] == "overhand"
    assert (empty.n_executions, empty.n_steps, empty.n_failures) == (0, 0, 0)
    with h5py.File(tmp_path / "none.h5", "r") as h5:
        assert list(h5.keys()) == [] and "library_sha256" not in h5.attrs  # no execution, no library
