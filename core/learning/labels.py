"""Labelled executions independent of the database, and the labels HDF5 file (one writer for all).

Index letters: n = cloud point, l = rope link (capsule), c = candidate.

The file layout is the app's export layout (``FORMAT_VERSION`` 1), so files written by
``knotlab label --auto`` and by ``knotlab export labels`` are interchangeable::

    /                      attrs: format="knotlab-labels", format_version, created (ISO 8601 UTC),
                                  task_filter ("" = all tasks), n_executions, n_steps, n_failures
    /{execution}-{step:02d}   one group per committed step, in (execution, step) order
        cloud_xyz   (n, 3)  observed cloud of the state                         [original]
        action      str     committed segment name                              [original]
        knot        int     1 if executing the action tied the knot, else 0     [original]
        pred        str     group name of the previous step, "" for the first   [original]
        rope_state  (l, 13) the simulator state the cloud was observed from
        candidates/ segment (str), rank, registration_cost, sim_status (str), knot_type (str,
                    "" = unknown), n_crossings (-1 = unknown), failure_cause (str), pull_verdict
                    (str: JSON of core.sim.pull.PullVerdict.to_dict(), "" = not pulled; absent in
                    files written before the pull test: read as "")
        attrs: execution_id, step, task, seed (-1 = none), labeler, committed_at, source,
               execution_status, library, unsure (0/1; absent before the mark: 0), review (a second
               labeller's verdict: "accepted", "rejected", "" = unreviewed; absent in older files: "")
    /f{k}                  failure states, k = 0, 1, ... in the order given to the writer
        cloud_xyz (n, 3), rope_state (l, 13)
        attrs: failure_id, task, execution_id (-1 = none), step (-1 = none), labeler, created_at

Strings are variable-length UTF-8 (read them with ``dataset.asstr()[()]``). The file is written next
to its destination and renamed into place, so a crash never leaves a half-written file.

States are kept as the (l, 13) arrays of ``RopeState.to_array()`` (lossless, and independent of the
rope parameters); ``LabelledStep.rope_state(link_length=...)`` rebuilds the ``RopeState``.
"""

from __future__ import annotations

import datetime as dt
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import h5py
import numpy as np

from core.demos.library import HDF5_LIBVER
from core.sim.pull import PullVerdict
from core.sim.state import STATE_COLUMNS, RopeState

FORMAT = "knotlab-labels"
FORMAT_VERSION = 1
LabelSource = Literal["oracle", "human"]

_STR = h5py.string_dtype(encoding="utf-8")


