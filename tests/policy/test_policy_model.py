"""Shapes of h and the heads, the Vision-Augmented head's computation, λ, loss, gradients."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from policy.config import ModelConfig, TrainConfig, preset
from policy.errors import ConfigError
from policy.heads import edge_feature_dim
from policy.model import PolicyModel
from policy.training import Batch, dual_path_loss, forward_losses, lambda_at, trainable_parameters

B = 3


def _inputs(cfg: ModelConfig, b: int = B) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    n_tok = len(cfg.backbone_cameras) * (cfg.image_size_px // 32) ** 2
    return torch.rand(b, n_tok, 320, generator=g) * 6, torch.randn(b, 384, generator=g), torch.randn(b, 8, generator=g)


@pytest.mark.parametrize("cfg", [
    ModelConfig(head="single"),
    ModelConfig(head="single", backbone_cameras=("agentview", "wrist")),
    ModelConfig(head="vision", lora_rank=4),
    ModelConfig(head="vision", edge_encoder="none", lora_rank=4),
    ModelConfig(head="vision", edge_proprio=True, edge_cameras=("agentview", "wrist")),
    ModelConfig(head="vision", edge_cameras=("agentview", "wrist"), edge_feature="map"),
])
def test_shapes_of_h_and_heads(cfg: ModelConfig) -> None:
    model = PolicyModel(cfg)
    h = model.encode(*_inputs(cfg))
    assert h.shape == (B, 56, cfg.d_model)
    dz = (1280 if cfg.edge_feature == "pooled" else 16 * 320) * len(cfg.edge_cameras)
    assert edge_feature_dim(cfg) == (dz if cfg.uses_edge_vision else 0)
    z = torch.rand(B, dz) if cfg.uses_edge_vision else None
    a = model.act(h, z, torch.randn(B, 8))
    assert a.shape == (B, 8, 7)


def test_vision_augmented_head_is_meanpool_project_concat_mlp() -> None:
    cfg = ModelConfig(head="vision")
    head = PolicyModel(cfg).head
    h = torch.randn(2, 56, cfg.d_model)
    z = torch.rand(2, 1280)
    plan = h.view(2, 8, 7, cfg.d_model).mean(dim=2)  # mean over the action-dimension axis
    zp = head.z_proj(z)[:, None].expand(2, 8, cfg.d_model)
    expected = head.mlp(torch.cat([plan, zp], dim=-1))
    torch.testing.assert_close(head(h, z), expected)
    # the head sees the action-dim axis only through its mean: permuting the A tokens of a step changes nothing
    perm = h.view(2, 8, 7, -1)[:, :, torch.randperm(7)].reshape(2, 56, -1)
    torch.testing.assert_close(head(perm, z), expected, atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="z"):
        head(h, None)


def test_lambda_schedule_ramps_then_holds() -> None:
    cfg = dataclasses.replace(preset("cloudedge"), lambda_max=0.6, lambda_warmup_steps=100)
    assert lambda_at(0, cfg) == 0.0
    assert lambda_at(50, cfg) == pytest.approx(0.3)
    assert lambda_at(100, cfg) == pytest.approx(0.6)
    assert lambda_at(5000, cfg) == pytest.approx(0.6)
    lams = [lambda_at(s, cfg) for s in range(120)]
    assert all(b >= a for a, b in zip(lams, lams[1:]))
    assert lambda_at(10, dataclasses.replace(cfg, loss_paths="fresh")) == 0.0
    assert lambda_at(0, dataclasses.replace(cfg, loss_paths="stale")) == 1.0


def test_dual_path_loss_matches_formula_on_hand_made_batch() -> None:
    target = torch.zeros(1, 2, 2)
    fresh = torch.tensor([[[0.1, -0.1], [0.2, 0.0]]])  # mean |.| = 0.1
    stale = torch.tensor([[[1.0, -1.0], [0.5, 0.5]]])  # mean |.| = 0.75
    loss, lf, ls = dual_path_loss(fresh, stale, target, lam=0.25)
    assert float(lf) == pytest.approx(0.1)
    assert float(ls) == pytest.approx(0.75)
    assert float(loss) == pytest.approx(0.75 * 0.1 + 0.25 * 0.75)


def _dual_batch(cfg: ModelConfig) -> Batch:
    tok, lang, prop = _inputs(cfg)
    stale_tok, _, stale_prop = _inputs(cfg, B)
    stale_tok = stale_tok.flip(0)
    return Batch(tokens=tok, proprio=prop, lang=lang, target=torch.rand(B, 8, 7) * 2 - 1, z=torch.rand(B, 1280),
                 stale_tokens=stale_tok, stale_proprio=stale_prop.flip(0), frames=np.arange(B), stale_frames=None)


def _lora_grads(model: PolicyModel, batch: Batch, lam: float) -> torch.Tensor:
    model.zero_grad(set_to_none=False)
    loss, _, _ = forward_losses(model, batch, lam)
    loss.backward()
    return torch.cat([p.grad.flatten() for n, p in model.backbone.named_parameters() if "lora_" in n])


def test_gradients_reach_backbone_through_both_paths() -> None:
    torch.manual_seed(0)
    cfg = ModelConfig(head="vision", lora_rank=4)
    model = PolicyModel(cfg)
    for n, p in model.backbone.named_parameters():
        if n.endswith("lora_B"):
            torch.nn.init.normal_(p, std=0.05)  # non-zero B so A receives gradient too
    params = trainable_parameters(model, "dualpath")
    assert all(not p.requires_grad for n, p in model.backbone.named_parameters() if "lora_" not in n)
    assert any(p is model.head.mlp.fc_out.weight for p in params)
    batch = _dual_batch(cfg)
    g_fresh = _lora_grads(model, batch, 0.0)  # L_fresh only
    g_stale = _lora_grads(model, batch, 1.0)  # L_stale only: the stale path is not detached
    g_mix = _lora_grads(model, batch, 0.3)
    assert g_fresh.abs().sum() > 0 and g_stale.abs().sum() > 0
    assert not torch.allclose(g_fresh, g_stale)
    torch.testing.assert_close(g_mix, 0.7 * g_fresh + 0.3 * g_stale, atol=1e-6, rtol=1e-4)


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ConfigError, match="head"):
        ModelConfig(head="bogus")
    with pytest.raises(ConfigError, match="edge_encoder"):
        ModelConfig(edge_encoder="resnet")
    with pytest.raises(ConfigError, match="edge_feature.*pooled"):
        ModelConfig(edge_feature="mean")
    with pytest.raises(ConfigError, match="gripper_output.*'continuous', 'binary'"):
        ModelConfig(gripper_output="soft")
    with pytest.raises(ConfigError, match="lambda_max"):
        TrainConfig(name="x", stage="single", lambda_max=1.5)
    with pytest.raises(ConfigError, match="config 'nope' unknown"):
        preset("nope")


def test_cli_lists_every_preset() -> None:
    from policy.commands import PRESET_NAMES
    from policy.config import PRESETS

    assert set(PRESET_NAMES) == set(PRESETS)


def test_binary_gripper_output_executes_the_gripper_entry_by_its_sign() -> None:
    """output_actions = denormalize_actions, except that a 'binary' checkpoint's gripper entry is
    +1 where the denormalised command is >= 0 and -1 below; every other entry is unchanged."""
    n = torch.tensor([[[0.3, -0.2, 0.1, 0.0, 0.0, 0.0, 0.51], [1.5, -2.0, 0.0, 0.0, 0.0, 0.0, -0.01],
                       [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]])
    cont = PolicyModel(ModelConfig(head="single"))
    assert torch.equal(cont.output_actions(n), cont.denormalize_actions(n))
    binary = PolicyModel(ModelConfig(head="single", gripper_output="binary"))
    a, ref = binary.output_actions(n), binary.denormalize_actions(n)
    assert torch.equal(a[..., :6], ref[..., :6])
    assert a[..., 6].tolist() == [[1.0, -1.0, 1.0]] and ref[0, 0, 6] == pytest.approx(0.51)
