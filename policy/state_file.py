"""A training run's resumable state in one safetensors file: the tensors (weights, optimiser
moments, RNG) and the state's JSON (step, config, RNG) in the file's metadata, so one atomic
rename publishes the whole state and a crash cannot pair one step's weights with another's
counters.  Used by policy.training.Trainer and evaluation.vlash.VlashTrainer."""

from __future__ import annotations

from pathlib import Path

import torch


def write_state_file(path: Path, tensors: dict[str, torch.Tensor], state_json: str, key: str) -> None:
    """Write `tensors` with `state_json` under metadata `key` to `path`, atomically."""
    from safetensors.torch import save_file

    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata={key: state_json})
    tmp.replace(path)


def read_state_json(path: Path, key: str) -> str | None:
    """The state's JSON stored under metadata `key` in `path`, or None if the file has none."""
    from safetensors import safe_open

    with safe_open(str(path), "pt") as f:
        return (f.metadata() or {}).get(key)
