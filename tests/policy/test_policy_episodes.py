"""Paired-frame sampling, chunk targets and the held-out split."""

from __future__ import annotations

import numpy as np
import pytest

from policy.episodes import EpisodeIndex, holdout_episodes
from policy.errors import DemoDataError

W = 21


def _index(lengths: list[int]) -> EpisodeIndex:
    episode = np.concatenate([np.full(n, e) for e, n in enumerate(lengths)])
    step = np.concatenate([np.arange(n) for n in lengths])
    return EpisodeIndex.from_arrays(episode, step)


def test_stale_frame_is_inside_the_window_and_from_the_same_episode() -> None:
    index = _index([60, 25, 90])
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 175, size=20000)
    stale, d = index.stale_indices(frames, W, rng)
    assert np.all(index.episode[stale] == index.episode[frames])
    back = frames - stale
    assert np.all((back >= 0) & (back <= W - 1))
    assert d.min() == 1 and d.max() == W - 1  # d ~ U{1, ..., W-1}: never 0, never W
    counts = np.bincount(d, minlength=W)[1:]
    assert counts.min() > 0.7 * counts.mean()  # roughly uniform
    deep = index.step[frames] >= W - 1  # full window available: the delay is exactly d
    assert np.array_equal(back[deep], d[deep])
    shallow = ~deep & (d > index.step[frames])  # window padded with the first frame
    assert np.all(index.step[stale[shallow]] == 0)


def test_chunk_targets_repeat_the_last_action_at_episode_end() -> None:
    index = _index([10, 5])
    chunk = index.chunk_indices(np.array([0, 7, 12]), 8)
    assert chunk[0].tolist() == list(range(8))
    assert chunk[1].tolist() == [7, 8, 9, 9, 9, 9, 9, 9]
    assert chunk[2].tolist() == [12, 13, 14, 14, 14, 14, 14, 14]


def test_non_contiguous_episodes_are_rejected() -> None:
    with pytest.raises(DemoDataError, match="contiguous"):
        EpisodeIndex.from_arrays(np.array([0, 1, 0]), np.array([0, 0, 1]))
    with pytest.raises(DemoDataError, match="step"):
        EpisodeIndex.from_arrays(np.array([0, 0, 0]), np.array([0, 2, 1]))


def test_holdout_takes_every_nth_episode_per_task_by_seed() -> None:
    tasks = ["a"] * 10 + ["b"] * 20
    seeds = list(range(10, 0, -1)) + list(range(20))
    held = holdout_episodes(tasks, seeds, 10)
    assert held[:10].sum() == 1 and held[0]  # task a: the largest seed (10) is rank 9
    assert held[10:].sum() == 2


def test_next_switch_indices_point_at_the_next_gripper_flip_or_the_episode_end() -> None:
    from policy.episodes import EpisodeIndex

    ep = np.array([0] * 6 + [1] * 3)
    step = np.r_[np.arange(6), np.arange(3)]
    grip = np.array([-1, -1, 1, 1, -1, -1, 1, 1, 1.0])
    idx = EpisodeIndex.from_arrays(ep, step)
    np.testing.assert_array_equal(idx.next_switch_indices(grip), [2, 2, 4, 4, 5, 5, 8, 8, 8])
    with pytest.raises(DemoDataError, match="gripper"):
        idx.next_switch_indices(grip[:3])
