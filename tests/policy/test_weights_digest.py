"""The tensors' digest names the weights, not the file: it ignores the header's key order and the
metadata, follows every byte, dtype and shape, and refuses what is not a safetensors file."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from policy.errors import CheckpointError
from policy.weights_digest import tensors_sha256
from tests.safetensors_support import resave_header_reversed

DTYPE_NAMES = {torch.float32: "F32", torch.float16: "F16", torch.int64: "I64"}


def _tensors() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {"b.weight": torch.randn(3, 4, generator=g), "a.bias": torch.randn(5, generator=g).half(),
            "c.count": torch.arange(6).reshape(2, 3)}


def _save(d: Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str] | None = None) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(d / "model.safetensors"), metadata=metadata)
    return d / "model.safetensors"


def _independent_digest(path: Path) -> str:
    """The digest's definition, computed from the tensors safetensors loads (not from the file)."""
    h = hashlib.sha256()
    for name, t in sorted(load_file(str(path)).items()):
        h.update(json.dumps([name, DTYPE_NAMES[t.dtype], list(t.shape)]).encode())
        h.update(t.contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def test_digest_is_the_tensors_in_name_order(tmp_path: Path) -> None:
    path = _save(tmp_path / "a", _tensors(), {"format": "x"})
    assert tensors_sha256(path) == _independent_digest(path)


def test_header_order_and_metadata_do_not_matter(tmp_path: Path) -> None:
    path = _save(tmp_path / "a", _tensors(), {"format": "x"})
    resave_header_reversed(tmp_path / "a", tmp_path / "b")
    other = tmp_path / "b" / "model.safetensors"
    assert path.read_bytes() != other.read_bytes()
    assert tensors_sha256(path) == tensors_sha256(other)
    assert tensors_sha256(_save(tmp_path / "c", _tensors(), {"format": "y", "more": "z"})) == tensors_sha256(path)


def test_any_change_to_a_tensor_changes_the_digest(tmp_path: Path) -> None:
    base = tensors_sha256(_save(tmp_path / "base", _tensors()))
    changed = _tensors()
    changed["b.weight"][2, 3] += 1e-6
    reshaped = _tensors()
    reshaped["b.weight"] = reshaped["b.weight"].reshape(4, 3).contiguous()
    retyped = _tensors()
    retyped["c.count"] = retyped["c.count"].to(torch.int32)
    renamed = _tensors()
    renamed["d.bias"] = renamed.pop("a.bias")
    digests = {tensors_sha256(_save(tmp_path / n, t)) for n, t in
               [("changed", changed), ("reshaped", reshaped), ("retyped", retyped), ("renamed", renamed)]}
    assert len(digests) == 4 and base not in digests


@pytest.mark.parametrize("content, needle", [
    (b"\x01\x02", "shorter than its header length"),
    ((1 << 40).to_bytes(8, "little"), "header length"),
    ((4).to_bytes(8, "little") + b"{{{{", "header"),
    ((2).to_bytes(8, "little") + b"[]", "not an object"),
    ((9).to_bytes(8, "little") + b'{"t": {}}', "no dtype / shape / data_offsets"),
    ((62).to_bytes(8, "little") + b'{"t": {"dtype": "F32", "shape": [4], "data_offsets": [0, 16]}}' + b"\0" * 8,
     "outside the file"),
], ids=["short", "huge_header", "bad_json", "not_object", "no_offsets", "past_end"])
def test_a_bad_file_is_named(tmp_path: Path, content: bytes, needle: str) -> None:
    path = tmp_path / "model.safetensors"
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match=needle) as err:
        tensors_sha256(path)
    assert str(path) in str(err.value)
