"""Replay rates of library segments (core/learning/replay_rates.py) and the feature that uses them."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from core.benchmark.mdp import MDPParams, Transition, observe
from core.demos.library import DemoLibrary, write_library
from core.learning.features import FeatureExtractor
from core.learning.replay_rates import (
    ReplayRates,
    library_fingerprint,
    measure_replay_rates,
    read_replay_rates,
    replay_jobs,
    replay_once,
    replay_start,
    write_replay_rates,
)
from core.parallel.executor import make_executor
from core.sim.state import RopeState
from tests.core.tiny_library import start_of, tiny_library  # noqa: F401


def test_every_segment_is_replayed_and_the_file_round_trips(tiny_library: DemoLibrary,  # noqa: F811
                                                            tiny_library_path: Path, tmp_path: Path) -> None:
    seen: list[tuple[int, int]] = []
    with make_executor(kind="local", workers=1) as executor:
        rates = measure_replay_rates("overhand", tiny_library_path, copies=1, executor=executor,
                                     progress=lambda done, total: seen.append((done, total)))
    n = len(tiny_library)
    assert seen[-1] == (n, n)
    assert list(rates.counts) == list(tiny_library.names)
    # a later step's copy must still pass the step before's check (the tiny library's knot rarely
    # survives the protocol's pushes): it may find no copy, the loop always does
    assert all(replays in (0, 1) and successes <= replays for successes, replays in rates.counts.values())
    assert rates.counts["demo0-seg00"][1] == 1
    assert len(rates.provenance["library_sha256"]) == 64
    write_replay_rates(rates, tmp_path / "rates.json")
    again = read_replay_rates(tmp_path / "rates.json")
    assert again == rates
    expected = [s / r if r else 0.0 for s, r in rates.counts.values()]  # no copy found: rate 0
    np.testing.assert_array_equal(again.rates_for(tiny_library), expected)


def test_rates_of_another_library_and_other_files_are_refused(tiny_library: DemoLibrary,  # noqa: F811
                                                               tmp_path: Path) -> None:
    rates = ReplayRates("overhand", {n: (1, 2) for n in tiny_library.names}, 2, 0,
                        library_fingerprint(tiny_library), {})
    np.testing.assert_array_equal(rates.rates_for(tiny_library), 0.5)
    np.testing.assert_array_equal(rates.centred_for(tiny_library), 0.0)
    steps = [seg.step for seg in tiny_library.segments]
    uneven = ReplayRates("overhand", {n: (k, 4) for k, n in enumerate(tiny_library.names)}, 4, 0,
                         library_fingerprint(tiny_library), {})
    centred = uneven.centred_for(tiny_library)
    for step in set(steps):  # each step's segments average 0, and keep their order
        mine = [k for k, s in enumerate(steps) if s == step]
        assert abs(centred[mine].sum()) < 1e-12
        assert np.all(np.diff(centred[mine]) > 0) or len(mine) == 1
    other = copy.deepcopy(tiny_library)
    other.segments[1].cloud_n3[0, 0] += 1e-3  # the same segment names, one cloud point moved
    with pytest.raises(ValueError, match="another library"):
        rates.rates_for(other)
    (tmp_path / "other.json").write_text('{"format": "knotlab-labels"}')
    with pytest.raises(ValueError, match="not a replay-rates file"):
        read_replay_rates(tmp_path / "other.json")


def test_a_replay_can_start_from_another_segments_start(tiny_library: DemoLibrary,  # noqa: F811
                                                         tiny_library_path: Path) -> None:
    path = str(tiny_library_path)
    assert replay_once(("overhand", path, 0, 0, 0, 0)) == replay_once(("overhand", path, 0, 0, 0))  # its own
    with Transition(MDPParams()) as transition:
        own = replay_start(("overhand", path, 0, 0, 0), transition)
        other = replay_start(("overhand", path, 0, 0, 0, 1), transition)  # the start of the second step
    assert own is not None and other is not None

    def distance(state: RopeState, k: int) -> float:  # mean node distance to segment k's recorded start
        return float(np.linalg.norm(state.nodes() - start_of(tiny_library, k).nodes(), axis=1).mean())

    assert distance(own, 0) < distance(own, 1) and distance(other, 1) < distance(other, 0)


def test_cross_start_replays_perturb_other_demonstrations_starts_of_the_step(
        tiny_library: DemoLibrary, tmp_path: Path) -> None:  # noqa: F811
    path = tmp_path / "two_demos.h5"
    second = [dataclasses.replace(seg, name=seg.name.replace("demo0", "demo1"), demo=1)
              for seg in tiny_library.segments]
    write_library(DemoLibrary(task="overhand", segments=list(tiny_library.segments) + second), path)
    jobs = replay_jobs("overhand", str(path), copies=3, starts="others")
    n = len(tiny_library)
    assert [job[2] for job in jobs] == [a for a in range(2 * n) for _ in range(3)]
    for _, _, a, _, _, b in jobs:  # b: the same step of the other demonstration
        assert (b % n, b // n) == (a % n, 1 - a // n)
    assert jobs == replay_jobs("overhand", str(path), copies=3, starts="others")
    assert all(len(job) == 5 for job in replay_jobs("overhand", str(path), copies=3))  # own: b = a


def test_an_action_without_other_starts_gets_no_cross_start_rate(tiny_library: DemoLibrary,  # noqa: F811
                                                                 tiny_library_path: Path, tmp_path: Path) -> None:
    with make_executor(kind="local", workers=1) as executor:  # one demonstration: no other starts, no replay
        rates = measure_replay_rates("overhand", tiny_library_path, copies=2, starts="others", executor=executor)
    assert rates.starts == "others" and set(rates.counts.values()) == {(0, 0)}
    write_replay_rates(rates, tmp_path / "cross.json")
    assert read_replay_rates(tmp_path / "cross.json") == rates
    np.testing.assert_array_equal(rates.rates_for(tiny_library), 0.0)
    with pytest.raises(ValueError, match="unknown starts"):
        measure_replay_rates("overhand", tiny_library_path, copies=1, starts="mine", executor=executor)  # type: ignore[arg-type]


@pytest.mark.parametrize(("feature_set", "column"), [("bias_cost_replay", "replay"),
                                                      ("bias_cost_cross_start", "cross_start")])
def test_the_replay_feature_is_the_action_rate(tiny_library: DemoLibrary,  # noqa: F811
                                               feature_set: str, column: str) -> None:
    rate_a = np.linspace(0.0, 1.0, len(tiny_library))
    ex = FeatureExtractor(tiny_library, feature_set, replay_rate_a=rate_a)
    phi = ex.state_features(observe(start_of(tiny_library, 0), MDPParams()))
    assert ex.feature_names[-1] == column
    np.testing.assert_array_equal(phi[:, -1], rate_a)
    again = FeatureExtractor.from_spec(tiny_library, ex.spec())
    np.testing.assert_array_equal(again.replay_rate_a, rate_a)
    with pytest.raises(ValueError, match="replay rates"):
        FeatureExtractor(tiny_library, feature_set)
    with pytest.raises(ValueError, match="one per action"):
        FeatureExtractor(tiny_library, feature_set, replay_rate_a=rate_a[:-1])
