"""Wire codec: exact round trips of every message kind, and fuzzing that every malformed input
(truncated, oversized, bit-flipped, random, well-framed garbage) is rejected with WireError."""

from __future__ import annotations

import json
import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.codec import FIXED_HEADER_BYTES, WIRE_MAGIC, WireLimits, decode, encode, read_header
from common.errors import WireError, WireFormatError, WireSizeError, WireValueError
from common.messages import (
    MESSAGE_TYPES, Action, Control, ControlCommand, Feature, Frame, MessageKind, RobotState, Telemetry,
    to_log_dict,
)

JPEG = b"\xff\xd8\xff\xe0" + bytes(range(256)) * 4 + b"\xff\xd9"
RNG = np.random.default_rng(7)


def samples() -> list:
    return [
        Frame("robot-0", "ep-1", 41, 1_700_000_000_000_000_001, JPEG, JPEG[:-2] + b"\x00\xff\xd9",
              RNG.standard_normal(8).astype(np.float32), "put the red cube in the box", "pick.red"),
        Feature("robot-0", "ep-1", 7, 1_700_000_000_100_000_000, 41, 1_700_000_000_000_000_001,
                RNG.standard_normal((56, 256)).astype(np.float16), "backbone-v3@abc", 1_500_000, 22_000_000,
                "pick.red", "cloud-a"),
        Action("robot-0", "ep-1", 42, 5, RNG.standard_normal((8, 7)).astype(np.float32), 41, 1_700_000_000_000_000_001),
        Action("robot-1", "", 0, 5, np.zeros(7, np.float32)),
        RobotState("robot-0", "ep-1", 3, 9, np.linspace(0, 1, 7), np.zeros(7), np.array([0.4, 0.0, 0.3]),
                   np.array([1.0, 0.0, 0.0, 0.0]), 0.04),
        Telemetry("robot-0", 11, 12, "edge", {"feature_age_ms": 31.5, "mode": "nominal", "fallback": False, "overruns": 2}),
        Control("robot-0", 1, 2, ControlCommand.EPISODE_START, "ep-2", "open the drawer", "drawer.open", {"seed": 3}),
        Control("robot-0", 2, 3, "episode_stop"),
    ]


@pytest.mark.parametrize("message", samples(), ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(message) -> None:
    data = encode(message)
    back = decode(data)
    assert back == message and type(back) is type(message)
    assert encode(back) == data  # canonical: re-encoding gives the same bytes
    assert decode(data, expect=type(message)) == message
    head = read_header(data)
    assert head.kind == message.KIND and head.fields["seq"] == message.seq
    json.dumps(to_log_dict(message))  # the log view is plain JSON


def test_every_kind_is_covered() -> None:
    assert {type(m) for m in samples()} == set(MESSAGE_TYPES.values())


def test_decoded_arrays_are_read_only_views() -> None:
    feature = samples()[1]
    back = decode(encode(feature))
    assert back.features.dtype == np.float16 and back.features.shape == (56, 256)
    with pytest.raises(ValueError):
        back.features[0, 0] = 1.0


def test_expect_rejects_other_kinds() -> None:
    with pytest.raises(WireValueError, match="expected a Feature"):
        decode(encode(samples()[0]), expect=Feature)


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: Frame("robot/0", "", 0, 0, JPEG, JPEG, np.zeros(8), ""), "robot_id"),
        (lambda: Frame("r", "", -1, 0, JPEG, JPEG, np.zeros(8), ""), "seq"),
        (lambda: Frame("r", "", 0, 0, b"PNG", JPEG, np.zeros(8), ""), "agent_jpeg"),
        (lambda: Frame("r", "", 0, 0, JPEG, JPEG, np.zeros(9), ""), "proprio"),
        (lambda: Frame("r", "", 0, 0, JPEG, JPEG, np.array([np.nan] * 8), ""), "non-finite"),
        (lambda: Feature("r", "", 0, 0, 0, 0, np.full((2, 2), 1e6), "v", 0, 0), "non-finite"),  # fp16 overflow
        (lambda: Feature("r", "", 0, 0, 0, 0, np.zeros(4, np.float16), "v", 0, 0), "dimension"),
        (lambda: Action("r", "", 0, 0, np.zeros((2, 3, 4))), "dimension"),
        (lambda: Action("r", "", 0, 0, np.zeros(0)), "non-empty"),
        (lambda: RobotState("r", "", 0, 0, np.zeros(7), np.zeros(6), np.zeros(3), np.zeros(4), 0.0), "joint_velocities"),
        (lambda: Telemetry("r", 0, 0, "edge", {"x": [1, 2]}), "values"),
        (lambda: Telemetry("r", 0, 0, "edge", {"x": float("inf")}), "finite"),
        (lambda: Control("r", 0, 0, "dance"), "valid commands: episode_start"),
        (lambda: Control("r", 0, 0, "episode_start"), "episode_id"),
    ],
)
def test_invalid_messages_are_refused_at_construction(build, match) -> None:
    with pytest.raises(WireValueError, match=match):
        build()


def test_limits_apply_to_encode_and_decode() -> None:
    feature = samples()[1]
    data = encode(feature)
    small = WireLimits(max_message_bytes=len(data) - 1)
    with pytest.raises(WireSizeError):
        encode(feature, limits=small)
    with pytest.raises(WireSizeError):
        decode(data, limits=small)
    with pytest.raises(WireSizeError):
        decode(data, limits=WireLimits(max_header_bytes=16))
    with pytest.raises(WireValueError):
        WireLimits(max_message_bytes=4)


