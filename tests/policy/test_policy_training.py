"""Train 2 steps and resume; stage 2 from stage 1; checkpoint round trip; mismatched loads."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from policy.checkpoint import load_checkpoint
from policy.config import ModelConfig, preset
from policy.errors import CheckpointMismatchError, ConfigError, DemoDataError, TrainingInterrupted
from policy.inference import CloudBackbone, load_cloud_backbone, load_edge_policy
from policy.model import PolicyModel
from policy.training import Trainer, make_batch, prepare_data
from tests.safetensors_support import assert_same_checkpoint_weights

STEPS = dict(log_every=1, ckpt_every=1000, lr_warmup_steps=1, lambda_warmup_steps=2, holdout_every=3,
             batch_size=8)


@pytest.fixture(scope="module")
def data(synthetic_demos, policy_cache_root):
    cfgs = [preset("single_path").model, preset("cloudedge").model]
    return prepare_data(synthetic_demos, cfgs, holdout_every=3, cache_root=policy_cache_root, progress=False)


@pytest.fixture(scope="module")
def stage1(data, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("stage1")
    Trainer(dataclasses.replace(preset("single_path"), steps=3, **STEPS), data, out).run(progress=False)
    return out


def test_cache_holds_frozen_outputs(data, synthetic_demos) -> None:
    n = len(synthetic_demos.actions)
    assert data.cache.tokens["lite0/agentview"].shape == (n, 16, 320)
    assert data.cache.pooled["lite0/agentview"].shape == (n, 1280)
    # the wrist is an edge camera of the cloudedge preset, whose z_t is each camera's trunk map:
    # its tokens are loaded as well as its pooled embedding
    assert data.cache.tokens["lite0/wrist"].shape == (n, 16, 320)
    assert data.cache.pooled["lite0/wrist"].shape == (n, 1280)


def test_pooled_edge_feature_loads_no_edge_tokens(data, synthetic_demos, policy_cache_root) -> None:
    """A pooled z_t needs only the wrist's pooled embedding; its tokens (0.8 GB for the real demos)
    stay on disk."""
    pooled = dataclasses.replace(preset("cloudedge").model, edge_feature="pooled")
    d = prepare_data(synthetic_demos, [preset("single_path").model, pooled], holdout_every=3,
                     cache_root=policy_cache_root, progress=False)
    assert d.cache.pooled["lite0/wrist"].shape == (len(synthetic_demos.actions), 1280)
    assert "lite0/wrist" not in d.cache.tokens
    assert data.cache.lang.shape == (6, 384)
    assert data.heldout_episode.sum() == 2  # one per task at holdout_every=3


def test_cache_encodes_only_the_cameras_a_config_reads(synthetic_demos, tmp_path) -> None:
    data = prepare_data(synthetic_demos, [preset("single_path").model], holdout_every=3, cache_root=tmp_path,
                        progress=False)
    assert set(data.cache.pooled) == set(data.cache.tokens) == {"lite0/agentview"}
    assert not (tmp_path / "lite0_wrist").exists()


def test_cache_entries_do_not_depend_on_the_callers_thread_count(synthetic_demos, tmp_path, caplog) -> None:
    """At two torch threads the cache encodes two episodes at once, each at one intra-op thread:
    the entries are bit for bit a one-thread build's, each says so, and the count is restored.
    An entry without the record (built before) is still loaded, with a warning."""
    from policy.feature_cache import ENCODE_THREADS, build_cache

    kw = dict(cameras=("agentview",), progress=False, map16_variants=("lite0",), map16_cameras=("agentview",))
    one = build_cache(synthetic_demos, ["lite0"], ["lite0"], root=tmp_path / "one", **kw)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        two = build_cache(synthetic_demos, ["lite0"], ["lite0"], root=tmp_path / "two", **kw)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    for table in ("tokens", "pooled", "tokens16"):
        a, b = getattr(one, table)["lite0/agentview"], getattr(two, table)["lite0/agentview"]
        assert a.dtype == np.float16 and np.array_equal(a, b), table
    entries = sorted((tmp_path / "two" / "lite0_agentview").glob("*.npz"))
    assert len(entries) == 6 and not list((tmp_path / "two" / "lite0_agentview").glob("*.tmp*"))
    for e in entries:
        with np.load(e) as z:
            assert int(z["encode_threads"]) == ENCODE_THREADS
    with np.load(entries[0]) as z:
        legacy = {k: z[k] for k in z.files if k != "encode_threads"}
    np.savez(entries[0], **legacy)
    with caplog.at_level("WARNING", logger="policy.feature_cache"):
        again = build_cache(synthetic_demos, ["lite0"], ["lite0"], root=tmp_path / "two", **kw)
    assert np.array_equal(again.tokens["lite0/agentview"], one.tokens["lite0/agentview"])
    assert caplog.text.count("1 of 6 entries were encoded before the cache fixed its torch thread count") == 1


def test_cache_build_error_stops_the_episodes_not_started(synthetic_demos, tmp_path, monkeypatch) -> None:
    """An encoding error surfaces without the rest of the folder's episodes being started first
    (6 here; two threads; the later calls take 0.5 s, so at most the ones in flight run)."""
    import threading
    import time

    import policy.efficientnet_lite as lite
    from policy.feature_cache import build_cache

    calls: list[int] = []
    lock = threading.Lock()

    def broken(*args, **kwargs):
        with lock:
            calls.append(1)
            n = len(calls)
        if n > 1:
            time.sleep(0.5)
        raise RuntimeError("encoder broke")

    monkeypatch.setattr(lite, "encode_images", broken)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with pytest.raises(RuntimeError, match="encoder broke"):
            build_cache(synthetic_demos, ["lite0"], ["lite0"], cameras=("agentview",), root=tmp_path, progress=False)
    finally:
        torch.set_num_threads(before)
    assert not list((tmp_path / "lite0_agentview").glob("*"))
    assert len(calls) <= 4, calls


def test_train_two_steps_then_resume_equals_straight_run(data, tmp_path, caplog) -> None:
    cfg2 = dataclasses.replace(preset("single_path"), steps=2, **STEPS)
    cfg4 = dataclasses.replace(cfg2, steps=4)
    Trainer(cfg2, data, tmp_path / "a").run(progress=False)
    resumed = Trainer(cfg4, data, tmp_path / "a")
    resumed.load_state()
    assert resumed.step == 2
    with caplog.at_level(logging.INFO, logger="policy.training"):
        resumed.run(progress=False)
    # without a bar, progress goes to the log (common.progress_log; always a line at the last step)
    assert "single_path steps: 4/4 (100.0 %), 2 this run" in caplog.text
    Trainer(cfg4, data, tmp_path / "b").run(progress=False)
    assert_same_checkpoint_weights(tmp_path / "a", tmp_path / "b", ("",))
    log = [json.loads(line) for line in (tmp_path / "a/train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    with pytest.raises(CheckpointMismatchError, match="lr"):
        Trainer(dataclasses.replace(cfg4, lr=0.5), data, tmp_path / "a").load_state()


def _signal_after_step(trainer: Trainer, at_step: int, times: int = 1) -> None:
    step = trainer.train_step

    def step_then_signal():
        out = step()
        if trainer.step == at_step:
            for _ in range(times):
                os.kill(os.getpid(), signal.SIGINT)
        return out

    trainer.train_step = step_then_signal  # type: ignore[method-assign]


def test_a_signal_stops_training_at_a_step_end_and_the_state_resumes_to_the_straight_run(data, tmp_path) -> None:
    cfg = dataclasses.replace(preset("single_path"), steps=4, **STEPS)
    stopped = Trainer(cfg, data, tmp_path / "a")
    _signal_after_step(stopped, 2)
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN, not the default, under nohup or a background job
    with pytest.raises(TrainingInterrupted) as info:
        stopped.run(progress=False)
    assert (info.value.step, info.value.steps, info.value.signum) == (2, 4, signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before  # the handlers are put back
    assert not (tmp_path / "a/model.safetensors").exists()  # no checkpoint of an unfinished run
    resumed = Trainer(cfg, data, tmp_path / "a")
    resumed.load_state()
    assert resumed.step == 2
    resumed.run(progress=False)
    Trainer(cfg, data, tmp_path / "b").run(progress=False)
    assert_same_checkpoint_weights(tmp_path / "a", tmp_path / "b", ("",))
    # a second signal does not wait for the step's end
    again = Trainer(cfg, data, tmp_path / "c")
    _signal_after_step(again, 1, times=2)
    with pytest.raises(KeyboardInterrupt) as info2:
        again.run(progress=False)
    assert type(info2.value) is KeyboardInterrupt


def test_the_resume_state_is_one_file_so_a_torn_save_cannot_mix_steps(data, tmp_path) -> None:
    from safetensors.torch import save_file

    from policy.training import STATE_JSON, STATE_TENSORS

    cfg = dataclasses.replace(preset("single_path"), steps=2, **STEPS)
    Trainer(cfg, data, tmp_path).run(progress=False)
    state = json.loads((tmp_path / STATE_JSON).read_text())
    # a crash after the tensors' rename and before the JSON's leaves an older JSON beside them
    (tmp_path / STATE_JSON).write_text(json.dumps({**state, "step": 1}))
    t = Trainer(dataclasses.replace(cfg, steps=4), data, tmp_path)
    t.load_state()
    assert t.step == 2  # the tensors file's own copy of the state wins
    # a state saved before the copy existed (no metadata) still resumes from its JSON
    save_file(load_file(str(tmp_path / STATE_TENSORS)), str(tmp_path / STATE_TENSORS))
    (tmp_path / STATE_JSON).write_text(json.dumps(state))
    t = Trainer(dataclasses.replace(cfg, steps=4), data, tmp_path)
    t.load_state()
    assert t.step == 2


def test_stage2_dual_path_round_trip_gives_identical_actions(data, stage1, tmp_path, synthetic_demos) -> None:
    # without the preset's weight average, so that the checkpoint is the in-memory model's last step
    cfg = dataclasses.replace(preset("cloudedge"), steps=3, ema_decay=0.0, **STEPS)
    trainer = Trainer(cfg, data, tmp_path / "ce", init_from=stage1)
    base, _ = load_checkpoint(stage1)
    torch.testing.assert_close(trainer.model.backbone.blocks[0].q.base.weight, base.backbone.blocks[0].q.weight)
    torch.testing.assert_close(trainer.model.action_q01, base.action_q01)
    summary = trainer.run(progress=False)
    assert summary["summary"]["final_l_stale_last100"] is not None
    trained = trainer.model.eval()

    backbone = load_cloud_backbone(tmp_path / "ce")
    edge = load_edge_policy(tmp_path / "ce")
    assert isinstance(backbone, CloudBackbone)
    assert backbone.feature_shape == (56, 128)
    d = synthetic_demos
    i = np.array([5, 40])
    h = backbone.encode({"agentview": d.agentview[i], "wrist": d.wrist[i]}, [d.instruction[0]] * 2, d.proprio[i])
    assert h.shape == (2, 56, 128) and h.dtype == np.float32
    a1 = edge.act(h[0], d.agentview[5], d.wrist[5], d.proprio[5])
    a2 = load_edge_policy(tmp_path / "ce").act(h[0], d.agentview[5], d.wrist[5], d.proprio[5])
    assert a1.shape == (8, 7) and np.all(np.abs(a1) <= 1.0)
    np.testing.assert_array_equal(a1, a2)
    # identical to the in-memory trained model on the same inputs
    with torch.inference_mode():
        z = torch.from_numpy(data.cache.edge_features("lite0", cfg.model.edge_cameras, i[:1], cfg.model.edge_feature))
        ref = trained.output_actions(trained.act(torch.from_numpy(h[:1]), z, None))[0].numpy()
    np.testing.assert_allclose(a1, ref, atol=1e-5)
    with pytest.raises(ConfigError, match="act_single"):
        edge.act_single(h[0])
    single = load_edge_policy(stage1)
    np.testing.assert_array_equal(single.act_single(h[0]), single.act(h[0], None, None, None))


def _served_chunk(ckpt: Path, demos, i: int) -> tuple[np.ndarray, np.ndarray]:
    """(h (1, L, D), the edge's chunk) for demo frame i through the saved checkpoint's public
    inference API: the cloud backbone on the agentview, the edge policy on frame i's own images."""
    h = load_cloud_backbone(ckpt).encode({"agentview": demos.agentview[[i]]}, [demos.instruction[0]],
                                         demos.proprio[[i]])
    return h, load_edge_policy(ckpt).act(h[0], demos.agentview[i], demos.wrist[i], demos.proprio[i])


@pytest.mark.parametrize("feature,width", [("map16", 64 * 112), ("map16+32", 64 * 112 + 16 * 320)])
def test_map16_edge_features_train_from_stride16_maps_and_serve_the_same_z(stage1, synthetic_demos, policy_cache_root,
                                                                          tmp_path, feature, width) -> None:
    """z_t "map16" (and "map16+32"): the cache holds every edge camera's stride-16 tokens (and its
    stride-32 ones), the head is sized for them, and the edge process (its own trunk pass on live
    images) feeds the head the z it was trained on."""
    model = dataclasses.replace(preset("cloudedge").model, edge_feature=feature)
    d = prepare_data(synthetic_demos, [preset("single_path").model, model], holdout_every=3,
                     cache_root=policy_cache_root, progress=False)
    n = len(synthetic_demos.actions)
    assert {k: v.shape for k, v in d.cache.tokens16.items()} == {"lite0/agentview": (n, 64, 112),
                                                                  "lite0/wrist": (n, 64, 112)}
    assert ("lite0/wrist" in d.cache.tokens) == (feature == "map16+32")  # the stride-32 wrist map only if read
    cfg = dataclasses.replace(preset("cloudedge"), model=model, steps=3, ema_decay=0.0, **STEPS)
    trainer = Trainer(cfg, d, tmp_path / "m16", init_from=stage1)
    assert trainer.model.head.z_proj[1].in_features == 2 * width
    trainer.run(progress=False)
    trained = trainer.model.eval()
    h, got = _served_chunk(tmp_path / "m16", synthetic_demos, 9)
    with torch.inference_mode():
        z = torch.from_numpy(d.cache.edge_features("lite0", model.edge_cameras, np.array([9]), feature))
        assert z.shape == (1, 2 * width)
        ref = trained.output_actions(trained.act(torch.from_numpy(h), z, None))[0].numpy()
    np.testing.assert_allclose(got, ref, atol=1e-5)
    with pytest.raises(DemoDataError, match="wrist at stride 16"):
        data_without = prepare_data(synthetic_demos, [preset("single_path").model], holdout_every=3,
                                    cache_root=policy_cache_root, progress=False)
        data_without.cache.edge_features("lite0", ("wrist",), np.array([0]), feature)


def test_mismatched_config_or_shape_fails_naming_the_field(stage1, tmp_path) -> None:
    with pytest.raises(CheckpointMismatchError, match="model.d_model"):
        load_checkpoint(stage1, expect=ModelConfig(d_model=64, n_heads=4))
    bad = tmp_path / "bad"
    shutil.copytree(stage1, bad)
    cfg = json.loads((bad / "config.json").read_text())
    cfg["model"]["head_hidden"] = 128
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointMismatchError, match=r"head\.mlp\.fc_in\.weight.*shape"):
        load_checkpoint(bad)
    cfg["model"]["head"] = "vision"
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointMismatchError, match="missing|unexpected"):
        load_checkpoint(bad)
    cfg["model"]["head"] = "bogus"
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointMismatchError, match="head"):
        load_checkpoint(bad)
    cfg["model"] = {**json.loads((stage1 / "config.json").read_text())["model"], "colour": 3}
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointMismatchError, match="colour"):
        load_checkpoint(bad)
    cfg["format"] = "something-else"
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointMismatchError, match="format"):
        load_checkpoint(bad)


