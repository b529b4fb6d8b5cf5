"""Per-task overhead of each executor (core.parallel): a no-op task and one transition, same run.

    PYTHONPATH=. python benchmarks/executor_overhead.py [--noop 200] [--transitions 3] [--workers 1]
        [--executors serial,local,ray]

For each executor: the start (a first map of one no-op per worker: workers spawned), then a map of
``--noop`` no-op tasks and one of ``--transitions`` transitions (one simulated action: demonstration
0's first segment from its own start state, shipped overhand library, ``core.benchmark.mdp.Transition``,
the library and transition built once per worker). Per task: the time between the first and the last
result of a map over the tasks in between (so a map's start and its workers' setup are not in it);
the setup: the time to a map's first result less one task. Prints seconds per task and the ratio
against serial (1.00 = no overhead). ``--workers 1`` (default) measures what one task costs without two
workers sharing this machine's one core's worth of throughput; the ray executor starts a local Ray
of max(2, workers) CPUs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


class Actor:
    """A worker's setup: the library and one transition, built once."""

    def __init__(self, library_path: str) -> None:
        from core.benchmark.evaluate import EpisodeConfig
        from core.benchmark.mdp import Transition
        from core.demos.library import read_library

        self.library = read_library(library_path)
        self.config = EpisodeConfig.for_task(self.library.task)
        self.transition = Transition(self.config.mdp)

    def close(self) -> None:
        self.transition.close()


def noop(actor: Actor, item: int) -> int:
    return item


def transition(actor: Actor, item: int) -> str:
    from core.sim.state import RopeState

    segment = actor.library.segments[0]
    state = RopeState.from_array(segment.rope_state_l13, link_length=actor.config.mdp.rope.link_length)
    return actor.transition(state, segment).knot


def nothing() -> None:
    return None


def _timed(executor: Any, fn: Any, n: int, setup: Any) -> tuple[float, float, list[Any]]:
    """(seconds to the first result, seconds per task after it, results)."""
    t0 = time.perf_counter()
    times, out = [], []
    for _, r in executor.map(fn, range(n), setup=setup, order="input"):
        times.append(time.perf_counter())
        out.append(r)
    per_task = (times[-1] - times[0]) / (n - 1) if n > 1 else float("nan")
    return times[0] - t0, per_task, out


def main() -> None:
    from core.benchmark.tasks import get_task
    from core.datasets import data_path
    from core.parallel.executor import WorkerSetup

    ap = argparse.ArgumentParser()
    ap.add_argument("--noop", type=int, default=200)
    ap.add_argument("--transitions", type=int, default=4)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--executors", default="serial,local,ray")
    args = ap.parse_args()
    library = str(data_path(get_task("overhand").library_file))
    rows: dict[str, tuple[float, float, float, float]] = {}
    knots: dict[str, list[str]] = {}
    light = WorkerSetup(nothing)
    for kind in args.executors.split(","):
        t0 = time.perf_counter()
        executor = _executor(kind, args.workers)
        made = time.perf_counter() - t0
        try:
            start, _, _ = _timed(executor, noop, executor.workers, light)
            _, noop_s, _ = _timed(executor, noop, args.noop, light)
            first, sim_s, knots[kind] = _timed(executor, transition, args.transitions, WorkerSetup(Actor, (library,)))
        finally:
            executor.close()
        rows[kind] = (made + start, first - sim_s, noop_s, sim_s)
        print(f"{kind:6s} ({executor.workers} worker(s)): started in {made + start:.2f} s; "
              f"setup {first - sim_s:.2f} s; per no-op {1e3 * noop_s:.3f} ms; per transition {sim_s:.3f} s", flush=True)
    base = rows.get("serial")
    print(f"\nper task, ratio against serial ({args.noop} no-ops, {args.transitions} transitions, "
          f"{args.workers} worker(s)):")
    print(f"{'executor':8s} {'start s':>8s} {'setup s':>8s} {'no-op ms':>10s} {'x serial':>9s} "
          f"{'transition s':>13s} {'x serial':>9s}")
    for kind, (start, setup_s, noop_s, sim_s) in rows.items():
        r_noop = f"{noop_s / base[2]:9.0f}" if base else "        -"
        r_sim = f"{sim_s / base[3]:9.3f}" if base else "        -"
        print(f"{kind:8s} {start:8.2f} {setup_s:8.2f} {1e3 * noop_s:10.3f} {r_noop} {sim_s:13.3f} {r_sim}")
    if base:
        for kind, (_, _, noop_s, sim_s) in rows.items():
            if kind != "serial":
                print(f"{kind}: {1e3 * (noop_s - base[2]):.3f} ms overhead per task (no-op); "
                      f"{sim_s - base[3]:+.3f} s per transition")
    same = len({tuple(k) for k in knots.values()}) == 1
    print(f"transition outcomes identical across executors: {same} ({next(iter(knots.values()))[:1]})")


def _executor(kind: str, workers: int) -> Any:
    from core.parallel.local import LocalExecutor
    from core.parallel.serial import SerialExecutor

    if kind == "serial":
        return SerialExecutor()
    if kind == "local":
        return LocalExecutor(workers=workers)  # a pool even of one worker: that is what is measured
    if kind == "ray":
        import ray

        from core.parallel.ray_executor import RayExecutor

        ray.init(num_cpus=max(2, workers), include_dashboard=False, configure_logging=False)
        return _OwningRay(RayExecutor(workers=workers), ray)
    raise SystemExit(f"unknown executor {kind!r}")


class _OwningRay:
    """The Ray executor, shutting down the local Ray this benchmark started."""

    def __init__(self, executor: Any, ray: Any) -> None:
        self.executor, self.ray, self.workers = executor, ray, executor.workers

    def map(self, *args: Any, **kwargs: Any) -> Any:
        return self.executor.map(*args, **kwargs)

    def close(self) -> None:
        self.executor.close()
        self.ray.shutdown()


if __name__ == "__main__":
    main()
