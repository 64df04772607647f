"""The paper's closed-loop delay protocol: at each query step the cloud feature comes from the
frame k steps old, k ~ Uniform{1, ..., d_max}; d_max = 0 is synchronous (k = 0).

Before step 0 the history is padded with the first frame (as the paired-frame training loader
does), so the source frame index is max(t − k, 0)."""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np

from evaluation.errors import EvalConfigError

D_MAX_VALUES: tuple[int, ...] = (0, 5, 10, 15, 20, 25, 30, 40)  # the paper's sweep


class DelaySampler:
    """Draws observation ages k (in control steps) for one episode."""

    def __init__(self, d_max: int, rng: np.random.Generator) -> None:
        if not isinstance(d_max, (int, np.integer)) or isinstance(d_max, bool) or d_max < 0:
            raise EvalConfigError(f"d_max={d_max!r} must be an int >= 0")
        self.d_max = int(d_max)
        self.rng = rng

    def sample(self) -> int:
        """k ∈ {1, ..., d_max} uniformly, or 0 when d_max = 0."""
        if self.d_max == 0:
            return 0
        return int(self.rng.integers(1, self.d_max + 1))

    def source_frame(self, t: int) -> tuple[int, int]:
        """(k, index of the frame the feature comes from) for query step t."""
        k = self.sample()
        return k, max(t - k, 0)


def episode_rng(method_seed: int, task_id: str, d_max: int, episode: int) -> np.random.Generator:
    """The delay stream of one episode: independent of worker, batching and resume order."""
    return np.random.default_rng([int(method_seed), zlib.crc32(task_id.encode()), int(d_max), int(episode)])


def env_seed(eval_seed: int, episode: int) -> int:
    """Initial-state seed of an evaluation episode; disjoint from the demo seeds (0, 1, ...) and
    shared by every method and d_max so comparisons are paired."""
    return 1_000_000 + 10_000 * int(eval_seed) + int(episode)


def parse_d_max(text: str, flag: str = "--d-max") -> tuple[int, ...]:
    """'0,5,10' → (0, 5, 10); names `flag` (the option the text came from) on bad input."""
    try:
        values = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise EvalConfigError(f"{flag} {text!r}: expected comma-separated integers >= 0, e.g. 0,10,20,40") from None
    if not values or any(v < 0 for v in values):
        raise EvalConfigError(f"{flag} {text!r}: expected a non-empty list of integers >= 0, e.g. 0,10,20,40")
    return values


def check_d_max(values: Sequence[int]) -> None:
    if not values or any(v < 0 for v in values):
        raise EvalConfigError(f"d_max values {list(values)} must be a non-empty list of ints >= 0")
