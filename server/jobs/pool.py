"""Work of a job process in this process or in a pool of spawned ones, cancellable either way.

- In this process: ``checked_transition`` is a ``core.benchmark.mdp.Transition`` that checks for
  cancellation before every simulated action.
- In a pool (``pool_map``): cancellation is checked every second, and on cancellation or any error
  the pool's processes are terminated at once (``concurrent.futures`` cannot stop running calls).
- ``JobExecutor``: the ``core.benchmark.evaluate.Executor`` of the evaluate job, either of the two.

The one module with the pool plumbing of the job kinds (a core executor is to replace it).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from server.jobs.progress import ProgressReporter

if TYPE_CHECKING:
    from core.benchmark.evaluate import EpisodeConfig, EpisodeJob, EpisodeResult, PolicySpec
    from core.benchmark.mdp import MDPParams, Transition

_SPAWN = mp.get_context("spawn")


def cpu_count() -> int:
    return os.cpu_count() or 1


def checked_transition(params: MDPParams, check: Callable[[], None]) -> Transition:
    """A ``core.benchmark.mdp.Transition`` that calls ``check`` (which raises ``JobCancelled``) before each action."""
    from core.benchmark.mdp import Transition

    class CheckedTransition(Transition):
        def __call__(self, *args: Any, **kwargs: Any) -> Any:
            check()
            return super().__call__(*args, **kwargs)

    return CheckedTransition(params)


def _kill_pool(pool: cf.ProcessPoolExecutor) -> None:
    # concurrent.futures has no public way to stop running calls: terminate its processes.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(5.0)
        if process.is_alive():
            process.kill()
            process.join(5.0)


def _guarded_init(initializer: Callable[..., None], *args: Any) -> None:
    from core.parallel.worker_guard import exit_with_parent  # a killed job worker leaves no orphans computing

    exit_with_parent()
    initializer(*args)


def pool_map(
    *,
    n_workers: int,
    initializer: Callable[..., None],
    initargs: tuple[Any, ...],
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    on_result: Callable[[int, Any], None],
    progress: ProgressReporter,
) -> None:
    """``fn`` over ``items`` in ``n_workers`` spawned processes; ``on_result(k, result)`` as each
    finishes. Cancellation is checked every second; on any error the pool is terminated at once."""
    pool = cf.ProcessPoolExecutor(max_workers=n_workers, mp_context=_SPAWN, initializer=_guarded_init,
                                  initargs=(initializer, *initargs))
    try:
        pending = {pool.submit(fn, item): k for k, item in enumerate(items)}
        while pending:
            done, _ = cf.wait(pending, timeout=1.0, return_when=cf.FIRST_COMPLETED)
            for future in done:
                on_result(pending.pop(future), future.result())
            progress.check_cancelled()
    except BaseException:
        _kill_pool(pool)
        raise
    pool.shutdown(wait=True)


class JobExecutor:
    """A ``core.benchmark.evaluate.Executor`` for job processes: episodes in this process (cancellation checked
    before every simulated action) when ``n_workers`` is 1, else in a pool of spawned processes."""

    def __init__(self, progress: ProgressReporter, n_workers: int) -> None:
        self.progress = progress
        self.n_workers = n_workers

    def map(self, spec: PolicySpec, config: EpisodeConfig, jobs: Sequence[EpisodeJob], *,
            on_result: Callable[[EpisodeResult], None] | None = None) -> list[EpisodeResult]:
        from core.benchmark.evaluate import build_policy, run_episode
        from core.sim.state import RopeState

        results: dict[int, EpisodeResult] = {}
        if self.n_workers <= 1 or len(jobs) <= 1:
            transition = checked_transition(config.mdp, self.progress.check_cancelled)
            try:
                policy = build_policy(spec, transition)
                for k, job in enumerate(jobs):
                    state = RopeState.from_array(job.state_l13, link_length=config.mdp.rope.link_length)
                    results[k] = run_episode(policy, state, config=config, transition=transition, index=job.index)
                    if on_result is not None:
                        on_result(results[k])
            finally:
                transition.close()
        else:
            from core.benchmark.evaluate import PolicySpec, _init_worker, _run_job

            # As LocalProcessExecutor: the cores are busy with episodes, registration single-threaded.
            single = PolicySpec(spec.kind, spec.library_path, spec.model_json, spec.width, spec.depth,
                                parallel_registration=False)

            def done(k: int, result: EpisodeResult) -> None:
                results[k] = result
                if on_result is not None:
                    on_result(result)

            pool_map(n_workers=min(self.n_workers, len(jobs)), initializer=_init_worker, initargs=(single, config),
                     fn=_run_job, items=list(jobs), on_result=done, progress=self.progress)
        return [results[k] for k in range(len(jobs))]


__all__ = ["JobExecutor", "checked_transition", "cpu_count", "pool_map"]
