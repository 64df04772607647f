"""`cloudedge eval sweep --drift` through a worker process, summarised by `cloudedge eval drift`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from evaluation.drift import parse_head, summarise
from evaluation.errors import EvalConfigError
from evaluation.store import RESULTS_FILE, read_records


def _sweep(ckpts: dict[str, Path], out: Path, *extra: str) -> None:
    cmd = [sys.executable, "-m", "cloudedge", "eval", "sweep", "--methods", "cloudedge,single_path",
           "--ckpt", f"cloudedge={ckpts['cloudedge']}", "--ckpt", f"single_path={ckpts['single_path']}",
           "--suites", "pilot", "--tasks-per-suite", "1", "--d-max", "0,4", "--episodes", "2", "--seeds", "0",
           "--max-steps", "6", "--workers", "1", "--envs-per-worker", "2", "--out", str(out), "--no-progress",
           "--no-report", *extra]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]


def test_a_drift_sweep_keeps_the_outcomes_and_is_summarised(tiny_checkpoints, tmp_path) -> None:
    _sweep(tiny_checkpoints, tmp_path / "plain")
    _sweep(tiny_checkpoints, tmp_path / "drift", "--drift")
    plain = {(r["method"], r["d_max"], r["episode"]): r for r in read_records(tmp_path / "plain" / RESULTS_FILE)}
    drift = {(r["method"], r["d_max"], r["episode"]): r for r in read_records(tmp_path / "drift" / RESULTS_FILE)}
    assert plain.keys() == drift.keys() and len(drift) == 8
    for key, rec in drift.items():
        assert ("drift" in rec) == (key[0] == "cloudedge")  # vision heads only
        assert rec["success"] == plain[key]["success"] and rec["steps"] == plain[key]["steps"]
        assert rec["grasp"] == plain[key]["grasp"]  # the same trajectory, to the gripper's contacts
    assert json.loads((tmp_path / "drift" / "sweep_config.json").read_text())["drift"] is True

    rows = summarise("x", [r for r in drift.values() if r["method"] == "cloudedge"])
    assert [(r.d_max, r.episodes, r.stale_queries) for r in rows] == [(4, 2, 10)]  # 5 stale queries of 6 steps
    recs = [r for r in drift.values() if r["method"] == "cloudedge" and r["d_max"] == 4]
    assert rows[0].d_a[0] == pytest.approx(sum(r["drift"]["d_a"] for r in recs) / 2)

    base = [sys.executable, "-m", "cloudedge", "eval", "drift"]
    res = subprocess.run(base + [f"ce={tmp_path / 'drift'}", "--method", "cloudedge", "--json"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out[0]["head"] == "ce" and out[0]["d_max"] == 4 and out[0]["episodes"] == 2
    res = subprocess.run(base + [str(tmp_path / "drift"), "--method", "cloudedge"], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0 and "| D_h |" in res.stdout
    # a store without drift, an unknown method: exit 2 naming what to do
    res = subprocess.run(base + [str(tmp_path / "plain")], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--drift" in res.stderr
    res = subprocess.run(base + [str(tmp_path / "drift"), "--method", "vlash"], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2 and "valid: cloudedge" in res.stderr


def test_head_names_are_parsed() -> None:
    assert parse_head("a=x+y") == ("a", (Path("x"), Path("y")))
    assert parse_head("x") == ("x", (Path("x"),))
    with pytest.raises(EvalConfigError, match="NAME=DIR"):
        parse_head("=x")
