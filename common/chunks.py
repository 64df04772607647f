"""Action-chunk indexing shared by the demo loader (sim/demos.py) and training (policy/episodes.py).

One rule, in one place: the chunk of step t is a_t .. a_{t+T-1}, and past the episode's last
step that last action repeats.  For an unperturbed demonstration this is exactly what the clean
expert does from step t on, so the loader's labels for clean files and training's chunk targets
agree by construction."""

from __future__ import annotations

import numpy as np


def chunk_window(frames: np.ndarray, last: np.ndarray | int, chunk_len: int) -> np.ndarray:
    """(B, chunk_len) int64 indices frames[b] + 0 .. chunk_len-1, each capped at last[b] (the index
    of frame b's episode's final step; a scalar applies to every row)."""
    if chunk_len < 1:
        raise ValueError(f"chunk_len must be >= 1, got {chunk_len}")
    frames = np.asarray(frames, dtype=np.int64)
    idx = frames[:, None] + np.arange(chunk_len, dtype=np.int64)[None]
    return np.minimum(idx, np.asarray(last, dtype=np.int64).reshape(-1, 1))  # a scalar broadcasts as (1, 1)
