"""Episode bookkeeping over flat demonstration arrays: chunk targets, paired stale frames, splits."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from common.chunks import chunk_window
from policy.errors import DemoDataError


@dataclass(frozen=True)
class EpisodeIndex:
    """Frames of each episode are contiguous in the flat arrays, steps 0..len-1 in order."""

    episode: np.ndarray  # (N,) int64 episode id per frame
    step: np.ndarray  # (N,) int64 step within the episode
    start: np.ndarray  # (E,) first flat index of each episode id
    length: np.ndarray  # (E,) frames per episode id

    @classmethod
    def from_arrays(cls, episode: np.ndarray, step: np.ndarray) -> "EpisodeIndex":
        episode = np.asarray(episode, np.int64)
        step = np.asarray(step, np.int64)
        if episode.ndim != 1 or episode.shape != step.shape or len(episode) == 0:
            raise DemoDataError(f"episode/step must be equal-length non-empty 1-D arrays, got "
                                f"{episode.shape} and {step.shape}")
        n_ep = int(episode.max()) + 1
        start = np.full(n_ep, -1, np.int64)
        length = np.bincount(episode, minlength=n_ep).astype(np.int64)
        first = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
        if len(first) != np.count_nonzero(length):
            raise DemoDataError("frames of each episode must be contiguous in the demo arrays")
        start[episode[first]] = first
        expected = np.arange(len(episode)) - start[episode]
        if not np.array_equal(expected, step):
            raise DemoDataError("step must count 0..len-1 within each episode, in order")
        return cls(episode, step, start, length)

    def episode_end(self, frames: np.ndarray) -> np.ndarray:
        """Last flat index of each frame's episode."""
        e = self.episode[frames]
        return self.start[e] + self.length[e] - 1

    def chunk_indices(self, frames: np.ndarray, chunk_len: int) -> np.ndarray:
        """(B, T) flat indices of a_t .. a_{t+T-1}; past the episode end the last action repeats."""
        return chunk_window(frames, self.episode_end(frames), chunk_len)

    def next_switch_indices(self, gripper: np.ndarray) -> np.ndarray:
        """(N,) flat index, per frame t, of the first later frame of its episode whose gripper
        command has the other sign (>= 0: close) than a_t's; the episode's last frame if none.
        The expert's EE position there is its next waypoint: the grasp point before a close,
        the release point before an open."""
        gripper = np.asarray(gripper)
        if gripper.shape != self.episode.shape:
            raise DemoDataError(f"gripper: expected shape {self.episode.shape}, got {gripper.shape}")
        closed = gripper >= 0
        out = np.empty(len(closed), np.int64)
        for start, length in zip(self.start, self.length):
            if start < 0:
                continue
            nxt = start + length - 1  # no switch after the last frame: the episode end
            for i in range(start + length - 1, start - 1, -1):
                out[i] = nxt
                if i > start and closed[i] != closed[i - 1]:
                    nxt = i  # frames before i (with i-1's sign) switch at i
        return out

    def stale_indices(self, frames: np.ndarray, window: int, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Paired delayed frames o_{t-d}, d ~ U{1, ..., W-1}, from the same episode.

        The window {o_{t-W+1}, ..., o_t} is padded with the episode's first frame before step 0
        (as frame-stacking loaders do), so near the start the delayed frame is step 0.
        Returns (stale flat indices, the drawn d)."""
        d = rng.integers(1, window, size=len(frames))  # high is exclusive: 1..W-1
        back = np.minimum(d, self.step[frames])
        return frames - back, d


def holdout_episodes(task_ids: Sequence[str], seeds: Sequence[int], every: int) -> np.ndarray:
    """Boolean (E,) mask of held-out episodes: per task, episodes sorted by seed, every `every`-th
    (indices every-1, 2·every-1, ...) is held out, so 10 episodes per task hold out one."""
    mask = np.zeros(len(task_ids), bool)
    by_task: dict[str, list[int]] = {}
    for e, task in enumerate(task_ids):
        by_task.setdefault(task, []).append(e)
    for eps in by_task.values():
        eps.sort(key=lambda e: (seeds[e], e))
        for rank, e in enumerate(eps):
            mask[e] = rank % every == every - 1
    return mask
