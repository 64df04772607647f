"""A tiny sweep end to end: interrupted, resumed without redoing finished episodes, reported;
and the same through worker processes and the CLI."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from evaluation.methods import MethodSpec
from evaluation.report import write_report
from evaluation.store import RESULTS_FILE, read_records, record_key
from evaluation.sweep import SweepConfig, run_sweep


class _Stop(Exception):
    pass


def _cfg(ckpts: dict[str, Path], workers: int) -> SweepConfig:
    methods = (MethodSpec("cloudedge", str(ckpts["cloudedge"]), "vision", seeds=(0, 1)),
               MethodSpec("single_path", str(ckpts["single_path"]), "chunk", exec_horizon=8))
    return SweepConfig(methods=methods, suites=("pilot",), d_max=(0, 5), episodes_per_task=1, tasks_per_suite=1,
                       max_steps=4, workers=workers, envs_per_worker=2, group_size=2)


def test_interrupted_sweep_resumes_without_redoing_episodes(tiny_checkpoints, tmp_path, caplog) -> None:
    cfg = _cfg(tiny_checkpoints, workers=0)  # 2 methods: (2 + 1 seeds) × 2 d_max = 6 episodes
    seen: list[tuple] = []

    def stop_after_three(rec: dict) -> None:
        seen.append(record_key(rec))
        if len(seen) == 3:
            raise _Stop

    with pytest.raises(_Stop):
        run_sweep(cfg, tmp_path, progress=False, on_record=stop_after_three)
    assert len(list(read_records(tmp_path / RESULTS_FILE))) == 3
    again: list[tuple] = []
    with caplog.at_level(logging.INFO, logger="evaluation.sweep"):
        result = run_sweep(cfg, tmp_path, progress=False, on_record=lambda r: again.append(record_key(r)))
    # without the bar the progress is logged; its last line says the sweep finished
    assert any(r.getMessage().startswith("sweep: 6/6 (100.0 %), 3 this run") for r in caplog.records)
    assert result["planned"] == 6 and result["skipped"] == 3 and result["ran"] == 3
    assert not set(again) & set(seen)
    records = list(read_records(tmp_path / RESULTS_FILE))
    assert len({record_key(r) for r in records}) == len(records) == 6
    assert all(r["steps"] <= 4 for r in records)

    rep = write_report(records, tmp_path / "report")
    for f in ("summary.csv", "summary.json", "table1.md", "curves.md", "fig3_success_vs_dmax.png"):
        assert (tmp_path / "report" / f).stat().st_size > 0, f
    cells = rep["summary"]["cells"]
    ce = [c for c in cells if c["method"] == "cloudedge"]
    assert {c["seeds"] for c in ce} == {2} and all(c["episodes"] == 2 for c in ce)
    assert "CloudEdge" in (tmp_path / "report" / "table1.md").read_text()
    # one d_max only: no curve to draw, so no Figure 3
    one = [r for r in records if r["d_max"] == records[0]["d_max"]]
    rep1 = write_report(one, tmp_path / "report1")
    assert not (tmp_path / "report1" / "fig3_success_vs_dmax.png").exists()
    assert "fig3_success_vs_dmax.png" not in rep1["files"]


def test_worker_processes_and_cli(tiny_checkpoints, tmp_path) -> None:
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "cloudedge", "eval", "sweep", "--methods", "cloudedge,single_path",
           "--ckpt", f"cloudedge={tiny_checkpoints['cloudedge']}", "--ckpt", f"single_path={tiny_checkpoints['single_path']}",
           "--suites", "pilot", "--tasks-per-suite", "1", "--d-max", "0,5", "--episodes", "1", "--seeds", "0",
           "--max-steps", "3", "--workers", "2", "--envs-per-worker", "1", "--out", str(out), "--no-progress", "--json"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads(res.stdout)
    assert summary["ran"] == 4 and summary["planned"] == 4
    assert "fig3_success_vs_dmax.png" in summary["files"]
    assert len(list(read_records(out / RESULTS_FILE))) == 4  # (resuming is covered in-process above)


def test_cli_rejects_bad_input_naming_the_field(tmp_path) -> None:
    base = [sys.executable, "-m", "cloudedge", "eval", "sweep", "--out", str(tmp_path)]
    for extra, needle in ((["--methods", "nope"], "valid:"), (["--d-max", "0,x"], "--d-max"),
                          (["--preset", "huge"], "valid:"), (["--ckpt-root", str(tmp_path)], "checkpoint missing"),
                          (["--ensemble-decay", "0.5"], "add it to --methods"),
                          (["--methods", "cloudedge_ensemble", "--ensemble-decay", "2"], "ensemble_decay=2.0 must lie")):
        res = subprocess.run(base + extra, capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and needle in res.stderr, (extra, res.stderr)


def test_resume_refuses_results_from_other_weights(tiny_checkpoints, tmp_path) -> None:
    from evaluation.errors import ResultsStoreError
    from evaluation.store import ResultsStore

    with ResultsStore(tmp_path / RESULTS_FILE) as store:
        store.add({"method": "cloudedge", "suite": "pilot", "task": "pilot/bear_in_box_static", "d_max": 0,
                   "seed": 0, "episode": 0, "success": True, "steps": 3, "weights_sha": "0123456789ab"})
    with pytest.raises(ResultsStoreError, match="another --out"):
        run_sweep(_cfg(tiny_checkpoints, workers=0), tmp_path, progress=False)


def test_resume_matches_weights_by_their_tensors(tiny_checkpoints, tmp_path) -> None:
    """A re-saved identical checkpoint (other file bytes) resumes into its records; records made
    before the tensors' digest existed (the file's sha as `weights_sha`) resume with the unchanged
    file and are refused with a re-saved one, since nothing then says the weights are the same."""
    from evaluation.errors import ResultsStoreError
    from evaluation.weights_id import weights_file_sha
    from tests.safetensors_support import resave_header_reversed

    resaved = tmp_path / "resaved"
    resave_header_reversed(tiny_checkpoints["cloudedge"], resaved)

    def one(ckpt: Path) -> SweepConfig:
        return SweepConfig(methods=(MethodSpec("cloudedge", str(ckpt), "vision", seeds=(0,)),), suites=("pilot",),
                           d_max=(0,), episodes_per_task=1, tasks_per_suite=1, max_steps=3, workers=0,
                           envs_per_worker=1, group_size=1)

    out = tmp_path / "new"
    assert run_sweep(one(tiny_checkpoints["cloudedge"]), out, progress=False)["ran"] == 1
    (rec,) = read_records(out / RESULTS_FILE)
    assert rec["weights_file_sha"] == weights_file_sha(tiny_checkpoints["cloudedge"]) != weights_file_sha(resaved)
    assert run_sweep(one(resaved), out, progress=False)["skipped"] == 1

    old = tmp_path / "old"
    old.mkdir()
    legacy = {k: v for k, v in rec.items() if k != "weights_file_sha"}
    legacy["weights_sha"] = rec["weights_file_sha"]
    (old / RESULTS_FILE).write_text(json.dumps(legacy) + "\n")
    assert run_sweep(one(tiny_checkpoints["cloudedge"]), old, progress=False)["skipped"] == 1
    with pytest.raises(ResultsStoreError, match=rf"weights \['{legacy['weights_sha']} \(file\)'\].*another --out"):
        run_sweep(one(resaved), old, progress=False)


def test_resume_names_stored_records_from_other_hosts(monkeypatch) -> None:
    import torch

    from common.machine import cpu_model, host_label
    from evaluation.sweep import current_host_label, other_hosts

    monkeypatch.delenv("CLOUDEDGE_EVAL_THREADS", raising=False)
    here = current_host_label()
    assert here == host_label({"cpu_model": cpu_model(), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                               "torch_threads": 1})
    mine = {"cpu_model": cpu_model(), "cpu_capability": torch.backends.cpu.get_cpu_capability(), "torch_threads": 1}
    intel = {"cpu_model": "Intel Xeon", "cpu_capability": "AVX512", "torch_threads": 1}
    recs = [{"host": mine}, {"host": intel}, {"host": intel}, {"host": dict(mine, torch_threads=2)}, {}]
    assert other_hosts(recs, here) == {"Intel Xeon (AVX512, 1 torch thread)": 2,
                                       host_label(dict(mine, torch_threads=2)): 1}
    assert other_hosts(recs[:1] + recs[-1:], here) == {}  # records without a host say nothing


def test_resume_refuses_results_with_another_ensemble_decay(tiny_checkpoints, tmp_path) -> None:
    import dataclasses

    from evaluation.errors import ResultsStoreError

    ens = MethodSpec("cloudedge_ensemble", str(tiny_checkpoints["cloudedge"]), "vision", ensemble_decay=0.5)
    cfg = dataclasses.replace(_cfg(tiny_checkpoints, workers=0), methods=(ens,), d_max=(0,))
    run_sweep(cfg, tmp_path, progress=False)
    assert {r["ensemble_decay"] for r in read_records(tmp_path / RESULTS_FILE)} == {0.5}
    other = dataclasses.replace(cfg, methods=(dataclasses.replace(ens, ensemble_decay=0.8),), d_max=(0, 5))
    with pytest.raises(ResultsStoreError, match=r"ensemble_decay \[0.5\], this sweep uses 0.8"):
        run_sweep(other, tmp_path, progress=False)


def test_records_carry_the_gripper_output_and_a_resume_refuses_the_other(tiny_checkpoints, tmp_path) -> None:
    """The same weights executed with a binary gripper are another policy: the record says which,
    and a sweep into records of the other setting refuses (records from before the field count as
    continuous)."""
    import shutil

    from evaluation.errors import ResultsStoreError
    from policy.checkpoint import set_gripper_output

    ckpt = tmp_path / "ckpt"
    shutil.copytree(tiny_checkpoints["cloudedge"], ckpt)
    assert set_gripper_output(ckpt, "continuous") == "binary"  # the presets' since the nineteenth session

    one = SweepConfig(methods=(MethodSpec("cloudedge", str(ckpt), "vision", seeds=(0,)),), suites=("pilot",),
                      d_max=(0,), episodes_per_task=1, tasks_per_suite=1, max_steps=3, workers=0,
                      envs_per_worker=1, group_size=1)
    assert run_sweep(one, tmp_path / "a", progress=False)["ran"] == 1
    (rec,) = read_records(tmp_path / "a" / RESULTS_FILE)
    assert rec["gripper_output"] == "continuous"
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    (legacy / RESULTS_FILE).write_text(json.dumps({k: v for k, v in rec.items() if k != "gripper_output"}) + "\n")
    assert run_sweep(one, legacy, progress=False)["skipped"] == 1
    assert set_gripper_output(ckpt, "binary") == "continuous"
    for out in (tmp_path / "a", legacy):
        with pytest.raises(ResultsStoreError, match="gripper_output"):
            run_sweep(one, out, progress=False)
    assert run_sweep(one, tmp_path / "b", progress=False)["ran"] == 1
    (rec,) = read_records(tmp_path / "b" / RESULTS_FILE)
    assert rec["gripper_output"] == "binary"


def test_gate_preset_is_the_documented_recipe_gate() -> None:
    """`--preset gate` plans the 160 episodes the gates of docs/training.md ran with explicit flags
    (`--methods cloudedge --suites spatial,goal --d-max 0,10 --episodes 5 --seeds 0,1`)."""
    from evaluation.methods import resolve_methods
    from evaluation.presets import get_preset
    from evaluation.sweep import plan

    pre = get_preset("gate")
    cfg = SweepConfig(methods=tuple(resolve_methods(list(pre.methods), cloudedge_seeds=pre.cloudedge_seeds)),
                      suites=pre.suites, d_max=pre.d_max, episodes_per_task=pre.episodes_per_task)
    flags = SweepConfig(methods=tuple(resolve_methods(["cloudedge"], cloudedge_seeds=(0, 1))),
                        suites=("spatial", "goal"), d_max=(0, 10), episodes_per_task=5)
    keys = [record_key({"method": m.name, **j.to_dict()}) for m, j in plan(cfg)]
    assert len(keys) == len(set(keys)) == 160
    assert keys == [record_key({"method": m.name, **j.to_dict()}) for m, j in plan(flags)]


def test_delay_gate_preset_is_the_full_sweeps_gate_subset() -> None:
    """`--preset delay_gate` plans the 480 episodes the W = 21 / W = 41 gates of docs/training.md ran as
    `--preset full --suites spatial,goal --methods cloudedge --d-max 0,10,20,40 --seeds 0,1,2`, and they
    are a subset of the full preset's CloudEdge episodes (so the stores pair with a full sweep's)."""
    from evaluation.methods import resolve_methods
    from evaluation.presets import get_preset
    from evaluation.sweep import plan

    def keys(pre_name: str, **override: object) -> list[tuple]:
        pre = get_preset(pre_name)
        fields = {"suites": pre.suites, "d_max": pre.d_max, "episodes_per_task": pre.episodes_per_task,
                  "methods": pre.methods, "seeds": pre.cloudedge_seeds, **override}
        cfg = SweepConfig(methods=tuple(resolve_methods(list(fields["methods"]), cloudedge_seeds=fields["seeds"])),
                          suites=fields["suites"], d_max=fields["d_max"],
                          episodes_per_task=fields["episodes_per_task"])
        return [record_key({"method": m.name, **j.to_dict()}) for m, j in plan(cfg)]

    gate = keys("delay_gate")
    assert len(gate) == len(set(gate)) == 480
    assert gate == keys("full", suites=("spatial", "goal"), methods=("cloudedge",), d_max=(0, 10, 20, 40),
                        seeds=(0, 1, 2))
    assert set(gate) <= set(keys("full"))


def test_ablation_preset_runs_every_row_at_the_same_seeds_and_episodes() -> None:
    """`--preset ablation` plans Table 2a: CloudEdge and the four ablations, 60 episodes each, on
    the same (task, episode, seed) triples, so the rows differ only in the weights."""
    from collections import Counter

    from evaluation.methods import resolve_methods
    from evaluation.presets import get_preset
    from evaluation.sweep import plan

    pre = get_preset("ablation")
    methods = resolve_methods(list(pre.methods), cloudedge_seeds=pre.cloudedge_seeds)
    jobs = plan(SweepConfig(methods=tuple(methods), suites=pre.suites, d_max=pre.d_max,
                            episodes_per_task=pre.episodes_per_task))
    per_method = Counter(m.name for m, _ in jobs)
    assert set(per_method) == {"cloudedge", "ablate_no_vision", "ablate_large_encoder", "ablate_fresh_only",
                               "ablate_stale_only"}
    assert set(per_method.values()) == {60}
    triples = {m.name: sorted((j.task, j.episode, j.seed) for mm, j in jobs if mm.name == m.name) for m in methods}
    assert all(t == triples["cloudedge"] for t in triples.values())
