"""Library generation (core.teacher.library.build_library) does not depend on the executor or its
worker count: the same segments serially and on a local pool of two processes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.parallel.local import LocalExecutor
from core.parallel.serial import SerialExecutor
from core.teacher.library import LIBRARY_SPECS, BuildReport, build_library


@pytest.mark.slow  # ~6 teacher runs (one library of one demonstration, twice)
def test_a_library_is_the_same_on_every_executor() -> None:
    spec = dataclasses.replace(LIBRARY_SPECS["overhand"], n_demos=1, n_recoveries=0)
    serial_report, pooled_report = BuildReport(), BuildReport()
    serial = build_library("overhand", 5, spec=spec, progress=False, report=serial_report,
                           executor=SerialExecutor())
    with LocalExecutor(workers=2) as pool:
        pooled = build_library("overhand", 5, spec=spec, progress=False, report=pooled_report, executor=pool)
    assert serial.names == pooled.names and len(serial.names) >= 1
    for a, b in zip(serial.segments, pooled.segments, strict=True):
        assert a.seed == b.seed
        np.testing.assert_array_equal(a.rope_state_l13, b.rope_state_l13)
        np.testing.assert_array_equal(a.cloud_n3, b.cloud_n3)
    assert serial.generator["params"] == pooled.generator["params"]
    assert pooled_report.demo_attempts >= serial_report.demo_attempts  # a larger chunk, results used in order


def test_a_library_says_which_grip_made_it() -> None:
    """Recorded in the spec since generator 5; generator 4's figure-eight candidates were of the per-link grip
    without saying so; older libraries of the shared grip."""
    from pathlib import Path

    from core.datasets import data_path
    from core.demos.library import DemoLibrary, read_library, read_library_gripper
    from core.sim.params import DEFAULT_GRIPPER, FIGURE_EIGHT_GRIPPER

    results = Path(__file__).resolve().parents[3] / "docs/results/figure_eight"
    assert read_library(data_path("figure_eight_library.h5")).gripper == DEFAULT_GRIPPER
    assert read_library(results / "per_link_grip/figure_eight_library.h5").gripper == FIGURE_EIGHT_GRIPPER
    spec = dataclasses.replace(LIBRARY_SPECS["figure_eight"], gripper=FIGURE_EIGHT_GRIPPER)
    recorded = {"version": 5, "spec": dataclasses.asdict(spec)}
    built = DemoLibrary(task="figure_eight", segments=[], seed=0, generator=recorded)
    assert built.gripper == FIGURE_EIGHT_GRIPPER
    assert read_library_gripper(results / "per_link_grip/figure_eight_library.h5") == FIGURE_EIGHT_GRIPPER
