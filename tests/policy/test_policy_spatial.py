"""The trainable spatial-keypoint pathway: soft-argmax geometry, shift augmentation, end-to-end
gradients in stage 1, frozen under stage-2 LoRA, and checkpoint/inference round trips."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from policy.checkpoint import load_checkpoint
from policy.config import ModelConfig, preset
from policy.errors import ConfigError
from policy.inference import load_cloud_backbone, load_edge_policy
from policy.spatial import SpatialKeypointNet, SpatialSoftArgmax
from policy.training import Trainer, make_batch, prepare_data

STEPS = dict(log_every=1, ckpt_every=1000, lr_warmup_steps=1, lambda_warmup_steps=2, holdout_every=3,
             batch_size=8)


def test_soft_argmax_returns_the_peak_coordinates() -> None:
    maps = torch.full((1, 3, 8, 16), -1e4)
    maps[0, 0, 0, 0] = 0.0  # top-left cell → (-1, -1)
    maps[0, 1, 7, 15] = 0.0  # bottom-right → (1, 1)
    maps[0, 2, 2, 5] = 0.0  # x = -1 + 5·2/15, y = -1 + 2·2/7
    kp = SpatialSoftArgmax()(maps)[0].detach()
    np.testing.assert_allclose(kp.numpy(), [[-1, -1], [1, 1], [-1 + 10 / 15, -1 + 4 / 7]], atol=1e-6)
    flat = SpatialSoftArgmax()(torch.zeros(1, 1, 8, 8))  # a uniform map averages to the centre
    np.testing.assert_allclose(flat.detach().numpy(), 0.0, atol=1e-6)


def test_shift_augmentation_moves_the_image_and_only_in_training() -> None:
    net = SpatialKeypointNet(ModelConfig(spatial_keypoints=4, spatial_shift_px=3))
    x = torch.arange(2 * 3 * 16 * 16, dtype=torch.float32).view(2, 3, 16, 16)
    torch.manual_seed(0)
    out = net._shift(x)
    p = 3
    padded = torch.nn.functional.pad(x, (p, p, p, p), mode="replicate")
    for i in range(2):  # each image is some ±3 px crop of its replicate-padded self
        hits = [(oy, ox) for oy in range(2 * p + 1) for ox in range(2 * p + 1)
                if torch.equal(out[i], padded[i, :, oy:oy + 16, ox:ox + 16])]
        assert hits
    img = torch.randint(0, 255, (2, 32, 32, 3), dtype=torch.uint8)
    net.eval()
    with torch.no_grad():
        torch.testing.assert_close(net(img), net(img), atol=0, rtol=0)
        assert net(img).shape == (2, 4, 2) and float(net(img).abs().max()) <= 1.0


def test_config_validates_the_spatial_fields() -> None:
    with pytest.raises(ConfigError, match="spatial_keypoints"):
        ModelConfig(spatial_keypoints=-1)
    with pytest.raises(ConfigError, match="spatial_channels"):
        ModelConfig(spatial_keypoints=8, spatial_channels=24)
    with pytest.raises(ConfigError, match="spatial_shift_px"):
        ModelConfig(spatial_shift_px=64)


def test_backbone_refuses_to_run_without_its_keypoints() -> None:
    from policy.model import PolicyModel

    model = PolicyModel(ModelConfig(spatial_keypoints=4))
    with pytest.raises(ConfigError, match="raw images"):
        model.keypoints(None)
    with pytest.raises(ConfigError, match=r"keypoints: this backbone needs \(B, 4, 2\)"):
        model.encode(torch.zeros(1, 16, 320), torch.zeros(1, 384), torch.zeros(1, 8))


@pytest.fixture(scope="module")
def spatial_runs(synthetic_demos, policy_cache_root, tmp_path_factory):
    s1 = dataclasses.replace(preset("single_path_spatial"), steps=3, **STEPS)
    s2 = dataclasses.replace(preset("cloudedge_spatial"), steps=3, **STEPS)
    data = prepare_data(synthetic_demos, [s1.model, s2.model], holdout_every=3, cache_root=policy_cache_root,
                        progress=False, release_images=True)
    root = tmp_path_factory.mktemp("spatial")
    t1 = Trainer(s1, data, root / "s1")
    conv0 = t1.model.backbone.spatial.convs[0][0].weight.detach().clone()
    t1.run(progress=False)
    t2 = Trainer(s2, data, root / "s2", init_from=root / "s1")
    conv1 = t2.model.backbone.spatial.convs[0][0].weight.detach().clone()
    t2.run(progress=False)
    return {"data": data, "root": root, "t1": t1, "t2": t2, "conv0": conv0, "conv1": conv1}


def test_release_images_keeps_the_spatial_cameras(spatial_runs, synthetic_demos) -> None:
    data = spatial_runs["data"]
    assert data.demos.agentview.shape == synthetic_demos.agentview.shape  # read by the spatial pathway
    assert data.demos.wrist.shape[0] == 0  # not used by either config: freed


def test_stage1_trains_the_conv_end_to_end_and_stage2_keeps_it_frozen(spatial_runs) -> None:
    t1, t2 = spatial_runs["t1"], spatial_runs["t2"]
    after1 = t1.model.backbone.spatial.convs[0][0].weight.detach()
    assert not torch.equal(after1, spatial_runs["conv0"])  # stage-1 gradients reached the raw-image conv
    torch.testing.assert_close(spatial_runs["conv1"], after1)  # stage 2 starts from the stage-1 conv ...
    torch.testing.assert_close(t2.model.backbone.spatial.convs[0][0].weight.detach(), after1, atol=0, rtol=0)
    assert not any(p.requires_grad for p in t2.model.backbone.spatial.parameters())  # ... and leaves it
    assert t2.model.backbone.kp_proj.lora_B.requires_grad  # the keypoint projection gets LoRA like every Linear


def test_spatial_checkpoint_round_trip_through_the_inference_api(spatial_runs, synthetic_demos) -> None:
    root, data = spatial_runs["root"], spatial_runs["data"]
    model, _ = load_checkpoint(root / "s2")
    assert model.cfg.spatial_keypoints == 32
    d = synthetic_demos
    i = np.array([3, 20])
    bb = load_cloud_backbone(root / "s2")
    h = bb.encode({"agentview": d.agentview[i], "wrist": d.wrist[i]}, [d.instruction[0]] * 2, d.proprio[i])
    batch = make_batch(data, model.cfg, i, None)
    with torch.inference_mode():
        ref = model.encode(batch.tokens, torch.from_numpy(data.cache.lang[[0, 0]]),
                           model.normalize_proprio(batch.proprio), model.keypoints(batch.images))
    np.testing.assert_allclose(h, ref.numpy(), atol=2e-3, rtol=1e-3)  # fp16 cache vs fp16 round trip
    # the keypoints matter: the same tokens with the image content moved give another h
    with torch.inference_mode():
        moved = model.encode(batch.tokens, torch.from_numpy(data.cache.lang[[0, 0]]),
                             model.normalize_proprio(batch.proprio),
                             model.keypoints(torch.flip(batch.images, dims=[3])))
    assert float((moved - ref).abs().max()) > 1e-4
    chunk = load_edge_policy(root / "s2").act(h[0], d.agentview[3], d.wrist[3], d.proprio[3])
    assert chunk.shape == (8, 7) and np.all(np.abs(chunk) <= 1.0)