def test_stage2_rejects_incompatible_stage1(data, stage1, tmp_path) -> None:
    model = dataclasses.replace(preset("cloudedge").model, n_layers=2)
    cfg = dataclasses.replace(preset("cloudedge"), model=model, steps=1, **STEPS)
    with pytest.raises(CheckpointMismatchError, match="model.n_layers"):
        Trainer(cfg, data, tmp_path / "x", init_from=stage1)


def test_offline_eval_reports_per_delay_metrics(data, stage1, tmp_path) -> None:
    from policy.offline_eval import offline_eval

    cfg = dataclasses.replace(preset("cloudedge"), steps=2, **STEPS)
    Trainer(cfg, data, tmp_path / "ce", init_from=stage1).run(progress=False)
    result = offline_eval([stage1, tmp_path / "ce"], data, delays=(0, 5, 20), max_states=50)
    assert result["states"] > 0 and [m["head"] for m in result["models"]] == ["single", "vision"]
    for m in result["models"]:
        zero, far = m["per_delay"]["0"], m["per_delay"]["20"]
        assert zero["d_a"] == 0.0 and abs(zero["d_h"]) < 1e-5 and zero["kappa"] is None
        assert far["d_h"] > 0 and far["e_demo"] > 0
        assert m["ratio_stale_max_over_fresh"] == pytest.approx(far["e_demo"] / zero["e_demo"])
        for row in (zero, far):  # the per-dimension errors average to E_demo
            assert len(row["e_demo_per_dim"]) == 7
            assert np.mean(row["e_demo_per_dim"]) == pytest.approx(row["e_demo"], rel=1e-5)
    # the closing states: held-out frames (step >= 3 here) whose 8-step chunk opens and closes the gripper
    near = offline_eval([tmp_path / "ce"], data, delays=(0, 3), max_states=10_000)
    grip = np.asarray(data.demos.actions[:, 6])
    frames = data.heldout_frames[data.index.step[data.heldout_frames] >= 3]
    ep = data.index.episode
    expected = sum(1 for t in frames if grip[t] <= 0 and any(
        grip[j] > 0 for j in range(t, t + 8) if j < len(grip) and ep[j] == ep[t]))
    m = near["models"][0]
    assert m["closing_states"] == expected > 0
    assert m["per_delay"]["0"]["e_demo_closing"] > 0
    assert result["models"][0]["closing_states"] == 0 and result["models"][0]["per_delay"]["0"]["e_demo_closing"] is None


