"""The shared chunk rule: a_t .. a_{t+T-1}, the episode's last action repeating past its end."""

from __future__ import annotations

import numpy as np
import pytest

from common.chunks import chunk_window


def test_scalar_last_caps_every_row() -> None:
    got = chunk_window(np.arange(4), 3, 3)
    assert got.tolist() == [[0, 1, 2], [1, 2, 3], [2, 3, 3], [3, 3, 3]]
    assert got.dtype == np.int64


def test_per_row_last_keeps_episodes_apart() -> None:
    # two episodes in one flat array: frames 0-2 end at 2, frames 3-4 end at 4
    got = chunk_window(np.array([1, 2, 3, 4]), np.array([2, 2, 4, 4]), 2)
    assert got.tolist() == [[1, 2], [2, 2], [3, 4], [4, 4]]


def test_bad_length_is_refused() -> None:
    with pytest.raises(ValueError, match="chunk_len"):
        chunk_window(np.arange(3), 2, 0)
