"""Safetensors helpers for tests: re-writing a file with its header's keys in another order (the
same tensors in a file with other bytes, as two saves of identical weights can give;
policy/weights_digest.py), and asserting that two checkpoints hold exactly the same tensors."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path


def resave_header_reversed(src_dir: Path, dst_dir: Path, file_name: str = "model.safetensors") -> None:
    """Copy the checkpoint dir `src_dir` to `dst_dir`, its weights file's header keys reversed."""
    shutil.copytree(src_dir, dst_dir)
    raw = (src_dir / file_name).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    data = raw[8 + n:]
    text = json.dumps({k: header[k] for k in reversed(list(header))}, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)  # safetensors pads its header to 8 bytes
    (dst_dir / file_name).write_bytes(struct.pack("<Q", len(text)) + text + data)


def assert_same_checkpoint_weights(a: Path, b: Path, subdirs: tuple[str, ...] = ("",),
                                   file_name: str = "model.safetensors") -> None:
    """The weights file in each subdir of checkpoint dirs `a` and `b` holds exactly the same tensors
    (same names, bit-equal values)."""
    import torch
    from safetensors.torch import load_file

    for sub in subdirs:
        x = load_file(str(a / sub / file_name))
        y = load_file(str(b / sub / file_name))
        assert x.keys() == y.keys(), sub
        for k in x:
            torch.testing.assert_close(x[k], y[k], atol=0, rtol=0, msg=f"{sub or '.'}:{k}")
