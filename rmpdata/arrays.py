"""Names for the array types of the package's signatures.

numpy's ``NDArray[dtype]`` says the element type; these aliases keep signatures short and uniform, and the
docstring beside each use says the shape and the units (``(A, T) float64 [m]``). Layer 0: depends on numpy only.

Example:
    >>> def speeds(vx: FloatArray, vy: FloatArray) -> FloatArray:
    ...     '''Speed of each sample, ``(N,) float64 [m/s]``, from velocities ``(N,) [m/s]``.'''
    ...     return np.hypot(vx, vy)
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "AnyArray",
    "BoolArray",
    "Float32Array",
    "FloatArray",
    "Int8Array",
    "Int32Array",
    "IntArray",
    "ObjectArray",
    "UInt8Array",
    "UInt64Array",
]

#: float64 values (positions [m], velocities [m/s], times [s], headings [rad], ...).
FloatArray = NDArray[np.float64]
#: float32 values (model inputs, compact tables).
Float32Array = NDArray[np.float32]
#: int64 indices, offsets, ids and step numbers.
IntArray = NDArray[np.int64]
#: int32 offsets and codes.
Int32Array = NDArray[np.int32]
#: int8 vocabulary codes (agent type, track state).
Int8Array = NDArray[np.int8]
#: uint8 raw bytes.
UInt8Array = NDArray[np.uint8]
#: uint64 hashes and seeds.
UInt64Array = NDArray[np.uint64]
#: Python objects, in practice str (scenario and track ids, type names read from Arrow or CSV).
ObjectArray = NDArray[np.object_]
#: masks (``True`` = observed / selected).
BoolArray = NDArray[np.bool_]
#: an array whose dtype the caller decides (generic helpers).
AnyArray = NDArray[Any]
