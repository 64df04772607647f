"""The vision head's feature-age input (model.feature_age_max_steps): its validation, what the head
does with the age (the whole head, or with model.feature_age_scope "gripper" the gripper entry only),
and that stage 2 gives the fresh path age 0 and the stale path its drawn offset."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from policy.config import ModelConfig, preset
from policy.errors import ConfigError
from policy.model import PolicyModel
from policy.training import Batch, forward_losses

B = 4
AGE_CFG = ModelConfig(head="vision", lora_rank=4, feature_age_max_steps=5)


def _head_inputs(cfg: ModelConfig, b: int = B) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return torch.randn(b, cfg.n_action_tokens, cfg.d_model, generator=g), torch.rand(b, 1280, generator=g)


def test_the_config_names_a_bad_age_setting() -> None:
    with pytest.raises(ConfigError, match="feature_age_max_steps=-1 must be >= 0"):
        ModelConfig(head="vision", feature_age_max_steps=-1)
    with pytest.raises(ConfigError, match="feature_age_max_steps > 0 needs head='vision'"):
        ModelConfig(head="single", feature_age_max_steps=3)
    base = preset("cloudedge_tail_ground_age")
    assert base.model.feature_age_max_steps == base.window - 1 == 40
    # ages the window never draws would have untrained embeddings
    with pytest.raises(ConfigError, match=r"feature_age_max_steps=40 exceeds window - 1 = 20.*at most 20"):
        dataclasses.replace(base, window=21)
    assert dataclasses.replace(base, window=21, model=dataclasses.replace(base.model, feature_age_max_steps=20))


def test_the_head_reads_the_age_clamped_to_its_maximum() -> None:
    torch.manual_seed(0)
    model = PolicyModel(AGE_CFG).eval()
    h, z = _head_inputs(AGE_CFG)
    by_age = {a: model.act(h, z, None, torch.full((B,), a)) for a in (0, 1, 5, 6, 100)}
    assert not torch.allclose(by_age[0], by_age[1])  # the age changes the chunk
    assert not torch.allclose(by_age[1], by_age[5])
    torch.testing.assert_close(by_age[6], by_age[5], rtol=0, atol=0)  # older ages share the last row
    torch.testing.assert_close(by_age[100], by_age[5], rtol=0, atol=0)
    # per row: a batch of mixed ages is each row's own age
    mixed = model.act(h, z, None, torch.tensor([0, 1, 5, 100]))
    for i, a in enumerate((0, 1, 5, 100)):
        torch.testing.assert_close(mixed[i], by_age[a][i])
    # the head is the concatenation of the plan, z's projection and the age's embedding, then the MLP
    head = model.head
    plan = h.view(B, 8, 7, -1).mean(dim=2)
    parts = [plan, head.z_proj(z)[:, None].expand(B, 8, -1), head.age_embed(torch.full((B,), 1))[:, None].expand(B, 8, -1)]
    torch.testing.assert_close(by_age[1], head.mlp(torch.cat(parts, dim=-1)))


GRIP_CFG = dataclasses.replace(AGE_CFG, feature_age_scope="gripper")


def test_the_config_names_a_bad_age_scope() -> None:
    with pytest.raises(ConfigError, match=r"feature_age_scope='arm' is invalid; valid: \['head', 'gripper'\]"):
        dataclasses.replace(GRIP_CFG, feature_age_scope="arm")
    with pytest.raises(ConfigError, match="feature_age_scope='gripper' needs feature_age_max_steps > 0"):
        dataclasses.replace(GRIP_CFG, feature_age_max_steps=0)


def test_a_gripper_scoped_age_moves_only_the_gripper_entry() -> None:
    torch.manual_seed(0)
    model = PolicyModel(GRIP_CFG).eval()
    head = model.head
    h, z = _head_inputs(GRIP_CFG)
    # the MLP does not read the age; its offset net starts at zero: at init the age changes nothing
    assert head.mlp.fc_in.in_features == 2 * GRIP_CFG.d_model
    torch.testing.assert_close(model.act(h, z, None, torch.full((B,), 0)), model.act(h, z, None, torch.full((B,), 5)),
                               rtol=0, atol=0)
    with torch.no_grad():  # as after some training: the offset's last layer away from zero
        head.age_gripper[-1].weight.normal_(generator=torch.Generator().manual_seed(2))
    by_age = {a: model.act(h, z, None, torch.full((B,), a)) for a in (0, 1, 5, 9)}
    for a in (1, 5):
        torch.testing.assert_close(by_age[a][..., :-1], by_age[0][..., :-1], rtol=0, atol=0)  # positions: untouched
        assert not torch.allclose(by_age[a][..., -1], by_age[0][..., -1])  # the gripper entry: moved
    torch.testing.assert_close(by_age[9], by_age[5], rtol=0, atol=0)  # clamped to the maximum, as the head scope
    # the gripper entry is the MLP's plus the offset from [MLP input; the age's embedding]
    x = torch.cat([h.view(B, 8, 7, -1).mean(dim=2), head.z_proj(z)[:, None].expand(B, 8, -1)], dim=-1)
    offset = head.age_gripper(torch.cat([x, head.age_embed(torch.full((B,), 1))[:, None].expand(B, 8, -1)], dim=-1))
    torch.testing.assert_close(by_age[1][..., -1:], head.mlp(x)[..., -1:] + offset)


def test_stage_two_trains_the_gripper_scoped_age() -> None:
    model = PolicyModel(GRIP_CFG)
    g = torch.Generator().manual_seed(0)
    tok = torch.rand(B, 16, 320, generator=g) * 6
    batch = Batch(tokens=tok, proprio=torch.randn(B, 8, generator=g), lang=torch.randn(B, 384, generator=g),
                  target=torch.rand(B, 8, 7, generator=g) * 2 - 1, z=torch.rand(B, 1280, generator=g),
                  stale_tokens=tok.flip(0), stale_proprio=torch.randn(B, 8, generator=g), frames=np.array([10, 11, 3, 40]),
                  stale_frames=np.array([7, 10, 0, 35]))
    loss, _, _ = forward_losses(model, batch, 0.5)
    loss.backward()
    # the zero-initialised last layer gets a gradient; through it, at the next step, the embedding will
    assert model.head.age_gripper[-1].weight.grad.abs().sum() > 0


def test_the_train_command_takes_the_age_scope(tmp_path, capsys) -> None:
    from cloudedge.cli import build_parser

    args = build_parser().parse_args(["train", "--config", "cloudedge_tail_ground", "--feature-age-scope", "gripper",
                                      "--demos", str(tmp_path / "absent")])
    assert args.handler(args) == 2  # the scope without the age input
    assert "feature_age_scope='gripper' needs feature_age_max_steps > 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--feature-age-scope", "arm"])
    assert "invalid choice: 'arm'" in capsys.readouterr().err


def test_the_head_refuses_a_missing_or_bad_age() -> None:
    model = PolicyModel(AGE_CFG)
    h, z = _head_inputs(AGE_CFG)
    with pytest.raises(ValueError, match="age_steps .* is required"):
        model.act(h, z, None)
    with pytest.raises(ValueError, match=r"expected shape \(4,\)"):
        model.act(h, z, None, torch.zeros(B, 1, dtype=torch.long))
    with pytest.raises(ValueError, match=">= 0"):
        model.act(h, z, None, torch.tensor([0, 1, -1, 2]))


def test_a_head_without_the_age_input_ignores_it() -> None:
    cfg = dataclasses.replace(AGE_CFG, feature_age_max_steps=0)
    model = PolicyModel(cfg).eval()
    assert model.head.age_embed is None
    h, z = _head_inputs(cfg)
    torch.testing.assert_close(model.act(h, z, None, torch.full((B,), 7)), model.act(h, z, None))


def test_stage_two_gives_the_fresh_path_age_0_and_the_stale_path_its_offset(monkeypatch) -> None:
    model = PolicyModel(AGE_CFG)
    g = torch.Generator().manual_seed(0)
    tok = torch.rand(B, 16, 320, generator=g) * 6
    frames = np.array([10, 11, 3, 40])
    # offsets 3, 1, 3 and 5; the third's frame 0 is an episode's first (any d >= 3 drawn lands there)
    stale_frames = np.array([7, 10, 0, 40 - 5])
    batch = Batch(tokens=tok, proprio=torch.randn(B, 8, generator=g), lang=torch.randn(B, 384, generator=g),
                  target=torch.rand(B, 8, 7, generator=g) * 2 - 1, z=torch.rand(B, 1280, generator=g),
                  stale_tokens=tok.flip(0), stale_proprio=torch.randn(B, 8, generator=g), frames=frames,
                  stale_frames=stale_frames)
    seen: list[list[int]] = []
    act = model.act

    def recording_act(h, z=None, proprio=None, age_steps=None):  # type: ignore[no-untyped-def]
        seen.append(age_steps.tolist())
        return act(h, z, proprio, age_steps)

    monkeypatch.setattr(model, "act", recording_act)
    loss, _, _ = forward_losses(model, batch, 0.5)
    assert seen == [[0, 0, 0, 0], [3, 1, 3, 5]]
    loss.backward()
    assert model.head.age_embed.weight.grad is not None
    assert model.head.age_embed.weight.grad[[0, 1, 3, 5]].abs().sum(1).gt(0).all()  # the ages drawn learn
    assert model.head.age_embed.weight.grad[[2, 4]].abs().sum() == 0  # the others do not


def test_the_train_command_names_a_window_too_narrow_for_the_ages(tmp_path, capsys) -> None:
    from cloudedge.cli import build_parser

    args = build_parser().parse_args(["train", "--config", "cloudedge_tail_ground_age", "--window", "21",
                                      "--demos", str(tmp_path / "absent")])
    assert args.handler(args) == 2
    assert "feature_age_max_steps=40 exceeds window - 1 = 20" in capsys.readouterr().err
    args = build_parser().parse_args(["train", "--config", "cloudedge_tail_ground_age", "--window", "21",
                                      "--feature-age-max-steps", "20", "--demos", str(tmp_path / "absent")])
    assert args.handler(args) == 2
    assert "no such directory" in capsys.readouterr().err  # valid: fails on the absent demos only
