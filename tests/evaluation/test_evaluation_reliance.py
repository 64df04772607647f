"""`cloudedge eval reliance` (evaluation/reliance.py): the swap partners, the sensitivities on a hand-made
head, a zeroed real head, and the command's errors."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch

from evaluation import reliance as hr


def test_partner_is_another_row_of_the_same_group() -> None:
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
        # the 95% t-interval across the two task means (t_{0.975, 1} = 12.706): half-width 12.706 × |a − b| / 2
        assert out[d]["s_h_ci95"] == pytest.approx(12.706 * 0.5) and out[d]["s_z_ci95"] == pytest.approx(12.706 * 63)
        assert "c" not in out[d]["per_task"]


@pytest.fixture(scope="module")
def data(tiny_data):
    return tiny_data


def test_a_real_head_and_its_zeroed_copy(tiny_checkpoints, data, tmp_path) -> None:
    from policy.checkpoint import load_checkpoint, read_config, save_checkpoint

    model, _ = load_checkpoint(tiny_checkpoints["cloudedge"])
    with torch.no_grad():
        for p in model.head.parameters():
            p.zero_()  # a constant chunk: nothing it reads moves it
    meta = {k: v for k, v in read_config(tiny_checkpoints["cloudedge"]).items()
            if k not in ("format", "format_version", "model")}
    save_checkpoint(tmp_path / "const", model, meta)
    res = hr.reliance([tiny_checkpoints["cloudedge"], tmp_path / "const"], {"synthetic": data}, [0, 2])
    real, const = res["models"]
    assert res["states"]["synthetic"] > 1 and real["name"] != const["name"]
    for d in ("0", "2"):
        assert const["mean"][d] == {"s_h": pytest.approx(0.0, abs=1e-7), "s_z": pytest.approx(0.0, abs=1e-7)}
        assert real["mean"][d]["s_z"] > 0 and real["mean"][d]["s_h"] > 0
    files = hr.write_reliance(res, tmp_path / "out")
    assert {f for f in files} == {p.name for p in (tmp_path / "out").iterdir()}
    table = (tmp_path / "out" / "reliance_table.md").read_text()
    assert "S_h(2) | S_z(2)" in table and real["name"] in table
    named = hr.reliance([tmp_path / "const"], {"synthetic": data}, [0], labels=["zeroed"])
    assert named["models"][0]["name"] == "zeroed"


def test_a_head_without_edge_vision_is_refused(tiny_checkpoints, data, capsys, tmp_path) -> None:
    from cloudedge.cli import main
    from evaluation.errors import EvalConfigError

    with pytest.raises(EvalConfigError, match="single_path.*not a vision head with edge vision"):
        hr.reliance([tiny_checkpoints["single_path"]], {"synthetic": data}, [0])
    # the command refuses it before it loads any demos (there are none here)
    assert main(["eval", "reliance", "--checkpoints", str(tiny_checkpoints["single_path"]),
                 "--demos", str(tmp_path / "absent"), "--out", str(tmp_path / "out")]) == 2
    assert "not a vision head with edge vision" in capsys.readouterr().err


@pytest.mark.parametrize("argv, field", [(["--suites", "spatial,nope"], "--suites: unknown suite 'nope'"),
                                         (["--delays", "0,x"], "--delays '0,x'"),
                                         (["--delays", "0,-1"], "--delays '0,-1'"),
                                         (["--threads", "0"], "--threads 0"),
                                         (["--labels", "a,b"], "--labels: 2 labels for 1 --checkpoints")])
def test_the_command_names_a_bad_field(argv, field, capsys, tmp_path) -> None:
    from cloudedge.cli import main

    assert main(["eval", "reliance", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cloudedge eval reliance: ") and field in err