def _check_cloud(cloud: np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(cloud, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{what}: cloud_n3 must have shape (n, 3), got {arr.shape}")
    return arr


def _check_state(state: np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(state, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != STATE_COLUMNS:
        raise ValueError(f"{what}: state_l13 must have shape (l, {STATE_COLUMNS}), got {arr.shape}")
    return arr


def pull_verdict_json(verdict: PullVerdict | None) -> str:
    """A candidate's ``pull_verdict``: its outcome's ``pulled`` as JSON, "" when it was not pulled."""
    return "" if verdict is None else json.dumps(verdict.to_dict(), sort_keys=True)


@dataclass(frozen=True)
class CandidateRecord:
    """One candidate the labeler was shown (or the oracle simulated) at a state."""

    segment: str
    rank: int  # 0 = lowest registration cost
    registration_cost: float
    sim_status: str = "done"  # the app's CandidateStatus values: pending, running, done, error
    knot_type: str = ""  # "" = unknown
    n_crossings: int = -1  # -1 = unknown
    failure_cause: str = ""
    pull_verdict: str = ""  # pull_verdict_json of the outcome's pull test; "" = not pulled (or unknown)


@dataclass(frozen=True, eq=False)
class LabelledStep:
    """An expert's choice: at the rope ``state_l13`` (observed as ``cloud_n3`` (n, 3)) the expert
    committed segment ``action``; ``knot_after`` says whether that tied the goal knot. ``unsure``:
    the expert executed it without claiming it is the best action (training sets no margins there).
    ``review``: the step's review state when exported ("accepted", "rejected", "" = unreviewed)."""

    state_l13: np.ndarray
    cloud_n3: np.ndarray
    action: str
    knot_after: bool
    candidates: tuple[CandidateRecord, ...] = ()
    labeler: str = ""
    committed_at: str = ""
    index: int | None = None  # step index within the execution (None: its position in the run)
    unsure: bool = False
    review: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "state_l13", _check_state(self.state_l13, "LabelledStep"))
        object.__setattr__(self, "cloud_n3", _check_cloud(self.cloud_n3, "LabelledStep"))
        object.__setattr__(self, "knot_after", bool(self.knot_after))
        object.__setattr__(self, "candidates", tuple(self.candidates))
        if not self.action:
            raise ValueError("LabelledStep.action must be a segment name")

    def rope_state(self, *, link_length: float) -> RopeState:
        return RopeState.from_array(self.state_l13, link_length=link_length)


@dataclass(frozen=True, eq=False)
class FailureRecord:
    """A state the expert (or oracle) judged a dead end."""

    state_l13: np.ndarray
    cloud_n3: np.ndarray
    task: str
    execution_id: int | None = None
    step: int | None = None
    failure_id: int = -1
    labeler: str = ""
    created_at: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "state_l13", _check_state(self.state_l13, "FailureRecord"))
        object.__setattr__(self, "cloud_n3", _check_cloud(self.cloud_n3, "FailureRecord"))

    def rope_state(self, *, link_length: float) -> RopeState:
        return RopeState.from_array(self.state_l13, link_length=link_length)


@dataclass(frozen=True, eq=False)
class LabelledRun:
    """One labelled execution: its committed steps in order, and the failure states met on the way.

    ``status`` uses the app's ExecutionStatus values (complete = ended in the knot). ``reached_goal``:
    the last step tied the knot.
    """

    execution_id: int
    task: str
    seed: int | None
    steps: tuple[LabelledStep, ...]
    failure_states: tuple[FailureRecord, ...] = ()
    source: LabelSource = "oracle"
    status: str = "complete"
    library: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "steps", tuple(self.steps))
        object.__setattr__(self, "failure_states", tuple(self.failure_states))

    @property
    def reached_goal(self) -> bool:
        return bool(self.steps) and self.steps[-1].knot_after


@dataclass(frozen=True, eq=False)
class LabelSet:
    """What a labels file holds: runs (with their failure states) and failures tied to no run."""

    runs: tuple[LabelledRun, ...]
    failures: tuple[FailureRecord, ...] = ()
    task_filter: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "runs", tuple(self.runs))
        object.__setattr__(self, "failures", tuple(self.failures))

    @property
    def all_failures(self) -> list[FailureRecord]:
        return [f for r in self.runs for f in r.failure_states] + list(self.failures)

    @property
    def n_steps(self) -> int:
        return sum(len(r.steps) for r in self.runs)

    def for_task(self, task: str) -> LabelSet:
        return LabelSet(tuple(r for r in self.runs if r.task == task),
                        tuple(f for f in self.failures if f.task == task), task)

    def subset(self, indices: Sequence[int]) -> LabelSet:
        """The runs at ``indices`` (with their failures); unattached failures are kept."""
        return LabelSet(tuple(self.runs[i] for i in indices), self.failures, self.task_filter)


def step_group_name(execution_id: int, step_index: int) -> str:
    return f"{execution_id}-{step_index:02d}"


def _write_candidates(group: h5py.Group, candidates: Sequence[CandidateRecord]) -> None:
    sub = group.create_group("candidates")
    sub.create_dataset("segment", data=np.array([c.segment for c in candidates], dtype=object), dtype=_STR)
    sub.create_dataset("rank", data=np.array([c.rank for c in candidates], dtype=np.int64))
    sub.create_dataset("registration_cost", data=np.array([c.registration_cost for c in candidates], dtype=np.float64))
    sub.create_dataset("sim_status", data=np.array([c.sim_status for c in candidates], dtype=object), dtype=_STR)
    sub.create_dataset("knot_type", data=np.array([c.knot_type for c in candidates], dtype=object), dtype=_STR)
    sub.create_dataset("n_crossings", data=np.array([c.n_crossings for c in candidates], dtype=np.int64))
    sub.create_dataset("failure_cause", data=np.array([c.failure_cause for c in candidates], dtype=object), dtype=_STR)
    sub.create_dataset("pull_verdict", data=np.array([c.pull_verdict for c in candidates], dtype=object), dtype=_STR)


