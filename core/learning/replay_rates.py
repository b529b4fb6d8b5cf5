"""How often each library action does its step when transferred onto perturbed copies of a start of its step.

Index letters: a = action (library segment), b = the segment whose start is perturbed, c = perturbed copy.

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

Two kinds of start (``starts``): ``"own"``, b = a; ``"others"``, *cross-start* rates, b drawn per copy
from the demonstration segments of a's step that belong to other demonstrations (``other_starts``), as a
benchmark start is nobody's own start. On the figure-eight library the loops' cross-start rate
correlates with how often they did their step as first actions in 600 benchmark episodes (r = 0.54),
their own-start rate does not (r = -0.28; docs/results/learning.md, "Cross-start rates").

The rates are a property of the library, not of any label or benchmark state: the ``bias_cost_replay``
and ``bias_cost_cross_start`` feature sets give them to MMQE as one shared column, so that one weight
learnt from all labels says how much a reliable action is worth, where the action biases each learn from
the few labels of one action (issue 22; docs/design.md §7). Shipped per task as
``core/data/<task>_replay_rates.json`` (own) and ``core/data/<task>_cross_start_rates.json`` (others),
made by ``knotlab library replay-rates [--starts others]``.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from core.demos.library import DemoLibrary
from core.parallel.executor import Executor

if TYPE_CHECKING:
    from core.benchmark.mdp import Transition
    from core.sim.state import RopeState

FORMAT = "knotlab-replay-rates"
Starts = Literal["own", "others"]
SHIPPED_FILE: dict[str, str] = {"own": "{task}_replay_rates.json", "others": "{task}_cross_start_rates.json"}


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
    starts: Starts = "own"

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
        return {"format": FORMAT, "task": self.task, "starts": self.starts, "copies": self.copies, "seed": self.seed,
                "library_fingerprint": self.library_fingerprint, "provenance": self.provenance,
                "counts": {n: list(c) for n, c in self.counts.items()}}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ReplayRates:
        if d.get("format") != FORMAT:
            raise ValueError(f"not a replay-rates file (format {d.get('format')!r}, expected {FORMAT!r})")
        starts = d.get("starts", "own")  # files from before cross-start rates are own-start rates
        if starts not in SHIPPED_FILE:
            raise ValueError(f"unknown starts {starts!r} in a replay-rates file; known: {sorted(SHIPPED_FILE)}")
        return cls(d["task"], {n: (int(c[0]), int(c[1])) for n, c in d["counts"].items()}, int(d["copies"]),
                   int(d["seed"]), str(d["library_fingerprint"]), dict(d.get("provenance", {})), starts)


def write_replay_rates(rates: ReplayRates, path: str | Path) -> None:
    Path(path).write_text(json.dumps(rates.to_dict(), indent=1) + "\n")


def read_replay_rates(path: str | Path) -> ReplayRates:
    return ReplayRates.from_dict(json.loads(Path(path).read_text()))


def shipped_replay_rates(task: str, starts: Starts = "own") -> ReplayRates:
    from core.datasets import data_path

    try:
        path = data_path(SHIPPED_FILE[starts].format(task=task))
    except FileNotFoundError:
        kind = "replay" if starts == "own" else "cross-start"
        raise ReplayRatesUnavailable(f"no {kind} rates are shipped for the {task} library") from None
    rates = read_replay_rates(path)
    if rates.starts != starts:
        raise ReplayRatesUnavailable(f"{path.name} holds {rates.starts}-start rates, not {starts}")
    return rates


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


def other_starts(library: DemoLibrary, a: int) -> list[int]:
    """The segments whose starts a cross-start replay of a perturbs: the demonstration segments of a's step
    from other demonstrations."""
    seg = library.segments[a]
    return [b for b, other in enumerate(library.segments)
            if other.step == seg.step and other.kind == "demo" and other.demo != seg.demo]


def replay_jobs(task: str, library_path: str, *, copies: int, seed: int = 0, starts: Starts = "own",
                actions: list[int] | None = None) -> list[ReplayJob]:
    """``copies`` jobs per action (default: every segment), in action-major order. Cross-start: copy c's
    start b is drawn by ``np.random.default_rng([seed, a, c])``; an action without other starts gets no
    job and no rate."""
    library = _library(library_path)
    jobs: list[ReplayJob] = []
    for a in range(len(library)) if actions is None else actions:
        if starts == "own":
            jobs.extend((task, library_path, a, c, seed) for c in range(copies))
            continue
        others = other_starts(library, a)
        for c in range(copies if others else 0):
            b = others[int(np.random.default_rng([seed, a, c]).integers(len(others)))]
            jobs.append((task, library_path, a, c, seed, b))
    return jobs


def run_replays(jobs: list[ReplayJob], executor: Executor,
                progress: Callable[[int, int], None] | None = None) -> dict[int, tuple[int, int]]:
    """Per action a, (successes, replays) of ``jobs`` run on ``executor``."""
    results: list[bool | None] = [None] * len(jobs)
    for done, (i, ok) in enumerate(executor.map(replay_once, jobs), start=1):
        results[i] = ok
        if progress:
            progress(done, len(jobs))
    counts: dict[int, tuple[int, int]] = {}
    for job, ok in zip(jobs, results, strict=True):
        successes, replays = counts.get(job[2], (0, 0))
        counts[job[2]] = (successes + (ok is True), replays + (ok is not None))
    return counts


def measure_replay_rates(task: str, library_path: str | Path, *, copies: int, executor: Executor, seed: int = 0,
                         starts: Starts = "own", progress: Callable[[int, int], None] | None = None) -> ReplayRates:
    """``copies`` replays of every segment of the library file, from ``starts``, on ``executor``."""
    from core.provenance import code_digest, cpu_level, git_revision, sha256_file

    if copies < 1:
        raise ValueError(f"copies must be >= 1, got {copies}")
    if starts not in SHIPPED_FILE:
        raise ValueError(f"unknown starts {starts!r}; known: {sorted(SHIPPED_FILE)}")
    library = _library(str(library_path))
    by_action = run_replays(replay_jobs(task, str(library_path), copies=copies, seed=seed, starts=starts),
                            executor, progress)
    counts = {name: by_action.get(a, (0, 0)) for a, name in enumerate(library.names)}
    provenance = {"library_sha256": sha256_file(library_path), "code_sha256": code_digest(), "cpu": cpu_level(),
                  "git_revision": git_revision()}
    return ReplayRates(task, counts, copies, seed, library_fingerprint(library), provenance, starts)


__all__ = ["ReplayJob", "ReplayRates", "ReplayRatesUnavailable", "Starts",
           "library_fingerprint", "measure_replay_rates", "other_starts", "read_replay_rates", "replay_jobs",
           "replay_once", "replay_start", "run_replays", "shipped_replay_rates", "write_replay_rates"]
