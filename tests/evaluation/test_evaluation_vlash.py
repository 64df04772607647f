"""VLASH-like fine-tuning: offsets are U{0..max} clamped to the episode; the result is a loadable
single-path checkpoint."""

from __future__ import annotations

import numpy as np

from evaluation.vlash import VlashConfig, offset_frames, train_vlash
from policy.inference import load_edge_policy
from tests.safetensors_support import assert_same_checkpoint_weights


def test_offsets_uniform_and_clamped() -> None:
    rng = np.random.default_rng(0)
    frames = np.full(20000, 100)
    img, d = offset_frames(frames, np.full(20000, 50), 4, rng)
    assert set(np.unique(d)) == {0, 1, 2, 3, 4} and np.all(img == 100 - d)
    assert abs(np.bincount(d).min() - 4000) < 300
    img, d = offset_frames(np.array([7, 7, 7]), np.array([2, 2, 2]), 20, np.random.default_rng(1))
    assert np.all(img >= 5)  # never before the episode's first frame


def test_train_vlash_writes_single_path_checkpoint(tiny_checkpoints, tmp_path) -> None:
    from eval_synthetic import make_demos

    meta = train_vlash(tiny_checkpoints["single_path"], make_demos(), tmp_path / "vlash",
                       VlashConfig(steps=2, batch_size=4, log_every=1), cache_root=tiny_checkpoints["root"] / "cache",
                       progress=False)
    assert meta["train"]["name"] == "vlash" and meta["vlash"]["max_offset"] == 20
    edge = load_edge_policy(tmp_path / "vlash")
    assert edge.kind == "single"
    assert edge.act_single(np.zeros((56, 128), np.float32)).shape == (8, 7)


def test_the_shipped_vlash_checkpoint_is_the_methods_default() -> None:
    """checkpoints/vlash (committed since the nineteenth session) is what `--methods vlash` runs
    without --ckpt, a single-path-shaped checkpoint fine-tuned from checkpoints/single_path."""
    import json
    from pathlib import Path

    from evaluation.methods import resolve_methods
    from policy.checkpoint import load_checkpoint

    root = Path(__file__).resolve().parents[2]
    spec = resolve_methods(["vlash"])[0]
    assert spec.checkpoint == "checkpoints/vlash" and spec.backbone_proprio == "current"
    model, _ = load_checkpoint(root / spec.checkpoint)
    assert model.cfg.head == "single"
    config = json.loads((root / spec.checkpoint / "config.json").read_text())
    assert config["train"]["name"] == "vlash"


def _steps_logged(path) -> list[int]:
    import json

    return [json.loads(line)["step"] for line in (path / "train_log.jsonl").read_text().splitlines()]


def test_a_signal_stops_vlash_at_a_step_end_and_the_resumed_run_equals_a_straight_one(tiny_checkpoints,
                                                                                      tmp_path) -> None:
    import os
    import signal

    import pytest

    from eval_synthetic import make_demos
    from evaluation.errors import EvalConfigError
    from evaluation.vlash import STATE_TENSORS, VlashTrainer
    from policy.errors import TrainingInterrupted

    demos, cache = make_demos(), tiny_checkpoints["root"] / "cache"
    cfg = VlashConfig(steps=4, batch_size=4, log_every=1)
    init = tiny_checkpoints["single_path"]
    stopped = VlashTrainer(init, demos, tmp_path / "a", cfg, cache, progress=False)
    step = stopped.train_step

    def step_then_signal() -> float:
        out = step()
        if stopped.step == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return out

    stopped.train_step = step_then_signal  # type: ignore[method-assign]
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN, not the default, under nohup or a background job
    with pytest.raises(TrainingInterrupted) as info:
        stopped.run(progress=False)
    assert (info.value.step, info.value.steps, info.value.signum) == (2, 4, signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before  # the handlers are put back
    assert (tmp_path / "a" / STATE_TENSORS).is_file() and not (tmp_path / "a/model.safetensors").exists()
    train_vlash(init, demos, tmp_path / "a", cfg, cache, progress=False, resume=True)
    train_vlash(init, demos, tmp_path / "b", cfg, cache, progress=False)
    assert_same_checkpoint_weights(tmp_path / "a", tmp_path / "b")
    assert _steps_logged(tmp_path / "a") == [1, 2, 3, 4]
    # a state is only resumed by the run that made it
    with pytest.raises(EvalConfigError, match="lr=0.5"):
        VlashTrainer(init, demos, tmp_path / "a", VlashConfig(steps=4, batch_size=4, lr=0.5), cache,
                     progress=False).load_state()
    with pytest.raises(EvalConfigError, match="no vlash_state"):
        VlashTrainer(init, demos, tmp_path / "c", cfg, cache, progress=False).load_state()


def test_a_crashed_vlash_run_resumes_from_its_last_save_and_drops_the_lines_logged_after_it(tiny_checkpoints,
                                                                                            tmp_path) -> None:
    import pytest

    from eval_synthetic import make_demos
    from evaluation.vlash import VlashTrainer

    demos, cache = make_demos(), tiny_checkpoints["root"] / "cache"
    cfg = VlashConfig(steps=5, batch_size=4, log_every=1, ckpt_every=2)
    init = tiny_checkpoints["single_path"]
    crashed = VlashTrainer(init, demos, tmp_path / "a", cfg, cache, progress=False)
    step = crashed.train_step

    def step_or_crash() -> float:
        if crashed.step == 3:
            raise RuntimeError("power cut")
        return step()

    crashed.train_step = step_or_crash  # type: ignore[method-assign]
    with pytest.raises(RuntimeError):
        crashed.run(progress=False)
    with open(tmp_path / "a/train_log.jsonl", "a") as log:
        log.write('{"step": 4, "lo')  # torn by the crash
    assert (tmp_path / "a/train_log.jsonl").read_text().count("\n") == 3
    train_vlash(init, demos, tmp_path / "a", cfg, cache, progress=False, resume=True)  # from step 2
    train_vlash(init, demos, tmp_path / "b", cfg, cache, progress=False)
    assert_same_checkpoint_weights(tmp_path / "a", tmp_path / "b")
    assert _steps_logged(tmp_path / "a") == [1, 2, 3, 4, 5]
