"""Library HDF5 round trip and segment naming."""

import numpy as np
import pytest

from core.demos.library import (
    DemoLibrary,
    Segment,
    parse_segment_name,
    read_library,
    segment_name,
    stored,
    write_library,
)
from core.demos.trajectory import BimanualTrajectory, GripperTrajectory


def _segment(kind, demo, step, rng):
    T = 30
    hmat = np.repeat(np.eye(4)[None], T, axis=0)
    hmat[:, :3, 3] = rng.normal(size=(T, 3))
    arm = GripperTrajectory(hmat, rng.uniform(0, 0.06, T))
    return Segment(
        name=segment_name(kind, demo, step), task="overhand", step=step, demo=demo, kind=kind, seed=7,
        cloud_n3=rng.normal(size=(120, 3)), rope_nodes_k3=rng.normal(size=(71, 3)),
        rope_state_l13=rng.normal(size=(70, 13)), trajectory=BimanualTrajectory(l=arm, r=arm),
    )


def test_library_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    segments = [_segment("demo", 0, 0, rng), _segment("demo", 0, 1, rng), _segment("recovery", 0, 0, rng)]
    library = DemoLibrary(task="overhand", segments=segments, seed=3, generator={"a": 1}, git_revision="abc")
    path = tmp_path / "lib.h5"
    write_library(library, path)
    back = read_library(path)
    assert back.names == library.names
    assert back.generator == {"a": 1} and back.seed == 3 and back.task == "overhand"
    assert back.counts_by_step() == {("demo", 0): 1, ("demo", 1): 1, ("recovery", 0): 1}
    for a, b in zip(library, back, strict=True):
        assert np.array_equal(b.rope_state_l13, a.rope_state_l13)  # states stay exact
        assert np.array_equal(b.rope_nodes_k3, a.rope_nodes_k3)
        assert np.array_equal(b.cloud_n3, stored(a.cloud_n3))
        assert np.array_equal(b.trajectory.l.hmat_t44, stored(a.trajectory.l.hmat_t44))
        assert (b.step, b.demo, b.kind) == (a.step, a.demo, a.kind)
    assert back.index("demo0-seg01") == 1
    with pytest.raises(KeyError, match="no segment"):
        back.index("demo9-seg00")


def test_segment_names():
    assert segment_name("recovery", 12, 3) == "recovery12-seg03"
    assert parse_segment_name("demo4-seg02") == ("demo", 4, 2)
    with pytest.raises(ValueError, match="not a segment name"):
        parse_segment_name("seg4")


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no library file"):
        read_library(tmp_path / "nope.h5")
