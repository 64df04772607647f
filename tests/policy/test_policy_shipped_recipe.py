"""The training presets reproduce the committed checkpoints: each one's recorded TrainConfig is its
preset's, field by field, so `cloudedge train --config NAME` is the recipe the checkpoint names."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from policy.config import PREVIOUS_SINGLE_PATH, SHIPPED_WINDOW, TrainConfig, preset, to_dict

ROOT = Path(__file__).resolve().parents[2]

# committed checkpoint → the preset that trained it, and the `cloudedge train` overrides it ran with
# (field → value: `--window 21` for the head the preset's W = 41 replaced)
SHIPPED: list[tuple[str, str, dict[str, Any]]] = [
    ("checkpoints/single_path", "single_path_ground", {}),
    ("checkpoints/cloudedge", "cloudedge_tail_ground", {}),
    ("checkpoints/previous/cloudedge_s32", "cloudedge_tail_ground", {"window": 21}),
    (PREVIOUS_SINGLE_PATH, "single_path", {}),
    ("checkpoints/previous/cloudedge_s27", "cloudedge_tail", {}),
    ("checkpoints/previous/cloudedge_s17", "cloudedge", {}),
    ("checkpoints/ablate_no_vision", "ablate_no_vision", {}),
    ("checkpoints/ablate_large_encoder", "ablate_large_encoder", {}),
    ("checkpoints/ablate_fresh_only", "ablate_fresh_only", {}),
    ("checkpoints/ablate_stale_only", "ablate_stale_only", {}),
]


def _recipe(name: str, overrides: dict[str, Any]) -> TrainConfig:
    return dataclasses.replace(preset(name), **overrides)


def _differences(recorded: dict[str, Any], wanted: dict[str, Any], prefix: str = "") -> list[str]:
    """Fields the record holds with another value than the preset's.  A field the record lacks was added
    to TrainConfig after that training and is not compared."""
    out = []
    for key, value in recorded.items():
        if key not in wanted:
            out.append(f"{prefix}{key}: not in the preset")
        elif isinstance(value, dict):
            out += _differences(value, wanted[key], prefix=f"{prefix}{key}.")
        elif value != wanted[key]:
            out.append(f"{prefix}{key}: {value!r} recorded, {wanted[key]!r} in the preset")
    return out


@pytest.mark.parametrize("checkpoint,name,overrides", SHIPPED)
def test_a_committed_checkpoint_was_trained_by_its_preset(checkpoint: str, name: str,
                                                          overrides: dict[str, Any]) -> None:
    config = json.loads((ROOT / checkpoint / "config.json").read_text())
    wanted = json.loads(json.dumps(to_dict(_recipe(name, overrides))))  # tuples as the record's lists
    assert _differences(config["train"], wanted) == []


@pytest.mark.parametrize("checkpoint,name,overrides", SHIPPED)
def test_a_committed_checkpoint_starts_from_a_committed_one(checkpoint: str, name: str,
                                                            overrides: dict[str, Any]) -> None:
    """The init a checkpoint records is committed (not a run dir), and is its preset's init."""
    config = json.loads((ROOT / checkpoint / "config.json").read_text())
    init = config["init_from"]
    assert init == _recipe(name, overrides).init_from
    if init is not None:
        assert (ROOT / init / "model.safetensors").is_file(), init


def test_the_shipped_stage_two_starts_from_the_shipped_stage_one() -> None:
    assert preset("cloudedge_tail_ground").init_from == "checkpoints/single_path"
    assert preset("single_path_ground").grounding_suites == ("object", "goal")


def test_only_the_shipped_stage_two_widens_the_window() -> None:
    """W = 41 is the shipped stage 2's (and its two feature-age variants'); every other preset keeps the
    paper's W = 21."""
    assert SHIPPED_WINDOW == 41 and preset("cloudedge_tail_ground").window == SHIPPED_WINDOW
    from policy.config import PRESETS

    assert ({n for n, c in PRESETS.items() if c.window != TrainConfig.window}
            == {"cloudedge_tail_ground", "cloudedge_tail_ground_age", "cloudedge_tail_ground_age_gripper"})


def test_the_age_preset_is_the_shipped_recipe_plus_the_age_input() -> None:
    import dataclasses

    age, shipped = preset("cloudedge_tail_ground_age"), preset("cloudedge_tail_ground")
    assert age.model.feature_age_max_steps == SHIPPED_WINDOW - 1 and shipped.model.feature_age_max_steps == 0
    assert dataclasses.replace(age, name=shipped.name, model=dataclasses.replace(age.model, feature_age_max_steps=0)) \
        == shipped


def test_the_gripper_age_preset_is_the_age_preset_with_the_gripper_scope() -> None:
    import dataclasses

    grip, age = preset("cloudedge_tail_ground_age_gripper"), preset("cloudedge_tail_ground_age")
    assert grip.model.feature_age_scope == "gripper" and age.model.feature_age_scope == "head"
    assert dataclasses.replace(grip, name=age.name, model=dataclasses.replace(grip.model, feature_age_scope="head")) \
        == age
