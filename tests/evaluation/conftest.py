"""Tiny checkpoints for the evaluation tests: stage 1 (single-path) and stage 2 (vision head)
trained a few steps on synthetic frames with the policy package's own training API."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from eval_synthetic import make_demos


@pytest.fixture(scope="session")
def tiny_checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """{"single_path": dir, "cloudedge": dir} trained 3 steps each."""
    from policy.config import preset
    from policy.training import Trainer, prepare_data

    root = tmp_path_factory.mktemp("eval_ckpt")
    demos = make_demos()
    fast = dict(log_every=1, ckpt_every=1000, lr_warmup_steps=1, lambda_warmup_steps=1, holdout_every=2,
                batch_size=8, steps=3)
    s1 = dataclasses.replace(preset("single_path"), **fast)
    # the last step's weights, as before the preset kept an average: 3 averaged steps leave the new
    # head too flat for the tests that need its chunks to change (test_evaluation_rollout's replan test)
    s2 = dataclasses.replace(preset("cloudedge"), ema_decay=0.0, **fast)
    data = prepare_data(demos, [s1.model, s2.model], 2, cache_root=root / "cache", progress=False)
    Trainer(s1, data, root / "single_path").run(progress=False)
    Trainer(s2, data, root / "cloudedge", init_from=root / "single_path").run(progress=False)
    # the agentview-only edge head (the preset before the wrist joined z_t; older checkpoints)
    s2a = dataclasses.replace(s2, model=dataclasses.replace(s2.model, edge_cameras=("agentview",)))
    Trainer(s2a, data, root / "cloudedge_agentview", init_from=root / "single_path").run(progress=False)
    # z_t from the pooled embeddings instead of the flattened trunk maps (the preset before the sixth session)
    s2p = dataclasses.replace(s2, model=dataclasses.replace(s2.model, edge_feature="pooled"))
    Trainer(s2p, data, root / "cloudedge_pooled", init_from=root / "single_path").run(progress=False)
    # z_t from the stride-16 maps (a 4x finer grid than the trunk's last map)
    s2m = dataclasses.replace(s2, model=dataclasses.replace(s2.model, edge_feature="map16"))
    mdata = prepare_data(demos, [s1.model, s2m.model], 2, cache_root=root / "cache", progress=False)
    Trainer(s2m, mdata, root / "cloudedge_map16", init_from=root / "single_path").run(progress=False)
    # ... through the head's copy of the encoder's stride-32 stages, its last two blocks trained (model.edge_tail_blocks)
    s2t = dataclasses.replace(s2, model=dataclasses.replace(s2m.model, edge_tail_blocks=2))
    Trainer(s2t, mdata, root / "cloudedge_tail", init_from=root / "single_path").run(progress=False)
    # ... and both maps of each camera (the agentview's from the backbone's own trunk pass)
    s2b = dataclasses.replace(s2, model=dataclasses.replace(s2.model, edge_feature="map16+32"))
    bdata = prepare_data(demos, [s1.model, s2b.model], 2, cache_root=root / "cache", progress=False)
    Trainer(s2b, bdata, root / "cloudedge_map16_32", init_from=root / "single_path").run(progress=False)
    # the head that also reads the cloud feature's age (model.feature_age_max_steps)
    s2g = dataclasses.replace(s2, model=dataclasses.replace(s2.model, feature_age_max_steps=4))
    Trainer(s2g, data, root / "cloudedge_age", init_from=root / "single_path").run(progress=False)
    # the vision head's trainable keypoint pathway on the raw edge images
    s2k = dataclasses.replace(s2, model=dataclasses.replace(s2.model, edge_keypoints=4))
    Trainer(s2k, data, root / "cloudedge_edge_keypoints", init_from=root / "single_path").run(progress=False)
    # the trainable spatial-keypoint pathway (reads raw images, so its own data without release)
    s1s = dataclasses.replace(preset("single_path_spatial"), **fast)
    s2s = dataclasses.replace(preset("cloudedge_spatial"), **fast)
    sdata = prepare_data(demos, [s1s.model, s2s.model], 2, cache_root=root / "cache", progress=False)
    Trainer(s1s, sdata, root / "single_path_spatial").run(progress=False)
    Trainer(s2s, sdata, root / "cloudedge_spatial", init_from=root / "single_path_spatial").run(progress=False)
    return {"single_path": root / "single_path", "cloudedge": root / "cloudedge",
            "cloudedge_agentview": root / "cloudedge_agentview", "cloudedge_pooled": root / "cloudedge_pooled",
            "cloudedge_spatial": root / "cloudedge_spatial", "cloudedge_map16": root / "cloudedge_map16",
            "cloudedge_tail": root / "cloudedge_tail",
            "cloudedge_map16_32": root / "cloudedge_map16_32",
            "cloudedge_edge_keypoints": root / "cloudedge_edge_keypoints", "cloudedge_age": root / "cloudedge_age",
            "root": root}


@pytest.fixture(scope="session")
def tiny_data(tiny_checkpoints: dict[str, Path]):
    """The synthetic demos prepared for the tiny single-path and CloudEdge checkpoints (diagnose, reliance)."""
    from policy.checkpoint import load_checkpoint
    from policy.training import prepare_data

    cfgs = [load_checkpoint(tiny_checkpoints[k])[0].cfg for k in ("single_path", "cloudedge")]
    return prepare_data(make_demos(), cfgs, 2, cache_root=tiny_checkpoints["root"] / "cache", progress=False)