def test_closing_states_are_chunks_that_open_then_close() -> None:
    from policy.offline_eval import closing_states

    chunks = torch.full((4, 3, 7), -1.0)
    chunks[1, 2, 6] = 1.0  # opens, closes at its last step: a closing state
    chunks[2, :, 6] = 1.0  # closed throughout: not one
    chunks[3, 0, 6] = 1.0  # closed first, then opens: not one
    assert closing_states(chunks).tolist() == [False, True, False, False]


def _train_cli_error(tmp_path: Path, capsys, *argv: str) -> str:
    """Run `cloudedge train ARGV --demos <absent dir>`, assert it exits 2 before loading, return stderr."""
    from cloudedge.cli import build_parser

    args = build_parser().parse_args(["train", *argv, "--demos", str(tmp_path / "absent")])
    assert args.handler(args) == 2
    return capsys.readouterr().err


def test_train_window_override_reaches_the_config(tmp_path, capsys) -> None:
    err = _train_cli_error(tmp_path, capsys, "--config", "cloudedge", "--window", "1")
    assert "window=1 must be >= 2" in err  # TrainConfig's own check: the flag is applied to the config
    err = _train_cli_error(tmp_path, capsys, "--config", "cloudedge", "--window", "41")
    assert "no such directory" in err and "must be" not in err  # a valid window fails on the absent demos only


