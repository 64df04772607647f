"""The feature the policy uses at step t is exactly the backbone's output on frame t − k."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from evaluation.errors import EvalConfigError
from evaluation.methods import MethodSpec
from evaluation.rollout import EnvPool, EpisodeJob, PolicyRunner, in_blocks, run_episodes
from policy.inference import load_cloud_backbone, load_edge_policy

TASK = "pilot/bear_in_box_static"


def _trace(spec: MethodSpec, d_max: int, steps: int, n_envs: int = 2, episodes: int = 2) -> list[dict]:
    runner = PolicyRunner(spec)
    jobs = [EpisodeJob("pilot", TASK, d_max, 0, e) for e in range(episodes)]
    with EnvPool() as pool:
        return list(run_episodes(runner, jobs, pool, n_envs=n_envs, max_steps=steps, trace=True))


def _encode(ckpt, frame, proprio) -> np.ndarray:
    bb = load_cloud_backbone(ckpt)
    return bb.encode({c: frame[c][None] for c in bb.cfg.backbone_cameras},
                     ["put the toy bear into the box"], proprio[None])[0]


@pytest.mark.parametrize("name", ["cloudedge", "cloudedge_agentview", "cloudedge_pooled", "cloudedge_spatial",
                                  "cloudedge_edge_keypoints", "cloudedge_map16", "cloudedge_map16_32",
                                  "cloudedge_tail", "cloudedge_age"])
def test_vision_head_uses_h_of_frame_t_minus_k(tiny_checkpoints, name) -> None:
    ckpt = tiny_checkpoints[name]
    recs = _trace(MethodSpec("ce", str(ckpt), "vision"), d_max=6, steps=10)
    assert len(recs) == 2
    edge = load_edge_policy(ckpt)
    bb = load_cloud_backbone(ckpt)
    for rec in recs:
        trace = rec["trace"]
        assert [q["t"] for q in trace] == list(range(10))  # the edge head runs every step
        assert any(q["k"] > 1 for q in trace) and all(1 <= q["k"] <= 6 for q in trace)
        # reference: the public inference API on every stored frame (with its own proprio), once
        frames = {q["t"]: q["frame_t"] for q in trace}
        ts = sorted(frames)
        refs = dict(zip(ts, bb.encode({c: np.stack([frames[t][c] for t in ts]) for c in bb.cfg.backbone_cameras},
                                      ["put the toy bear into the box"] * len(ts),
                                      np.stack([frames[t]["proprio"] for t in ts]))))
        for q in trace:
            assert q["src"] == max(q["t"] - q["k"], 0)
            assert q["frame"] is frames[q["src"]]
            np.testing.assert_allclose(q["h"], refs[q["src"]], atol=2e-3, rtol=1e-3)
            # ... and no other frame of the episode matches it as well
            errs = {t: float(np.abs(q["h"] - r).max()) for t, r in refs.items()}
            assert errs[q["src"]] == min(errs.values())
            # the head fused that stale h with the *current* image (and, where it reads one, h's age:
            # t − src, which is k but near the episode's start)
            wrist = q["frame_t"].get("wrist", q["frame_t"]["agentview"])  # only read if an edge camera
            chunk = edge.act(q["h"], q["frame_t"]["agentview"], wrist, q["frame_t"]["proprio"], q["t"] - q["src"])
            np.testing.assert_allclose(q["chunk"], chunk, atol=2e-3)
        if edge.cfg.feature_age_max_steps:  # ... and the age is what made the chunk: age 0 gives another
            q = next(q for q in trace if q["t"] > q["src"])
            fresh_age = edge.act(q["h"], q["frame_t"]["agentview"], q["frame_t"]["wrist"], q["frame_t"]["proprio"], 0)
            assert np.abs(q["chunk"] - fresh_age).max() > 1e-3


def test_the_edge_policy_names_a_bad_age(tiny_checkpoints) -> None:
    from policy.errors import ConfigError

    edge = load_edge_policy(tiny_checkpoints["cloudedge_age"])
    h = np.zeros((edge.cfg.n_action_tokens, edge.cfg.d_model), np.float32)
    img = np.zeros((edge.cfg.image_size_px, edge.cfg.image_size_px, 3), np.uint8)
    for bad in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="age_steps=.* must be an int >= 0"):
            edge.act(h, img, img, np.zeros(8, np.float32), bad)
    assert edge.act(h, img, img, np.zeros(8, np.float32), 99).shape == (8, 7)  # older than trained: clamped


def test_chunk_mode_queries_every_exec_horizon_and_vlash_uses_current_proprio(tiny_checkpoints) -> None:
    ckpt = tiny_checkpoints["single_path"]
    recs = _trace(MethodSpec("sp", str(ckpt), "chunk", exec_horizon=4), d_max=5, steps=9, n_envs=1, episodes=1)
    for rec in recs:
        assert [q["t"] for q in rec["trace"]] == [0, 4, 8]
        assert rec["queries"] == 3
        assert rec["host"]["torch_threads"] == torch.get_num_threads() and rec["host"]["cpu_model"]
        assert rec["host"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    recs = _trace(MethodSpec("vl", str(ckpt), "chunk", exec_horizon=1, backbone_proprio="current"), d_max=5, steps=5, episodes=1)
    edge = load_edge_policy(ckpt)
    for q in recs[0]["trace"][1:]:
        ref = _encode(ckpt, q["frame"], q["frame_t"]["proprio"])  # image of t-k, proprio of t
        np.testing.assert_allclose(q["h"], ref, atol=2e-3, rtol=1e-3)
        np.testing.assert_allclose(q["chunk"], edge.act_single(q["h"]), atol=2e-3)


def test_lazy_frames_are_the_images_an_eager_render_gives() -> None:
    """CameraFrames render from a copy of the kinematics, possibly many steps later and after other
    frames: the images must equal the env's own eager renderer on the same trajectory, bit for bit
    (this also catches a field mjv_updateScene reads that RENDER_FIELDS lacks)."""
    from sim.env import EnvConfig, FrankaEnv

    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (12, 7))
    with EnvPool() as pool, FrankaEnv(TASK, EnvConfig(render=True)) as ref:
        env = pool.get(TASK)
        frame, _ = env.reset(3)
        ref_obs, _ = ref.reset(3)
        frames, refs = [frame], [ref_obs]
        for a in actions:
            frames.append(env.step(a)[0])
            refs.append(ref.step(a)[0])
        assert env.renders == 0 and all(f.rendered == () for f in frames)  # nothing drawn until read
        for i in [12, 0, 7, 3, 12]:  # out of order, one twice
            for cam in ("wrist", "agentview"):
                np.testing.assert_array_equal(frames[i][cam], refs[i][cam])
            np.testing.assert_array_equal(frames[i]["proprio"], refs[i]["proprio"])
        assert env.renders == 8  # four frames × two cameras, the repeated frame from its cache
        with pytest.raises(KeyError):
            frames[0]["depth"]
        # a frame holds kilobytes, not an MjData (whose 2 MB buffer per step filled a worker's memory)
        assert sum(a.nbytes for a in frames[0]._kinematics) < 32_000


def test_chunk_mode_renders_only_the_frames_it_reads(tiny_checkpoints) -> None:
    runner = PolicyRunner(MethodSpec("sp", str(tiny_checkpoints["single_path"]), "chunk", exec_horizon=4))
    with EnvPool() as pool:
        recs = list(run_episodes(runner, [EpisodeJob("pilot", TASK, 0, 0, 0)], pool, n_envs=1, max_steps=9))
        (env,) = pool.envs
        assert recs[0]["queries"] == 3  # frames 0, 4, 8: one agentview image each
        assert env.renders == 3 * len(runner.cfg.backbone_cameras)


def test_vision_mode_rejects_single_path_checkpoint(tiny_checkpoints) -> None:
    from evaluation.errors import EvalConfigError

    with pytest.raises(EvalConfigError, match="vision-head"):
        PolicyRunner(MethodSpec("x", str(tiny_checkpoints["single_path"]), "vision"))


def test_in_blocks_passes_fixed_size_blocks_and_drops_the_padding() -> None:
    seen: list[list[float]] = []

    def fn(a: torch.Tensor, b: torch.Tensor | None) -> torch.Tensor:
        assert b is None
        seen.append(a.tolist())
        return a * 2

    out = in_blocks(fn, torch.arange(7.0), None, rows=3)
    assert torch.equal(out, torch.arange(7.0) * 2)
    assert seen == [[0, 1, 2], [3, 4, 5], [6, 6, 6]]  # the last block padded with its own first row
    assert torch.equal(in_blocks(fn, torch.arange(2.0), None, rows=None), torch.arange(2.0) * 2)
    with pytest.raises(EvalConfigError, match="rows"):
        in_blocks(fn, torch.arange(2.0), None, rows=0)


@pytest.fixture
def one_torch_thread():
    """What each sweep worker runs with (CLOUDEDGE_EVAL_THREADS=1).  With two threads the trunk's
    convolutions at batch 1 split their work differently and differ from batch ≥ 2 by ≈ 1e-7."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("name", ["single_path", "cloudedge"])
