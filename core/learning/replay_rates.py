"""How often each library action does its step when transferred onto perturbed copies of its own start.

Index letters: a = action (library segment), c = perturbed copy.

For segment a and copy c (generator ``np.random.default_rng([seed, a, c])``), the segment's recorded
start is perturbed by the benchmark protocol (``core.benchmark.tasks.perturb``, keeping its crossing
count, as the library's recoveries are drawn, and the teacher's check of the step before: a copy
whose push undid the wrap is no start of the thread; on the figure-eight library 76% of thread
copies that kept their count had lost the wrap) and the segment is transferred onto it
(``core.benchmark.mdp.Transition``, the task's episode settings). The replay *succeeds* when it ends
without failure and the rope meets the condition the teacher's step is meant to reach
(``KnotScript.check``: for the last step, the goal knot). ``rate[a]`` = successes / replays; copies
for which no perturbation was found are not replays. The feature uses the rate centred on the mean of
the segments of the same step (``ReplayRates.centred_for``).

The rates are a property of the library, not of any label or benchmark state: the ``bias_cost_replay``
feature set gives them to MMQE as one shared column, so that one weight learnt from all labels says how
much a reliable action is worth, where the action biases each learn from the few labels of one action
(issue 22; docs/design.md §7). Shipped per task as ``core/data/<task>_replay_rates.json``, made by
``knotlab library replay-rates``.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from core.demos.library import DemoLibrary
from core.parallel.executor import Executor

if TYPE_CHECKING:
    from core.benchmark.mdp import Transition
    from core.sim.state import RopeState

FORMAT = "knotlab-replay-rates"


class ReplayRatesUnavailable(ValueError):
    """No replay rates for this library: none shipped for its task, or measured on another library."""


def library_fingerprint(library: DemoLibrary) -> str:
    """A hash of every segment's name, start cloud and trajectory: which library the rates belong to
    (libraries of one task share segment names)."""
    digest = hashlib.sha256()
    for seg in library.segments:
        digest.update(seg.name.encode())
        for arr in (seg.cloud_n3, seg.trajectory.l.hmat_t44, seg.trajectory.r.hmat_t44):
            digest.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    return digest.hexdigest()


@dataclass(frozen=True)
class ReplayRates:
    """Per segment name, (successes, replays); and how they were made."""

    task: str
    counts: dict[str, tuple[int, int]]
    copies: int
    seed: int
    library_fingerprint: str
    provenance: dict[str, Any]

    def rates_for(self, library: DemoLibrary) -> np.ndarray:
        """rate_a (A,) in the library's action order; ``ReplayRatesUnavailable`` for another library."""
        if library_fingerprint(library) != self.library_fingerprint:
            raise ReplayRatesUnavailable(f"these replay rates of task {self.task!r} were measured on another library")
        return np.array([self.counts[n][0] / self.counts[n][1] if self.counts[n][1] else 0.0
                         for n in library.names])

    def centred_for(self, library: DemoLibrary) -> np.ndarray:
        """``rates_for`` minus the mean rate of the library's segments of the same step (A,): how much
        more reliable an action is than the others that do its step. Uncentred, the feature would mostly
        say which step is easy to replay (the figure-eight's loop steps far more often than its tighten)."""
        rate_a = self.rates_for(library)
        step_a = np.array([seg.step for seg in library.segments])
        return rate_a - np.array([rate_a[step_a == step].mean() for step in step_a])

    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "task": self.task, "copies": self.copies, "seed": self.seed,
                "library_fingerprint": self.library_fingerprint, "provenance": self.provenance,
                "counts": {n: list(c) for n, c in self.counts.items()}}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ReplayRates:
        if d.get("format") != FORMAT:
            raise ValueError(f"not a replay-rates file (format {d.get('format')!r}, expected {FORMAT!r})")
        return cls(d["task"], {n: (int(c[0]), int(c[1])) for n, c in d["counts"].items()}, int(d["copies"]),
                   int(d["seed"]), str(d["library_fingerprint"]), dict(d.get("provenance", {})))


def write_replay_rates(rates: ReplayRates, path: str | Path) -> None:
    Path(path).write_text(json.dumps(rates.to_dict(), indent=1) + "\n")