def write_labels(label_set: LabelSet, path: str | os.PathLike[str], *,
                 attrs: Mapping[str, str | int] | None = None) -> Path:
    """Write ``label_set`` to ``path`` (replaced atomically); returns the path. ``attrs``: extra file
    attributes saying how the labels were made (read back with ``read_label_attrs``)."""
    out_path = Path(path)
    tmp_path = out_path.with_name(f".{out_path.name}.{os.getpid()}.tmp")
    failures = label_set.all_failures
    try:
        with h5py.File(tmp_path, "w", libver=HDF5_LIBVER) as h5:
            h5.attrs["format"] = FORMAT
            h5.attrs["format_version"] = FORMAT_VERSION
            h5.attrs["created"] = dt.datetime.now(dt.UTC).isoformat()
            h5.attrs["task_filter"] = label_set.task_filter
            for key, value in (attrs or {}).items():
                h5.attrs[key] = value
            for run in label_set.runs:
                pred = ""
                for position, step in enumerate(run.steps):
                    index = position if step.index is None else step.index
                    name = step_group_name(run.execution_id, index)
                    group = h5.create_group(name)
                    group.create_dataset("cloud_xyz", data=step.cloud_n3)
                    group["action"] = step.action
                    group["knot"] = int(step.knot_after)
                    group["pred"] = pred
                    group.create_dataset("rope_state", data=step.state_l13)
                    _write_candidates(group, step.candidates)
                    group.attrs["execution_id"] = run.execution_id
                    group.attrs["step"] = index
                    group.attrs["task"] = run.task
                    group.attrs["seed"] = -1 if run.seed is None else run.seed
                    group.attrs["labeler"] = step.labeler
                    group.attrs["committed_at"] = step.committed_at
                    group.attrs["source"] = run.source
                    group.attrs["execution_status"] = run.status
                    group.attrs["library"] = run.library
                    group.attrs["unsure"] = int(step.unsure)
                    group.attrs["review"] = step.review
                    pred = name
            for k, failure in enumerate(failures):
                group = h5.create_group(f"f{k}")
                group.create_dataset("cloud_xyz", data=failure.cloud_n3)
                group.create_dataset("rope_state", data=failure.state_l13)
                group.attrs["failure_id"] = failure.failure_id
                group.attrs["task"] = failure.task
                group.attrs["execution_id"] = -1 if failure.execution_id is None else failure.execution_id
                group.attrs["step"] = -1 if failure.step is None else failure.step
                group.attrs["labeler"] = failure.labeler
                group.attrs["created_at"] = failure.created_at
            h5.attrs["n_executions"] = sum(1 for r in label_set.runs if r.steps)
            h5.attrs["n_steps"] = label_set.n_steps
            h5.attrs["n_failures"] = len(failures)
        os.replace(tmp_path, out_path)
    finally:
        tmp_path.unlink(missing_ok=True)
    return out_path


def read_label_attrs(path: str | os.PathLike[str]) -> dict[str, str | int]:
    """The file attributes of a labels file (format, counts and what ``write_labels`` was given)."""
    with h5py.File(path, "r") as h5:
        return {k: v.item() if isinstance(v, np.generic) else str(v) for k, v in h5.attrs.items()}


def _str(node: h5py.Dataset) -> str:
    return str(node.asstr()[()])


def _read_candidates(group: h5py.Group) -> tuple[CandidateRecord, ...]:
    if "candidates" not in group:
        return ()
    c = group["candidates"]
    segments = list(c["segment"].asstr()[()])
    verdicts = list(c["pull_verdict"].asstr()[()]) if "pull_verdict" in c else [""] * len(segments)
    return tuple(
        CandidateRecord(segment=str(segments[i]), rank=int(c["rank"][i]),
                        registration_cost=float(c["registration_cost"][i]),
                        sim_status=str(c["sim_status"].asstr()[i]), knot_type=str(c["knot_type"].asstr()[i]),
                        n_crossings=int(c["n_crossings"][i]), failure_cause=str(c["failure_cause"].asstr()[i]),
                        pull_verdict=str(verdicts[i]))
        for i in range(len(segments))
    )


