"""The CloudEdge wire format: bytes <-> `common.messages` types.

Layout of one message (all integers little-endian):

    offset  size  field
    0       4     magic b"CEDG"
    4       1     format version (WIRE_VERSION = 1)
    5       1     message kind (common.messages.MessageKind)
    6       2     flags: 0, or FLAG_NO_CRC (0x0001); other bits reserved, must be 0
    8       4     header_len: bytes of the JSON header
    12      4     body_len: bytes of the buffers that follow the header
    16      4     CRC-32 (zlib) of everything after these 20 bytes; 0 when FLAG_NO_CRC is set
    20      ...   JSON header (UTF-8 object): {"fields": {...}, "buffers": [...]}
    ...     ...   buffers, back to back, in the order the header lists them

`fields` holds the message's scalar fields by name; `buffers` lists, in order, each byte blob
as `{"name", "nbytes"}` and each array as `{"name", "nbytes", "dtype", "shape"}`.
Decoding checks the magic, version, kind, flags, exact total length, CRC (when present; see
`encode` for why it is optional), JSON shape, the
exact field and buffer names for the kind, the dtype allow-list and declared dtype, shape vs
byte count, and every value (via the message's own validation). Any failure raises a
`common.errors.WireError` subclass; nothing read from the wire is ever executed or used to
construct anything but the declared message type.
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass, fields
from operator import attrgetter
from typing import Any, TypeVar, overload

from common.arrays import from_descriptor, to_wire_array
from common.errors import WireError, WireFormatError, WireSizeError, WireValueError
from common.messages import MESSAGE_TYPES, Message, MessageKind

WIRE_MAGIC = b"CEDG"
WIRE_VERSION = 1
_FIXED = struct.Struct("<4sBBHIII")
FIXED_HEADER_BYTES = _FIXED.size  # 20
FLAG_NO_CRC = 0x0001  # flags bit 0: the CRC field is 0 and unchecked (integrity left to the transport)

M = TypeVar("M")


@dataclass(frozen=True)
class WireLimits:
    """Size limits enforced on both encode and decode."""

    max_message_bytes: int = 8 * 1024 * 1024  # whole message, fixed header included
    max_header_bytes: int = 64 * 1024  # JSON header

    def __post_init__(self) -> None:
        if not isinstance(self.max_message_bytes, int) or self.max_message_bytes <= FIXED_HEADER_BYTES:
            raise WireValueError(f"max_message_bytes must be an int > {FIXED_HEADER_BYTES}, got {self.max_message_bytes!r}")
        if not isinstance(self.max_header_bytes, int) or self.max_header_bytes < 2:
            raise WireValueError(f"max_header_bytes must be an int >= 2, got {self.max_header_bytes!r}")


DEFAULT_LIMITS = WireLimits()


@dataclass(frozen=True)
class WireHeader:
    """The decoded framing of a message, without building the message."""

    kind: MessageKind
    version: int
    fields: dict[str, Any]  # scalar fields as sent (unvalidated beyond JSON types)
    buffers: list[dict[str, Any]]  # buffer descriptors as sent
    header_len: int
    body_len: int


class _Layout:
    """Per-type constants of the wire layout, computed once (the hot path only fills values in)."""

    __slots__ = ("buffer_names", "scalar_names", "scalar_set", "get_scalars", "field_prefixes", "blobs", "arrays")

    def __init__(self, cls: type) -> None:
        blobs, arrays = tuple(cls.BLOBS), dict(cls.ARRAYS)  # type: ignore[attr-defined]
        self.buffer_names = blobs + tuple(arrays)
        self.scalar_names = tuple(f.name for f in fields(cls) if f.name not in self.buffer_names)
        self.scalar_set = frozenset(self.scalar_names)
        self.get_scalars = attrgetter(*self.scalar_names) if len(self.scalar_names) > 1 else (
            lambda message, name=self.scalar_names[0]: (getattr(message, name),)
        )
        # '{"fields":{"robot_id":' then ',"episode_id":' ...: exactly what _JSON_ENCODER writes
        self.field_prefixes = tuple(
            ('{"fields":{' if i == 0 else ",") + _json_str(name) + ":" for i, name in enumerate(self.scalar_names)
        )
        self.blobs = tuple((name, '{"name":' + _json_str(name) + ',"nbytes":') for name in blobs)
        self.arrays = tuple(
            (name, dtype, '{"name":' + _json_str(name) + ',"nbytes":', ',"dtype":' + _json_str(dtype) + ',"shape":[')
            for name, dtype in arrays.items()
        )


def _json_value(value: Any) -> str:
    """One scalar field as _JSON_ENCODER writes it (int and str, the common cases, without it)."""
    kind = type(value)
    if kind is int:
        return int.__repr__(value)
    if kind is str:
        return _json_str(value)
    return _JSON_ENCODER.encode(value)  # float, dict, ...: rare, and the encoder's rules (no NaN) apply


def encode(message: Message, *, limits: WireLimits = DEFAULT_LIMITS, checksum: bool = False) -> bytes:
    """Serialise a message; raises `WireSizeError` when it exceeds `limits`.

    `checksum=True` adds the CRC-32 (flags 0, as every message before the flag existed); the
    default sets `FLAG_NO_CRC` and leaves integrity to the transport (TCP/TLS/QUIC below
    Zenoh), which saves a pass over the bytes on both ends. `decode` reads both forms.

    The message was validated when it was built (it is frozen), so nothing is validated again
    here. The JSON header is assembled from per-type constant pieces; the bytes are exactly
    those of `json.dumps(header, separators=(",", ":"))` (tested), so the format is unchanged.
    """
    cls = type(message)
    layout = _LAYOUTS.get(cls)
    if layout is None:
        if MESSAGE_TYPES.get(getattr(cls, "KIND", None)) is not cls:  # type: ignore[arg-type]
            raise WireValueError(f"cannot encode {cls.__name__}; valid types: {', '.join(t.__name__ for t in MESSAGE_TYPES.values())}")
        layout = _layout(cls)
    parts: list[str] = []
    try:
        for prefix, value in zip(layout.field_prefixes, layout.get_scalars(message)):
            parts.append(prefix)
            parts.append(_json_value(value))
    except (TypeError, ValueError) as exc:
        raise WireValueError(f"cannot encode {cls.__name__} header: {exc}") from exc
    parts.append('},"buffers":[')
    chunks: list[bytes | memoryview] = []
    body_len = 0
    for name, head in layout.blobs:
        blob = getattr(message, name)
        parts.append(head if not chunks else "," + head)
        parts.append(f"{len(blob)}}}")
        chunks.append(blob)
        body_len += len(blob)
    for name, _dtype, head, tail in layout.arrays:
        array = getattr(message, name)  # validated at construction: declared LE dtype, C order
        if not array.flags.c_contiguous:
            array = to_wire_array(array)
        view = memoryview(array).cast("B") if array.size else memoryview(b"")
        parts.append(head if not chunks else "," + head)
        parts.append(f"{len(view)}{tail}{','.join(map(str, array.shape))}]}}")
        chunks.append(view)
        body_len += len(view)
    parts.append("]}")
    header = "".join(parts).encode()
    total = FIXED_HEADER_BYTES + len(header) + body_len
    if len(header) > limits.max_header_bytes:
        raise WireSizeError(f"{cls.__name__} header of {len(header)} bytes exceeds {limits.max_header_bytes}")
    if total > limits.max_message_bytes:
        raise WireSizeError(f"{cls.__name__} of {total} bytes exceeds the {limits.max_message_bytes}-byte limit")
    if checksum:
        crc = zlib.crc32(header)
        for chunk in chunks:
            crc = zlib.crc32(chunk, crc)
        flags = 0
    else:
        crc, flags = 0, FLAG_NO_CRC
    fixed = _FIXED.pack(WIRE_MAGIC, WIRE_VERSION, cls.KIND, flags, len(header), body_len, crc)  # type: ignore[attr-defined]
    return b"".join((fixed, header, *chunks))


def _reject_constant(name: str) -> Any:
    raise WireFormatError(f"JSON header holds the non-standard constant {name}")


_JSON_DECODER = json.JSONDecoder(parse_constant=_reject_constant)
_scan_json = _JSON_DECODER.scan_once  # (str, index) -> (value, end); StopIteration when no value
_KINDS: dict[int, MessageKind] = {int(kind): kind for kind in MessageKind}
_JSON_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
_json_str = json.encoder.encode_basestring_ascii  # what _JSON_ENCODER (ensure_ascii) writes for a str
_LAYOUTS: dict[type, _Layout] = {}
_BLOB_KEYS = frozenset(("name", "nbytes"))
_ARRAY_KEYS = frozenset(("name", "nbytes", "dtype", "shape"))


def _layout(cls: type) -> _Layout:
    """The cached layout of a message type."""
    layout = _LAYOUTS.get(cls)
    if layout is None:
        layout = _LAYOUTS[cls] = _Layout(cls)
    return layout


def read_header(data: bytes | bytearray | memoryview, *, limits: WireLimits = DEFAULT_LIMITS) -> WireHeader:
    """Validate the framing (magic, version, flags, lengths, CRC when present, JSON) and return it."""
    view = memoryview(data)
    if view.ndim != 1 or view.itemsize != 1:
        view = view.cast("B")
    return WireHeader(*_parse_framing(view, limits))


_HEADER_KEYS = frozenset(("fields", "buffers"))


def _parse_framing(
    view: memoryview, limits: WireLimits
) -> tuple[MessageKind, int, dict[str, Any], list[Any], int, int]:
    size = len(view)
    if size > limits.max_message_bytes:
        raise WireSizeError(f"message of {size} bytes exceeds the {limits.max_message_bytes}-byte limit")
    if size < FIXED_HEADER_BYTES:
        raise WireFormatError(f"message of {size} bytes is shorter than the {FIXED_HEADER_BYTES}-byte header")
    magic, version, kind_code, flags, header_len, body_len, crc = _FIXED.unpack_from(view)
    if magic != WIRE_MAGIC:
        raise WireFormatError(f"bad magic {bytes(magic)!r}, expected {WIRE_MAGIC!r}")
    if version != WIRE_VERSION:
        raise WireFormatError(f"unsupported wire version {version}, this build reads {WIRE_VERSION}")
    kind = _KINDS.get(kind_code)
    if kind is None:
        raise WireFormatError(
            f"unknown message kind {kind_code}; valid kinds: {', '.join(f'{k.value}={k.name}' for k in MessageKind)}"
        )
    if flags & ~FLAG_NO_CRC:
        raise WireFormatError(f"unknown flags {flags:#06x}; valid: {FLAG_NO_CRC:#06x} (no CRC) or 0")
    if header_len > limits.max_header_bytes:
        raise WireSizeError(f"JSON header of {header_len} bytes exceeds {limits.max_header_bytes}")
    if FIXED_HEADER_BYTES + header_len + body_len != size:
        raise WireFormatError(
            f"length mismatch: header says {FIXED_HEADER_BYTES}+{header_len}+{body_len} bytes, message has {size}"
        )
    if not flags:
        if zlib.crc32(view[FIXED_HEADER_BYTES:]) != crc:
            raise WireFormatError("CRC-32 mismatch: message corrupted")
    elif crc != 0:
        raise WireFormatError(f"CRC field must be 0 when flag {FLAG_NO_CRC:#06x} (no CRC) is set, got {crc:#010x}")
    try:
        text = str(view[FIXED_HEADER_BYTES : FIXED_HEADER_BYTES + header_len], "utf-8")
        header, json_end = _scan_json(text, 0)  # the C scanner; JSONDecoder.decode adds two regex calls
    except WireError:
        raise
    except StopIteration:
        raise WireFormatError("JSON header is invalid: expecting a value at offset 0") from None
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError, huge ints
        raise WireFormatError(f"JSON header is invalid: {exc}") from None
    if json_end != len(text):
        raise WireFormatError(f"JSON header is invalid: extra data at offset {json_end}")
    if not isinstance(header, dict) or header.keys() != _HEADER_KEYS:
        raise WireFormatError("JSON header must be an object with exactly 'fields' and 'buffers'")
    if not isinstance(header["fields"], dict) or not isinstance(header["buffers"], list):
        raise WireFormatError("'fields' must be an object and 'buffers' a list")
    return kind, version, header["fields"], header["buffers"], header_len, body_len


@overload
def decode(data: bytes | bytearray | memoryview, *, limits: WireLimits = ..., expect: None = None) -> Message: ...
@overload
def decode(data: bytes | bytearray | memoryview, *, limits: WireLimits = ..., expect: type[M]) -> M: ...


def decode(
    data: bytes | bytearray | memoryview, *, limits: WireLimits = DEFAULT_LIMITS, expect: type[Any] | None = None
) -> Any:
    """Parse and validate one message. `expect` additionally demands a message type.

    Arrays in the result are read-only views into `data` (no copy).
    """
    view = memoryview(data)
    if view.ndim != 1 or view.itemsize != 1:
        view = view.cast("B")
    kind, _version, head_fields, head_buffers, header_len, body_len = _parse_framing(view, limits)
    cls = MESSAGE_TYPES[kind]
    if expect is not None and cls is not expect:
        raise WireValueError(f"expected a {expect.__name__} message, got {cls.__name__}")
    layout = _LAYOUTS.get(cls) or _layout(cls)
    names = layout.buffer_names
    if len(head_buffers) != len(names):
        raise WireFormatError(f"{cls.__name__} carries buffers {list(names)}, message lists {len(head_buffers)}")
    values: dict[str, Any] = {}
    offset = FIXED_HEADER_BYTES + header_len
    end = offset + body_len
    arrays = cls.ARRAYS
    for name, desc in zip(names, head_buffers):
        if type(desc) is not dict or desc.get("name") != name:
            raise WireFormatError(f"{cls.__name__} buffer {name!r} expected, got {desc!r:.80}")
        nbytes = desc.get("nbytes")
        if type(nbytes) is not int or nbytes < 0 or offset + nbytes > end:
            raise WireFormatError(f"buffer {name!r} has an invalid length {nbytes!r}")
        chunk = view[offset : offset + nbytes]
        offset += nbytes
        want = arrays.get(name)
        if want is None:
            if desc.keys() != _BLOB_KEYS:
                raise WireFormatError(f"blob {name!r} descriptor has unexpected keys {sorted(desc)}")
            values[name] = bytes(chunk)
        else:
            if desc.keys() != _ARRAY_KEYS:
                raise WireFormatError(f"array {name!r} descriptor has unexpected keys {sorted(desc)}")
            if desc["dtype"] != want:
                raise WireValueError(f"array {name!r} must have dtype {want}, got {desc['dtype']!r}")
            values[name] = from_descriptor(desc, chunk)
    if offset != end:
        raise WireFormatError(f"buffers cover {offset - FIXED_HEADER_BYTES - header_len} of {body_len} body bytes")
    if head_fields.keys() != layout.scalar_set:
        scalar_names = layout.scalar_set
        missing, extra = set(scalar_names) - set(head_fields), set(head_fields) - set(scalar_names)
        raise WireFormatError(f"{cls.__name__} fields mismatch (missing {sorted(missing)}, unexpected {sorted(extra)[:8]})")
    values.update(head_fields)
    try:
        return cls(**values)
    except WireError:
        raise
    except (TypeError, ValueError, OverflowError, AttributeError) as exc:
        raise WireValueError(f"invalid {cls.__name__}: {exc}") from None
