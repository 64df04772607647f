"""`cloudedge bench faults` end to end on one short scenario: exit code, JSON on stdout and in --json."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from cloudedge import bench_commands


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cloudedge")
    bench_commands.register(p.add_subparsers(dest="command"))
    return p


def test_bench_faults_writes_the_scenario_table_as_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "faults.json"
    args = parser().parse_args(["bench", "faults", "--scenarios", "loss-burst", "--loss-burst-s", "0.5", "--settle-s",
                                "0.5", "--no-record", "--out", str(tmp_path), "--json", str(out)])
    assert args.handler(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    (row,) = printed["scenarios"]
    assert row["scenario"] == "loss-burst" and row["released"] and row["engage_ms"] is not None
    assert printed["exit_codes"] and set(printed["exit_codes"].values()) == {0}


def test_bad_bench_arguments_fail_fast_naming_the_field(capsys: pytest.CaptureFixture[str]) -> None:
    args = parser().parse_args(["bench", "faults", "--scenarios", "meteor-strike"])
    assert args.handler(args) == 2
    assert "--scenarios" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser().parse_args(["bench", "soak", "--robots", "0"])
    assert "--robots: must be an integer > 0" in capsys.readouterr().err


def test_router_runs_one_fifo_level_below_the_robots(tmp_path) -> None:
    """Equal SCHED_FIFO priorities never preempt each other: a restarted router at the robots'
    level held a robot's loop 32-57 ms late on 2 cores (docs/reliability.md)."""
    from cloudedge.reliability import System, SystemConfig

    system = System(SystemConfig(out_dir=tmp_path, robots=1, rt_priority=10))
    assert system._argv("router")[:3] == ["chrt", "-f", "9"]
    robot = system._argv("robot0")
    assert robot[robot.index("--rt-priority") + 1] == "10"
    assert System(SystemConfig(out_dir=tmp_path, rt_priority=0))._argv("router")[0] != "chrt"
