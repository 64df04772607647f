"""`cloudedge eval compare --landing`: where each head's first closes land, per task."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from evaluation.compare import parse_group
from evaluation.errors import EvalConfigError
from evaluation.landing import ALL_TASKS, format_task_landings, task_landings
from grasp_records import NO_CLOSE, PUSH, write_grasp_records as _write


def _close(dist_m: float, dx_m: float, dy_m: float) -> dict[str, Any]:
    return {"goal": "PickPlace", "target": "red_cube", "target_lift_max_m": 0.0,
            "first_close": {"nearest": "red_cube", "target_xy_m": dist_m, "offset_xy_m": [dx_m, dy_m]}}


def test_counts_closes_near_ones_medians_and_bias_per_head_and_task(tmp_path: Path) -> None:
    # goal/a: episodes 0-2; goal/b: 3; 4 a push and 5 without a grasp summary in one head (both left out)
    a = _write(tmp_path / "a", [("goal/a", True, _close(0.01, -0.01, 0.0)), ("goal/a", False, _close(0.05, -0.04, 0.03)),
                                ("goal/a", False, NO_CLOSE), ("goal/b", False, _close(0.03, 0.02, -0.02)),
                                ("goal/a", False, PUSH), ("goal/a", True, _close(0.0, 0.0, 0.0))])
    b = _write(tmp_path / "b", [("goal/a", False, NO_CLOSE), ("goal/a", False, NO_CLOSE),
                                ("goal/a", False, NO_CLOSE), ("goal/b", True, _close(0.02, 0.01, 0.01)),
                                ("goal/a", True, PUSH), ("goal/a", True, None)])
    rows = task_landings([parse_group(f"A={a}"), parse_group(f"B={b}")])
    by = {(r.group, r.task): r for r in rows}
    ra = by[("A", "goal/a")]
    assert (ra.episodes, ra.successes, ra.closes, ra.near) == (3, 1, 2, 1)
    assert ra.median_cm == pytest.approx(3.0) and ra.offset_median_cm == pytest.approx((-2.5, 1.5))
    rb = by[("B", "goal/a")]
    assert (rb.episodes, rb.closes, rb.near, rb.median_cm, rb.offset_median_cm) == (3, 0, 0, None, None)
    assert by[("A", "goal/b")].near == 0 and by[("B", "goal/b")].near == 1  # 3 cm > 2.5 cm; 2 cm within
    table = format_task_landings(rows)
    assert "| goal/a | A #0 | 3 | 1 | 2 | 1 | 3.0 cm | -2.5 / +1.5 cm | 0 | 0 | – |" in table
    assert "| goal/a | B #0 | 3 | 0 | 0 | 0 | – | – | 0 | 0 | – |" in table
    # rows of one task keep the groups' order; each head's pooled row comes last
    assert table.index("| goal/a | A #0") < table.index("| goal/a | B #0") < table.index("| goal/b | A #0")
    pooled = by[("A", ALL_TASKS)]
    assert (pooled.episodes, pooled.closes, pooled.near, pooled.median_cm) == (4, 3, 1, pytest.approx(3.0))
    assert table.index(f"| {ALL_TASKS} | A #0 | 4 | 1 | 3 | 1 | 3.0 cm |") > table.index("| goal/b | B #0")


def test_counts_lifts_and_drops_and_the_release_distance_from_the_place_site(tmp_path: Path) -> None:
    def lifted(site_m: float | None) -> dict[str, Any]:
        g = _close(0.01, 0.0, 0.0) | {"target_lift_max_m": 0.12}
        g["first_release"] = None if site_m is None else {"site_xy_m": site_m, "offset_xy_m": [0.0, 0.0]}
        return g

    # a success that lifted; two drops (released 10 and 30 cm from the site); one lifted, never opened
    a = _write(tmp_path / "a", [("goal/a", True, lifted(0.01)), ("goal/a", False, lifted(0.10)),
                                ("goal/a", False, lifted(0.30)), ("goal/a", False, lifted(None) | {"opens_after_lift": 0}),
                                ("goal/a", False, _close(0.01, 0.0, 0.0))])
    [row] = task_landings([parse_group(f"A={a}")])
    assert (row.lifted, row.dropped, row.release_site_median_cm) == (4, 2, pytest.approx(20.0))
    assert row.to_dict()["dropped"] == 2
    assert "| 4 | 2 | 20.0 cm |" in format_task_landings([row])


def test_a_d_max_filter_keeps_only_those_episodes(tmp_path: Path) -> None:
    a = _write(tmp_path / "a", [("goal/a", True, _close(0.01, 0.0, 0.0)), ("goal/a", False, NO_CLOSE)])
    with open(a / "results.jsonl") as fh:
        recs = [json.loads(line) for line in fh]
    recs[1]["d_max"] = 40
    (a / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    [row] = task_landings([parse_group(str(a))], d_max={40})
    assert (row.episodes, row.closes, row.successes) == (1, 0, 0)
    [row] = task_landings([parse_group(str(a))])
    assert (row.episodes, row.closes, row.successes) == (2, 1, 1)


def test_records_without_a_pick_grasp_summary_are_refused(tmp_path: Path) -> None:
    old = _write(tmp_path / "old", [("goal/a", False, None), ("goal/a", False, PUSH)])
    with pytest.raises(EvalConfigError, match="no paired pick episode has a grasp summary"):
        task_landings([parse_group(str(old))])


def test_cli_prints_the_landing_table_and_puts_each_groups_heads_in_the_json(tmp_path: Path) -> None:
    a1 = _write(tmp_path / "a1", [("goal/a", True, _close(0.01, 0.0, -0.01))])
    a2 = _write(tmp_path / "a2", [("goal/a", False, _close(0.04, 0.04, 0.0))])
    b = _write(tmp_path / "b", [("goal/a", False, NO_CLOSE)])
    cmd = [sys.executable, "-m", "cloudedge", "eval", "compare", "--landing", f"A={a1},{a2}", f"B={b}"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "| goal/a | A #1 | 1 | 0 | 1 | 0 | 4.0 cm | +4.0 / +0.0 cm | 0 | 0 | – |" in out.stdout
    out = subprocess.run(cmd + ["--json"], capture_output=True, text=True, timeout=60)
    rows = json.loads(out.stdout)
    assert [x["head"] for x in rows[0]["landing"]] == [0, 1]
    assert rows[1]["landing"] == [{"group": "B", "head": 0, "task": "goal/a", "episodes": 1, "successes": 0,
                                   "closes": 0, "near": 0, "median_cm": None, "offset_median_cm": None,
                                   "lifted": 0, "dropped": 0, "release_site_median_cm": None}]


def test_compare_loads_each_heads_records_once_for_all_three_tables(tmp_path: Path, monkeypatch, capsys) -> None:
    import evaluation.compare as compare
    from cloudedge.cli import build_parser
    from evaluation.grasp_pairs import grasp_transitions

    a = _write(tmp_path / "a", [("goal/a", True, _close(0.01, 0.0, -0.01)), ("goal/a", False, NO_CLOSE)])
    b = _write(tmp_path / "b", [("goal/a", False, NO_CLOSE), ("goal/a", True, _close(0.02, 0.01, 0.0))])
    groups = [parse_group(f"A={a}"), parse_group(f"B={b}")]
    records = compare.load_group_records(groups)
    # the tables from records loaded once are the tables each function loads for itself
    assert task_landings(groups, records=records) == task_landings(groups)
    assert grasp_transitions(groups, records=records) == grasp_transitions(groups)
    assert ([r.to_dict() for r in compare.compare_groups(groups, records=records)]
            == [r.to_dict() for r in compare.compare_groups(groups)])
    with pytest.raises(EvalConfigError, match=r"records: \[1\] heads per group, the groups have \[1, 1\]"):
        task_landings(groups, records=records[:1])
    loads: list[Any] = []
    real = compare.load_head_records

    def counting(dirs, method=None, d_max=None):  # type: ignore[no-untyped-def]
        loads.append(tuple(dirs))
        return real(dirs, method, d_max)

    monkeypatch.setattr(compare, "load_head_records", counting)
    args = build_parser().parse_args(["eval", "compare", "--grasp", "--landing", f"A={a}", f"B={b}"])
    assert args.handler(args) == 0
    assert "| goal/a |" in capsys.readouterr().out
    assert sorted(loads) == sorted([(a,), (b,)])  # once per head, not once per table
