"""A digest of a safetensors file's tensors, independent of how the file lays them out.

Two saves of the same weights need not give the same file: `safetensors` writes its JSON header
from a hash map, so the header's key order (and with it the file's bytes and SHA-256) can differ
between two saves of identical tensors.  `tensors_sha256` hashes, for every tensor in name order,
its name, dtype, shape and data bytes, and nothing else (not the `__metadata__` entry), so it names
the weights rather than the file.  Read with the standard library only (no torch, no copy of the
tensors beyond one at a time)."""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path

from policy.errors import CheckpointError

METADATA_KEY = "__metadata__"
_HEADER_LEN_BYTES = 8
_MAX_HEADER_BYTES = 100 << 20  # safetensors itself refuses headers above 100 MB


def _read_header(fh, path: Path) -> tuple[dict, int]:
    raw = fh.read(_HEADER_LEN_BYTES)
    if len(raw) != _HEADER_LEN_BYTES:
        raise CheckpointError(f"{path}: not a safetensors file (shorter than its header length)")
    (n,) = struct.unpack("<Q", raw)
    if n > _MAX_HEADER_BYTES:
        raise CheckpointError(f"{path}: not a safetensors file (header length {n} bytes)")
    try:
        header = json.loads(fh.read(n))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: not a safetensors file (header: {exc})") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{path}: not a safetensors file (header is not an object)")
    return header, _HEADER_LEN_BYTES + n


def tensors_sha256(path: Path) -> str:
    """Hex SHA-256 over the tensors of the safetensors file at `path` in name order (module
    docstring).  Raises CheckpointError naming the file and what is wrong with it."""
    path = Path(path)
    size = path.stat().st_size
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        header, data_start = _read_header(fh, path)
        for name in sorted(k for k in header if k != METADATA_KEY):
            entry = header[name]
            try:
                dtype, shape, (begin, end) = entry["dtype"], entry["shape"], entry["data_offsets"]
            except (KeyError, TypeError, ValueError):
                raise CheckpointError(f"{path}: tensor {name!r} has no dtype / shape / data_offsets") from None
            if not (isinstance(begin, int) and isinstance(end, int) and 0 <= begin <= end
                    and data_start + end <= size):
                raise CheckpointError(f"{path}: tensor {name!r} has data_offsets {[begin, end]} outside the file")
            h.update(json.dumps([name, dtype, shape]).encode())
            fh.seek(data_start + begin)
            h.update(fh.read(end - begin))
    return h.hexdigest()
