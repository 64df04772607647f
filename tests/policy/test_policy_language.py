"""Instruction conditioning: whitening of the frozen sentence embeddings and its use in the model."""

from __future__ import annotations

import numpy as np
import torch

from policy.config import ModelConfig
from policy.model import PolicyModel, whitening


def _near_parallel(n: int = 4, dim: int = 384, spread: float = 0.05, seed: int = 0) -> np.ndarray:
    """n unit vectors with pairwise cosine ≈ 0.99, like one suite's MiniLM embeddings."""
    rng = np.random.default_rng(seed)
    base = rng.normal(size=dim)
    rows = base / np.linalg.norm(base) + spread * rng.normal(size=(n, dim)) / np.sqrt(dim)
    return rows / np.linalg.norm(rows, axis=1, keepdims=True)


def _cos(x: np.ndarray) -> np.ndarray:
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    return x @ x.T


def test_whitening_separates_near_parallel_instructions() -> None:
    e = _near_parallel()
    assert _cos(e)[~np.eye(4, dtype=bool)].min() > 0.99
    mean, w = whitening(e)
    y = (e - mean) @ w
    off = _cos(y)[~np.eye(4, dtype=bool)]
    assert np.abs(off).max() < 0.5  # the instructions are now clearly different inputs
    norms = np.linalg.norm(y, axis=1)
    assert np.all((norms > 0.5) & (norms < 3.0))  # unit variance along each spanned direction


def test_whitening_does_not_amplify_directions_outside_the_training_span() -> None:
    e = _near_parallel()
    mean, w = whitening(e)
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr((e - mean).T)  # orthonormal basis of the span
    off_span = rng.normal(size=384)
    off_span -= q @ (q.T @ off_span)
    assert np.linalg.norm(off_span @ w) < 1e-6 * np.linalg.norm(off_span)


def test_whitening_of_a_single_instruction_ignores_language() -> None:
    e = _near_parallel(n=1)
    mean, w = whitening(e)
    assert np.allclose(mean, e[0]) and not w.any()


def test_model_whitens_with_training_stats_and_conditions_every_query() -> None:
    cfg = ModelConfig(head="single")
    model = PolicyModel(cfg).eval()
    e = _near_parallel()
    model.set_stats(np.zeros((10, 7)), np.zeros((10, 8)), e)
    assert not torch.equal(model.lang_whiten, torch.eye(384))
    tokens = torch.rand(1, 16, 320).expand(4, -1, -1)
    proprio = torch.zeros(4, 8)
    with torch.no_grad():
        h = model.encode(tokens, torch.as_tensor(e, dtype=torch.float32), proprio)
    # same image and proprio, different instructions -> clearly different features
    diff = (h[0] - h[1]).abs().mean() / h[0].abs().mean()
    assert diff > 0.05


def test_whitening_off_keeps_the_identity() -> None:
    model = PolicyModel(ModelConfig(head="single", lang_whitening=False))
    model.set_stats(np.zeros((10, 7)), np.zeros((10, 8)), _near_parallel())
    assert torch.equal(model.lang_whiten, torch.eye(384)) and not model.lang_mean.any()


def test_a_checkpoint_from_before_language_whitening_loads_as_it_was_trained(tmp_path) -> None:
    import json

    from safetensors.torch import load_file, save_file

    from policy.checkpoint import WEIGHTS_FILE, load_checkpoint, save_checkpoint
    from policy.config import to_dict

    cfg = ModelConfig(head="single", lang_whitening=False, lang_to_queries=False)
    model = PolicyModel(cfg).eval()
    save_checkpoint(tmp_path, model, {})
    # rewrite it as the older format wrote it: no whitening buffers, no lang_* config fields
    tensors = {k: v for k, v in load_file(str(tmp_path / WEIGHTS_FILE)).items() if not k.startswith("lang_")}
    save_file(tensors, str(tmp_path / WEIGHTS_FILE))
    config = json.loads((tmp_path / "config.json").read_text())
    for name in ("lang_whitening", "lang_to_queries"):
        del config["model"][name]
    (tmp_path / "config.json").write_text(json.dumps(config))
    loaded, _ = load_checkpoint(tmp_path)
    assert not loaded.cfg.lang_whitening and not loaded.cfg.lang_to_queries
    tokens, lang, proprio = torch.rand(2, 16, 320), torch.randn(2, 384), torch.randn(2, 8)
    with torch.no_grad():
        assert torch.equal(loaded.encode(tokens, lang, proprio), model.encode(tokens, lang, proprio))
    assert to_dict(loaded.cfg) == to_dict(cfg)
