"""The Ray executor on a local Ray of 2 CPUs: the same episodes as serial and local runs, a killed
worker loses nothing, cancellation kills the map's actors. Slow: a local Ray takes ~10 s to start."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from core.benchmark.evaluate import EpisodeConfig, PolicySpec, evaluate
from core.demos.library import DemoLibrary
from core.parallel.executor import WorkerSetup
from core.parallel.local import LocalExecutor
from core.parallel.serial import SerialExecutor
from tests.core.parallel.tasks import fail, offset_state, pid_then_sleep
from tests.core.parallel.test_executors import _alive, _wait_for_pids_of, kill_when_started
from tests.core.tiny_library import shifted, start_of, tiny_library  # noqa: F401

# Three evaluations of 4 episodes and a Ray start: ~3 min alone, over the default 600 s when the machine is shared.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]
ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def ray_executor() -> Iterator[object]:
    from core.parallel.ray_executor import RayExecutor

    ray.init(num_cpus=2, include_dashboard=False, configure_logging=False)
    try:
        yield RayExecutor(workers=2)
    finally:
        ray.shutdown()


def test_every_executor_gives_the_same_episodes(ray_executor: object, tiny_library: DemoLibrary,  # noqa: F811
                                                tiny_library_path: Path) -> None:
    config = EpisodeConfig.for_task("overhand")
    states = [start_of(tiny_library, 2), shifted(start_of(tiny_library, 2), 0.02, 0.0),
              start_of(tiny_library, 1), shifted(start_of(tiny_library, 0), -0.01, 0.01)]
    spec = PolicySpec("nn", str(tiny_library_path))
    serial = evaluate(spec, states, config=config, executor=SerialExecutor())
    with LocalExecutor(workers=2) as pool:
        local = evaluate(spec, states, config=config, executor=pool)
    on_ray = evaluate(spec, states, config=config, executor=ray_executor)  # type: ignore[arg-type]

    def key(e: object) -> tuple[object, ...]:
        return (e.index, e.actions, e.success, e.failure, e.final_knot,  # type: ignore[attr-defined]
                [(s.knot, s.n_crossings, s.failure, s.registration_cost) for s in e.steps])  # type: ignore[attr-defined]

    assert [key(e) for e in serial.episodes] == [key(e) for e in local.episodes] == [key(e) for e in on_ray.episodes]
    assert any(e.success for e in serial.episodes)


def test_a_killed_ray_worker_loses_nothing(ray_executor: object, tmp_path: Path) -> None:
    """kill -9 of one actor's process mid-task: Ray restarts the actor and re-runs the task."""
    items = [(k, str(tmp_path), 4.0 if k == 0 else 0.1) for k in range(6)]
    killed: list[int] = []
    killer = kill_when_started(tmp_path, 0, killed)
    got = dict(ray_executor.map(pid_then_sleep, items, setup=WorkerSetup(offset_state, (100,))))  # type: ignore[attr-defined]
    killer.join()
    assert sorted(got) == list(range(6)) and [got[k][0] for k in range(6)] == [100 + k for k in range(6)]
    assert killed and got[0][1] != killed[0]


def test_a_failing_check_kills_the_maps_ray_workers(ray_executor: object, tmp_path: Path) -> None:
    class Cancelled(Exception):
        pass

    def check() -> None:
        if len(list(tmp_path.glob("*.pid"))) >= 2:
            raise Cancelled

    items = [(k, str(tmp_path), 120.0) for k in range(4)]
    t0 = time.monotonic()
    with pytest.raises(Cancelled):
        list(ray_executor.map(pid_then_sleep, items, setup=WorkerSetup(offset_state, (0,)),  # type: ignore[attr-defined]
                              check=check))
    pids = [int(f.read_text()) for f in tmp_path.glob("*.pid")]
    deadline = time.monotonic() + 20
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert pids and not any(_alive(p) for p in pids) and time.monotonic() - t0 < 60


def test_ray_submissions_return_raise_and_cancel(ray_executor: object) -> None:
    """``submit`` (the candidate simulation's way in): results, the task's own exception, cancellation."""
    assert ray_executor.submit(pow, 2, 5).result(timeout=120) == 32  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="bad item 7"):
        ray_executor.submit(fail, 7).result(timeout=120)  # type: ignore[attr-defined]
    busy = ray_executor.submit(time.sleep, 60)  # type: ignore[attr-defined]
    assert busy.cancel() and busy.cancelled()


def test_closing_cancels_unfinished_ray_submissions(ray_executor: object, tmp_path: Path) -> None:
    """The labeling page's stop on a cluster: its running simulations do not go on (Ray is left running)."""
    running = ray_executor.submit(pid_then_sleep, offset_state(0), (0, str(tmp_path), 120.0))  # type: ignore[attr-defined]
    pid = int(_wait_for_pids_of(tmp_path, 0))
    ray_executor.close()  # type: ignore[attr-defined]
    assert running.cancelled() and ray.is_initialized()
    deadline = time.monotonic() + 30
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _alive(pid)
