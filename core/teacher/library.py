"""Deterministic generation of a task's demonstration library from a seed.

1. *Demonstrations*: attempt a = 0, 1, ... draws a start state (``core.teacher.starts``) and the
   teacher's parameters from ``np.random.default_rng(attempt_seed(seed, a))`` and runs the script;
   the first ``n_demos`` successful attempts (in attempt order) become ``demo{K}-seg{NN}``, one
   segment per step. With ``robust_copies`` > 0 an attempt is kept only if the script, with the
   attempt's parameters, also ties from at least ``robust_ties`` of ``robust_copies`` copies of its
   start moved by ``robust_sigma`` (``core.teacher.robustness``, key ``(attempt seed, ROBUST_KEY)``):
   a recipe that only ties from its exact start makes a demonstration that transfers poorly.
   A build that keeps only recipes tying from *all* their copies can be extended to more copies
   (``EarlierBuild``): its rejections stand, its kept recipes run only the further copies, and
   attempts go on after its last kept one. The result is the library a fresh build with the new spec
   gives on the same machine, for the cost of the new copies.
   Attempts run in parallel (on a ``core.parallel`` executor) in chunks; results
   are used in attempt order, never in completion order, so the library does not depend on the
   worker count or the executor.
2. *Recoveries* (tasks with ``n_recoveries > 0``): attempt r (generator ``recovery_seed(seed, r)``)
   picks a demonstration segment of a step that may fail, perturbs its start state by the benchmark
   protocol and transfers the segment onto it with ``core.benchmark.mdp.Transition`` (exact registration).
   If the transfer did not reach the condition the next step needs (``KnotScript.check``) but left
   the rope on the table, the teacher re-plans that step from the failed state and finishes the
   knot; if it ties it, every segment of that continuation becomes ``recovery{K}-seg{NN}`` (NN =
   the step). The first ``n_recoveries`` such recoveries are kept.
"""

from __future__ import annotations

import dataclasses
import datetime
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from core.benchmark.mdp import MDPParams, Transition
from core.benchmark.tasks import git_revision, perturb
from core.demos.library import DemoLibrary, Segment, segment_name
from core.parallel.executor import Executor, make_executor
from core.sim.params import DEFAULT_GRIPPER, GripperParams
from core.sim.state import RopeState
from core.teacher import get_script
from core.teacher.base import ScriptRun, StepRecord, params_dict, run_script
from core.teacher.robustness import ROBUST_SIGMA, copies_tied
from core.teacher.starts import DEFAULT_STARTS, StartParams, start_state

# 2: faster teacher motions (the overhand 3x, figure-eight free moves and pulls 3x); 3: the figure-eight
# teacher reads layout crossings and drags the wrap from the tail's side; 4: the figure-eight built on the
# per-link grip (branch f8-per-link-grip, which did not record its gripper); 5: the figure-eight's drags
# close both grippers together and grasp a curled end further in (``FigureEightParams``), and the spec
# records its gripper
GENERATOR_VERSION = 5


@dataclass(frozen=True)
class LibrarySpec:
    """How a task's library is built (recorded in the file's ``generator`` attribute)."""

    task: str
    n_demos: int
    n_recoveries: int = 0
    recovery_steps: tuple[int, ...] = (0, 1)  # steps whose transfers are tried for failures
    max_attempts: int = 400
    max_recovery_attempts: int = 300
    starts: StartParams = field(default_factory=lambda: DEFAULT_STARTS)
    robust_copies: int = 0  # 0: no robustness check
    robust_ties: int = 0
    robust_sigma: float = ROBUST_SIGMA
    gripper: GripperParams = DEFAULT_GRIPPER  # the teacher's and the copies' grip (``GRIPPERS_BY_NAME``)

    def __post_init__(self) -> None:
        if not 0 <= self.robust_ties <= self.robust_copies:
            raise ValueError(f"robust_ties must be within 0..robust_copies ({self.robust_copies}), "
                             f"got {self.robust_ties}")


# overhand: 45 demonstrations x 3 steps + 4 recoveries (2-3 segments each) ~ the paper's 148; figure-eight: 22 x 4 = 88.
LIBRARY_SPECS: dict[str, LibrarySpec] = {
    "overhand": LibrarySpec("overhand", n_demos=45, n_recoveries=4),
    "figure_eight": LibrarySpec("figure_eight", n_demos=22),
}


@dataclass(frozen=True)
class EarlierBuild:
    """What an earlier build of the same recipes that kept only those tying from all their ``copies``
    settled: attempts before ``attempts`` are decided. The ``kept`` ones (attempt seeds) tied from
    copies 0 .. copies - 1; every other one failed its own start or a copy, and so fails a build asking
    for more copies too. ``demo_failures`` are its counts over those attempts."""

    attempts: int
    kept: frozenset[int]
    copies: int
    demo_failures: dict[str, int]


