"""Checkpoint directories: `model.safetensors` (weights + normalisation buffers, no pickle) and
`config.json` (format tag, ModelConfig, TrainConfig, training summary).  Loading validates the
format, every config field and every tensor's name and shape, and names what does not match."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Any

import torch

from policy.config import ModelConfig, model_config_from_dict, to_dict
from policy.errors import CheckpointError, CheckpointMismatchError, ConfigError
from policy.model import PolicyModel

logger = logging.getLogger(__name__)

FORMAT = "cloudedge-policy"
FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"


def save_checkpoint(directory: Path, model: PolicyModel, meta: dict[str, Any]) -> None:
    """Write weights and config (with `meta`: train config, stats, losses) atomically-ish."""
    from safetensors.torch import save_file

    directory.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    tmp = directory / (WEIGHTS_FILE + ".tmp")
    save_file(tensors, str(tmp), metadata={"format": FORMAT, "format_version": str(FORMAT_VERSION)})
    tmp.replace(directory / WEIGHTS_FILE)
    config = {"format": FORMAT, "format_version": FORMAT_VERSION, "model": to_dict(model.cfg), **meta}
    (directory / CONFIG_FILE).write_text(json.dumps(config, indent=1))


def read_config(directory: Path) -> dict[str, Any]:
    """config.json of a checkpoint dir, format-checked."""
    path = Path(directory) / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError(f"{path} not found (a checkpoint dir holds {CONFIG_FILE} and {WEIGHTS_FILE})")
    config = json.loads(path.read_text())
    if config.get("format") != FORMAT:
        raise CheckpointMismatchError("format", f"{config.get('format')!r} is not {FORMAT!r}")
    if config.get("format_version") != FORMAT_VERSION:
        raise CheckpointMismatchError("format_version", f"{config.get('format_version')!r}, this code reads "
                                      f"{FORMAT_VERSION}")
    return config


def model_config_of(config: dict[str, Any]) -> ModelConfig:
    """The ModelConfig a checkpoint's config.json (`read_config`) describes; a bad one raises
    CheckpointMismatchError naming the field."""
    try:
        return model_config_from_dict(config.get("model", {}))
    except (ConfigError, TypeError) as exc:
        raise CheckpointMismatchError("model", str(exc)) from exc


def read_model_config(directory: Path) -> ModelConfig:
    """A checkpoint dir's ModelConfig, without loading its weights."""
    return model_config_of(read_config(directory))


def set_gripper_output(directory: Path, mode: str) -> str:
    """Set a checkpoint's ModelConfig.gripper_output (inference only: how the gripper entry of its
    chunks is executed; the weights are untouched) and return the previous value.  config.json is
    rewritten through a temporary file, so a crash leaves the old one or the new one."""
    directory = Path(directory)
    config = read_config(directory)
    cfg = model_config_of(config)
    try:
        new = dataclasses.replace(cfg, gripper_output=mode)
    except ConfigError as exc:
        raise CheckpointMismatchError("model.gripper_output", str(exc)) from exc
    config["model"] = to_dict(new)
    tmp = directory / (CONFIG_FILE + ".tmp")
    tmp.write_text(json.dumps(config, indent=1))
    tmp.replace(directory / CONFIG_FILE)
    return cfg.gripper_output


# stat buffers a checkpoint written before they existed lacks; their defaults are what it used
LEGACY_IDENTITY_BUFFERS: frozenset[str] = frozenset({"lang_mean", "lang_whiten"})


def load_checkpoint(directory: Path, expect: ModelConfig | None = None) -> tuple[PolicyModel, dict[str, Any]]:
    """Build the model a checkpoint describes and load its weights strictly.

    `expect`: if given, the stored ModelConfig must equal it field by field."""
    from safetensors import safe_open

    directory = Path(directory)
    config = read_config(directory)
    cfg = model_config_of(config)
    if expect is not None:
        for f in dataclasses.fields(ModelConfig):
            a, b = getattr(cfg, f.name), getattr(expect, f.name)
            if a != b:
                raise CheckpointMismatchError(f"model.{f.name}", f"checkpoint has {a!r}, expected {b!r}")
    model = PolicyModel(cfg)
    wanted = model.state_dict()
    path = directory / WEIGHTS_FILE
    if not path.is_file():
        raise CheckpointError(f"{path} not found")
    loaded: dict[str, torch.Tensor] = {}
    with safe_open(str(path), framework="pt") as f:
        keys = set(f.keys())
        if not cfg.lang_whitening:
            # checkpoints from before the whitening buffers existed: those buffers are the identity
            for k in sorted(LEGACY_IDENTITY_BUFFERS & (set(wanted) - keys)):
                loaded[k] = wanted[k]
        for k in sorted(set(wanted) - keys - set(loaded)):
            raise CheckpointMismatchError(k, f"tensor missing from {path.name} (config says {cfg})")
        for k in sorted(keys - set(wanted)):
            raise CheckpointMismatchError(k, f"unexpected tensor in {path.name} for this config")
        for k in wanted:
            if k in loaded:
                continue
            t = f.get_tensor(k)
            if tuple(t.shape) != tuple(wanted[k].shape):
                raise CheckpointMismatchError(k, f"shape {tuple(t.shape)} in file, model expects "
                                              f"{tuple(wanted[k].shape)}")
            loaded[k] = t
    model.load_state_dict(loaded, strict=True)
    model.eval()
    return model, config
