"""Demo collection → MCAP → loader round trip, and the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from sim.collection import collect_demos
from sim.demos import load_demos, read_episode_metadata
from sim.env import EnvConfig, FrankaEnv


def test_collect_and_load_round_trip(tmp_path: Path) -> None:
    report = collect_demos(["goal/push_red_cube_to_green_zone"], 2, tmp_path, workers=1, seed_start=3,
                           progress=False)
    assert report["episodes_written"] == 2
    files = sorted(tmp_path.rglob("*.mcap"))
    assert [f.name for f in files] == ["seed_000003.mcap", "seed_000004.mcap"]
    meta = read_episode_metadata(files[0])
    assert meta["task_id"] == "goal/push_red_cube_to_green_zone" and meta["success"] == "true"
    d = load_demos(tmp_path)
    n = len(d)
    assert d.agentview.shape == (n, 128, 128, 3) and d.wrist.shape == (n, 128, 128, 3)
    assert d.agentview.dtype == np.uint8 and d.proprio.shape == (n, 8) and d.actions.shape == (n, 7)
    assert d.proprio.dtype == np.float32 and d.actions.dtype == np.float32
    assert np.all(np.abs(d.actions) <= 1.0)
    assert d.seed == [3, 4] and d.suite == ["goal", "goal"]
    assert d.instruction == ["push the red cube into the green zone"] * 2
    assert n == int(meta["steps"]) + int(read_episode_metadata(files[1])["steps"])
    first = d.episode == 0
    assert np.array_equal(d.step[first], np.arange(first.sum()))
    # The stored episode replays: same seed + stored actions give the same proprio.
    with FrankaEnv("goal/push_red_cube_to_green_zone", EnvConfig(render=True)) as env:
        obs, _ = env.reset(3)
        assert np.array_equal(obs["proprio"], d.proprio[0])
        assert np.abs(obs["agentview"].astype(int) - d.agentview[0].astype(int)).mean() < 4  # JPEG loss only
        for t in range(5):
            obs, *_ = env.step(d.actions[t])
        assert np.allclose(obs["proprio"], d.proprio[5], atol=1e-5)
    # A second run with more episodes extends the set instead of redoing it.
    again = collect_demos(["goal/push_red_cube_to_green_zone"], 3, tmp_path, workers=1, seed_start=3,
                          progress=False)
    assert again["episodes_written"] == 1 and again["tasks"][0]["already_present"] == 2


def test_cli_demos_with_two_workers_and_bad_suite(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "cloudedge", "demos", "--task", "goal/push_red_cube_to_green_zone",
           "--episodes", "2", "--workers", "2", "--out", str(tmp_path), "--json", "--no-progress"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["workers"] == 2 and report["episodes_written"] == 2
    assert len(load_demos(tmp_path).task_id) == 2
    bad = subprocess.run([sys.executable, "-m", "cloudedge", "demos", "--suite", "libero", "--episodes", "1",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "spatial" in bad.stderr and "pilot" in bad.stderr


def test_cli_expert_json() -> None:
    cmd = [sys.executable, "-m", "cloudedge", "expert", "--task", "pilot/bear_in_box_dynamic",
           "--episodes", "2", "--workers", "1", "--json", "--no-progress", "--close-xy-tol", "0.02"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["tasks"][0]["task_id"] == "pilot/bear_in_box_dynamic"
    assert report["tasks"][0]["successes"] == 2
    assert report["expert_config"] == {"close_xy_tol_m": 0.02}
    bad = subprocess.run(cmd[:-1] + ["0.05"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--close-xy-tol" in bad.stderr


def test_suite_choices_match_tasks() -> None:
    from sim.commands import SUITE_CHOICES
    from sim.tasks import SUITES

    assert SUITE_CHOICES == SUITES


def test_phase_choices_match_the_expert() -> None:
    from sim.commands import PHASE_CHOICES
    from sim.expert import EXPERT_PHASES

    assert PHASE_CHOICES == EXPERT_PHASES


def test_action_noise_process_is_seeded_ar1_on_translation_only() -> None:
    from sim.collection import ActionNoise

    noise = ActionNoise(sigma=0.5, rho=0.5)
    p, q, other = noise.process(7), noise.process(7), noise.process(8)
    xs = np.array([p.sample() for _ in range(4000)])
    assert np.array_equal(xs[:5], [q.sample() for _ in range(5)])  # one stream per seed
    assert not np.array_equal(xs[0], other.sample())
    assert np.all(xs[:, 3:] == 0.0)  # rotation and gripper untouched
    assert np.allclose(xs[100:, :3].std(axis=0), 0.5, atol=0.05)
    lag1 = np.corrcoef(xs[100:-1, 0], xs[101:, 0])[0, 1]
    assert abs(lag1 - 0.5) < 0.07
    for bad in (dict(sigma=1.5), dict(sigma=-0.1), dict(rho=1.0)):
        try:
            ActionNoise(**bad)
        except ValueError as exc:
            assert list(bad)[0] in str(exc)
        else:
            raise AssertionError(f"ActionNoise({bad}) accepted")


def test_dart_demo_executes_noisy_actions_but_records_clean_labels(tmp_path: Path) -> None:
    """With action noise the arm leaves the clean path (proprio differs from the clean run of the
    same seed), the stored labels are not what was executed (replaying them does not reproduce
    the proprio), the metadata says so, and the expert still succeeds."""
    from sim.collection import ActionNoise

    task = "goal/put_red_cube_in_bowl"
    collect_demos([task], 1, tmp_path / "clean", workers=1, seed_start=5, progress=False)
    report = collect_demos([task], 1, tmp_path / "dart", workers=1, seed_start=5, progress=False,
                           noise=ActionNoise(sigma=0.5))
    assert report["episodes_written"] == 1 and report["action_noise"]["sigma"] == 0.5
    (f_clean,), (f_dart,) = sorted((tmp_path / "clean").rglob("*.mcap")), sorted((tmp_path / "dart").rglob("*.mcap"))
    assert read_episode_metadata(f_dart)["action_noise"] == "0.5"
    assert read_episode_metadata(f_clean)["action_noise"] == "0.0"
    clean, dart = load_demos(tmp_path / "clean"), load_demos(tmp_path / "dart")
    n = min(len(clean), len(dart))
    assert np.abs(clean.proprio[:n, :3] - dart.proprio[:n, :3]).max() > 0.005  # > 5 mm off the clean path
    with FrankaEnv(task, EnvConfig(render=False)) as env:
        obs, _ = env.reset(5)
        for t in range(10):
            obs, *_ = env.step(dart.actions[t])
        assert not np.allclose(obs["proprio"], dart.proprio[10], atol=1e-4)


def _clean_continuation(actions: np.ndarray, horizon: int) -> np.ndarray:
    """(T, H, 7): per step its own next H actions, the last repeating (EpisodeIndex.chunk_indices)."""
    idx = np.minimum(np.arange(len(actions))[:, None] + np.arange(horizon)[None], len(actions) - 1)
    return actions[idx]


def test_snapshot_restore_repeats_the_continuation_and_refuses_another_env() -> None:
    import pytest

    from sim.errors import EpisodeStateError
    from sim.expert import ScriptedExpert

    task = "pilot/bear_in_box_dynamic"  # its fixture slides on a step-count schedule: restored too
    with FrankaEnv(task, EnvConfig(render=False)) as env, FrankaEnv(task, EnvConfig(render=False)) as other:
        env.reset(2)
        expert = ScriptedExpert(env)
        for _ in range(30):
            env.step(expert.act())
        snap, state = env.snapshot(), expert.snapshot()
        first = [env.step(expert.act())[0]["proprio"] for _ in range(40)]
        env.restore(snap)
        expert.restore(state)
        assert env.step_count == 30
        again = [env.step(expert.act())[0]["proprio"] for _ in range(40)]
        np.testing.assert_array_equal(np.stack(first), np.stack(again))
        other.reset(2)
        with pytest.raises(EpisodeStateError, match="this env"):
            other.restore(snap)


def test_expert_chunk_of_a_clean_episode_is_its_own_continuation() -> None:
    """Look-ahead from every state of an unperturbed episode gives exactly the actions the
    episode then takes (so snapshot/restore leaves no trace), padded past the end."""
    from sim.expert import ScriptedExpert, expert_chunk

    with FrankaEnv("goal/put_red_cube_in_bowl", EnvConfig(render=False)) as env:
        env.reset(4)
        expert = ScriptedExpert(env)
        actions, chunks = [], []
        while True:
            chunks.append(expert_chunk(env, expert, 8))
            action = np.clip(expert.act(), -1.0, 1.0)  # executed in float64, stored in float32 (as recorded)
            actions.append(action.astype(np.float32))
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    assert info["success"]
    np.testing.assert_array_equal(np.stack(chunks), _clean_continuation(np.stack(actions), 8))


def test_drift_bursts_replace_xy_for_bounded_runs_and_validate() -> None:
    import pytest

    from sim.collection import DriftBursts

    cfg = DriftBursts(rate=0.1, steps_min=3, steps_max=5, speed=0.4)
    p, q = cfg.process(3), cfg.process(3)
    action = np.array([0.1, -0.2, 0.3, 0.01, 0.02, 0.03, -1.0])
    out = np.stack([p.apply(action) for _ in range(3000)])
    np.testing.assert_array_equal(out[:50], [q.apply(action) for _ in range(50)])  # seeded
    np.testing.assert_array_equal(out[:, 2:], np.broadcast_to(action[2:], (3000, 5)))  # dz, rotation, gripper kept
    burst = np.any(out[:, :2] != action[:2], axis=1)
    np.testing.assert_allclose(np.linalg.norm(out[burst, :2], axis=1), 0.4)
    edges = np.flatnonzero(np.diff(np.r_[0, burst.astype(int), 0]))
    ends = edges[1::2]
    lengths = (ends - edges[::2])[ends < len(out)]  # back-to-back bursts merge; the last may be cut off
    assert lengths.min() >= 3 and 0.2 < burst.mean() < 0.4
    assert np.array_equal(DriftBursts(rate=0.0).process(1).apply(action), action)
    # Restricted to phases: none outside them, and a running burst stops when the phase changes.
    only = DriftBursts(rate=1.0, steps_min=8, steps_max=8, phases=("descend",)).process(0)
    assert np.array_equal(only.apply(action, "approach"), action)
    assert not np.array_equal(only.apply(action, "descend"), action) and only.in_burst
    assert np.array_equal(only.apply(action, "close"), action) and not only.in_burst
    for bad, field in ((dict(rate=1.5), "rate"), (dict(steps_min=4, steps_max=2), "steps"), (dict(speed=0.0), "speed"),
                       (dict(phases=("hover",)), "'hover'.*valid: approach, descend")):
        with pytest.raises(ValueError, match=field):
            DriftBursts(**bad)


def test_chunk_labelled_dart_demos_round_trip_and_mix_with_clean(tmp_path: Path) -> None:
    """A burst-perturbed episode with chunk labels: row 0 of each label is the recorded action,
    the labels differ from the recorded (noisy) continuation, loading it beside clean demos gives
    the clean episodes their own continuation as labels, and --max-episodes-per-task counts
    per path."""
    import pytest

    from sim.collection import DriftBursts
    from sim.errors import DemoFormatError

    task = "goal/put_red_cube_in_bowl"
    report = collect_demos([task], 1, tmp_path / "dartc", workers=1, seed_start=5, progress=False,
                           noise=DriftBursts(rate=0.1), chunk_horizon=8)
    assert report["chunk_horizon"] == 8 and report["action_noise"]["kind"] == "bursts"
    (f_dartc,) = sorted((tmp_path / "dartc").rglob("*.mcap"))
    meta = read_episode_metadata(f_dartc)
    assert meta["chunk_horizon"] == "8" and json.loads(meta["perturbation"])["rate"] == 0.1
    dartc = load_demos(tmp_path / "dartc")
    assert dartc.action_chunks is not None and dartc.action_chunks.shape == (len(dartc), 8, 7)
    np.testing.assert_array_equal(dartc.action_chunks[:, 0], dartc.actions)
    assert np.abs(dartc.action_chunks - _clean_continuation(dartc.actions, 8)).max() > 0.3

    collect_demos([task], 2, tmp_path / "clean", workers=1, seed_start=5, progress=False)
    assert load_demos(tmp_path / "clean").action_chunks is None
    mixed = load_demos([tmp_path / "clean", tmp_path / "dartc"], max_episodes_per_task=1)
    assert mixed.seed == [5, 5] and mixed.action_chunks is not None  # one episode from each path
    clean_rows = mixed.episode == 0
    np.testing.assert_array_equal(mixed.action_chunks[clean_rows],
                                  _clean_continuation(mixed.actions[clean_rows], 8))
    np.testing.assert_array_equal(mixed.action_chunks[~clean_rows], dartc.action_chunks)

    collect_demos([task], 1, tmp_path / "h4", workers=1, seed_start=9, progress=False, chunk_horizon=4)
    h4 = load_demos(tmp_path / "h4")  # unperturbed: the look-ahead is exactly the recorded continuation
    np.testing.assert_array_equal(h4.action_chunks, _clean_continuation(h4.actions, 4))
    with pytest.raises(DemoFormatError, match="different chunk horizons"):
        load_demos([tmp_path / "dartc", tmp_path / "h4"])


def test_cli_demos_perturbation_flags_fail_fast(tmp_path: Path) -> None:
    base = [sys.executable, "-m", "cloudedge", "demos", "--task", "goal/put_red_cube_in_bowl", "--episodes", "1",
            "--out", str(tmp_path)]
    both = subprocess.run(base + ["--action-noise", "0.5", "--drift-bursts", "0.1"], capture_output=True,
                          text=True, timeout=60)
    assert both.returncode == 2 and "--action-noise and --drift-bursts" in both.stderr
    bad = subprocess.run(base + ["--burst-steps", "5-2"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--burst-steps" in bad.stderr and "LO <= HI" in bad.stderr
    phases = subprocess.run(base + ["--drift-bursts", "0.1", "--burst-phases", "approach,hover"], capture_output=True,
                            text=True, timeout=60)
    assert phases.returncode == 2 and "'hover'" in phases.stderr and "retreat" in phases.stderr
    alone = subprocess.run(base + ["--burst-phases", "approach"], capture_output=True, text=True, timeout=60)
    assert alone.returncode == 2 and "--burst-phases needs --drift-bursts" in alone.stderr
    assert not list(tmp_path.rglob("*.mcap"))


def test_a_resumed_run_skips_seeds_that_failed_with_the_same_recipe(tmp_path: Path, caplog) -> None:
    """Failed seeds go to OUT/.failed_seeds.jsonl; a later run with the same perturbation, look-ahead
    and expert skips them (the expert is deterministic), another recipe does not, and a torn line
    is ignored with a warning."""
    import logging

    from sim.collection import (FAILED_SEEDS_FILE, DriftBursts, _recipe, _record_failed_seed,
                                failed_seeds_on_record)

    task = "goal/push_red_cube_to_green_zone"
    clean, bursts = _recipe(None, 0, None), _recipe(DriftBursts(rate=0.1), 8, None)
    assert clean != bursts
    ledger = tmp_path / FAILED_SEEDS_FILE
    ledger.write_text(json.dumps({"task_id": task, "seed": 3, "recipe": clean}) + "\n"
                      + json.dumps({"task_id": task, "seed": 4, "recipe": bursts}) + "\n" + '{"task_id": "go')
    with caplog.at_level(logging.WARNING, logger="sim.collection"):
        assert failed_seeds_on_record(tmp_path, clean) == {task: {3}}
    assert "line 3 is not a failed-seed record" in caplog.text
    collect_demos([task], 1, tmp_path, workers=1, seed_start=3, progress=False)
    assert [p.name for p in (tmp_path / "push_red_cube_to_green_zone").glob("*.mcap")] == ["seed_000004.mcap"]
    _record_failed_seed(tmp_path, task, 9, clean)  # after the torn line, on a line of its own
    assert failed_seeds_on_record(tmp_path, clean) == {task: {3, 9}}
