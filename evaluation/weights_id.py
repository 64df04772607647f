"""Which weights an episode record was run with, and whether two records name the same ones.

Since the seventeenth session a record carries `weights_sha`, the first 12 hex digits of
`policy.weights_digest.tensors_sha256` (the tensors, whatever order the file lays them out in),
and `weights_file_sha`, the same of the file's SHA-256.  Records made before then carry only
`weights_sha`, and it is the file's.  Two records name the same weights when their tensor digests
agree, or, where either lacks one, when their file digests agree: so old records keep matching the
checkpoint they were run with as long as its file is unchanged, and a re-saved identical checkpoint
matches every new record."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

SHA_DIGITS = 12


@dataclass(frozen=True)
class WeightsId:
    """`tensors`: digest of the tensors (None in records made before it existed); `file`: of the file."""

    tensors: str | None
    file: str

    def same_as(self, other: "WeightsId") -> bool:
        if self.tensors is not None and other.tensors is not None:
            return self.tensors == other.tensors
        return self.file == other.file

    def __str__(self) -> str:
        return self.tensors if self.tensors is not None else f"{self.file} (file)"


def weights_sha(checkpoint_dir: Path) -> str:
    """First 12 hex digits of the digest of a checkpoint's tensors (identifies the weights)."""
    from policy.checkpoint import WEIGHTS_FILE
    from policy.weights_digest import tensors_sha256

    return tensors_sha256(Path(checkpoint_dir) / WEIGHTS_FILE)[:SHA_DIGITS]


def weights_file_sha(checkpoint_dir: Path) -> str:
    """First 12 hex digits of the SHA-256 of a checkpoint's weights file (what records made before
    the seventeenth session call `weights_sha`)."""
    from policy.checkpoint import WEIGHTS_FILE

    h = hashlib.sha256()
    with open(Path(checkpoint_dir) / WEIGHTS_FILE, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:SHA_DIGITS]


def checkpoint_id(checkpoint_dir: Path) -> WeightsId:
    return WeightsId(tensors=weights_sha(checkpoint_dir), file=weights_file_sha(checkpoint_dir))


def record_id(record: dict[str, Any]) -> WeightsId | None:
    """The weights a record names (None: it names none)."""
    if "weights_file_sha" in record:
        return WeightsId(tensors=str(record["weights_sha"]), file=str(record["weights_file_sha"]))
    if record.get("weights_sha") is not None:
        return WeightsId(tensors=None, file=str(record["weights_sha"]))
    return None


def distinct_weights(ids: Iterable[WeightsId]) -> list[WeightsId]:
    """The first of every set of ids that name the same weights: an id with a tensors' digest is
    keyed by it, one without by the tensors' digest of any id with its file digest, else by the
    file digest alone (one file holds one set of tensors)."""
    ids = list(ids)
    tensors_of_file = {i.file: i.tensors for i in ids if i.tensors is not None}
    first: dict[tuple[str, str], WeightsId] = {}
    for i in ids:
        tensors = i.tensors if i.tensors is not None else tensors_of_file.get(i.file)
        first.setdefault(("tensors", tensors) if tensors is not None else ("file", i.file), i)
    return list(first.values())