ENCODED = [encode(m) for m in samples()]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(index=st.sampled_from(range(len(ENCODED))), data=st.data())
def test_truncated_messages_are_rejected(index: int, data) -> None:
    blob = ENCODED[index]
    cut = data.draw(st.integers(0, len(blob) - 1))
    with pytest.raises(WireError):
        decode(blob[:cut])


@settings(max_examples=300, deadline=None)
@given(index=st.sampled_from(range(len(ENCODED))), extra=st.binary(min_size=1, max_size=64))
def test_oversized_messages_are_rejected(index: int, extra: bytes) -> None:
    with pytest.raises(WireError):
        decode(ENCODED[index] + extra)


CHECKSUMMED = [encode(m, checksum=True) for m in samples()]


@settings(max_examples=500, deadline=None)
@given(index=st.sampled_from(range(len(CHECKSUMMED))), data=st.data())
def test_bit_flips_are_rejected_with_crc(index: int, data) -> None:
    blob = bytearray(CHECKSUMMED[index])
    bit = data.draw(st.integers(0, len(blob) * 8 - 1))
    blob[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(WireError):
        decode(bytes(blob))


@settings(max_examples=500, deadline=None)
@given(index=st.sampled_from(range(len(ENCODED))), data=st.data())
def test_bit_flips_without_crc_are_rejected_or_valid(index: int, data) -> None:
    """Without the CRC (the default) a flip is caught by the framing and validation or yields a
    valid message of the same kind; flips in the fixed header (flags, CRC field) are caught."""
    blob = bytearray(ENCODED[index])
    bit = data.draw(st.integers(0, len(blob) * 8 - 1))
    blob[bit // 8] ^= 1 << (bit % 8)
    try:
        message = decode(bytes(blob))
    except WireError:
        return
    assert bit >= FIXED_HEADER_BYTES * 8, "a flip in the fixed header went unnoticed"
    assert message.KIND == samples()[index].KIND and decode(encode(message)) == message


@settings(max_examples=300, deadline=None)
@given(blob=st.binary(max_size=4096))
def test_random_bytes_are_rejected(blob: bytes) -> None:
    with pytest.raises(WireError):
        decode(blob)


def _frame(kind: int, header: bytes, body: bytes) -> bytes:
    crc = zlib.crc32(body, zlib.crc32(header))
    return struct.pack("<4sBBHIII", WIRE_MAGIC, 1, kind, 0, len(header), len(body), crc) + header + body


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=12), inner, max_size=4),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(kind=st.integers(0, 255), header=JSON_VALUES, body=st.binary(max_size=256))
def test_well_framed_garbage_is_rejected(kind: int, header, body: bytes) -> None:
    """Correct magic, lengths and CRC around arbitrary JSON: the typed error, nothing else."""
    with pytest.raises(WireError):
        decode(_frame(kind, json.dumps(header).encode(), body))


@settings(max_examples=300, deadline=None)
@given(index=st.sampled_from(range(len(ENCODED))), data=st.data())
def test_mutated_fields_are_rejected_or_valid(index: int, data) -> None:
    """Replace one header value (CRC recomputed): either WireError or a valid message of the kind."""
    blob = ENCODED[index]
    head = read_header(blob)
    header = {"fields": dict(head.fields), "buffers": [dict(b) for b in head.buffers]}
    section = data.draw(st.sampled_from(["fields", "buffers"] if header["buffers"] else ["fields"]))
    if section == "fields":
        key = data.draw(st.sampled_from(sorted(header["fields"])))
        header["fields"][key] = data.draw(JSON_VALUES)
    else:
        entry = data.draw(st.sampled_from(header["buffers"]))
        entry[data.draw(st.sampled_from(sorted(entry)))] = data.draw(JSON_VALUES)
    body = blob[FIXED_HEADER_BYTES + head.header_len :]
    try:
        message = decode(_frame(int(head.kind), json.dumps(header).encode(), body))
    except WireError:
        return
    assert message.KIND == head.kind and decode(encode(message)) == message


def test_non_standard_json_constants_are_rejected() -> None:
    blob = ENCODED[5]
    head = read_header(blob)
    header = json.dumps({"fields": head.fields, "buffers": head.buffers}).replace("31.5", "NaN").encode()
    with pytest.raises(WireFormatError, match="constant"):
        decode(_frame(MessageKind.TELEMETRY, header, b""))


def test_deeply_nested_json_is_rejected() -> None:
    header = b"[" * 50_000 + b"]" * 50_000
    with pytest.raises(WireError):
        decode(_frame(MessageKind.TELEMETRY, header, b""), limits=WireLimits(max_header_bytes=200_000))


@settings(max_examples=200, deadline=None)
@given(
    array=st.sampled_from(["<f2", "<f4", "<f8", "<i8", "|u1", "|b1"]).flatmap(
        lambda dt: st.lists(st.integers(0, 5), min_size=0, max_size=3).map(
            lambda shape: np.ones(shape, dtype=np.dtype(dt))
        )
    ),
    data=st.data(),
)
def test_ndarray_records_round_trip_and_reject_damage(array: np.ndarray, data) -> None:
    """The MCAP ndarray channel format: exact round trip; truncation and random bytes → WireError."""
    from common.arrays import decode_ndarray, encode_ndarray

    blob = encode_ndarray(array)
    back = decode_ndarray(blob)
    assert back.dtype == array.dtype and back.shape == array.shape and back.tobytes() == array.tobytes()
    cut = data.draw(st.integers(0, len(blob) - 1))
    with pytest.raises(WireError):
        decode_ndarray(blob[:cut])
    with pytest.raises(WireError):
        decode_ndarray(blob + b"\x00")
    with pytest.raises(WireError):
        decode_ndarray(data.draw(st.binary(max_size=64)).replace(b"CEND", b"XXXX"))
