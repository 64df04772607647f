"""The grounding auxiliary: scoring, caching, the loss in training, its config and CLI checks."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from policy.checkpoint import load_checkpoint
from policy.config import ModelConfig, preset
from policy.errors import ConfigError, DemoDataError
from policy.grounding import (GroundingData, cache_path, encode_scenes, from_table_units, grounding_eval,
                              load_grounding, save_grounding, to_table_units)
from policy.inference import load_edge_policy
from policy.training import Trainer, prepare_data

STEPS = dict(log_every=1, ckpt_every=1000, lr_warmup_steps=1, lambda_warmup_steps=2, holdout_every=3,
             batch_size=8, grounding_batch=8)


@dataclass
class FakeScenes:
    """GroundingScenes-shaped: 10 scenes of two coloured squares; task 0 names the red, task 1 the blue."""

    images: dict
    proprio: np.ndarray
    seeds: np.ndarray
    candidates_xy_m: np.ndarray
    task_ids: list
    instructions: list
    pair_scene: np.ndarray
    pair_task: np.ndarray
    pair_object_xy_m: np.ndarray
    pair_site_xy_m: np.ndarray
    pair_candidate: np.ndarray


def fake_scenes(n: int = 10) -> FakeScenes:
    rng = np.random.default_rng(0)
    images = np.full((n, 128, 128, 3), 90, np.uint8)
    cands = np.full((n, 4, 2), np.nan, np.float32)
    for s in range(n):
        for c, colour in enumerate(((220, 30, 30), (30, 30, 220))):
            px = rng.integers(8, 104, 2)
            images[s, px[1]:px[1] + 16, px[0]:px[0] + 16] = colour
            cands[s, c] = [0.33 + 0.35 * px[1] / 128, -0.26 + 0.52 * px[0] / 128]
    pair_scene = np.repeat(np.arange(n), 2)
    pair_task = np.tile([0, 1], n)
    obj = cands[pair_scene, pair_task]
    return FakeScenes({"agentview": images}, rng.normal(size=(n, 8)).astype(np.float32),
                      np.arange(100, 100 + n), cands, ["synthetic/task_0", "synthetic/task_1"],
                      ["put the red cube in the bowl", "put the blue cube on the plate"], pair_scene, pair_task,
                      obj, np.zeros_like(obj) + [0.4, 0.1], pair_task.copy())


@pytest.fixture(scope="module")
def grounding() -> GroundingData:
    return encode_scenes(fake_scenes(), "lite0", ("agentview",), heldout_every=5)


def test_table_units_round_trip_and_span_the_placement_region() -> None:
    corners = np.array([[0.33, -0.26], [0.68, 0.26]])
    np.testing.assert_allclose(to_table_units(corners), [[-1, -1], [1, 1]], atol=1e-6)
    np.testing.assert_allclose(from_table_units(to_table_units(corners)), corners, atol=1e-6)


class Oracle(nn.Module):
    """ground() returns the labels of the pairs whose tokens it is given (or the other object's)."""

    def __init__(self, data: GroundingData, wrong: bool) -> None:
        super().__init__()
        self.data, self.wrong = data, wrong

    def normalize_proprio(self, p: torch.Tensor) -> torch.Tensor:
        return p

    def encode(self, tokens, lang, proprio):  # h: which scene and task (recovered from the inputs)
        s = [int(np.flatnonzero((self.data.tokens.astype(np.float32) == t.numpy()).all((1, 2)))[0]) for t in tokens]
        k = [int(np.flatnonzero((self.data.lang == la.numpy()).all(1))[0]) for la in lang]
        return torch.tensor([s, k], dtype=torch.float32).T[:, None]

    def ground(self, h: torch.Tensor) -> torch.Tensor:
        out = []
        for s, k in h[:, 0].long().tolist():
            k_obj = 1 - k if self.wrong else k
            obj = to_table_units(self.data.candidates_xy_m[s, k_obj])
            m = np.flatnonzero((self.data.pair_scene == s) & (self.data.pair_task == k))[0]
            out.append(np.r_[obj, self.data.target[m, 2:]])
        return torch.tensor(np.array(out))


def test_grounding_eval_scores_a_hand_made_model(grounding) -> None:
    assert grounding.heldout_pair.sum() == 4  # seeds 104 and 109, both tasks
    right = grounding_eval(Oracle(grounding, wrong=False), grounding)
    assert right["pairs"] == 4 and right["nearest_named"] == 1.0
    assert right["object_error_cm_median"] == pytest.approx(0, abs=1e-3)
    assert right["site_error_cm_median"] == pytest.approx(0, abs=1e-3)
    wrong = grounding_eval(Oracle(grounding, wrong=True), grounding)
    assert wrong["nearest_named"] == 0.0 and wrong["object_error_cm_median"] > 1
    assert set(wrong["per_task"]) == {"synthetic/task_0", "synthetic/task_1"}
    with pytest.raises(ConfigError, match="no pairs"):
        grounding_eval(Oracle(grounding, wrong=False), grounding, pairs=np.array([], np.int64))


def test_cache_round_trip_and_a_foreign_file_is_named(grounding, tmp_path) -> None:
    path = cache_path(tmp_path, "lite0", ("agentview",), ("object",), 10, 3_000_000)
    assert path != cache_path(tmp_path, "lite0", ("agentview",), ("object",), 11, 3_000_000)
    save_grounding(path, grounding)
    back = load_grounding(path)
    for f in dataclasses.fields(GroundingData):
        a, b = getattr(grounding, f.name), getattr(back, f.name)
        assert (a == b if isinstance(a, list) else np.array_equal(a, b, equal_nan=a.dtype.kind == "f")), f.name
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(DemoDataError, match="bad.npz"):
        load_grounding(bad)


@pytest.fixture(scope="module")
def data(synthetic_demos, policy_cache_root):
    cfgs = [preset("single_path").model, preset("cloudedge").model, preset("cloudedge_tail_ground").model]
    return prepare_data(synthetic_demos, cfgs, holdout_every=3, cache_root=policy_cache_root, progress=False)


def test_grounding_weight_trains_the_auxiliary_in_both_stages_and_inference_ignores_it(data, grounding,
                                                                                      tmp_path) -> None:
    cfg1 = dataclasses.replace(preset("single_path_ground"), steps=3, **STEPS)
    t1 = Trainer(cfg1, data, tmp_path / "s1", grounding=grounding)
    before = t1.model.grounding_head[1].weight.detach().clone()
    s1 = t1.run(progress=False)["summary"]
    assert not torch.equal(before, t1.model.grounding_head[1].weight)  # the auxiliary's gradient reached it
    assert s1["final_l_ground_last100"] > 0 and s1["grounding_heldout"]["pairs"] == 4
    log = [json.loads(line) for line in (tmp_path / "s1/train_log.jsonl").read_text().splitlines()]
    assert all("l_ground" in r for r in log)
    model, _ = load_checkpoint(tmp_path / "s1")
    assert model.cfg.grounding_aux
    chunk = load_edge_policy(tmp_path / "s1").act_single(np.zeros((56, 128), np.float32))
    assert chunk.shape == (8, 7)
    # stage 2 starts from stage 1's grounding head, then trains it beside the LoRA adapters
    cfg2 = dataclasses.replace(preset("cloudedge_tail_ground"), steps=2, ema_decay=0.0, **STEPS)
    t2 = Trainer(cfg2, data, tmp_path / "s2", init_from=tmp_path / "s1", grounding=grounding)
    assert torch.equal(t2.model.grounding_head[1].weight, model.grounding_head[1].weight)
    assert any(p is t2.model.grounding_head[1].weight for p in t2.params)
    assert "grounding_heldout" in t2.run(progress=False)["summary"]


def test_grounding_config_is_validated(data, tmp_path, capsys) -> None:
    with pytest.raises(ConfigError, match="grounding_aux"):
        dataclasses.replace(preset("single_path"), grounding_weight=0.5)
    with pytest.raises(ConfigError, match="grounding_weight=-1"):
        dataclasses.replace(preset("single_path_ground"), grounding_weight=-1.0)
    with pytest.raises(ConfigError, match="grounding_batch"):
        dataclasses.replace(preset("single_path_ground"), grounding_batch=0)
    with pytest.raises(ConfigError, match="needs the grounding scenes"):
        Trainer(dataclasses.replace(preset("single_path_ground"), steps=1, **STEPS), data, tmp_path / "x")
    with pytest.raises(ConfigError, match="no grounding output"):
        from policy.model import PolicyModel

        PolicyModel(ModelConfig()).ground(torch.zeros(1, 56, 128))
    from cloudedge.cli import build_parser

    args = build_parser().parse_args(["train", "--config", "single_path_ground", "--grounding-suites", "object,lng",
                                      "--demos", str(tmp_path / "absent")])
    assert args.handler(args) == 2
    err = capsys.readouterr().err
    assert "'lng'" in err and "spatial, object, goal, long, pilot" in err
    from policy.commands import GROUNDING_SUITE_CHOICES
    from sim.tasks import SUITES

    assert GROUNDING_SUITE_CHOICES == SUITES  # every suite's tasks can label scenes
    args = build_parser().parse_args(["train", "--config", "single_path", "--grounding-weight", "0",
                                      "--demos", str(Path(tmp_path) / "absent")])
    assert args.handler(args) == 2  # a valid override; it fails on the absent demos, not on the config
    assert "absent" in capsys.readouterr().err
