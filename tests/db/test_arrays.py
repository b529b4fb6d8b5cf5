"""NumpyArray blobs: exact round trips (dtype, byte order, shape, bytes) and clear refusals."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from db.arrays import arrays_equal, decode_array, encode_array
from db.models import TrainedModel

rng = np.random.default_rng(0)
CASES = {
    "float64 2-d": rng.normal(size=(150, 3)),
    "float32 3-d": rng.normal(size=(4, 5, 6)).astype(np.float32),
    "big-endian float": rng.normal(size=7).astype(">f8"),
    "int16": rng.integers(-1000, 1000, size=(10, 2)).astype(np.int16),
    "uint64 max": np.array([0, 2**64 - 1], dtype=np.uint64),
    "bool": rng.uniform(size=(3, 3)) > 0.5,
    "complex": rng.normal(size=4) + 1j * rng.normal(size=4),
    "0-d": np.array(3.5),
    "empty": np.zeros((0, 3)),
    "nan and inf": np.array([np.nan, np.inf, -np.inf, -0.0]),
    "fortran order": np.asfortranarray(rng.normal(size=(5, 4))),
    "non-contiguous view": rng.normal(size=(10, 10))[::2, 1::3],
    "bytes": np.array([b"ab", b"cde"]),
}


@pytest.mark.parametrize("name", list(CASES))
def test_encode_decode_is_exact(name: str) -> None:
    array = CASES[name]
    back = decode_array(encode_array(array))
    assert back.dtype == array.dtype
    assert back.shape == array.shape
    assert back.tobytes() == np.ascontiguousarray(array).tobytes()
    assert back.flags.writeable and back.flags.c_contiguous


def test_compression_shrinks_redundant_arrays() -> None:
    array = np.zeros((1000, 3))
    assert len(encode_array(array)) < array.nbytes / 20


@pytest.mark.parametrize(
    "array",
    [np.array([object()], dtype=object), np.zeros(3, dtype=[("a", "f8"), ("b", "i4")])],
    ids=["object", "structured"],
)
def test_unsupported_dtypes_are_refused(array: np.ndarray) -> None:
    with pytest.raises(ValueError, match="cannot store arrays of dtype"):
        encode_array(array)


def test_non_arrays_are_refused() -> None:
    with pytest.raises(TypeError, match="numpy.ndarray"):
        encode_array([1.0, 2.0])  # type: ignore[arg-type]


def test_corrupt_blobs_are_refused() -> None:
    blob = encode_array(np.arange(10.0))
    with pytest.raises(ValueError, match="bad magic"):
        decode_array(b"XXXX" + blob[4:])
    with pytest.raises(ValueError, match="corrupt"):
        decode_array(blob[:-3])
    with pytest.raises(ValueError, match="corrupt"):
        decode_array(blob[:8])  # cut inside the header, before the shape


def test_arrays_equal_is_exact() -> None:
    a = np.array([1.0, np.nan])
    assert arrays_equal(a, a.copy())
    assert not arrays_equal(a, a.astype(np.float32))
    assert not arrays_equal(a, a.reshape(2, 1))
    assert arrays_equal(None, None) and not arrays_equal(a, None)


@pytest.mark.parametrize("name", ["float64 2-d", "big-endian float", "bool", "0-d", "empty", "nan and inf"])
def test_column_round_trip_through_sqlite(session_factory: sessionmaker[Session], name: str) -> None:
    array = CASES[name]
    with session_factory() as session:
        session.add(TrainedModel(task="overhand", feature_set="bias", C=1.0, D=1.0, weights=array))
        session.commit()
    with session_factory() as session:
        weights = session.scalars(select(TrainedModel.weights)).one()
    assert arrays_equal(weights, array)


def test_reassigning_an_equal_array_is_not_an_update(session_factory: sessionmaker[Session]) -> None:
    # compare_values must not choke on arrays (the default == is elementwise).
    with session_factory() as session:
        model = TrainedModel(task="overhand", feature_set="bias", C=1.0, D=1.0, weights=np.arange(3.0))
        session.add(model)
        session.commit()
        model.weights = np.arange(3.0)
        session.commit()
        model.weights = np.arange(4.0)
        session.commit()
    with session_factory() as session:
        assert session.scalars(select(TrainedModel.weights)).one().shape == (4,)
