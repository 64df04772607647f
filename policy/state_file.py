"""A training run's resumable state in one safetensors file: the tensors (weights, optimiser
moments, RNG) and the state's JSON (step, config, RNG) in the file's metadata, so one atomic
rename publishes the whole state and a crash cannot pair one step's weights with another's
counters.  Used by policy.training.Trainer and evaluation.vlash.VlashTrainer.

Both trainers lay their tensors out the same way (`pack_training_tensors`): `model.<name>` for the
weights, `opt.<i>.<key>` for the optimiser state of the i-th trainable parameter, and `torch_rng`."""

from __future__ import annotations

from collections.abc import Sequence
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


def pack_training_tensors(model: torch.nn.Module, params: Sequence[torch.nn.Parameter],
                          opt: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    """Copies of `model`'s weights, `opt`'s per-parameter state (in `params` order) and the torch RNG."""
    tensors = {f"model.{k}": v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    for i, p in enumerate(params):
        for k, v in opt.state.get(p, {}).items():
            tensors[f"opt.{i}.{k}"] = torch.as_tensor(v).contiguous().clone()
    tensors["torch_rng"] = torch.get_rng_state()
    return tensors


def unpack_training_tensors(tensors: dict[str, torch.Tensor], model: torch.nn.Module,
                            params: Sequence[torch.nn.Parameter], opt: torch.optim.Optimizer) -> None:
    """Restore what `pack_training_tensors` stored into `model`, `opt` and the torch RNG; a parameter
    with no stored state (not yet stepped) keeps none."""
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")}, strict=True)
    for i, p in enumerate(params):
        prefix = f"opt.{i}."
        st = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
        if st:
            opt.state[p] = st
    torch.set_rng_state(tensors["torch_rng"])