@pytest.mark.parametrize("flag", ["--backbone-cameras", "--edge-cameras"])
def test_train_camera_override_is_validated_before_loading_demos(flag, tmp_path, capsys) -> None:
    err = _train_cli_error(tmp_path, capsys, "--config", "single_path", flag, "agentview,thermal")
    field = flag[2:].replace("-", "_")
    assert f"{field}='thermal' is invalid" in err and "'wrist'" in err


def test_train_camera_override_reaches_the_model_config(synthetic_demos, policy_cache_root, tmp_path) -> None:
    """The config --backbone-cameras agentview,wrist produces: stage 1 trains on both cameras'
    tokens and the checkpoint records them."""
    cfg = dataclasses.replace(preset("single_path"), steps=1, **STEPS)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, backbone_cameras=("agentview", "wrist")))
    wdata = prepare_data(synthetic_demos, [cfg.model], holdout_every=3, cache_root=policy_cache_root, progress=False)
    Trainer(cfg, wdata, tmp_path / "w").run(progress=False)
    model, _ = load_checkpoint(tmp_path / "w")
    assert model.cfg.backbone_cameras == ("agentview", "wrist")


def test_release_images_keeps_labels_and_cache_only(synthetic_demos, policy_cache_root) -> None:
    cfgs = [preset("single_path").model]
    full = prepare_data(synthetic_demos, cfgs, holdout_every=3, cache_root=policy_cache_root, progress=False)
    light = prepare_data(synthetic_demos, cfgs, holdout_every=3, cache_root=policy_cache_root, progress=False,
                         release_images=True)
    assert light.demos.agentview.shape == (0, 128, 128, 3) and light.demos.wrist.shape[0] == 0
    assert synthetic_demos.agentview.shape[0] == len(synthetic_demos.actions)  # the caller's copy is untouched
    assert light.fingerprint == full.fingerprint
    np.testing.assert_array_equal(light.demos.actions, full.demos.actions)
    batch = make_batch(light, cfgs[0], light.train_frames[:4], None)
    ref = make_batch(full, cfgs[0], full.train_frames[:4], None)
    torch.testing.assert_close(batch.tokens, ref.tokens)


