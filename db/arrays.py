"""NumPy arrays stored in the database as compressed binary blobs that keep dtype and shape.

Blob layout (all integers little-endian):

    b"KNA1"            magic and format version
    u8   len(dtype)    followed by the dtype string, ASCII (``np.dtype.str``, e.g. ``<f8``, ``|b1``)
    u8   ndim          followed by ndim u64 dimensions
    zlib(payload)      the array's C-order bytes

Round trips are exact: same dtype (byte order included), same shape, same bytes. Object and
structured dtypes are refused (they cannot be restored from a dtype string alone).

SQLAlchemy tracks assignments, not in-place changes: assign a new array (``row.state = arr``)
rather than writing into the one that was loaded.
"""

from __future__ import annotations

import struct
import zlib
from typing import Any

import numpy as np
from sqlalchemy import LargeBinary
from sqlalchemy.engine import Dialect
from sqlalchemy.types import TypeDecorator

MAGIC = b"KNA1"
_MAX_NDIM = 32


def encode_array(array: np.ndarray, *, level: int = 6) -> bytes:
    """Serialise ``array`` to the blob layout above (zlib ``level`` 0..9)."""
    if not isinstance(array, np.ndarray):
        raise TypeError(f"expected a numpy.ndarray, got {type(array).__name__}")
    dtype = array.dtype
    if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
        raise ValueError(f"cannot store arrays of dtype {dtype!r}: only plain numeric/bool/bytes dtypes")
    if array.ndim > _MAX_NDIM:
        raise ValueError(f"array has {array.ndim} dimensions, at most {_MAX_NDIM} are supported")
    dtype_str = dtype.str.encode("ascii")
    header = MAGIC + struct.pack("<B", len(dtype_str)) + dtype_str
    header += struct.pack(f"<B{array.ndim}Q", array.ndim, *array.shape)
    return header + zlib.compress(np.ascontiguousarray(array).tobytes(), level)


def decode_array(blob: bytes) -> np.ndarray:
    """Inverse of ``encode_array``; raises ``ValueError`` on a blob that is not one of ours."""
    view = memoryview(blob)
    if bytes(view[:4]) != MAGIC:
        raise ValueError("not a knotlab array blob (bad magic)")
    try:
        (n_dtype,) = struct.unpack_from("<B", view, 4)
        offset = 5 + n_dtype
        dtype = np.dtype(bytes(view[5:offset]).decode("ascii"))
        (ndim,) = struct.unpack_from("<B", view, offset)
        shape = struct.unpack_from(f"<{ndim}Q", view, offset + 1)
        offset += 1 + 8 * ndim
        payload = zlib.decompress(view[offset:])
    except (struct.error, zlib.error, TypeError, UnicodeDecodeError) as error:
        raise ValueError(f"corrupt knotlab array blob: {error}") from error
    expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if len(payload) != expected:
        raise ValueError(f"corrupt knotlab array blob: {len(payload)} payload bytes, expected {expected}")
    # bytearray makes the result writeable and independent of the blob.
    return np.frombuffer(bytearray(payload), dtype=dtype).reshape(shape)


def arrays_equal(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    """Exact equality: same dtype, same shape, same bytes (so NaNs compare equal to themselves)."""
    if a is None or b is None:
        return a is b
    return (
        a.dtype == b.dtype
        and a.shape == b.shape
        and np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()
    )


class NumpyArray(TypeDecorator[np.ndarray]):
    """Column type for ``np.ndarray`` values, stored as ``encode_array`` blobs."""

    impl = LargeBinary
    cache_ok = True

    def __init__(self, *, level: int = 6) -> None:
        super().__init__()
        if not 0 <= level <= 9:
            raise ValueError(f"zlib level must be in 0..9, got {level}")
        self.level = level

    def process_bind_param(self, value: Any, dialect: Dialect) -> bytes | None:
        if value is None:
            return None
        return encode_array(value, level=self.level)

    def process_result_value(self, value: Any, dialect: Dialect) -> np.ndarray | None:
        if value is None:
            return None
        return decode_array(bytes(value))

    def compare_values(self, x: Any, y: Any) -> bool:
        # The default ``x == y`` is elementwise for arrays and cannot be used as a truth value;
        # SQLAlchemy also compares against sentinels (never-loaded attributes) and None.
        if isinstance(x, np.ndarray) and isinstance(y, np.ndarray):
            return arrays_equal(x, y)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            return False
        return bool(x == y)

    @property
    def python_type(self) -> type:
        return np.ndarray