def test_backbone_and_head_rows_do_not_depend_on_the_batch(tiny_checkpoints, name, one_torch_thread) -> None:
    """A row's h and action chunk are the same bits whatever rows share its pass and in which order
    (a plain GEMM's are not: they depend on the row count), so a re-run reproduces every episode.
    At one thread, as in every sweep worker: at two, a row's bits depended on its position in a
    6-row block on an AMD EPYC (AVX2), presumably as the GEMM splits its rows between the threads."""
    runner = PolicyRunner(MethodSpec(name, str(tiny_checkpoints[name]), "vision" if name == "cloudedge" else "chunk"))
    rng = np.random.default_rng(0)
    frames = [{c: rng.integers(0, 256, (128, 128, 3), dtype=np.uint8) for c in ("agentview", "wrist")}
              for _ in range(8)]
    feats = runner.frame_features(frames)
    proprio = [rng.standard_normal(runner.cfg.proprio_dim).astype(np.float32) for _ in frames]
    lang = runner.lang("put the toy bear into the box")

    def run(idx: list[int]) -> tuple[np.ndarray, np.ndarray]:
        h = runner.encode([feats[i][0] for i in idx], [lang] * len(idx), [proprio[i] for i in idx])
        z = [feats[i][1] for i in idx] if runner.edge is not None else None
        return h, runner.act(h, z, [proprio[i] for i in idx])

    h_all, a_all = run(list(range(8)))
    for idx in ([0], [3], [1, 0], [4, 2, 0], [5, 4, 3, 2, 1, 0], [7, 0, 6, 1, 5, 2, 4]):
        h, a = run(idx)
        for j, i in enumerate(idx):
            assert np.array_equal(h[j], h_all[i]) and np.array_equal(a[j], a_all[i]), (idx, i)