def test_per_step_chunk_labels_are_the_training_target(synthetic_demos, policy_cache_root) -> None:
    """Demos with `action_chunks` (chunk-consistent DART) are trained on those labels, not on the
    recorded continuation; labels shorter than the chunk are refused, naming both lengths."""
    cfg = preset("single_path").model
    rng = np.random.default_rng(0)
    n = len(synthetic_demos.actions)
    labels = rng.uniform(-1, 1, (n, 8, 7)).astype(np.float32)
    plain = prepare_data(synthetic_demos, [cfg], holdout_every=3, cache_root=policy_cache_root, progress=False)
    relabelled = prepare_data(dataclasses.replace(synthetic_demos, action_chunks=labels), [cfg], holdout_every=3,
                              cache_root=policy_cache_root, progress=False)
    frames = plain.train_frames[:6]
    batch = make_batch(relabelled, cfg, frames, None)
    np.testing.assert_array_equal(batch.target.numpy(), labels[frames, :cfg.chunk_len])
    ref = make_batch(plain, cfg, frames, None)
    np.testing.assert_array_equal(ref.target.numpy(), synthetic_demos.actions[plain.index.chunk_indices(frames, cfg.chunk_len)])
    torch.testing.assert_close(batch.tokens, ref.tokens)  # the same cache entries
    short = prepare_data(dataclasses.replace(synthetic_demos, action_chunks=labels[:, :4]), [cfg], holdout_every=3,
                         cache_root=policy_cache_root, progress=False)
    with pytest.raises(ConfigError, match="cover 4 steps, fewer than chunk_len=8"):
        make_batch(short, cfg, frames, None)


def test_train_lambda_max_override_is_validated(tmp_path, capsys) -> None:
    assert "lambda_max=1.5 must lie in [0, 1]" in _train_cli_error(tmp_path, capsys, "--config", "cloudedge",
                                                                   "--lambda-max", "1.5")


def _waypoint_cfg(weight: float = 0.25):
    cfg = dataclasses.replace(preset("cloudedge"), steps=3, **STEPS)
    return dataclasses.replace(cfg, waypoint_weight=weight,
                               model=dataclasses.replace(cfg.model, waypoint_aux=weight > 0))


def test_waypoint_batch_is_the_next_gripper_switch_offset(data, synthetic_demos) -> None:
    cfg = _waypoint_cfg().model
    frames = data.train_frames
    batch = make_batch(data, cfg, frames, None)
    d = synthetic_demos
    ee, grip = np.asarray(d.proprio[:, :3]), np.asarray(d.actions[:, 6]) >= 0
    for row, t in enumerate(frames):  # brute force: the first later frame of t's episode with the other sign
        e = d.episode[t]
        later = [j for j in range(t + 1, len(grip)) if d.episode[j] == e]
        switch = next((j for j in later if grip[j] != grip[t]), later[-1] if later else t)
        np.testing.assert_allclose(batch.waypoint_m[row].numpy(), ee[switch] - ee[t], atol=1e-6)
    assert make_batch(data, preset("cloudedge").model, frames[:2], None).waypoint_m is None


def test_waypoint_weight_trains_the_auxiliary_output_and_adds_to_the_loss(data, stage1, tmp_path) -> None:
    from policy.training import forward_losses, waypoint_loss

    trainer = Trainer(_waypoint_cfg(), data, tmp_path / "wp", init_from=stage1)
    batch = trainer.sample()
    extras: dict[str, float] = {}
    total, l_f, l_s = forward_losses(trainer.model, batch, 0.5, 0.25, extras)
    plain, _, _ = forward_losses(trainer.model, batch, 0.5)
    aux = float(waypoint_loss(trainer.model, batch).detach())
    assert extras["l_waypoint"] == pytest.approx(aux) and aux > 0
    assert float(total.detach()) == pytest.approx(float(plain.detach()) + 0.25 * aux, rel=1e-5)
    total.backward()
    head = trainer.model.head
    assert head.waypoint_proj.weight.grad is not None and head.waypoint_proj.weight.grad.abs().sum() > 0
    summary = trainer.run(progress=False)
    assert summary["summary"]["final_l_waypoint_last100"] > 0
    log = [json.loads(line) for line in (tmp_path / "wp/train_log.jsonl").read_text().splitlines()]
    assert all("l_waypoint" in r for r in log)
    # the checkpoint loads and acts like any vision checkpoint (the waypoint output is training-only)
    model, _ = load_checkpoint(tmp_path / "wp")
    assert model.cfg.waypoint_aux and model.head.waypoint_proj is not None


def test_waypoint_config_is_validated(tmp_path, capsys) -> None:
    with pytest.raises(ConfigError, match="waypoint_aux"):
        dataclasses.replace(preset("cloudedge"), waypoint_weight=0.25)  # model.waypoint_aux left False
    with pytest.raises(ConfigError, match="needs the vision head"):
        ModelConfig(head="single", waypoint_aux=True)
    with pytest.raises(ConfigError, match="waypoint_weight=-1"):
        _waypoint_cfg(-1.0)
    assert "needs the vision head" in _train_cli_error(tmp_path, capsys, "--config", "single_path",
                                                       "--waypoint-weight", "0.25")


def _keypoint_cfg(k: int = 4):
    # no weight average: the tests hold the checkpoint against the in-memory model's last step
    cfg = dataclasses.replace(preset("cloudedge"), steps=3, ema_decay=0.0, **STEPS)
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, edge_keypoints=k))


