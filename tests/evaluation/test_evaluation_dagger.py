"""On-policy recovery demos (evaluation/dagger.py): the bursts' mechanics with a stand-in actor,
the expert's descend-from-below option, and a recorded episode driven by a tiny checkpoint."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from evaluation.dagger import POLICY_DIMS, PolicyBurstProcess, PolicyBursts
from evaluation.errors import EvalConfigError

ACTION = np.array([0.1, -0.2, 0.3, 0.01, 0.02, 0.03, -1.0])
OBS = {"agentview": np.zeros((128, 128, 3), np.uint8), "wrist": np.zeros((128, 128, 3), np.uint8),
       "proprio": np.zeros(8, np.float32)}


class _Actor:
    def __init__(self) -> None:
        self.calls: list[str] = []

    def __call__(self, obs: dict[str, np.ndarray], instruction: str) -> np.ndarray:
        self.calls.append(instruction)
        return np.array([0.5, 0.6, -1.7, 0.2, 0.3, 0.4, 0.9])


def _process(actor: _Actor, **kwargs: object) -> PolicyBurstProcess:
    cfg = PolicyBursts(checkpoint="unused", **kwargs)  # type: ignore[arg-type]
    return PolicyBurstProcess(cfg, np.random.default_rng(0), actor, "put the cube in the bowl")


def test_a_burst_executes_the_policys_motion_with_the_experts_gripper_and_only_in_its_phases() -> None:
    actor = _Actor()
    p = _process(actor, rate=1.0, steps_min=3, steps_max=3, phases=("approach", "descend"))
    assert np.array_equal(p.apply(ACTION, "close", OBS), ACTION) and not actor.calls  # outside: untouched, not asked
    out = [p.apply(ACTION, "approach", OBS) for _ in range(3)]
    for a in out:
        np.testing.assert_array_equal(a[:POLICY_DIMS], [0.5, 0.6, -1.0, 0.2, 0.3, 0.4])  # clipped to [-1, 1]
        assert a[6] == ACTION[6]  # the gripper stays the expert's
    assert actor.calls == ["put the cube in the bowl"] * 3 and p.perturbed_steps == 3 and p.bursts == 1
    assert p.in_burst is False  # 3 steps done; rate 1 starts the next one at once
    p.apply(ACTION, "descend", OBS)
    assert p.in_burst and p.bursts == 2
    assert np.array_equal(p.apply(ACTION, "lift", OBS), ACTION) and not p.in_burst  # a phase change ends it
    assert p.perturbed_steps == 4
    with pytest.raises(EvalConfigError, match="observation"):
        _process(actor, rate=1.0).apply(ACTION, "approach", None)


def test_bursts_are_seeded_and_their_rate_and_lengths_hold() -> None:
    cfg = PolicyBursts(checkpoint="unused", rate=0.05, steps_min=4, steps_max=9, phases=())
    runs = []
    for _ in range(2):
        p = PolicyBurstProcess(cfg, np.random.default_rng([7, 1]), _Actor(), "")
        runs.append(np.array([p.apply(ACTION, "carry", OBS)[0] != ACTION[0] for _ in range(4000)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    edges = np.flatnonzero(np.diff(np.r_[0, runs[0].astype(int), 0]))
    lengths = edges[1::2] - edges[::2]
    assert lengths.min() >= 4
    # mean burst 6.5 steps, then ~1/rate steps until the next: a share of ≈ 6.5 / (6.5 + 20)
    assert 0.15 < runs[0].mean() < 0.35


@pytest.mark.parametrize("bad, field", [(dict(rate=1.5), "rate"), (dict(steps_min=5, steps_max=2), "steps"),
                                        (dict(phases=("hover",)), "'hover'.*valid: approach, descend")])
def test_bad_settings_fail_fast_naming_the_field(bad: dict, field: str) -> None:
    with pytest.raises(EvalConfigError, match=field):
        PolicyBursts(checkpoint="x", **{"rate": 0.1, **bad})


def test_for_checkpoint_refuses_what_is_not_a_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(EvalConfigError, match="not a checkpoint directory"):
        PolicyBursts.for_checkpoint(tmp_path / "missing", 0.1)
    (tmp_path / "empty").mkdir()
    with pytest.raises(EvalConfigError, match="--ckpt"):
        PolicyBursts.for_checkpoint(tmp_path / "empty", 0.1)


def test_the_expert_descends_from_below_only_when_told() -> None:
    """At the grasp point with the expert's phase put back to 'approach' (where a policy leaves
    it), the default expert rises to the hover first; descend_from_below_m descends from there."""
    from sim.env import EnvConfig, FrankaEnv
    from sim.expert import ExpertConfig, ScriptedExpert

    with FrankaEnv("goal/put_red_cube_in_bowl", EnvConfig(render=False)) as env:
        env.reset(4)
        expert = ScriptedExpert(env)
        while expert.phase != "close":
            env.step(np.clip(expert.act(), -1.0, 1.0))
        at_grasp = (0, "approach", 0, expert.snapshot()[3], 0)
        expert.restore(at_grasp)
        rise = expert.act()
        assert expert.phase == "approach" and rise[2] > 0.5
        low = ScriptedExpert(env, ExpertConfig(descend_from_below_m=0.025))
        low.restore(at_grasp)
        stay = low.act()
        assert low.phase == "descend" and abs(stay[2]) < 0.5
    with pytest.raises(ValueError, match="descend_from_below_m"):
        ExpertConfig(descend_from_below_m=0.5)


def test_an_episode_driven_by_a_checkpoint_records_expert_labels_and_its_provenance(
        tiny_checkpoints: dict[str, Path], tmp_path: Path) -> None:
    from sim.collection import EpisodeRunner
    from sim.expert import ExpertConfig

    task, seed = "goal/put_red_cube_in_bowl", 4
    bursts = PolicyBursts.for_checkpoint(tiny_checkpoints["cloudedge"], 0.3, steps_min=5, steps_max=10)
    runner = EpisodeRunner(render=True)
    try:
        record = runner.record_episode(task, seed, 90, bursts, chunk_horizon=4,
                                       expert_config=ExpertConfig(descend_from_below_m=0.025))
        clean = runner.record_episode(task, seed, 90)
    finally:
        runner.close()
    assert record.perturbed_steps > 0 and clean.expert_config == ""
    assert json.loads(record.expert_config) == {"descend_from_below_m": 0.025}
    described = json.loads(record.perturbation)
    assert described["kind"] == "policy_bursts" and described["weights_sha"] == bursts.weights_sha
    assert len(described["weights_sha"]) == 12
    np.testing.assert_array_equal(record.action_chunks[:, 0], record.actions)  # labels: the expert's
    n = min(len(record.proprio), len(clean.proprio))
    assert np.abs(record.proprio[:n] - clean.proprio[:n]).max() > 0.01  # the policy moved the arm


def test_cli_collects_and_reports_perturbed_steps(tiny_checkpoints: dict[str, Path], tmp_path: Path) -> None:
    from sim.demos import demo_files, read_episode_metadata

    cmd = [sys.executable, "-m", "cloudedge", "eval", "dagger", "--ckpt", str(tiny_checkpoints["cloudedge"]),
           "--task", "goal/put_red_cube_in_bowl", "--episodes", "1", "--workers", "1", "--seed-start", "4",
           "--rate", "0.1", "--burst-steps", "2-4", "--burst-phases", "approach,descend", "--max-attempts", "1",
           "--out", str(tmp_path / "d"), "--no-progress", "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode in (0, 1), out.stderr  # 1: the expert did not finish within the one attempt
    report = json.loads(out.stdout)
    assert report["episodes_run"] == 1
    assert report["action_noise"]["kind"] == "policy_bursts" and report["chunk_horizon"] == 8
    assert report["expert"] == {"descend_from_below_m": 0.025, "close_xy_tol_m": 0.0}
    for f in demo_files(tmp_path / "d"):
        meta = read_episode_metadata(f)
        assert int(meta["perturbed_steps"]) > 0
        assert json.loads(meta["expert_config"]) == {"descend_from_below_m": 0.025}
    if out.returncode == 0:
        assert report["perturbed_steps_written"] > 0
    bad = list(cmd)
    bad[bad.index("--burst-phases") + 1] = "hover"
    bad = subprocess.run(bad, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "valid: approach" in bad.stderr
