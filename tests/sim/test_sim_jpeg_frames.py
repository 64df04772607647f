"""Demo images kept as JPEG and decoded when indexed: the same arrays as decoding at load."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.jpeg import encode_jpeg
from policy.feature_cache import episode_key, fingerprint
from sim.demos import EpisodeRecord, load_demos, write_episode
from sim.errors import DemoFormatError
from sim.jpeg_frames import JpegFrames


def _episode(seed: int, steps: int, bad_step: int | None = None) -> EpisodeRecord:
    rng = np.random.default_rng(seed)
    imgs = [rng.integers(0, 256, (16, 16, 3), dtype=np.uint8) for _ in range(2 * steps)]
    av = [encode_jpeg(i, 90) for i in imgs[:steps]]
    wr = [encode_jpeg(i, 90) for i in imgs[steps:]]
    if bad_step is not None:
        wr[bad_step] = b"\xff\xd8 not a jpeg"
    return EpisodeRecord("goal/push_red_cube_to_green_zone", "push the red cube into the green zone", seed, 20.0,
                         av, wr, rng.standard_normal((steps, 8)).astype(np.float32),
                         rng.uniform(-1, 1, (steps, 7)).astype(np.float32), True, 90, 16)


def test_lazy_images_index_like_the_decoded_arrays(tmp_path: Path) -> None:
    for seed, steps in ((0, 9), (1, 12)):
        write_episode(tmp_path / f"seed_{seed:06d}.mcap", _episode(seed, steps))
    lazy, eager = load_demos(tmp_path), load_demos(tmp_path, decode_images=True)
    assert isinstance(lazy.agentview, JpegFrames) and isinstance(eager.agentview, np.ndarray)
    for name in ("agentview", "wrist"):
        lz, ea = getattr(lazy, name), getattr(eager, name)
        assert lz.shape == ea.shape == (21, 16, 16, 3) and lz.dtype == ea.dtype and lz.ndim == 4 and len(lz) == 21
        for key in (0, 20, -1, -21, np.int64(5), slice(None), slice(3, 17, 4), slice(None, None, -2), slice(30, 40),
                    np.array([4, 0, 4, -2]), [1, 2], np.arange(21) % 3 == 0, np.array([], np.int64)):
            assert np.array_equal(lz[key], ea[key]), key
        assert np.array_equal(np.asarray(lz), ea)
        for bad in (21, -22, np.array([21]), np.zeros(5, bool), np.array([[0]]), 1.5):
            with pytest.raises(IndexError):
                lz[bad]
    # the cache keys and the demo-set fingerprint are computed from the same pixels
    assert fingerprint(lazy) == fingerprint(eager)
    frames = np.arange(9)
    assert episode_key(lazy, 0, frames) == episode_key(eager, 0, frames)


def test_a_corrupt_image_fails_at_load_when_decoding_and_on_read_when_lazy(tmp_path: Path) -> None:
    path = write_episode(tmp_path / "seed_000007.mcap", _episode(7, 6, bad_step=4))
    with pytest.raises(DemoFormatError, match=r"seed_000007\.mcap: wrist step 4"):
        load_demos(tmp_path, decode_images=True)
    lazy = load_demos(tmp_path)
    assert lazy.wrist[:4].shape == (4, 16, 16, 3)  # the good frames still read
    with pytest.raises(DemoFormatError, match=rf"{path}: wrist step 4"):
        lazy.wrist[2:6]
    write_episode(tmp_path / "seed_000007.mcap", _episode(7, 6, bad_step=0))
    with pytest.raises(DemoFormatError, match="wrist step 0"):  # a file's first image is checked at load
        load_demos(tmp_path)


def test_train_cli_names_the_bad_image_instead_of_a_traceback(tmp_path: Path) -> None:
    write_episode(tmp_path / "demos" / "t" / "seed_000003.mcap", _episode(3, 12, bad_step=8))
    proc = subprocess.run([sys.executable, "-m", "cloudedge", "train", "--config", "single_path", "--steps", "1",
                           "--demos", str(tmp_path / "demos"), "--cache-dir", str(tmp_path / "cache"),
                           "--out", str(tmp_path / "out"), "--no-progress"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "seed_000003.mcap: wrist step 8" in proc.stderr and "Traceback" not in proc.stderr