def test_edge_keypoints_train_end_to_end_and_the_edge_computes_them_alike(data, stage1, tmp_path,
                                                                         synthetic_demos) -> None:
    cfg = _keypoint_cfg()
    trainer = Trainer(cfg, data, tmp_path / "kp", init_from=stage1)
    batch = trainer.sample()
    assert batch.edge_images.shape == (STEPS["batch_size"], 1, 128, 128, 3)  # the wrist of o_t (default camera)
    from policy.training import forward_losses

    loss, _, _ = forward_losses(trainer.model, batch, 0.5)
    loss.backward()
    net = trainer.model.head.keypoint_net
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.to_maps.parameters())
    trainer.opt.zero_grad(set_to_none=True)
    trainer.run(progress=False)
    trained = trainer.model.eval()

    d = synthetic_demos
    h, got = _served_chunk(tmp_path / "kp", d, 7)
    with torch.inference_mode():
        z = torch.from_numpy(data.cache.edge_features("lite0", cfg.model.edge_cameras, np.array([7]),
                                                      cfg.model.edge_feature))
        z = trained.edge_z(z, torch.from_numpy(d.wrist[[7]])[None])
        assert z.shape[1] == 2 * 16 * 320 + 4 * 2  # two trunk maps + 4 wrist keypoints (x, y)
        ref = trained.output_actions(trained.act(torch.from_numpy(h), z, None))[0].numpy()
        # the keypoints matter: other images give other keypoints and another chunk
        z_other = trained.edge_z(z[:, :2 * 16 * 320], torch.from_numpy(d.wrist[[40]])[None])
        other = trained.output_actions(trained.act(torch.from_numpy(h), z_other, None))[0].numpy()
        with pytest.raises(ValueError, match="keypoint"):
            trained.act(torch.from_numpy(h), z[:, :2 * 16 * 320], None)  # z without the keypoint columns
    np.testing.assert_allclose(got, ref, atol=1e-4)
    assert np.abs(other - ref).max() > 1e-6


def test_edge_keypoints_config_is_validated_and_release_keeps_the_edge_images(synthetic_demos,
                                                                            policy_cache_root) -> None:
    with pytest.raises(ConfigError, match="edge_keypoints=-1"):
        dataclasses.replace(preset("cloudedge").model, edge_keypoints=-1)
    with pytest.raises(ConfigError, match="edge_keypoints > 0 needs the vision head"):
        ModelConfig(head="single", edge_keypoints=4)
    m = _keypoint_cfg().model
    light = prepare_data(synthetic_demos, [m], holdout_every=3, cache_root=policy_cache_root, progress=False,
                         release_images=True)
    assert len(light.demos.wrist) == len(synthetic_demos.actions) and len(light.demos.agentview) == 0
    assert make_batch(light, m, light.train_frames[:2], None).edge_images.shape[1] == 1
    with pytest.raises(ConfigError, match="edge_keypoint_cameras='thermal' is invalid"):
        dataclasses.replace(m, edge_keypoint_cameras=("thermal",))


def test_ema_checkpoint_holds_the_average_raw_the_last_step_and_resume_keeps_both(data, stage1, tmp_path) -> None:
    from policy.weight_average import WeightAverage

    cfg4 = dataclasses.replace(preset("cloudedge"), steps=4, ema_decay=0.5, **STEPS)
    straight = Trainer(cfg4, data, tmp_path / "b", init_from=stage1)
    # the average the trainer should end with, from its parameters after each step
    shadow = WeightAverage(straight.params, 0.5)
    for _ in range(4):
        straight.train_step()
        shadow.update()
    b = tmp_path / "b2"  # the same run in a fresh trainer (same seed), through run() and its checkpoints
    summary = Trainer(cfg4, data, b, init_from=stage1).run(progress=False)
    assert summary["summary"]["weights"] == "ema" and summary["summary"]["ema_updates"] == 4
    ema, meta = load_checkpoint(b)
    raw, raw_meta = load_checkpoint(b / "raw")
    assert meta["train"]["ema_decay"] == 0.5 and raw_meta["summary"]["weights"] == "last step"
    names = {id(p): n for n, p in straight.model.named_parameters()}
    ema_sd, raw_sd = ema.state_dict(), raw.state_dict()
    for p, a in zip(straight.params, shadow.averages()):
        name = names[id(p)]
        torch.testing.assert_close(ema_sd[name], a, msg=name)  # same seed, same steps: the same average
        torch.testing.assert_close(raw_sd[name], p.detach(), msg=name)
    assert any(not torch.equal(ema_sd[names[id(p)]], raw_sd[names[id(p)]]) for p in straight.params)
    frozen = [k for k, v in straight.model.named_parameters() if not v.requires_grad]
    assert frozen and all(torch.equal(ema_sd[k], raw_sd[k]) for k in frozen)
    # two steps, then resumed to four: the same two checkpoints as the straight run
    cfg2 = dataclasses.replace(cfg4, steps=2)
    Trainer(cfg2, data, tmp_path / "a", init_from=stage1).run(progress=False)
    resumed = Trainer(cfg4, data, tmp_path / "a", init_from=stage1)
    resumed.load_state()
    assert resumed.ema is not None and resumed.ema.updates == 2
    resumed.run(progress=False)
    assert_same_checkpoint_weights(tmp_path / "a", b, ("", "raw"))
    with pytest.raises(CheckpointMismatchError, match="ema_decay"):
        Trainer(dataclasses.replace(cfg4, ema_decay=0.9), data, tmp_path / "a", init_from=stage1).load_state()