def read_replay_rates(path: str | Path) -> ReplayRates:
    return ReplayRates.from_dict(json.loads(Path(path).read_text()))


def shipped_replay_rates(task: str) -> ReplayRates:
    from core.datasets import data_path

    try:
        path = data_path(f"{task}_replay_rates.json")
    except FileNotFoundError:
        raise ReplayRatesUnavailable(f"no replay rates are shipped for the {task} library") from None
    return read_replay_rates(path)


@functools.lru_cache(maxsize=2)
def _library(path: str) -> DemoLibrary:
    from core.demos.library import read_library

    return read_library(path)


ReplayJob = tuple[str, str, int, int, int] | tuple[str, str, int, int, int, int]


def replay_start(job: ReplayJob, transition: Transition, *, keep_step_before: bool = True) -> RopeState | None:
    """The perturbed copy that ``replay_once`` transfers onto, settled in ``transition``'s world; None:
    none found. ``keep_step_before=False``: the copy as drawn before it had to pass the teacher's check
    of the step before (only its crossing count kept; ``benchmarks/step_copies.py``)."""
    from core.benchmark.tasks import perturb
    from core.sim.state import RopeState
    from core.teacher import get_script

    task, library_path, a, c, seed, *start = job
    step = _library(library_path).segments[a].step
    recorded_seg = _library(library_path).segments[start[0] if start else a]
    script = get_script(task)
    still_a_start = (lambda nodes: script.check(step - 1, nodes)) if step > 0 and keep_step_before else None
    recorded = RopeState.from_array(recorded_seg.rope_state_l13, link_length=transition.params.rope.link_length)
    try:
        return perturb(recorded, np.random.default_rng([seed, a, c]), transition.world(), keep_crossings=True,
                       accept=still_a_start)
    except ValueError:
        return None


def replay_once(job: ReplayJob) -> bool | None:
    """(task, library path, action a, copy c, seed[, start b]) -> did the replay succeed; None: no
    perturbation. b (default a): the segment whose recorded start is perturbed, e.g. another
    demonstration's of the same step (``benchmarks/cross_start_rates.py``)."""
    from core.benchmark.evaluate import EpisodeConfig
    from core.benchmark.mdp import Transition
    from core.teacher import get_script

    task, library_path, a = job[:3]
    seg = _library(library_path).segments[a]
    with Transition(EpisodeConfig.for_task(task).mdp) as transition:
        state = replay_start(job, transition)
        if state is None:
            return None
        out = transition(state, seg)
    return out.failure is None and get_script(task).check(seg.step, out.next_state.nodes())


def measure_replay_rates(task: str, library_path: str | Path, *, copies: int, executor: Executor, seed: int = 0,
                         progress: Callable[[int, int], None] | None = None) -> ReplayRates:
    """``copies`` replays of every segment of the library file, on ``executor``."""
    from core.provenance import code_digest, cpu_level, git_revision, sha256_file

    if copies < 1:
        raise ValueError(f"copies must be >= 1, got {copies}")
    library = _library(str(library_path))
    jobs = [(task, str(library_path), a, c, seed) for a in range(len(library)) for c in range(copies)]
    results: list[bool | None] = [None] * len(jobs)
    for done, (i, ok) in enumerate(executor.map(replay_once, jobs), start=1):
        results[i] = ok
        if progress:
            progress(done, len(jobs))
    counts = {}
    for a, name in enumerate(library.names):
        mine = results[a * copies:(a + 1) * copies]
        counts[name] = (sum(r is True for r in mine), sum(r is not None for r in mine))
    provenance = {"library_sha256": sha256_file(library_path), "code_sha256": code_digest(), "cpu": cpu_level(),
                  "git_revision": git_revision()}
    return ReplayRates(task, counts, copies, seed, library_fingerprint(library), provenance)


__all__ = ["ReplayJob", "ReplayRates", "ReplayRatesUnavailable",
           "replay_start", "library_fingerprint", "measure_replay_rates",
           "read_replay_rates", "replay_once", "shipped_replay_rates", "write_replay_rates"]
