"""A teacher recipe's robustness (core.teacher.robustness): copies of a start moved by 0.2 mm, and the
whole script run from them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from core.benchmark.tasks import straight_state
from core.datasets import data_path
from core.demos.library import DemoLibrary, read_library, write_library
from core.sim.params import FIGURE_EIGHT_GRIPPER
from core.sim.world import RopeWorld
from core.teacher import get_script
from core.teacher.library import GENERATOR_VERSION, LIBRARY_SPECS, BuildReport, build_library, earlier_build
from core.teacher.robustness import ROBUST_SIGMA, copies_tied, perturbed_copy

SCRIPT = get_script("overhand")
STAGED_GENERATOR4 = Path(__file__).resolve().parents[3] / "docs/results/figure_eight/generator4/figure_eight_library.h5"
# the end swung away from the standing part: no loop forms, step 0's check fails from every copy
NO_LOOP = dataclasses.replace(SCRIPT.default_params(), cross_xy=(0.6, 0.5), swing_via=((0.3, 0.35),))


def test_a_copy_moves_every_node_by_about_sigma_and_depends_only_on_its_key():
    start = straight_state(SCRIPT.rope)
    a, b, other = (perturbed_copy(SCRIPT, start, np.random.default_rng(key), ROBUST_SIGMA)
                   for key in ([3, 0], [3, 0], [3, 1]))
    moved = np.linalg.norm(a.nodes() - start.nodes(), axis=1)
    assert 0.5 * ROBUST_SIGMA < float(np.median(moved)) < 3 * ROBUST_SIGMA and float(moved.max()) < 1e-3
    np.testing.assert_array_equal(a.to_array(), b.to_array())
    assert not np.array_equal(a.to_array(), other.to_array())


def test_a_failing_recipe_stops_at_its_first_miss_when_all_copies_must_tie():
    with RopeWorld(SCRIPT.rope) as world:
        start = straight_state(SCRIPT.rope)
        assert copies_tied(SCRIPT, NO_LOOP, start, world, copies=3, need=3, key=(0,)) == (0, 1)
        assert copies_tied(SCRIPT, NO_LOOP, start, world, copies=3, need=0, key=(0,)) == (0, 3)


@pytest.mark.slow  # two whole overhand ties
def test_the_nominal_overhand_recipe_ties_from_perturbed_copies():
    with RopeWorld(SCRIPT.rope) as world:
        assert copies_tied(SCRIPT, SCRIPT.default_params(), straight_state(SCRIPT.rope), world, copies=2, need=2,
                           key=(0,)) == (2, 2)


@pytest.mark.slow  # ~4 overhand teacher runs
def test_a_library_build_keeps_only_recipes_that_tie_from_their_copies():
    spec = dataclasses.replace(LIBRARY_SPECS["overhand"], n_demos=1, n_recoveries=0, robust_copies=1, robust_ties=1)
    library = build_library("overhand", 5, spec=spec, progress=False, workers=1)
    assert library.generator["robust_ties"] == {"demo0": [1, 1]}
    # copies moved by 5 cm per node are no longer the start: every recipe is judged fragile
    shaken = dataclasses.replace(spec, robust_sigma=0.05, max_attempts=2)
    report = BuildReport()
    with pytest.raises(RuntimeError, match="only 0 successful demonstrations in 2 attempts"):
        build_library("overhand", 5, spec=shaken, progress=False, workers=1, report=report)
    assert report.demo_failures.get("not robust", 0) >= 1


def test_a_spec_cannot_ask_for_more_ties_than_copies():
    with pytest.raises(ValueError, match="robust_ties must be within 0..robust_copies"):
        dataclasses.replace(LIBRARY_SPECS["overhand"], robust_copies=2, robust_ties=3)


class _Killed(Exception):
    pass


def _assert_same_build(a_lib: DemoLibrary, b_lib: DemoLibrary) -> None:
    assert [(s.name, s.seed) for s in a_lib] == [(s.name, s.seed) for s in b_lib]
    for a, b in zip(a_lib, b_lib, strict=True):
        np.testing.assert_array_equal(a.rope_state_l13, b.rope_state_l13)
        for arm in ("l", "r"):
            np.testing.assert_array_equal(a.trajectory.gripper(arm).hmat_t44, b.trajectory.gripper(arm).hmat_t44)
    for key in ("robust_ties", "demo_failures", "params"):  # not demo_attempts: it counts chunk overshoot
        assert a_lib.generator[key] == b_lib.generator[key], key


@pytest.mark.slow  # ~25 overhand teacher runs
def test_extending_or_resuming_a_build_gives_the_fresh_build(tmp_path: Path):
    # Copies moved by 1 cm. From seed 7, attempts 0 and 1 tie from copy 0 but not from copy 1; attempt 2 does
    # not tie from its own start; attempt 3 ties from both copies.
    one = dataclasses.replace(LIBRARY_SPECS["overhand"], n_demos=1, n_recoveries=0, robust_copies=1, robust_ties=1,
                              robust_sigma=0.01, max_attempts=8)
    two = dataclasses.replace(one, robust_copies=2, robust_ties=2)
    earlier = build_library("overhand", 7, spec=one, progress=False, workers=1)
    extended = build_library("overhand", 7, spec=two, progress=False, workers=1, extend=earlier)
    fresh = build_library("overhand", 7, spec=two, progress=False, workers=1)
    assert {s.seed for s in earlier} != {s.seed for s in extended}  # the recipe kept before is rejected now
    _assert_same_build(extended, fresh)
    assert extended.generator["demo_failures"]["not robust"] >= 2
    assert extended.generator["extended"]["copies"] == 1

    # killed after its first chunk (attempts 0 and 1, both rejected), then resumed from the checkpoint file
    def kill(partial: DemoLibrary) -> None:
        write_library(partial, tmp_path / "partial.h5")
        raise _Killed

    with pytest.raises(_Killed):
        build_library("overhand", 7, spec=two, progress=False, workers=1, checkpoint=kill)
    checkpoint = read_library(tmp_path / "partial.h5")
    assert len(checkpoint) == 0 and checkpoint.generator["checkpoint_attempts"] == 2
    resumed = build_library("overhand", 7, spec=two, progress=False, workers=1, extend=checkpoint)
    _assert_same_build(resumed, fresh)


def test_only_an_all_copies_build_of_the_same_seed_can_be_extended():
    old = read_library(STAGED_GENERATOR4)  # a 10-copy build of generator 3
    twenty = dataclasses.replace(LIBRARY_SPECS["figure_eight"], robust_copies=20, robust_ties=20)
    with pytest.raises(ValueError, match=f"of generator 3, this is {GENERATOR_VERSION}"):
        earlier_build(old, 0, twenty)
    # the same build as if this generator had made it, for the other rules
    staged = dataclasses.replace(old, generator={**old.generator, "version": GENERATOR_VERSION})
    earlier = earlier_build(staged, 0, twenty)
    assert (earlier.copies, len(earlier.kept)) == (10, 22)
    assert earlier.attempts <= staged.generator["demo_attempts"]
    assert sum(earlier.demo_failures.values()) == earlier.attempts - 22  # every other attempt was rejected
    with pytest.raises(ValueError, match="not figure_eight seed 1"):
        earlier_build(staged, 1, twenty)
    with pytest.raises(ValueError, match="all of at least 10 copies"):
        earlier_build(staged, 0, dataclasses.replace(twenty, robust_ties=19))
    with pytest.raises(ValueError, match="drew its starts or copies differently"):
        earlier_build(staged, 0, dataclasses.replace(twenty, robust_sigma=1e-3))
    with pytest.raises(ValueError, match="built with gripper"):
        earlier_build(staged, 0, dataclasses.replace(twenty, gripper=FIGURE_EIGHT_GRIPPER))
    shipped = read_library(data_path("figure_eight_library.h5"))  # a plain build: no copies
    shipped = dataclasses.replace(shipped, generator={**shipped.generator, "version": GENERATOR_VERSION})
    with pytest.raises(ValueError, match="ran no robustness copies"):
        earlier_build(shipped, 0, twenty)
    plain = earlier_build(shipped, 0, dataclasses.replace(twenty, robust_copies=0, robust_ties=0))  # resuming it
    assert (plain.copies, len(plain.kept)) == (0, 22)
