"""The runtime experiment's config validation, table layout and keyed store."""

from __future__ import annotations

import pytest

from evaluation.errors import EvalConfigError
from evaluation.runtime import RUNTIME_KEYS, RuntimeConfig, runtime_table
from evaluation.store import ResultsStore


def test_config_rejects_unknown_values() -> None:
    with pytest.raises(EvalConfigError, match="valid"):
        RuntimeConfig(rtt_ms=(250,))
    with pytest.raises(EvalConfigError, match="valid"):
        RuntimeConfig(policies=("vlash",))


def test_table_and_store(tmp_path) -> None:
    recs = [{"policy": "cloudedge", "variant": v, "rtt_ms": 1000, "episode": i, "success": i < k}
            for v, k in (("static", 8), ("dynamic", 7)) for i in range(10)]
    recs += [{"policy": "single-path", "variant": "static", "rtt_ms": 1000, "episode": 0, "success": False}]
    with ResultsStore(tmp_path / "rt.jsonl", RUNTIME_KEYS) as store:
        for r in recs:
            store.add(r)
    again = ResultsStore(tmp_path / "rt.jsonl", RUNTIME_KEYS)
    assert len(again) == 21 and ("cloudedge", "dynamic", 1000, 6) in again
    table = runtime_table(list(again.records.values()))
    assert "| cloudedge | 80/70 (n=10) |" in table
    assert "| single-path | 0/not run (n=1) |" in table


def test_ckpt_for_an_unknown_policy_is_refused() -> None:
    with pytest.raises(EvalConfigError, match="--ckpt vlash"):
        RuntimeConfig(checkpoints=(("vlash", "checkpoints/vlash"),))


def test_trials_name_their_weights_and_a_resume_with_others_is_refused(tmp_path, caplog) -> None:
    """Records carry checkpoint, weights digests and gripper_output; stored trials of other weights
    or another gripper execution refuse the resume, trials from before records named weights warn."""
    import logging
    from pathlib import Path

    from evaluation.errors import ResultsStoreError
    from evaluation.runtime import check_resume, policy_weights
    from evaluation.weights_id import checkpoint_id
    from policy.checkpoint import read_model_config

    cfg = RuntimeConfig()
    w = policy_weights("single-path", cfg)
    ident = checkpoint_id(Path("checkpoints/single_path"))
    assert w == {"checkpoint": "checkpoints/single_path", "weights_sha": ident.tensors,
                 "weights_file_sha": ident.file,
                 "gripper_output": read_model_config(Path("checkpoints/single_path")).gripper_output}
    trial = {"policy": "single-path", "variant": "static", "rtt_ms": 0, "episode": 0, "success": False}
    path = tmp_path / "runtime.jsonl"
    check_resume("single-path", w, [dict(trial, **w)], path)  # same weights: fine
    with pytest.raises(ResultsStoreError, match="another --out"):
        check_resume("single-path", w, [dict(trial, **dict(w, weights_sha="0123456789ab"))], path)
    other_gripper = "continuous" if w["gripper_output"] == "binary" else "binary"
    with pytest.raises(ResultsStoreError, match="gripper_output"):
        check_resume("single-path", w, [dict(trial, **dict(w, gripper_output=other_gripper))], path)
    with caplog.at_level(logging.WARNING, logger="evaluation.runtime"):
        check_resume("single-path", w, [trial], path)
    assert "1 stored single-path trials name no weights" in caplog.text
    with pytest.raises(EvalConfigError, match="no config.json"):
        policy_weights("cloudedge", RuntimeConfig(checkpoints=(("cloudedge", str(tmp_path)),)))


def test_run_runtime_stores_named_trials_resumes_and_logs_progress(tmp_path, monkeypatch, caplog) -> None:
    """The experiment loop with the process set replaced by a stand-in: every trial record gets
    the weights of its policy, a re-run with more trials runs only the missing ones, and without
    the bar the last progress line says it finished."""
    import logging

    import evaluation.runtime as rt

    calls: list[tuple] = []

    def fake_cell(policy, rtt_ms, variant, episodes, cfg, log_dir):
        calls.append((policy, rtt_ms, variant, tuple(episodes)))
        return [{"policy": policy, "variant": variant, "rtt_ms": rtt_ms, "episode": i, "success": i == 0,
                 "steps": 3} for i in episodes]

    monkeypatch.setattr(rt, "run_cell", fake_cell)
    cfg = RuntimeConfig(policies=("single-path",), rtt_ms=(0,), variants=("static",), trials=2)
    rt.run_runtime(cfg, tmp_path, progress=False)
    with caplog.at_level(logging.INFO, logger="evaluation.runtime"):
        out = rt.run_runtime(RuntimeConfig(policies=("single-path",), rtt_ms=(0,), variants=("static",), trials=3),
                             tmp_path, progress=False)
    assert calls == [("single-path", 0, "static", (0, 1)), ("single-path", 0, "static", (2,))]
    assert out["ran"] == 1 and "| single-path | 33/not run (n=3) |" in out["table"]
    records = list(ResultsStore(tmp_path / "runtime.jsonl", RUNTIME_KEYS).records.values())
    assert {r["weights_sha"] for r in records} == {rt.policy_weights("single-path", cfg)["weights_sha"]}
    assert any(r.getMessage().startswith("runtime: 3/3 (100.0 %), 1 this run") for r in caplog.records)
