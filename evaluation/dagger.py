"""On-policy recovery demos: the trained policy drives, the expert labels (DAgger-style bursts).

DART's drift bursts (sim.collection.DriftBursts) move the arm off the expert's path in a random
direction, in xy only.  The states a trained policy fails in are its own: the eleventh session's
trace found the DART candidate pressing the open fingers into the table 12 mm below the cube's
centre, 1.7 cm off in xy, a state no demo shows (docs/training.md, "The hover is an arm pressed
into the table").  `PolicyBursts` puts those states into the data the way DAgger does (Ross et al.
2011): at each step with probability `rate` (while none is running, in the expert phases named)
a burst of `steps_min..steps_max` steps starts, during which the executed translation and
rotation are the policy's own (entry 0 of its chunk, re-planned every step as the edge executes
it, synchronous: h from the current frame); the gripper stays the expert's, so the expert's phase
machine stays consistent with the fingers.  Every recorded label is the expert's, and with
`--chunk-labels` every chunk label is the clean expert's look-ahead from the state the policy
left.  A burst ends early when the expert leaves the phases.

The policy runs in the collection's worker processes, loaded once per process and checkpoint,
at $CLOUDEDGE_EVAL_THREADS torch threads (default 1; `load_actor`).  This module sits above `sim`
and `policy` (DESIGN.md §2): the sim package knows only the `Perturbation` protocol.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.errors import EvalConfigError
from sim.collection import BurstSchedule, ScheduledBurstProcess, check_burst_settings

logger = logging.getLogger(__name__)

# (observation, instruction) → the policy's next action, (7,) in the env's [-1, 1] units
Actor = Callable[[Mapping[str, np.ndarray], str], np.ndarray]

POLICY_DIMS = 6  # executed from the policy: dx, dy, dz, droll, dpitch, dyaw; the gripper stays the expert's


@dataclass(frozen=True)
class PolicyBursts:
    """Bursts in which a trained policy executes translation and rotation (module docstring).
    `checkpoint`: a checkpoint directory (stage 2 or single-path); `weights_sha`: its weights'
    hash, recorded with every episode (filled in by `for_checkpoint`)."""

    checkpoint: str
    rate: float
    steps_min: int = 10
    steps_max: int = 30
    phases: tuple[str, ...] = ("approach", "descend")
    weights_sha: str = ""

    def __post_init__(self) -> None:
        try:
            check_burst_settings("policy bursts", self.rate, self.steps_min, self.steps_max, self.phases)
        except ValueError as exc:
            raise EvalConfigError(str(exc)) from None

    @classmethod
    def for_checkpoint(cls, checkpoint: str | Path, rate: float, **kwargs: Any) -> "PolicyBursts":
        """Check that `checkpoint` loads (fails fast, naming what is wrong) and record its hash."""
        from evaluation.weights_id import weights_sha
        from policy.checkpoint import load_checkpoint
        from policy.errors import PolicyError

        path = Path(checkpoint)
        if not path.is_dir():
            raise EvalConfigError(f"--ckpt {path}: not a checkpoint directory")
        try:
            load_checkpoint(path)
        except PolicyError as exc:
            raise EvalConfigError(f"--ckpt {path}: {exc}") from exc
        return cls(checkpoint=str(path), rate=rate, weights_sha=weights_sha(path), **kwargs)

    @property
    def active(self) -> bool:
        return self.rate > 0

    def describe(self) -> dict[str, Any]:
        return {"kind": "policy_bursts", "checkpoint": self.checkpoint, "weights_sha": self.weights_sha,
                "rate": self.rate, "steps": [self.steps_min, self.steps_max], "phases": list(self.phases),
                "policy_dims": POLICY_DIMS, "delay_steps": 0}

    def process(self, seed: int, instruction: str = "") -> "PolicyBurstProcess":
        return PolicyBurstProcess(self, np.random.default_rng([seed, 0xDA66E2]), _actor(self.checkpoint),
                                  instruction)


class PolicyBurstProcess(ScheduledBurstProcess):
    """One episode's bursts; `actor` is called only inside a burst."""

    def __init__(self, cfg: PolicyBursts, rng: np.random.Generator, actor: Actor, instruction: str) -> None:
        super().__init__(BurstSchedule(rng, cfg.rate, cfg.steps_min, cfg.steps_max, cfg.phases))
        self._actor, self._instruction = actor, instruction

    def apply(self, action: np.ndarray, phase: str = "",
              obs: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        if not self.schedule.step(phase):
            return action
        if obs is None:
            raise EvalConfigError("policy bursts need the observation: call apply(action, phase, obs)")
        policy = np.asarray(self._actor(obs, self._instruction), np.float64)
        out = np.array(action, dtype=np.float64)
        out[:POLICY_DIMS] = policy[:POLICY_DIMS]
        return np.clip(out, -1.0, 1.0)


_actors: dict[str, Actor] = {}  # per process: checkpoint dir → loaded actor


def _actor(checkpoint: str) -> Actor:
    if checkpoint not in _actors:
        _actors[checkpoint] = load_actor(checkpoint)
    return _actors[checkpoint]


def load_actor(checkpoint: str | Path) -> Actor:
    """The synchronous CloudEdge loop of one checkpoint as a function: h from the current frame
    (cloud half), then the edge half's chunk on the same images and proprio; returns entry 0.
    In a collection worker process torch runs at $CLOUDEDGE_EVAL_THREADS threads (default 1, one
    core per worker); in the caller's own process (workers=1) its torch setting is left alone."""
    import multiprocessing

    import torch

    from evaluation.rollout import eval_threads
    from policy.checkpoint import load_checkpoint
    from policy.inference import EdgePolicy, TokenCloudBackbone, model_version

    if multiprocessing.parent_process() is not None:
        torch.set_num_threads(eval_threads())
    model, config = load_checkpoint(Path(checkpoint))
    backbone = TokenCloudBackbone(model, model_version(config))
    edge = EdgePolicy(model)
    logger.info("policy bursts: loaded %s (%s)", checkpoint, backbone.model_version)

    def act(obs: Mapping[str, np.ndarray], instruction: str) -> np.ndarray:
        av, wr = np.ascontiguousarray(obs["agentview"]), np.ascontiguousarray(obs["wrist"])
        proprio = np.asarray(obs["proprio"], np.float32)
        h = backbone.encode({"agentview": av[None], "wrist": wr[None]}, [instruction], proprio[None])
        return edge.act(h[0], av, wr, proprio)[0]

    return act