@pytest.mark.parametrize("name", ["cloudedge", "cloudedge_map16", "cloudedge_map16_32", "cloudedge_pooled"])
def test_one_trunk_pass_over_both_cameras_is_each_cameras_own_pass(tiny_checkpoints, name, one_torch_thread) -> None:
    """frame_features runs the agentview (backbone and edge) and the wrist (edge only) through the
    shared trunk in one batch; z_t must be what a separate pass per camera gives, bit for bit."""
    from policy.inference import edge_embedding, edge_trunk_strides

    runner = PolicyRunner(MethodSpec(name, str(tiny_checkpoints[name]), "vision"))
    assert runner.edge is runner.trunk and "wrist" in runner.cfg.edge_cameras
    assert "wrist" not in runner.cfg.backbone_cameras and not runner.cfg.edge_keypoints
    rng = np.random.default_rng(1)
    frames = [{c: rng.integers(0, 256, (128, 128, 3), dtype=np.uint8) for c in ("agentview", "wrist")}
              for _ in range(5)]
    strides = tuple(sorted({32, *edge_trunk_strides(runner.cfg.edge_feature)}))
    per_cam = []
    with torch.inference_mode():
        for cam in runner.cfg.edge_cameras:
            x = runner.trunk.preprocess(torch.from_numpy(np.stack([f[cam] for f in frames])))
            maps = runner.trunk.trunk_maps(x.contiguous(memory_format=torch.channels_last), strides)
            per_cam.append(edge_embedding(runner.edge, maps, runner.cfg.edge_feature))
    want = torch.cat(per_cam, dim=1).numpy()
    got = np.stack([z for _, z in runner.frame_features(frames)])
    assert np.array_equal(got, want)


def test_an_episode_is_the_same_whatever_episodes_share_its_lock_step_batch(tiny_checkpoints,
                                                                             one_torch_thread) -> None:
    spec = MethodSpec("ce", str(tiny_checkpoints["cloudedge"]), "vision")
    together = {r["episode"]: r for r in _trace(spec, d_max=4, steps=6, n_envs=3, episodes=3)}
    runner = PolicyRunner(spec)
    with EnvPool() as pool:
        for e in range(3):
            alone = next(run_episodes(runner, [EpisodeJob("pilot", TASK, 4, 0, e)], pool, n_envs=1, max_steps=6,
                                      trace=True))
            assert [q["k"] for q in alone["trace"]] == [q["k"] for q in together[e]["trace"]]
            for q, r in zip(alone["trace"], together[e]["trace"], strict=True):
                assert np.array_equal(q["h"], r["h"]) and np.array_equal(q["chunk"], r["chunk"]), (e, q["t"])


