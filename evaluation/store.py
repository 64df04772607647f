"""Resumable results store: one JSON line per finished episode, keyed by
(method, suite, task, d_max, seed, episode).  Appended and flushed after every episode, so an
interrupted sweep loses at most the episodes in flight (a line torn by a killed writer is moved to
<file>.torn before the next append); a restarted sweep skips finished keys."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TextIO

from evaluation.errors import ResultsStoreError

logger = logging.getLogger(__name__)

KEY_FIELDS: tuple[str, ...] = ("method", "suite", "task", "d_max", "seed", "episode")
RESULTS_FILE = "results.jsonl"


def record_key(record: dict[str, Any], fields: tuple[str, ...] = KEY_FIELDS) -> tuple[Any, ...]:
    try:
        return tuple(record[f] for f in fields)
    except KeyError as exc:
        raise ResultsStoreError(f"record lacks key field {exc.args[0]!r}; key fields: {list(fields)}") from None


class ResultsStore:
    """Append-only JSONL file of episode records (context manager)."""

    def __init__(self, path: Path, key_fields: tuple[str, ...] = KEY_FIELDS) -> None:
        self.path = Path(path)
        self.key_fields = key_fields
        self.records: dict[tuple[Any, ...], dict[str, Any]] = {}
        if self.path.exists():
            for rec in read_records(self.path, key_fields):
                self.records[record_key(rec, key_fields)] = rec
        self._fh: TextIO | None = None

    def __contains__(self, key: tuple[Any, ...]) -> bool:
        return key in self.records

    def __len__(self) -> int:
        return len(self.records)

    def add(self, record: dict[str, Any]) -> None:
        key = record_key(record, self.key_fields)
        if self._fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            _end_on_a_whole_line(self.path)
            self._fh = open(self.path, "a")
        self._fh.write(json.dumps(record, sort_keys=True) + "\n")
        self._fh.flush()
        self.records[key] = record

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> "ResultsStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _end_on_a_whole_line(path: Path) -> None:
    """Before appending: a last line without its newline gets one if it is a whole record, and is
    otherwise (a writer killed mid-line) moved to PATH.torn, so the next record starts a line of
    its own instead of being glued to the torn one."""
    if not path.exists():
        return
    with open(path, "rb") as fh:  # the usual case costs one byte: the file ends on a newline
        if fh.seek(0, 2) == 0:
            return
        fh.seek(-1, 2)
        if fh.read(1) == b"\n":
            return
    data = path.read_bytes()
    cut = data.rfind(b"\n") + 1
    tail = data[cut:]
    try:
        json.loads(tail)
    except (json.JSONDecodeError, UnicodeDecodeError):
        side = path.with_name(path.name + ".torn")
        with open(side, "ab") as fh:
            fh.write(tail + b"\n")
        with open(path, "rb+") as fh:
            fh.truncate(cut)
        logger.warning("%s: moved a torn last line (%d bytes) to %s before appending", path, len(tail), side)
        return
    with open(path, "ab") as fh:
        fh.write(b"\n")


def read_records(path: Path, key_fields: tuple[str, ...] = KEY_FIELDS) -> Iterator[dict[str, Any]]:
    """Records of a store; a torn last line (killed writer) is skipped with a warning."""
    lines = Path(path).read_text().splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                logger.warning("%s: skipping torn last line", path)
                continue
            raise ResultsStoreError(f"{path}:{i + 1}: not JSON") from None
        record_key(rec, key_fields)
        yield rec
