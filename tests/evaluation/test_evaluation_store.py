"""The resumable results store after a killed writer: a torn last line is set aside, not glued
to the next record (which would make the file unreadable and lose that record too)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from evaluation.store import RESULTS_FILE, ResultsStore, read_records


def _rec(episode: int) -> dict:
    return {"method": "cloudedge", "suite": "goal", "task": "goal/t", "d_max": 0, "seed": 0,
            "episode": episode, "success": episode % 2 == 0}


def test_a_torn_last_line_is_set_aside_before_the_next_record(tmp_path: Path, caplog) -> None:
    path = tmp_path / RESULTS_FILE
    whole = "".join(json.dumps(_rec(e), sort_keys=True) + "\n" for e in range(2))
    path.write_text(whole + json.dumps(_rec(2))[:25])  # the writer was killed mid-line
    with caplog.at_level(logging.WARNING, logger="evaluation.store"):
        with ResultsStore(path) as store:
            assert len(store) == 2
            store.add(_rec(3))
    assert [r["episode"] for r in read_records(path)] == [0, 1, 3]
    assert path.read_text().startswith(whole)
    assert (tmp_path / (RESULTS_FILE + ".torn")).read_text() == json.dumps(_rec(2))[:25] + "\n"
    assert "torn" in caplog.text
    with ResultsStore(path) as again:  # and it resumes from there
        assert len(again) == 3


def test_a_whole_last_record_without_its_newline_is_kept(tmp_path: Path) -> None:
    path = tmp_path / RESULTS_FILE
    path.write_text(json.dumps(_rec(0)) + "\n" + json.dumps(_rec(1)))  # e.g. edited by hand
    with ResultsStore(path) as store:
        store.add(_rec(2))
    assert [r["episode"] for r in read_records(path)] == [0, 1, 2]
    assert not (tmp_path / (RESULTS_FILE + ".torn")).exists()