def earlier_build(library: DemoLibrary, seed: int, spec: LibrarySpec) -> EarlierBuild:
    """``library``'s decided attempts, for a build of ``spec`` from ``seed`` with at least as many copies;
    ValueError if ``library`` was not built so that the new build can reuse it."""
    gen = library.generator
    old = gen.get("spec", {})
    copies = int(old.get("robust_copies", 0))
    if library.task != spec.task or library.seed != seed:
        raise ValueError(f"the earlier library is {library.task} seed {library.seed}, not {spec.task} seed {seed}")
    if gen.get("version") != GENERATOR_VERSION:
        raise ValueError(f"the earlier library is of generator {gen.get('version')}, this is {GENERATOR_VERSION}")
    if copies == 0:  # a plain build: its kept recipes tied their own start, and nothing more is known
        if spec.robust_copies:
            raise ValueError("the earlier library ran no robustness copies, so it can only be resumed "
                             "by a build without them")
    elif old.get("robust_ties") != copies:
        raise ValueError("the earlier library must have kept only recipes that tie from all their copies "
                         f"(it has robust_copies {copies}, robust_ties {old.get('robust_ties')})")
    elif spec.robust_ties != spec.robust_copies or spec.robust_copies < copies:
        raise ValueError(f"extending needs all of at least {copies} copies to tie "
                         f"(asked: {spec.robust_ties} of {spec.robust_copies})")
    if old.get("starts") != asdict(spec.starts) or (copies and old.get("robust_sigma") != spec.robust_sigma):
        raise ValueError("the earlier library drew its starts or copies differently")
    if library.gripper != spec.gripper:
        raise ValueError(f"the earlier library was built with gripper {library.gripper}, "
                         f"this build asks for {spec.gripper}")
    kept = {s.seed for s in library if s.kind == "demo"}
    decided = [a for a in range(int(gen["demo_attempts"])) if attempt_seed(seed, a) in kept]
    if len(decided) != len(kept):
        raise ValueError("the earlier library's demonstrations are not attempts of its seed")
    # a finished build's count includes its last chunk's undecided overshoot; a checkpoint's does not
    attempts = int(gen["checkpoint_attempts"]) if "checkpoint_attempts" in gen else max(decided) + 1
    return EarlierBuild(attempts=attempts, kept=frozenset(kept), copies=copies,
                        demo_failures=dict(gen.get("demo_failures", {})))


def attempt_seed(seed: int, attempt: int) -> int:
    return int(np.random.SeedSequence([seed, attempt]).generate_state(1)[0])


ROBUST_KEY = 17  # second element of the robustness copies' key (the benchmark's keys start with its --seed)


def recovery_seed(seed: int, attempt: int) -> int:
    return int(np.random.SeedSequence([seed, 1 << 20, attempt]).generate_state(1)[0])


# ----------------------------------------------------------------------------------------------
# One attempt (runs in a worker process)


def run_demo_attempt(task: str, demo_seed: int, *, starts: StartParams = DEFAULT_STARTS,
                     gripper: GripperParams = DEFAULT_GRIPPER, generator: int = GENERATOR_VERSION,
                     world: Any = None) -> tuple[ScriptRun, dict[str, Any]]:
    """Regenerate one demonstration attempt from its seed, as library generator ``generator`` made it
    with ``gripper`` (``world``, if given, must have that gripper): (run, teacher parameters)."""
    run, params, _ = _attempt(task, demo_seed, starts=starts, gripper=gripper, generator=generator, world=world)
    return run, params_dict(params)


def _attempt(task: str, demo_seed: int, *, starts: StartParams, gripper: GripperParams,
             generator: int = GENERATOR_VERSION, world: Any = None,
             robust: Robust = (0, 0, ROBUST_SIGMA, 0)) -> tuple[ScriptRun, Any, tuple[int, int] | None]:
    """(run, parameters, (copies tied, copies run) of the robustness check or None) of one attempt."""
    from core.sim.world import RopeWorld

    script = get_script(task)
    own = world is None
    w = RopeWorld(script.rope, gripper=gripper) if own else world
    try:
        rng = np.random.default_rng(demo_seed)
        start = start_state(script.rope, rng, w, params=starts)
        params = script.for_generator(script.sample_params(rng), generator)
        run = run_script(script, params, start, w)
        copies, need, sigma, first = robust
        if not (run.success and copies):
            return run, params, None
        return run, params, copies_tied(script, params, start, w, copies=copies, need=need,
                                        key=(demo_seed, ROBUST_KEY), sigma=sigma, first=first)
    finally:
        if own:
            w.close()


Robust = tuple[int, int, float, int]  # copies, ties needed, sigma, first copy to run
DemoResult = tuple[int, bool, str | None, list[StepRecord], dict[str, Any], tuple[int, int] | None]