def test_eval_threads_reads_the_environment_and_names_a_bad_value(monkeypatch) -> None:
    from evaluation.rollout import eval_threads

    monkeypatch.delenv("CLOUDEDGE_EVAL_THREADS", raising=False)
    assert eval_threads() == 1
    monkeypatch.setenv("CLOUDEDGE_EVAL_THREADS", "2")
    assert eval_threads() == 2
    for bad in ("two", "0", "-1", ""):
        monkeypatch.setenv("CLOUDEDGE_EVAL_THREADS", bad)
        with pytest.raises(EvalConfigError, match="CLOUDEDGE_EVAL_THREADS"):
            eval_threads()


@pytest.mark.parametrize("name,mode,horizon", [("cloudedge", "vision", 1), ("single_path", "chunk", 4)])
def test_replan_stats_compare_each_new_chunk_with_the_old_plan(tiny_checkpoints, name, mode, horizon) -> None:
    recs = _trace(MethodSpec("m", str(tiny_checkpoints[name]), mode, exec_horizon=horizon), d_max=3, steps=9,
                  n_envs=1, episodes=1)
    trace = recs[0]["trace"]
    pos, grip, flips, command = [], [], 0, []
    for old, new in zip(trace, trace[1:]):
        planned = old["chunk"][new["t"] - old["t"]]  # what the old chunk said for the new chunk's step
        pos.append(np.linalg.norm(new["chunk"][0][:3] - planned[:3]))
        grip.append(abs(new["chunk"][0][6] - planned[6]))
        flips += (planned[6] >= 0) != (new["chunk"][0][6] >= 0)
        command.append(np.linalg.norm(new["chunk"][0][:3]))
    got = recs[0]["replan"]
    assert got["n"] == len(trace) - 1 == (8 if mode == "vision" else 2)
    assert got["position"] == pytest.approx(np.mean(pos), abs=1e-5) and got["position"] > 0
    assert got["gripper"] == pytest.approx(np.mean(grip), abs=1e-5) and got["gripper_flips"] == flips
    assert got["rotation"] is not None and got["command"] == pytest.approx(np.mean(command), abs=1e-5)


def test_ensemble_action_weighs_chunks_by_age() -> None:
    from evaluation.rollout import ensemble_action

    c0 = np.arange(4 * 7, dtype=np.float32).reshape(4, 7)  # predicted at t = 0
    c2 = -np.ones((4, 7), np.float32)  # predicted at t = 2
    np.testing.assert_allclose(ensemble_action([(0, c0), (2, c2)], 3, 0.5), (0.125 * c0[3] + 0.5 * c2[1]) / 0.625,
                               rtol=1e-6)
    np.testing.assert_allclose(ensemble_action([(0, c0), (2, c2)], 4, 0.5), c2[2])  # c0 no longer covers t = 4
    np.testing.assert_allclose(ensemble_action([(0, c0), (2, c2)], 2, 1.0), (c0[2] + c2[0]) / 2)
    np.testing.assert_allclose(ensemble_action([(0, c0), (2, c2)], 2, 0.0), c2[0])  # 0**0 = 1: the newest alone
    with pytest.raises(ValueError, match="no chunk covers step 9"):
        ensemble_action([(0, c0)], 9, 0.5)


def test_the_sweep_executes_the_temporal_ensemble(tiny_checkpoints) -> None:
    from evaluation.rollout import ensemble_action

    spec = MethodSpec("ens", str(tiny_checkpoints["cloudedge"]), "vision", ensemble_decay=0.7)
    rec = _trace(spec, d_max=2, steps=8, n_envs=1, episodes=1)[0]
    assert rec["ensemble_decay"] == 0.7
    trace = rec["trace"]
    for i, q in enumerate(trace):
        expect = ensemble_action([(p["t"], p["chunk"]) for p in trace[:i + 1]], q["t"], 0.7)
        np.testing.assert_allclose(q["action"], expect, rtol=1e-6, atol=1e-7)
    assert not np.allclose(trace[-1]["action"], trace[-1]["chunk"][0])  # it is not the newest chunk alone
    plain = _trace(MethodSpec("p", str(tiny_checkpoints["cloudedge"]), "vision"), d_max=2, steps=3, n_envs=1,
                   episodes=1)[0]
    assert all(np.array_equal(q["action"], q["chunk"][0]) for q in plain["trace"]) and plain["ensemble_decay"] == 0.0
    with pytest.raises(EvalConfigError, match=r"ensemble_decay=1.5 must lie in \[0, 1\]"):
        MethodSpec("x", "ck", "vision", ensemble_decay=1.5)


