"""Numpy arrays as (descriptor, raw bytes) pairs, validated on the way back in.

Used by the wire codec (arrays inside a message) and by the MCAP log's ndarray channel.
A descriptor is a JSON-able dict `{"dtype": "<f2", "shape": [56, 256]}`. Only the dtypes in
`ALLOWED_DTYPES` are accepted: no object, string, void or structured dtypes ever come back
from bytes, so decoding can never construct anything but a plain numeric array.
Arrays are always sent little-endian and C-contiguous.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np

from common.errors import WireFormatError, WireSizeError, WireValueError

# dtype string (little-endian numpy `.str`) -> numpy dtype.  Single-byte types carry "|".
ALLOWED_DTYPES: dict[str, np.dtype] = {
    np.dtype(name).newbyteorder("<").str: np.dtype(name).newbyteorder("<")
    for name in ("bool", "u1", "i1", "u2", "i2", "u4", "i4", "u8", "i8", "f2", "f4", "f8")
}

# Upper bound on the number of dimensions of any array accepted from bytes.
MAX_NDIM = 8

_NDARRAY_MAGIC = b"CEND"
_NDARRAY_VERSION = 1
# magic, version, ndim, dtype code (index into _DTYPE_CODES), reserved
_NDARRAY_HEADER = struct.Struct("<4sBBBx")
_DTYPE_CODES: tuple[str, ...] = tuple(sorted(ALLOWED_DTYPES))


def to_wire_array(array: np.ndarray) -> np.ndarray:
    """Return `array` as a little-endian C-contiguous array with an allowed dtype."""
    if not isinstance(array, np.ndarray):
        raise WireValueError(f"expected a numpy.ndarray, got {type(array).__name__}")
    if array.dtype.fields is not None or array.dtype.subdtype is not None:
        raise WireValueError(f"structured dtype {array.dtype} is not allowed")
    key = array.dtype.newbyteorder("<").str
    if key not in ALLOWED_DTYPES:
        raise WireValueError(
            f"dtype {array.dtype} is not allowed; valid dtypes: {', '.join(_DTYPE_CODES)}"
        )
    if array.ndim > MAX_NDIM:
        raise WireValueError(f"array has {array.ndim} dimensions, at most {MAX_NDIM} allowed")
    return np.asarray(array, dtype=ALLOWED_DTYPES[key], order="C")  # (ascontiguousarray makes 0-d arrays 1-d)


def describe(array: np.ndarray) -> dict[str, Any]:
    """Descriptor of an array already passed through `to_wire_array`."""
    return {"dtype": array.dtype.str, "shape": list(array.shape)}


def _check_shape(shape: Any) -> tuple[int, ...]:
    if not isinstance(shape, list) or len(shape) > MAX_NDIM:
        raise WireFormatError(f"array shape must be a list of at most {MAX_NDIM} ints, got {shape!r}")
    dims: list[int] = []
    for dim in shape:
        if type(dim) is not int or dim < 0 or dim > 2**31:
            raise WireFormatError(f"array dimension must be a non-negative int, got {dim!r}")
        dims.append(dim)
    return tuple(dims)


def from_descriptor(descriptor: Any, buffer: bytes | memoryview) -> np.ndarray:
    """Rebuild a read-only array from its descriptor and raw bytes, validating both."""
    if not isinstance(descriptor, dict):
        raise WireFormatError(f"array descriptor must be an object, got {type(descriptor).__name__}")
    dtype_str = descriptor.get("dtype")
    if not isinstance(dtype_str, str) or dtype_str not in ALLOWED_DTYPES:
        raise WireValueError(
            f"dtype {dtype_str!r} is not allowed; valid dtypes: {', '.join(_DTYPE_CODES)}"
        )
    dtype = ALLOWED_DTYPES[dtype_str]
    shape = _check_shape(descriptor.get("shape"))
    expected_bytes = math.prod(shape) * dtype.itemsize
    if expected_bytes != len(buffer):
        raise WireFormatError(
            f"array of dtype {dtype_str} and shape {list(shape)} needs {expected_bytes} bytes, "
            f"buffer holds {len(buffer)}"
        )
    array = np.ndarray(shape, dtype, buffer)  # one call: a view with the shape (frombuffer+reshape is two)
    if array.flags.writeable:  # a view of read-only bytes already is read-only
        array.flags.writeable = False
    return array


# itemsize -> (unsigned view type, magnitude mask, exponent-all-ones threshold) of IEEE floats
_FLOAT_BITS = {
    2: (np.uint16, 0x7FFF, 0x7C00),
    4: (np.uint32, 0x7FFF_FFFF, 0x7F80_0000),
    8: (np.uint64, 0x7FFF_FFFF_FFFF_FFFF, 0x7FF0_0000_0000_0000),
}
# itemsize -> the byte values a little-endian float's most significant byte can take when the
# value is certainly finite. fp16: that byte holds the sign and all 5 exponent bits, so a value
# is NaN/inf exactly when (byte & 0x7C) == 0x7C. fp32/fp64: it holds the sign and the top 7
# exponent bits, so (byte & 0x7F) != 0x7F proves finiteness (only |x| >= 2**127 resp. 2**1023,
# NaN and inf have all 7 set; those few candidates get the exact check).
_FINITE_TOP_BYTES = {
    2: bytes(b for b in range(256) if b & 0x7C != 0x7C),
    4: bytes(b for b in range(256) if b & 0x7F != 0x7F),
    8: bytes(b for b in range(256) if b & 0x7F != 0x7F),
}


def _all_finite_exact(array: np.ndarray) -> bool:
    if array.dtype.byteorder == ">" or not array.flags.c_contiguous:
        return bool(np.isfinite(array).all())
    view_type, mask, threshold = _FLOAT_BITS[array.dtype.itemsize]
    bits = array.view(view_type)
    return bool((bits & view_type(mask)).max() < threshold)


def all_finite(array: np.ndarray) -> bool:
    """True when a float array holds no NaN/inf (non-float arrays always are).

    Looks only at each element's most significant byte (sign + exponent): a copy, a strided bytes
    slice and `bytes.translate` with a table, all plain C loops, no numpy ufunc. Warm that is
    slower than the bit-mask reduction (≈ 10 vs 2.4 µs for 56×256 fp16), but after an idle gap,
    the regime of a 20 Hz loop on this shared VM, it measured ≈ 45–60 vs 100–115 µs (docs/wire.md
    §7). Exact for fp16; for fp32/fp64 a hit only triggers the exact check.
    """
    dtype = array.dtype
    if dtype.kind != "f" or array.size == 0:
        return True
    if array.size <= 64:  # small vectors (proprio): a Python loop beats any per-call setup
        return all(map(math.isfinite, array.ravel().tolist()))
    itemsize = dtype.itemsize
    allowed = _FINITE_TOP_BYTES.get(itemsize)
    if allowed is None or dtype.byteorder == ">" or not array.flags.c_contiguous:
        return bool(np.isfinite(array).all())
    if not array.tobytes()[itemsize - 1 :: itemsize].translate(None, allowed):  # C copies, no ufunc
        return True
    return itemsize != 2 and _all_finite_exact(array)


def require_finite(name: str, array: np.ndarray) -> None:
    """Raise `WireValueError` when a floating-point array holds NaN or infinity."""
    if not all_finite(array):
        raise WireValueError(f"{name} holds non-finite values (NaN or inf)")


def encode_ndarray(array: np.ndarray) -> bytes:
    """Self-describing bytes of one array: 8-byte header, ndim u32 dims, then the raw data."""
    wire = to_wire_array(array)
    code = _DTYPE_CODES.index(wire.dtype.str)
    head = _NDARRAY_HEADER.pack(_NDARRAY_MAGIC, _NDARRAY_VERSION, wire.ndim, code)
    dims = struct.pack(f"<{wire.ndim}I", *wire.shape)
    return head + dims + wire.tobytes()


def decode_ndarray(data: bytes | memoryview, *, max_bytes: int = 1 << 30) -> np.ndarray:
    """Inverse of `encode_ndarray`; every field is validated, errors are `WireError`s."""
    view = memoryview(data)
    if len(view) > max_bytes:
        raise WireSizeError(f"ndarray record of {len(view)} bytes exceeds the {max_bytes}-byte limit")
    if len(view) < _NDARRAY_HEADER.size:
        raise WireFormatError(f"ndarray record of {len(view)} bytes is shorter than its header")
    magic, version, ndim, code = _NDARRAY_HEADER.unpack_from(view)
    if magic != _NDARRAY_MAGIC:
        raise WireFormatError(f"bad ndarray magic {magic!r}")
    if version != _NDARRAY_VERSION:
        raise WireFormatError(f"unsupported ndarray version {version}, expected {_NDARRAY_VERSION}")
    if ndim > MAX_NDIM or code >= len(_DTYPE_CODES):
        raise WireFormatError(f"bad ndarray header (ndim {ndim}, dtype code {code})")
    offset = _NDARRAY_HEADER.size
    if len(view) < offset + 4 * ndim:
        raise WireFormatError("ndarray record truncated inside its shape")
    shape = list(struct.unpack_from(f"<{ndim}I", view, offset))
    offset += 4 * ndim
    return from_descriptor({"dtype": _DTYPE_CODES[code], "shape": shape}, view[offset:])