def _demo_job(job: tuple[str, int, StartParams, GripperParams, Robust]) -> DemoResult:
    task, demo_seed, starts, gripper, robust = job
    run, params, ties = _attempt(task, demo_seed, starts=starts, gripper=gripper, robust=robust)
    return demo_seed, run.success, run.error, _light(run.records) if run.success else [], params_dict(params), ties


def _light(records: list[StepRecord]) -> list[StepRecord]:
    """Records without the execution recordings (not needed, costly to send between processes)."""
    return [dataclasses.replace(r, outcome=dataclasses.replace(r.outcome, execution=None)) for r in records]


def _pick(rec_seed: int, n_candidates: int) -> tuple[np.random.Generator, int]:
    """The recovery attempt's generator, after drawing which candidate segment it transfers."""
    rng = np.random.default_rng(rec_seed)
    return rng, int(rng.integers(n_candidates))


def _recovery_job(job: tuple[str, int, int, Segment, GripperParams]) -> tuple[int, str, list[StepRecord] | None, str]:
    """(seed, source segment, continuation records or None, note)."""
    from core.sim.world import RopeWorld

    task, rec_seed, n_candidates, seg, gripper = job
    script = get_script(task)
    rng, _ = _pick(rec_seed, n_candidates)
    mdp = MDPParams(rope=script.rope, gripper=gripper)
    with RopeWorld(script.rope, gripper=gripper) as world, Transition(mdp) as transition:
        start = RopeState.from_array(seg.rope_state_l13, link_length=script.rope.link_length)
        try:
            state = perturb(start, rng, world, keep_crossings=True)
        except ValueError:
            return rec_seed, seg.name, None, "no perturbation"
        out = transition(state, seg)
        if out.failure is not None and out.failure != "misgrasp":
            return rec_seed, seg.name, None, f"transfer {out.failure}"
        if script.check(seg.step, out.next_state.nodes()):
            return rec_seed, seg.name, None, "transfer fine"
        params = script.sample_params(rng)
        run = run_script(script, params, out.next_state, world, mdp=mdp, first_step=seg.step)
        if not run.success:
            return rec_seed, seg.name, None, f"teacher {run.error}"
        return rec_seed, seg.name, _light(run.records), "recovered"


def _in_order(executor: Executor, fn: Callable[[Any], Any], jobs: list[Any]) -> Iterator[Any]:
    """Results of ``fn`` over ``jobs`` in job order, as they become available."""
    for _, result in executor.map(fn, jobs, order="input"):
        yield result


# ----------------------------------------------------------------------------------------------
# The library


def _segments(task: str, kind: str, k: int, seed: int, records: list[StepRecord]) -> list[Segment]:
    out = []
    for r in records:
        out.append(Segment(
            name=segment_name("demo" if kind == "demo" else "recovery", k, r.step), task=task, step=r.step, demo=k,
            kind="demo" if kind == "demo" else "recovery", seed=seed, cloud_n3=r.cloud_n3,
            rope_nodes_k3=r.start_state.nodes(), rope_state_l13=r.start_state.to_array(), trajectory=r.trajectory))
    return out


@dataclass
class BuildReport:
    demo_attempts: int = 0
    demo_failures: dict[str, int] = field(default_factory=dict)
    recovery_attempts: int = 0
    recovery_notes: dict[str, int] = field(default_factory=dict)