def test_closed_loop_drift_is_measured_on_the_episode_it_leaves_unchanged(tiny_checkpoints,
                                                                           one_torch_thread) -> None:
    """`drift=True`: D_h, D_a of each stale query against the plan from the current frame's feature
    (same z_t and proprio), and the episode is the one run without it, bit for bit."""
    spec = MethodSpec("ce", str(tiny_checkpoints["cloudedge"]), "vision")
    runner = PolicyRunner(spec)
    jobs = [EpisodeJob("pilot", TASK, 4, 0, e) for e in range(2)] + [EpisodeJob("pilot", TASK, 0, 0, 0)]
    with EnvPool() as pool:
        plain = {(r["d_max"], r["episode"]): r for r in run_episodes(runner, jobs, pool, n_envs=3, max_steps=8,
                                                                      trace=True)}
        measured = {(r["d_max"], r["episode"]): r for r in run_episodes(runner, jobs, pool, n_envs=3, max_steps=8,
                                                                         trace=True, drift=True)}
    lang = runner.lang("put the toy bear into the box")
    for key, rec in measured.items():
        assert "drift" not in plain[key]
        for q, r in zip(rec["trace"], plain[key]["trace"], strict=True):
            assert np.array_equal(q["h"], r["h"]) and np.array_equal(q["chunk"], r["chunk"]), (key, q["t"])
        want = {"n": 0, "d_h": 0.0, "d_a": 0.0, "d_a_first": 0.0, "k": 0}
        for q in rec["trace"]:
            if q["src"] == q["t"]:
                continue
            tokens = runner.frame_features([q["frame_t"]])[0][0]
            h_now = runner.encode([tokens], [lang], [q["frame_t"]["proprio"]])
            a_stale = runner.head_outputs(q["h"][None], [q["z"]], [q["proprio"]])[0]
            a_now = runner.head_outputs(h_now, [q["z"]], [q["proprio"]])[0]
            u, v = q["h"].ravel().astype(np.float64), h_now[0].ravel().astype(np.float64)
            want["n"] += 1
            want["k"] += q["k"]
            want["d_h"] += 1.0 - u @ v / (np.linalg.norm(u) * np.linalg.norm(v))
            want["d_a"] += float(np.abs(a_stale - a_now).mean())
            want["d_a_first"] += float(np.abs(a_stale[0] - a_now[0]).mean())
        got = rec["drift"]
        assert got["n"] == want["n"]
        if key[0] == 0:  # synchronous: nothing is stale
            assert got == {"n": 0, "mean_k": None, "d_h": None, "d_a": None, "d_a_first": None, "kappa": None}
            continue
        assert want["n"] == 7 and got["mean_k"] == pytest.approx(want["k"] / 7, abs=1e-4)
        for name in ("d_h", "d_a", "d_a_first"):
            assert got[name] == pytest.approx(want[name] / 7, rel=1e-4, abs=1e-6), name
        assert got["d_a"] > 0 and got["kappa"] == pytest.approx(got["d_a"] / (got["d_h"] + 1e-6), rel=1e-3)


def test_drift_is_measured_for_vision_heads_only(tiny_checkpoints) -> None:
    from evaluation.rollout import measures_drift

    runner = PolicyRunner(MethodSpec("sp", str(tiny_checkpoints["single_path"]), "chunk", exec_horizon=4))
    with EnvPool() as pool:
        rec = next(run_episodes(runner, [EpisodeJob("pilot", TASK, 4, 0, 0)], pool, n_envs=1, max_steps=5,
                                drift=True))
    assert "drift" not in rec
    assert not measures_drift(MethodSpec("v", "x", "chunk", exec_horizon=1, backbone_proprio="current"))
    assert measures_drift(MethodSpec("ce", "x", "vision"))
