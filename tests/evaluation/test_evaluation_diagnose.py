"""Diagnostics on hand-made models give the known values; CIs are Student-t intervals."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from evaluation.diagnose import diagnose, mean_ci95, plot_diagnostics, select_states, table_markdown
from policy.checkpoint import load_checkpoint, read_config, save_checkpoint


def test_mean_ci95_known_values() -> None:
    mu, hw = mean_ci95([1.0, 2.0, 3.0])
    assert mu == pytest.approx(2.0) and hw == pytest.approx(4.303 / math.sqrt(3), rel=1e-4)
    assert mean_ci95([5.0]) == (5.0, 0.0)


@pytest.fixture(scope="module")
def data(tiny_data):
    return tiny_data


def test_hand_made_models(tiny_checkpoints, data, tmp_path) -> None:
    # (1) a constant head (every head weight zero → normalised output 0): D_a = κ = 0 and
    #     E_demo = mean |normalised demo chunk|, whatever the backbone does.
    model, _ = load_checkpoint(tiny_checkpoints["cloudedge"])
    with torch.no_grad():
        for p in model.head.parameters():
            p.zero_()
    meta = {k: v for k, v in read_config(tiny_checkpoints["cloudedge"]).items() if k not in ("format", "format_version", "model")}
    save_checkpoint(tmp_path / "const", model, meta)
    # (2) the real tiny CloudEdge model, for D_h
    res = diagnose([tmp_path / "const", tiny_checkpoints["cloudedge"]], data, states_per_task=3, delays=(0, 1, 3))
    states = select_states(data, 3, 3)
    frames = np.concatenate(list(states.values()))
    assert res["states"] == len(frames) == 3  # one synthetic task: 3 states of its held-out demo
    assert all(data.heldout_episode[data.index.episode[f]] for f in frames)
    const = res["models"][0]["mean"]
    chunk = data.index.chunk_indices(frames, 8)
    target = model.normalize_actions(torch.from_numpy(np.asarray(data.demos.actions[chunk], np.float32)))
    for d in ("0", "1", "3"):
        assert const[d]["d_a"]["mean"] == pytest.approx(0.0, abs=1e-7)
        assert const[d]["e_demo"]["mean"] == pytest.approx(float(target.abs().mean()), rel=1e-5)
    assert const["1"]["kappa"]["mean"] == pytest.approx(0.0, abs=1e-4)
    real = res["models"][1]["mean"]
    assert real["0"]["d_h"]["mean"] == pytest.approx(0.0, abs=1e-6) and real["0"]["kappa"] is None
    assert real["3"]["d_h"]["mean"] > 0
    assert np.allclose(res["models"][0]["chunk_drift"]["3"], 0.0)
    assert "D_h" in table_markdown(res)
    assert {p.name for p in plot_diagnostics(res, tmp_path / "fig", d_ref=3)} >= {"diag_curves.png", "diag_chunk_drift.png"}


def test_two_checkpoints_of_one_preset_get_distinct_labels() -> None:
    from evaluation.diagnose import unique_labels

    assert unique_labels([("single_path", "checkpoints/single_path"), ("ce", "checkpoints/cloudedge")]) == [
        "single_path", "ce"]
    assert unique_labels([("ce", "checkpoints/cloudedge"), ("ce", "checkpoints/candidates/w41")]) == [
        "ce (cloudedge)", "ce (w41)"]
    assert unique_labels([("ce", "a/x"), ("ce", "b/x"), (None, "c/y")]) == ["a/x", "b/x", "y"]