def build_library(task: str, seed: int, *, spec: LibrarySpec | None = None, workers: int = 2,
                  progress: bool = True, report: BuildReport | None = None,
                  executor: Executor | None = None, extend: DemoLibrary | None = None,
                  checkpoint: Callable[[DemoLibrary], None] | None = None) -> DemoLibrary:
    """Generate ``task``'s library from ``seed`` (see the module docstring) on ``executor`` (default: a
    local pool of ``workers`` processes, this process if 1); the result does not depend on either.
    ``extend``: an earlier build of no more copies, or a checkpoint of this one, whose decided attempts
    are reused (``earlier_build``). ``checkpoint`` is called after every chunk of demonstration attempts
    with the library so far: passed back as ``extend``, it resumes the build."""
    if executor is None:
        with make_executor(kind="local", workers=workers) as own:
            return build_library(task, seed, spec=spec, progress=progress, report=report, executor=own,
                                 extend=extend, checkpoint=checkpoint)
    from tqdm import tqdm

    workers = executor.workers
    spec = spec or LIBRARY_SPECS[task]
    report = report if report is not None else BuildReport()
    segments: list[Segment] = []
    demo_params: dict[str, dict[str, Any]] = {}
    robust_ties: dict[str, list[int]] = {}  # demo -> [copies tied, copies run]
    robust = (spec.robust_copies, spec.robust_ties, spec.robust_sigma, 0)
    earlier = None if extend is None else earlier_build(extend, seed, spec)
    bar = tqdm(total=spec.n_demos + spec.n_recoveries, desc=f"{task} library", unit="demo", disable=not progress)
    n_ok = 0
    attempt = 0
    jobs: list[tuple[str, int, StartParams, GripperParams, Robust]] = []
    if earlier is not None:  # its rejections stand; its kept recipes run the further copies only
        report.demo_failures.update(earlier.demo_failures)
        report.demo_attempts += earlier.attempts - len(earlier.kept)
        further = (*robust[:3], earlier.copies)
        jobs = [(task, s, spec.starts, spec.gripper, further)
                for s in (attempt_seed(seed, a) for a in range(earlier.attempts)) if s in earlier.kept]
        attempt = earlier.attempts
    while n_ok < spec.n_demos:
        if not jobs:
            if attempt >= spec.max_attempts:
                raise RuntimeError(f"only {n_ok} successful demonstrations in {attempt} attempts")
            chunk = max(2 * workers, int(1.3 * (spec.n_demos - n_ok)) + 1)
            jobs = [(task, attempt_seed(seed, a), spec.starts, spec.gripper, robust)
                    for a in range(attempt, min(attempt + chunk, spec.max_attempts))]
            attempt += len(jobs)
        report.demo_attempts += len(jobs)
        chunk_jobs, jobs = jobs, []
        for demo_seed, ok, error, records, params, ties in _in_order(executor, _demo_job, chunk_jobs):
            if n_ok >= spec.n_demos:
                continue  # chunk overshoot: ignored, so the library does not depend on chunking
            if not ok:
                cause = (error or "?").split(" (")[0]
                report.demo_failures[cause] = report.demo_failures.get(cause, 0) + 1
                continue
            if ties is not None and ties[0] < spec.robust_ties:
                report.demo_failures["not robust"] = report.demo_failures.get("not robust", 0) + 1
                continue
            if ties is not None:
                robust_ties[f"demo{n_ok}"] = list(ties)
            segments.extend(_segments(task, "demo", n_ok, demo_seed, records))
            demo_params[f"demo{n_ok}"] = params
            n_ok += 1
            bar.update(1)
        if checkpoint is not None and n_ok < spec.n_demos:
            partial = _generator(spec, report, demo_params, robust_ties, earlier, extend)
            partial["checkpoint_attempts"] = attempt
            checkpoint(DemoLibrary(task=task, segments=list(segments), seed=seed, generator=partial,
                                   git_revision=git_revision(), created=_now()))
    n_rec = 0
    rec_attempt = 0
    candidates = [s for s in segments if s.step in spec.recovery_steps]
    while n_rec < spec.n_recoveries and rec_attempt < spec.max_recovery_attempts:
        chunk = max(2 * workers, 3 * (spec.n_recoveries - n_rec))
        stop = min(rec_attempt + chunk, spec.max_recovery_attempts)
        seeds = [recovery_seed(seed, r) for r in range(rec_attempt, stop)]
        rec_jobs = [(task, s, len(candidates), candidates[_pick(s, len(candidates))[1]], spec.gripper) for s in seeds]
        for rec_seed, source, records, note in _in_order(executor, _recovery_job, rec_jobs):
            rec_attempt += 1
            report.recovery_attempts += 1
            key = note.split(" (")[0]
            report.recovery_notes[key] = report.recovery_notes.get(key, 0) + 1
            if records is None or n_rec >= spec.n_recoveries:
                continue
            segments.extend(_segments(task, "recovery", n_rec, rec_seed, records))
            demo_params[f"recovery{n_rec}"] = {"source": source}
            n_rec += 1
            bar.update(1)
    bar.close()
    return DemoLibrary(task=task, segments=segments, seed=seed, git_revision=git_revision(), created=_now(),
                       generator=_generator(spec, report, demo_params, robust_ties, earlier, extend))


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _generator(spec: LibrarySpec, report: BuildReport, demo_params: dict[str, dict[str, Any]],
               robust_ties: dict[str, list[int]], earlier: EarlierBuild | None,
               extend: DemoLibrary | None) -> dict[str, Any]:
    """A library's ``generator`` attribute: how it was built."""
    generator = {"version": GENERATOR_VERSION, "spec": asdict(spec), "demo_attempts": report.demo_attempts,
                 "recovery_attempts": report.recovery_attempts, "demo_failures": dict(report.demo_failures),
                 "recovery_notes": dict(report.recovery_notes), "params": dict(demo_params)}
    if spec.robust_copies:
        generator["robust_ties"] = dict(robust_ties)
    if earlier is not None:
        generator["extended"] = {"copies": earlier.copies, "attempts": earlier.attempts,
                                 "git_revision": extend.git_revision if extend else ""}
    return generator
