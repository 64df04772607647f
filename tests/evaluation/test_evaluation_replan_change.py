"""bench/replan_change.py: per-d_max means of the records' `replan` field, split by outcome."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench_support import load_bench

ROOT = Path(__file__).resolve().parents[2]


def _bench():
    return load_bench("replan_change")


def _rec(d_max: int, ok: bool, n: int, pos: float, grip: float, flips: int) -> dict:
    return {"method": "cloudedge", "suite": "goal", "task": "goal/t", "d_max": d_max, "seed": 0, "episode": 0,
            "success": ok, "replan": {"n": n, "position": pos, "rotation": 0.0, "gripper": grip,
                                      "gripper_flips": flips, "command": None if pos is None else 2 * pos}}


def test_summary_means_and_flip_rate() -> None:
    recs = [_rec(0, True, 100, 0.2, 0.1, 2), _rec(0, False, 300, 0.4, 0.3, 10), _rec(10, False, 50, 0.1, 0.0, 0),
            _rec(10, False, 0, None, None, 0)]  # no re-plan: not counted
    out = _bench().summarise(recs)
    assert out[0]["episodes"] == 2 and out[0]["successes"] == 1
    assert out[0]["all"]["position"] == pytest.approx(0.3) and out[0]["all"]["flips_per_100"] == pytest.approx(3.0)
    assert out[0]["success"]["gripper"] == pytest.approx(0.1) and out[0]["failure"]["position"] == pytest.approx(0.4)
    assert out[0]["all"]["relative"] == pytest.approx(0.5)
    assert out[10]["episodes"] == 1 and out[10]["success"]["position"] is None


def test_cli_merges_dirs_and_skips_old_records(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    old = {k: v for k, v in _rec(0, False, 1, 0.1, 0.1, 0).items() if k != "replan"}
    old["episode"] = 1  # a record from before `replan` existed
    for d, recs in ((a, [_rec(0, True, 10, 0.5, 0.2, 1), old]),
                    (b, [_rec(10, False, 10, 0.1, 0.4, 0)])):
        d.mkdir()
        (d / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    cmd = [sys.executable, str(ROOT / "bench" / "replan_change.py"), f"head={a}+{b}"]
    out = subprocess.run(cmd + ["--json"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)["head"]
    assert res["skipped_without_replan"] == 1 and set(res["per_d_max"]) == {"0", "10"}
    table = subprocess.run(cmd, capture_output=True, text=True, timeout=60).stdout
    assert "| head | 0 | 1 | 1 | 0.500 | 0.500 | 0.200 | 10.00 | 0.500 / – |" in table and "1 records without" in table
    bad = subprocess.run(cmd[:2] + [str(a)], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "NAME=DIR" in bad.stderr
