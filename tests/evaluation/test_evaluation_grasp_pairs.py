"""`cloudedge eval compare --grasp`: the paired cross-table of grasp outcomes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from evaluation.compare import parse_group
from evaluation.errors import EvalConfigError
from evaluation.grasp_pairs import format_grasp_transitions, grasp_transitions
from grasp_records import NO_CLOSE, PUSH, write_grasp_records

_MISSED = {"goal": "PickPlace", "target": "red_cube", "target_lift_max_m": 0.0,
           "first_close": {"nearest": "red_cube", "target_xy_m": 0.06}}


def _write(d: Path, episodes: list[tuple[bool, dict[str, Any] | None]]) -> Path:
    return write_grasp_records(d, [("goal/t", ok, grasp) for ok, grasp in episodes])


def test_counts_each_pair_of_categories_and_leaves_out_pushes_and_old_records(tmp_path: Path) -> None:
    # episodes 0-3 picks; 4 a push (left out); 5 has no grasp summary in the base (left out)
    base = _write(tmp_path / "base", [(True, _MISSED), (False, _MISSED), (False, _MISSED), (False, NO_CLOSE),
                                      (False, PUSH), (False, None)])
    new = _write(tmp_path / "new", [(False, NO_CLOSE), (False, NO_CLOSE), (True, _MISSED), (False, NO_CLOSE),
                                    (True, PUSH), (True, _MISSED)])
    [t] = grasp_transitions([parse_group(f"old={base}"), parse_group(f"new={new}")])
    assert t.episodes == 4 and t.base == "old" and t.name == "new"
    assert t.counts == {("success", "no_close"): 1, ("missed", "no_close"): 1, ("missed", "success"): 1,
                        ("no_close", "no_close"): 1}
    table = format_grasp_transitions([t])
    assert "4 paired pick episodes" in table
    # rows are the base's categories, columns this head's; totals both ways
    assert "| first close > 2.5 cm from the target | 1 | 1 | 2 |" in table
    assert "| total | 1 | 3 | 4 |" in table


def test_groups_pair_head_by_head_and_unequal_groups_are_refused(tmp_path: Path) -> None:
    a1 = _write(tmp_path / "a1", [(False, _MISSED)])
    a2 = _write(tmp_path / "a2", [(True, _MISSED)])
    b1 = _write(tmp_path / "b1", [(False, NO_CLOSE)])
    b2 = _write(tmp_path / "b2", [(False, NO_CLOSE)])
    [t] = grasp_transitions([parse_group(f"A={a1},{a2}"), parse_group(f"B={b1},{b2}")])
    assert t.counts == {("missed", "no_close"): 1, ("success", "no_close"): 1}  # a1-b1, a2-b2, not a1-b2
    with pytest.raises(EvalConfigError, match="as many heads as the base"):
        grasp_transitions([parse_group(f"A={a1},{a2}"), parse_group(f"B={b1}")])
    old = _write(tmp_path / "old", [(False, None)])
    with pytest.raises(EvalConfigError, match="no paired pick episode has a grasp summary"):
        grasp_transitions([parse_group(str(old)), parse_group(str(b1))])


def test_cli_prints_the_cross_table_and_puts_it_in_the_json(tmp_path: Path) -> None:
    base = _write(tmp_path / "base", [(True, _MISSED), (False, _MISSED)])
    new = _write(tmp_path / "new", [(False, NO_CLOSE), (True, _MISSED)])
    cmd = [sys.executable, "-m", "cloudedge", "eval", "compare", "--grasp", f"old={base}", f"new={new}"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "Grasp outcome of new (across) where old had each (down), 2 paired pick episodes" in out.stdout
    out = subprocess.run(cmd + ["--json"], capture_output=True, text=True, timeout=60)
    rows = json.loads(out.stdout)
    assert "grasp" not in rows[0]
    assert rows[1]["grasp"]["counts"] == [{"base": "missed", "this": "success", "episodes": 1},
                                          {"base": "success", "this": "no_close", "episodes": 1}]