def read_labels(path: str | os.PathLike[str]) -> LabelSet:
    """Read a labels file (ours or the app's export). Failures tied to an execution in the file are
    attached to that run; the others are returned in ``LabelSet.failures``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no labels file at {path}")
    with h5py.File(path, "r") as h5:
        if h5.attrs.get("format") != FORMAT:
            raise ValueError(f"{path}: not a {FORMAT} file (format = {h5.attrs.get('format')!r})")
        version = int(h5.attrs.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise ValueError(f"{path}: labels format version {version}, this knotlab reads {FORMAT_VERSION}")
        steps_by_run: dict[int, list[tuple[int, LabelledStep]]] = {}
        run_attrs: dict[int, dict[str, object]] = {}
        failures: list[tuple[int, FailureRecord]] = []
        for name, group in h5.items():
            if name.startswith("f") and name[1:].isdigit():
                a = group.attrs
                execution_id = int(a["execution_id"])
                step = int(a["step"])
                failures.append((int(name[1:]), FailureRecord(
                    state_l13=group["rope_state"][()], cloud_n3=group["cloud_xyz"][()], task=str(a["task"]),
                    execution_id=None if execution_id < 0 else execution_id, step=None if step < 0 else step,
                    failure_id=int(a["failure_id"]), labeler=str(a["labeler"]), created_at=str(a["created_at"]))))
                continue
            a = group.attrs
            execution_id = int(a["execution_id"])
            step_obj = LabelledStep(
                state_l13=group["rope_state"][()], cloud_n3=group["cloud_xyz"][()], action=_str(group["action"]),
                knot_after=bool(int(group["knot"][()])), candidates=_read_candidates(group),
                labeler=str(a["labeler"]), committed_at=str(a["committed_at"]), index=int(a["step"]),
                unsure=bool(int(a.get("unsure", 0))),  # files before the unsure mark: every step sure
                review=str(a.get("review", "")))  # files before reviews: unreviewed
            steps_by_run.setdefault(execution_id, []).append((int(a["step"]), step_obj))
            run_attrs[execution_id] = {k: a[k] for k in ("task", "seed", "source", "execution_status", "library")}
        task_filter = str(h5.attrs.get("task_filter", ""))
    failures.sort(key=lambda kf: kf[0])
    attached: dict[int, list[FailureRecord]] = {}
    loose: list[FailureRecord] = []
    for _, f in failures:
        if f.execution_id is not None and f.execution_id in steps_by_run:
            attached.setdefault(f.execution_id, []).append(f)
        else:
            loose.append(f)
    runs = []
    for execution_id in sorted(steps_by_run):
        a = run_attrs[execution_id]
        seed = int(a["seed"])  # type: ignore[call-overload]
        source = str(a["source"])
        runs.append(LabelledRun(
            execution_id=execution_id, task=str(a["task"]), seed=None if seed < 0 else seed,
            steps=tuple(s for _, s in sorted(steps_by_run[execution_id], key=lambda kv: kv[0])),
            failure_states=tuple(attached.get(execution_id, ())),
            source="human" if source == "human" else "oracle", status=str(a["execution_status"]),
            library=str(a["library"])))
    return LabelSet(tuple(runs), tuple(loose), task_filter)


def merge_label_sets(sets: Sequence[LabelSet]) -> LabelSet:
    """Concatenate label sets, renumbering executions 0, 1, ... so that group names stay unique."""
    runs: list[LabelledRun] = []
    loose: list[FailureRecord] = []
    for ls in sets:
        for r in ls.runs:
            new_id = len(runs)
            fs = tuple(_with_execution(f, new_id) for f in r.failure_states)
            runs.append(LabelledRun(new_id, r.task, r.seed, r.steps, fs, r.source, r.status, r.library))
        loose.extend(ls.failures)
    return LabelSet(tuple(runs), tuple(loose), "")


def _with_execution(f: FailureRecord, execution_id: int) -> FailureRecord:
    return FailureRecord(f.state_l13, f.cloud_n3, f.task, execution_id, f.step, f.failure_id, f.labeler, f.created_at)


__all__ = ["FORMAT", "FORMAT_VERSION", "CandidateRecord", "FailureRecord", "LabelSet", "LabelSource",
           "LabelledRun", "LabelledStep", "merge_label_sets", "pull_verdict_json", "read_label_attrs", "read_labels",
           "step_group_name",
           "write_labels"]
