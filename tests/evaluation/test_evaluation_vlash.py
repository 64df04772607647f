"""VLASH-like fine-tuning: offsets are U{0..max} clamped to the episode; the result is a loadable
single-path checkpoint."""

from __future__ import annotations

import numpy as np

from evaluation.vlash import VlashConfig, offset_frames, train_vlash
from policy.inference import load_edge_policy


def test_offsets_uniform_and_clamped() -> None:
    rng = np.random.default_rng(0)
    frames = np.full(20000, 100)
    img, d = offset_frames(frames, np.full(20000, 50), 4, rng)
    assert set(np.unique(d)) == {0, 1, 2, 3, 4} and np.all(img == 100 - d)
    assert abs(np.bincount(d).min() - 4000) < 300
    img, d = offset_frames(np.array([7, 7, 7]), np.array([2, 2, 2]), 20, np.random.default_rng(1))
    assert np.all(img >= 5)  # never before the episode's first frame


def test_train_vlash_writes_single_path_checkpoint(tiny_checkpoints, tmp_path) -> None:
    from eval_synthetic import make_demos

    meta = train_vlash(tiny_checkpoints["single_path"], make_demos(), tmp_path / "vlash",
                       VlashConfig(steps=2, batch_size=4, log_every=1), cache_root=tiny_checkpoints["root"] / "cache",
                       progress=False)
    assert meta["train"]["name"] == "vlash" and meta["vlash"]["max_offset"] == 20
    edge = load_edge_policy(tmp_path / "vlash")
    assert edge.kind == "single"
    assert edge.act_single(np.zeros((56, 128), np.float32)).shape == (8, 7)


def test_the_shipped_vlash_checkpoint_is_the_methods_default() -> None:
    """checkpoints/vlash (committed since the nineteenth session) is what `--methods vlash` runs
    without --ckpt, a single-path-shaped checkpoint fine-tuned from checkpoints/single_path."""
    import json
    from pathlib import Path

    from evaluation.methods import resolve_methods
    from policy.checkpoint import load_checkpoint

    root = Path(__file__).resolve().parents[2]
    spec = resolve_methods(["vlash"])[0]
    assert spec.checkpoint == "checkpoints/vlash" and spec.backbone_proprio == "current"
    model, _ = load_checkpoint(root / spec.checkpoint)
    assert model.cfg.head == "single"
    config = json.loads((root / spec.checkpoint / "config.json").read_text())
    assert config["train"]["name"] == "vlash"
