"""A report over several results dirs: shared episodes counted once, mixed heads refused, `--from`
picks the dir a method comes from, `--suites` keeps some suites."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from evaluation.errors import EvalConfigError
from evaluation.report_inputs import gather_records, parse_take
from evaluation.store import RESULTS_FILE


def _recs(method: str, suite: str, weights: str, successes: list[bool], first: int = 0) -> list[dict]:
    return [{"method": method, "suite": suite, "task": f"{suite}/t", "d_max": 10, "seed": 0, "episode": first + i,
             "success": s, "steps": 10, "weights_sha": weights, "weights_file_sha": "f" + weights}
            for i, s in enumerate(successes)]


def _store(d: Path, recs: list[dict]) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    (d / RESULTS_FILE).write_text("".join(json.dumps(r) + "\n" for r in recs))
    return d


def test_an_episode_two_dirs_hold_alike_is_counted_once(tmp_path) -> None:
    a = _store(tmp_path / "a", _recs("cloudedge", "spatial", "w1", [True, False]) + _recs("vlash", "spatial", "v", [True]))
    b = _store(tmp_path / "b", _recs("cloudedge", "spatial", "w1", [False, True, True], first=1))
    recs = gather_records([a, b])
    ce = sorted(r["episode"] for r in recs if r["method"] == "cloudedge")
    assert ce == [0, 1, 2, 3] and sum(r["method"] == "vlash" for r in recs) == 1


def test_an_episode_with_two_outcomes_is_an_error(tmp_path) -> None:
    a = _store(tmp_path / "a", _recs("cloudedge", "spatial", "w1", [True]))
    b = _store(tmp_path / "b", _recs("cloudedge", "spatial", "w1", [False]))
    with pytest.raises(EvalConfigError, match="both hold the episode .*--from cloudedge=DIR"):
        gather_records([a, b])


def test_one_method_from_two_heads_is_refused_unless_from_picks_one(tmp_path) -> None:
    base = _store(tmp_path / "full", _recs("cloudedge", "spatial", "old", [True, True])
                  + _recs("vlash", "spatial", "v", [False, True]))
    new = _store(tmp_path / "new", _recs("cloudedge", "spatial", "new", [False, False, False], first=5))
    with pytest.raises(EvalConfigError, match=r"method cloudedge: the results ran different weights \(old in .*full, "
                                              r"new in .*new\); choose one dir for it with --from cloudedge=DIR"):
        gather_records([base, new])
    recs = gather_records([base], take={"cloudedge": new})  # the dir of --from is read without --results
    assert sorted((r["method"], r["weights_sha"]) for r in recs) == [("cloudedge", "new")] * 3 + [("vlash", "v")] * 2
    # shared episodes of the dropped head do not clash with the taken one
    clash = _store(tmp_path / "clash", _recs("cloudedge", "spatial", "new", [True, True]))
    assert len(gather_records([base, clash], take={"cloudedge": clash})) == 4


def test_methods_filter_comes_before_the_weights_check(tmp_path) -> None:
    base = _store(tmp_path / "full", _recs("cloudedge", "spatial", "old", [True]) + _recs("vlash", "spatial", "v", [True]))
    new = _store(tmp_path / "new", _recs("cloudedge", "spatial", "new", [False], first=5))
    # cloudedge ran two heads, but a report of vlash alone does not need --from cloudedge
    recs = gather_records([base, new], methods=["vlash"])
    assert [(r["method"], r["weights_sha"]) for r in recs] == [("vlash", "v")]
    assert len(gather_records([base, new], take={"cloudedge": new}, methods=["vlash"])) == 1
    with pytest.raises(EvalConfigError, match=r"--methods 'vlash,oft': \['oft'\] not in the results; "
                                              r"valid: \['cloudedge', 'vlash'\]"):
        gather_records([base, new], methods=["vlash", "oft"])
    with pytest.raises(EvalConfigError, match="different weights"):
        gather_records([base, new], methods=["cloudedge"])


def test_from_a_dir_without_the_method_and_the_suites_filter(tmp_path) -> None:
    a = _store(tmp_path / "a", _recs("cloudedge", "spatial", "w", [True]) + _recs("cloudedge", "long", "w", [False])
               + _recs("vlash", "spatial", "v", [True]))
    with pytest.raises(EvalConfigError, match=r"--from single_path=.*: no single_path records there; "
                                              r"methods there: \['cloudedge', 'vlash'\]"):
        gather_records([a], take={"single_path": a})
    assert {(r["method"], r["suite"]) for r in gather_records([a], suites=["long"])} == {("cloudedge", "long")}
    with pytest.raises(EvalConfigError, match="no vlash records there in the chosen suites"):
        gather_records([a], take={"vlash": a}, suites=["long"])
    with pytest.raises(EvalConfigError, match="no results.jsonl there"):
        gather_records([tmp_path / "missing"])


def test_parse_take() -> None:
    assert parse_take(["cloudedge=results/x", " vlash = y "]) == {"cloudedge": Path("results/x"), "vlash": Path("y")}
    for bad in (["cloudedge"], ["=x"], ["cloudedge="]):
        with pytest.raises(EvalConfigError, match="expected METHOD=DIR"):
            parse_take(bad)
    with pytest.raises(EvalConfigError, match="named twice"):
        parse_take(["a=x", "a=y"])


def test_report_cli_from_and_suites(tmp_path) -> None:
    base = _store(tmp_path / "full", _recs("cloudedge", "spatial", "old", [True, True])
                  + _recs("vlash", "spatial", "v", [False, True]) + _recs("vlash", "goal", "v", [True]))
    new = _store(tmp_path / "new", _recs("cloudedge", "spatial", "new", [False, True]))
    cmd = [sys.executable, "-m", "cloudedge", "eval", "report", "--results", str(base), str(new),
           "--out", str(tmp_path / "rep"), "--json"]
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--from cloudedge=DIR" in bad.stderr
    res = subprocess.run(cmd + ["--from", f"cloudedge={new}", "--suites", "spatial"], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    cells = {(c["method"], c["suite"]): c["success_pct"] for c in json.loads(res.stdout)["summary"]["cells"]}
    assert cells == {("cloudedge", "spatial"): 50.0, ("vlash", "spatial"): 50.0}
    bad = subprocess.run(cmd + ["--suites", "spatial,moon"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "['moon'] unknown; valid: ['spatial'" in bad.stderr


def test_runtime_report_takes_a_rerun_policy_beside_stored_baseline_trials(tmp_path) -> None:
    def trials(d: Path, policy: str, weights: str, successes: list[bool]) -> Path:
        d.mkdir(parents=True, exist_ok=True)
        recs = [{"policy": policy, "variant": "dynamic", "rtt_ms": 1000, "episode": i, "success": s,
                 "weights_sha": weights, "weights_file_sha": "f" + weights} for i, s in enumerate(successes)]
        with open(d / "runtime.jsonl", "a") as fh:
            fh.write("".join(json.dumps(r) + "\n" for r in recs))
        return d

    old = trials(trials(tmp_path / "old", "cloudedge", "w0", [False, False]), "single-path", "s", [False, True])
    new = trials(tmp_path / "new", "cloudedge", "w1", [True, True])
    cmd = [sys.executable, "-m", "cloudedge", "eval", "runtime-report", "--results", str(old), str(new)]
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "choose one dir for cloudedge with --from cloudedge=DIR" in bad.stderr
    doc = tmp_path / "doc.md"
    doc.write_text("<!-- BEGIN runtime-table -->\n<!-- END runtime-table -->\n")
    res = subprocess.run(cmd[:-1] + ["--from", f"cloudedge={new}", "--update-doc", str(doc), "--json"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout)
    assert out["trials"] == {"cloudedge": 2, "single-path": 2}
    assert "| cloudedge | not run/100 (n=2) |" in out["table"] and "| single-path | not run/50 (n=2) |" in out["table"]
    assert out["table"] in doc.read_text()
