"""The lean encode/decode path (docs/wire.md §7) changes no bytes and drops no check: the JSON
header equals `json.dumps`'s, `checksum=True` reproduces the original CRC framing byte for byte,
messages without the CRC are framed strictly, and the byte-level finiteness check agrees with
`np.isfinite` on every float dtype, shape and layout."""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import fields

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from common.arrays import all_finite
from common.codec import FIXED_HEADER_BYTES, FLAG_NO_CRC, WIRE_MAGIC, WIRE_VERSION, decode, encode, read_header
from common.errors import WireFormatError
from common.messages import Control, Feature, Frame, Telemetry

from test_common_codec import samples

_FIXED = struct.Struct("<4sBBHIII")


def reference_encode(message) -> bytes:
    """The encoder as first written: a dict through json.dumps, CRC over header and buffers."""
    cls = type(message)
    buffers = tuple(cls.BLOBS) + tuple(cls.ARRAYS)
    scalars = {f.name: getattr(message, f.name) for f in fields(message) if f.name not in buffers}
    descriptors, chunks = [], []
    for name in cls.BLOBS:
        descriptors.append({"name": name, "nbytes": len(getattr(message, name))})
        chunks.append(getattr(message, name))
    for name in cls.ARRAYS:
        array = getattr(message, name)
        descriptors.append({"name": name, "nbytes": array.nbytes, "dtype": array.dtype.str, "shape": list(array.shape)})
        chunks.append(array.tobytes())
    header = json.dumps({"fields": scalars, "buffers": descriptors}, separators=(",", ":"), allow_nan=False).encode()
    body = b"".join(chunks)
    crc = zlib.crc32(body, zlib.crc32(header))
    return _FIXED.pack(WIRE_MAGIC, WIRE_VERSION, int(cls.KIND), 0, len(header), len(body), crc) + header + body


@pytest.mark.parametrize("message", samples(), ids=lambda m: type(m).__name__)
def test_checksummed_bytes_equal_the_reference_encoder(message) -> None:
    data = encode(message, checksum=True)
    assert data == reference_encode(message)
    assert decode(data) == message


@pytest.mark.parametrize("message", samples(), ids=lambda m: type(m).__name__)
def test_default_encoding_differs_only_in_flags_and_crc(message) -> None:
    fast, checked = encode(message), encode(message, checksum=True)
    assert fast[FIXED_HEADER_BYTES:] == checked[FIXED_HEADER_BYTES:]
    magic, version, kind, flags, header_len, body_len, crc = _FIXED.unpack_from(fast)
    assert (flags, crc) == (FLAG_NO_CRC, 0)
    assert _FIXED.unpack_from(checked)[:3] + _FIXED.unpack_from(checked)[4:6] == (magic, version, kind, header_len, body_len)
    assert decode(fast) == message == decode(checked)
    assert encode(decode(fast)) == fast and encode(decode(checked), checksum=True) == checked


TEXT = st.text(st.characters(codec="utf-8"), max_size=64)


@settings(max_examples=200, deadline=None)
@given(instruction=TEXT, model_version=st.text(max_size=40), seq=st.integers(0, 2**63 - 1),
       values=st.dictionaries(st.text(min_size=1, max_size=10),
                              st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats(allow_nan=False, allow_infinity=False) | TEXT,
                              max_size=5))
def test_any_text_and_numbers_encode_like_json_dumps(instruction: str, model_version: str, seq: int, values) -> None:
    jpeg = b"\xff\xd8" + b"x" * 10 + b"\xff\xd9"
    messages = [
        Frame("r", "", seq, seq, jpeg, jpeg, np.zeros(8, np.float32), instruction),
        Feature("r", "e", seq, 1, 2, 3, np.ones((2, 3), np.float16), model_version, 4, 5),
        Telemetry("r", seq, 2, "edge", values),
        Control("r", seq, 2, "instruction", instruction=instruction, params=values),
    ]
    for message in messages:
        assert encode(message, checksum=True) == reference_encode(message)
        assert decode(encode(message)) == message


def _with_fixed(data: bytes, *, flags: int, crc: int) -> bytes:
    magic, version, kind, _, header_len, body_len, _ = _FIXED.unpack_from(data)
    return _FIXED.pack(magic, version, kind, flags, header_len, body_len, crc) + data[FIXED_HEADER_BYTES:]


def test_no_crc_framing_is_strict() -> None:
    data = encode(samples()[1])
    with pytest.raises(WireFormatError, match="CRC field must be 0"):
        decode(_with_fixed(data, flags=FLAG_NO_CRC, crc=1))
    with pytest.raises(WireFormatError, match="CRC-32 mismatch"):  # flag cleared: the CRC is demanded
        decode(_with_fixed(data, flags=0, crc=0))
    for bad_flags in (0x0002, 0x8000, FLAG_NO_CRC | 0x0100):
        with pytest.raises(WireFormatError, match="unknown flags"):
            decode(_with_fixed(data, flags=bad_flags, crc=0))
    assert read_header(data).kind == samples()[1].KIND


def test_json_header_framing_stays_strict() -> None:
    data = encode(samples()[0])
    header_len = _FIXED.unpack_from(data)[4]
    header = data[FIXED_HEADER_BYTES : FIXED_HEADER_BYTES + header_len]
    body = data[FIXED_HEADER_BYTES + header_len :]
    for bad in (b" " + header, header + b" ", header + b"{}", b"", b"   "):
        framed = _FIXED.pack(WIRE_MAGIC, WIRE_VERSION, 1, FLAG_NO_CRC, len(bad), len(body), 0) + bad + body
        with pytest.raises(WireFormatError, match="JSON header is invalid"):
            decode(framed)


FLOATS = st.sampled_from([np.dtype(d) for d in ("<f2", "<f4", "<f8", ">f2", ">f4", ">f8")])


@settings(max_examples=400, deadline=None)
@given(array=hnp.arrays(FLOATS, hnp.array_shapes(min_dims=1, max_dims=3, max_side=70),
                        elements={"allow_nan": True, "allow_infinity": True}),
       transpose=st.booleans())
def test_all_finite_agrees_with_isfinite(array: np.ndarray, transpose: bool) -> None:
    if transpose:
        array = array.T
    assert all_finite(array) == bool(np.isfinite(array).all())


@pytest.mark.parametrize("dtype", ["<f2", "<f4", "<f8"])
def test_all_finite_extremes(dtype: str) -> None:
    info = np.finfo(dtype)
    edge = np.array([info.max, -info.max, info.tiny, -info.tiny, 0.0, -0.0, info.smallest_subnormal] * 20, dtype)
    assert all_finite(edge)
    for bad in (np.nan, np.inf, -np.inf):
        damaged = edge.copy()
        damaged[77] = bad
        assert not all_finite(damaged)
