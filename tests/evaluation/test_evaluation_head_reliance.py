"""bench/head_reliance.py: the swap partners and the sensitivities on a hand-made head."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch

from bench_support import load_bench


def test_partner_is_another_row_of_the_same_group() -> None:
    hr = load_bench("head_reliance")
    groups = np.array(["a", "b", "a", "a", "b", "c", "a"])
    mate = hr.partner(groups)
    assert mate.tolist() == [3, 4, 6, 0, 1, -1, 2]  # a: rows 0 2 3 6 shifted by 2; b: 1 4 by 1; c alone
    ok = mate >= 0
    assert (groups[mate[ok]] == groups[ok]).all() and (mate[ok] != np.flatnonzero(ok)).all()


class _Head:
    """â = mean of h over (L, D) + 2 × mean of z, broadcast to a (T, A) = (2, 1) chunk, + 10 × age:
    swapping h moves â by |Δ mean h|, swapping z by 2 |Δ mean z|, and the age cancels."""

    cfg = types.SimpleNamespace()

    def normalize_proprio(self, p):
        return p

    def edge_z(self, z, images):
        return z

    def keypoints(self, images):
        return None

    def encode(self, tokens, lang, proprio, keypoints):
        return tokens  # h: the state's frame value

    def act(self, h, z, proprio, age):
        v = h.mean(dim=(1, 2)) + 2 * z.mean(dim=1) + 10 * age
        return v[:, None, None].expand(-1, 2, 1)


def test_sensitivities_are_the_mean_change_when_one_input_is_swapped(monkeypatch) -> None:
    hr = load_bench("head_reliance")
    import policy.training

    def make_batch(data, cfg, frames, stale):  # frame f: tokens filled with f, z with f²
        f = torch.as_tensor(frames, dtype=torch.float32)
        return types.SimpleNamespace(tokens=f[:, None, None].expand(-1, 3, 4).clone(), lang=torch.zeros(len(f), 2),
                                     proprio=torch.zeros(len(f), 1), z=(f ** 2)[:, None].expand(-1, 5).clone(),
                                     edge_images=None, images=None)

    monkeypatch.setattr(policy.training, "make_batch", make_batch)
    frames = np.array([10, 11, 20, 22, 30])
    tasks = np.array(["a", "a", "b", "b", "c"])  # c has one state: left out
    out = hr.sensitivities(_Head(), None, frames, tasks, [0, 3])
    for d in (0, 3):
        # h from frame t − d: task a swaps 10−d and 11−d (|Δ| 1), task b 20−d and 22−d (|Δ| 2); mean over tasks 1.5
        assert out[d]["s_h"] == pytest.approx(1.5)
        assert out[d]["per_task"]["a"] == {"s_h": pytest.approx(1.0), "s_z": pytest.approx(2 * 21), "states": 2}
        # z is the current frame's: 2 × |10² − 11²| = 42 and 2 × |20² − 22²| = 168
        assert out[d]["s_z"] == pytest.approx((42 + 168) / 2)
        assert "c" not in out[d]["per_task"]