def test_ema_decay_is_validated(tmp_path, capsys) -> None:
    from policy.config import SHIPPED_EMA_DECAY

    # the shipped head's recipe keeps the weight average, and so does each of Table 2a's recipes
    # (the shipped recipe with one change); the experiments outside Table 2a do not
    assert preset("cloudedge").ema_decay == SHIPPED_EMA_DECAY == 0.995
    assert all(preset(n).ema_decay == SHIPPED_EMA_DECAY for n in ("ablate_both", "ablate_fresh_only",
                                                                  "ablate_stale_only", "ablate_no_vision",
                                                                  "ablate_large_encoder"))
    assert preset("cloudedge_edge_proprio").ema_decay == 0.0
    assert dataclasses.replace(preset("ablate_both"), name="cloudedge") == preset("cloudedge")
    with pytest.raises(ConfigError, match=r"ema_decay=1.0 must lie in \[0, 1\)"):
        dataclasses.replace(preset("cloudedge"), ema_decay=1.0)
    assert "ema_decay=-0.5 must lie in [0, 1)" in _train_cli_error(tmp_path, capsys, "--config", "cloudedge",
                                                                   "--ema-decay", "-0.5")


def test_extra_averages_are_written_beside_the_checkpoint_and_resume(data, stage1, tmp_path) -> None:
    from policy.training import extra_average_dir
    from policy.weight_average import WeightAverage

    cfg3 = dataclasses.replace(preset("cloudedge"), steps=3, ema_decay=0.5, ema_extra_decays=(0.9, 0.25), **STEPS)
    straight = Trainer(cfg3, data, tmp_path / "b", init_from=stage1)
    shadows = {d: WeightAverage(straight.params, d) for d in (0.5, 0.9, 0.25)}
    for _ in range(3):
        straight.train_step()
        for s in shadows.values():
            s.update()
    b = tmp_path / "b2"
    Trainer(cfg3, data, b, init_from=stage1).run(progress=False)
    names = {id(p): n for n, p in straight.model.named_parameters()}
    for decay, out in ((0.5, b), (0.9, extra_average_dir(b, 0.9)), (0.25, b / "ema_0.25")):
        model, meta = load_checkpoint(out)
        assert meta["summary"]["weights"] == ("ema" if out == b else f"ema {decay:g}")
        sd = model.state_dict()
        for p, a in zip(straight.params, shadows[decay].averages()):
            torch.testing.assert_close(sd[names[id(p)]], a, msg=f"{decay}:{names[id(p)]}")
    # 2 steps, then resumed to 3: every average as in the straight run
    Trainer(dataclasses.replace(cfg3, steps=2), data, tmp_path / "a", init_from=stage1).run(progress=False)
    resumed = Trainer(cfg3, data, tmp_path / "a", init_from=stage1)
    resumed.load_state()
    assert [x.updates for x in resumed.extra_emas] == [2, 2]
    resumed.run(progress=False)
    assert_same_checkpoint_weights(tmp_path / "a", b, ("ema_0.9", "ema_0.25"))
    with pytest.raises(CheckpointMismatchError, match="ema_extra_decays"):
        Trainer(dataclasses.replace(cfg3, ema_extra_decays=(0.9,)), data, tmp_path / "a", init_from=stage1).load_state()


def test_extra_averages_are_validated(tmp_path, capsys) -> None:
    base = preset("single_path")  # no weight average of its own
    assert base.ema_decay == 0.0
    with pytest.raises(ConfigError, match="needs ema_decay > 0"):
        dataclasses.replace(base, ema_extra_decays=(0.9,))
    with pytest.raises(ConfigError, match=r"ema_extra_decays: 1.0 must lie in \(0, 1\)"):
        dataclasses.replace(base, ema_decay=0.5, ema_extra_decays=(1.0,))
    with pytest.raises(ConfigError, match="each decay once"):
        dataclasses.replace(base, ema_decay=0.5, ema_extra_decays=(0.9, 0.5))
    err = _train_cli_error(tmp_path, capsys, "--config", "cloudedge", "--ema-decay", "0.995", "--ema-extra", "0.99,x")
    assert "--ema-extra '0.99,x'" in err and "e.g. 0.99,0.999" in err
    err = _train_cli_error(tmp_path, capsys, "--config", "cloudedge", "--ema-decay", "0", "--ema-extra", "0.99")
    assert "needs ema_decay > 0" in err


@pytest.mark.parametrize("map16", [False, True])
def test_cache_cli_stores_the_stride16_maps_only_when_asked(tmp_path, map16: bool) -> None:
    """`cloudedge policy cache --map16` pre-builds what a map16 / map16+32 training reads."""
    from cloudedge.cli import main
    from common.jpeg import encode_jpeg
    from sim.demos import EpisodeRecord, write_episode

    rng = np.random.default_rng(0)
    for seed in (0, 1):
        imgs = [encode_jpeg(rng.integers(0, 256, (32, 32, 3), dtype=np.uint8), 90) for _ in range(10)]
        write_episode(tmp_path / "demos" / "push" / f"seed_{seed:06d}.mcap", EpisodeRecord(
            "goal/push_red_cube_to_green_zone", "push the red cube into the green zone", seed, 20.0,
            imgs[:5], imgs[5:], rng.standard_normal((5, 8)).astype(np.float32),
            rng.uniform(-1, 1, (5, 7)).astype(np.float32), True, 90, 32))
    argv = ["policy", "cache", "--demos", str(tmp_path / "demos"), "--cache-dir", str(tmp_path / "cache"),
            "--cameras", "agentview,wrist", "--threads", "1"] + (["--map16"] if map16 else [])
    assert main(argv) == 0
    for cam in ("agentview", "wrist"):
        assert len(list((tmp_path / "cache" / f"lite0_{cam}").glob("*.npz"))) == 2
        s16 = tmp_path / "cache" / f"lite0-s16_{cam}"
        assert len(list(s16.glob("*.npz"))) == (2 if map16 else 0)


