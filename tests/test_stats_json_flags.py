"""`--stats-json PATH` is the one spelling for "final stats to a file" (cloud, netem, record);
netem still accepts the old `--json-stats`; the demo passes it to every process and reads the
files back (nothing parsed out of logs)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cloudedge.cli import build_parser
from cloudedge.demo import STATS_FILES, DemoConfig, _summary, demo_processes

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("flag", ["--stats-json", "--json-stats"])
def test_netem_accepts_both_spellings_into_one_dest(flag: str) -> None:
    args = build_parser().parse_args(["netem", "--profile", "rtt0", flag, "out/netem.json"])
    assert args.stats_json == "out/netem.json"
    assert not hasattr(args, "json_stats")


def test_netem_help_documents_stats_json() -> None:
    netem = build_parser()._subparsers._group_actions[0].choices["netem"]  # type: ignore[union-attr]
    usage = netem.format_usage()
    assert "--stats-json PATH" in usage and "--json-stats" not in usage


def test_demo_processes_parse_and_write_their_stats_files(tmp_path: Path) -> None:
    processes = demo_processes(DemoConfig(), tmp_path, "tcp/127.0.0.1:7447")
    assert [p.name for p in processes] == ["router", "recorder", "netem", "cloud", "edge"]
    parsed = {p.name: build_parser().parse_args(p.argv[3:]) for p in processes}  # argv = python -m cloudedge ...
    assert all(args.handler is not None for args in parsed.values())
    for name in ("recorder", "netem", "cloud"):
        assert parsed[name].stats_json == str(tmp_path / f"{name}.json"), name
    assert parsed["edge"].json == str(tmp_path / "edge.json")
    assert "--json-stats" not in processes[2].argv and "--json" not in processes[1].argv
    assert set(STATS_FILES) == {f"{name}.json" for name in ("recorder", "netem", "cloud", "edge")}


def test_demo_summary_reads_the_recorder_stats_file(tmp_path: Path) -> None:
    recorder = {"written": 123, "dropped_queue_full": 0, "per_key": {"cloudedge/edge/robot0/frames": 123}}
    (tmp_path / "recorder.json").write_text(json.dumps(recorder))
    (tmp_path / "recorder.log").write_text('{"written": 999}\n')  # the log is no longer parsed
    summary = _summary(DemoConfig(), tmp_path, {"recorder": 0}, 1.0)
    assert summary["recorder"] == recorder
    (tmp_path / "recorder.json").unlink()
    assert _summary(DemoConfig(), tmp_path, {}, 1.0)["recorder"] is None  # missing: None, not a crash


def test_compose_and_docs_use_stats_json() -> None:
    compose = (ROOT / "docker-compose.yml").read_text()
    assert "--json-stats" not in compose and '"--stats-json", "/logs/netem.json"' in compose
    assert "--json-stats" not in (ROOT / "docs" / "netem.md").read_text().replace("the old name `--json-stats` still works", "")
