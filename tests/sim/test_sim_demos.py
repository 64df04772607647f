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
    proc = subprocess.run([sys.executable, "-m", "cloudedge", "expert", "--task", "pilot/bear_in_box_dynamic",
                           "--episodes", "2", "--workers", "1", "--json", "--no-progress"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["tasks"][0]["task_id"] == "pilot/bear_in_box_dynamic"
    assert report["tasks"][0]["successes"] == 2


def test_suite_choices_match_tasks() -> None:
    from sim.commands import SUITE_CHOICES
    from sim.tasks import SUITES

    assert SUITE_CHOICES == SUITES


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