def test_gripper_output_cli_sets_it_on_a_trained_checkpoint_and_the_edge_executes_it(stage1, tmp_path,
                                                                                    capsys) -> None:
    from cloudedge.cli import main

    from policy.checkpoint import set_gripper_output

    ckpt = tmp_path / "ckpt"
    shutil.copytree(stage1, ckpt)
    assert set_gripper_output(ckpt, "continuous") == "binary"  # every preset's since the nineteenth session
    weights = (ckpt / "model.safetensors").read_bytes()
    h = np.random.default_rng(0).standard_normal((56, 128)).astype(np.float32)
    before = load_edge_policy(ckpt).act_single(h)
    assert main(["policy", "gripper-output", str(ckpt), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["gripper_output"] == "continuous"
    assert main(["policy", "gripper-output", str(ckpt), "--set", "binary"]) == 0
    assert "continuous -> binary" in capsys.readouterr().out
    assert (ckpt / "model.safetensors").read_bytes() == weights  # config only
    after = load_edge_policy(ckpt).act_single(h)
    assert np.array_equal(after[:, :6], before[:, :6])
    assert np.array_equal(after[:, 6], np.where(before[:, 6] >= 0, 1.0, -1.0))
    with pytest.raises(SystemExit) as exc:  # argparse names the choices
        main(["policy", "gripper-output", str(ckpt), "--set", "soft"])
    assert exc.value.code == 2 and "invalid choice: 'soft'" in capsys.readouterr().err
    assert main(["policy", "gripper-output", str(tmp_path / "none")]) == 2
    assert "config.json not found" in capsys.readouterr().err


def test_edge_tail_starts_as_the_frozen_encoder_trains_its_last_blocks_slower_and_serves_the_same_chunk(
        stage1, synthetic_demos, policy_cache_root, tmp_path) -> None:
    """model.edge_tail_blocks: the head's copy of the encoder's stride-32 stages, run on the cached
    stride-16 maps, starts as the frozen encoder (its output is the cached stride-32 map up to the
    cache's fp16 rounding); only its last blocks train, at edge_tail_lr_scale × the LR; the edge
    process serves the chunk the trained model gives on the cached z."""
    from policy.training import forward_losses

    base = preset("cloudedge_tail")
    model = dataclasses.replace(base.model, edge_tail_blocks=2)
    assert base.model.edge_feature == "map16" and base.model.edge_tail_blocks == 1
    d = prepare_data(synthetic_demos, [preset("single_path").model, model, preset("cloudedge").model],
                     holdout_every=3, cache_root=policy_cache_root, progress=False)
    cfg = dataclasses.replace(base, model=model, steps=3, ema_decay=0.0, edge_tail_lr_scale=0.25, **STEPS)
    trainer = Trainer(cfg, d, tmp_path / "tail", init_from=stage1)
    tail = trainer.model.head.edge_tail
    assert len(tail.blocks) == 5 and tail.n_frozen == 3
    frames = np.array([3, 9])
    with torch.inference_mode():
        z16 = torch.from_numpy(d.cache.edge_features("lite0", model.edge_cameras, frames, "map16"))
        z32 = torch.from_numpy(d.cache.edge_features("lite0", model.edge_cameras, frames, "map"))
        assert z16.shape == (2, 2 * 64 * 112) and z32.shape == (2, 2 * 16 * 320)
        np.testing.assert_allclose(trainer.model.edge_z(z16, None).numpy(), z32.numpy(),
                                   atol=0.02 * float(z32.abs().max()))
    assert trainer.model.head.z_proj[1].in_features == 2 * 16 * 320
    trained_ids = {id(p) for b in tail.blocks[3:] for p in b.parameters()}
    assert {id(p) for p in tail.parameters() if p.requires_grad} == trained_ids
    groups = {g["lr_scale"]: {id(p) for p in g["params"]} for g in trainer.opt.param_groups}
    assert groups[0.25] == trained_ids and not groups[1.0] & {id(p) for p in tail.parameters()}
    before = [p.detach().clone() for p in tail.parameters()]
    loss, _, _ = forward_losses(trainer.model, trainer.sample(), 0.5)
    loss.backward()
    assert all((p.grad is not None) == (id(p) in trained_ids) for p in tail.parameters())
    trainer.opt.zero_grad(set_to_none=True)
    trainer.run(progress=False)
    lrs = {g["lr_scale"]: g["lr"] for g in trainer.opt.param_groups}
    assert lrs[0.25] == pytest.approx(0.25 * lrs[1.0])
    moved = [bool((a - b.detach()).abs().max() > 0) for a, b in zip(before, tail.parameters())]
    assert moved == [id(p) in trained_ids for p in tail.parameters()]  # the frozen blocks stay pretrained
    trained = trainer.model.eval()
    h, got = _served_chunk(tmp_path / "tail", synthetic_demos, 9)
    with torch.inference_mode():
        ref = trained.output_actions(trained.act(torch.from_numpy(h), trained.edge_z(z16[1:], None), None))[0].numpy()
    np.testing.assert_allclose(got, ref, atol=1e-5)
    with pytest.raises(ConfigError, match="edge_tail_blocks > 0 needs .* edge_feature='map16'"):
        dataclasses.replace(model, edge_feature="map")
    with pytest.raises(ConfigError, match="edge_tail_blocks=6: EfficientNet-lite0 has 5 blocks"):
        PolicyModel(dataclasses.replace(model, edge_tail_blocks=6))
    with pytest.raises(ConfigError, match="edge_tail_lr_scale"):
        dataclasses.replace(cfg, edge_tail_lr_scale=0.0)
