"""Turning the newest cloud output + the current observation into this tick's action.

* `HeadActor` (CloudEdge): every tick runs v_ψ on the current image and g_φ(h, z_t) with the
  newest feature h, and executes the first action of the predicted chunk — the paper's
  deployment protocol (§3.4): no blocking, no temporal alignment.  A head trained with the
  feature's age (model.feature_age_max_steps) is also given h's age in control steps.
* `ChunkPlayer` (single-path baseline): plays the newest action chunk from the cloud in
  order, one action per tick, starting over when a newer chunk arrives; an exhausted chunk
  holds still (the conventional design waits for the cloud).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from common.messages import Action, Feature


class Actor(Protocol):
    expects: type  # the cloud message type it consumes (Feature or Action)
    expected_shape: tuple[int, int]  # shape of that message's array

    def reset(self) -> None: ...

    def act(self, message: Any, token: int, obs: dict[str, np.ndarray], age_steps: int) -> np.ndarray | None:
        """The 7-D action for this tick, or None if it has nothing to execute (hold).  `age_steps`:
        how many control steps older the message's source frame is than `obs` (>= 0)."""
        ...


class HeadActor:
    expects = Feature

    def __init__(self, edge_policy: Any) -> None:
        self.policy = edge_policy
        cfg = edge_policy.cfg
        self.expected_shape = (cfg.n_action_tokens, cfg.d_model)

    def reset(self) -> None:
        pass

    def act(self, message: Feature, token: int, obs: dict[str, np.ndarray], age_steps: int) -> np.ndarray:
        chunk = self.policy.act(message.features, obs["agentview"], obs["wrist"], obs["proprio"], age_steps)
        return np.asarray(chunk[0], dtype=np.float32)


class ChunkPlayer:
    expects = Action

    def __init__(self, chunk_shape: tuple[int, int] = (8, 7)) -> None:
        self.expected_shape = chunk_shape
        self._token = -1
        self._index = 0

    def reset(self) -> None:
        self._token = -1
        self._index = 0

    def act(self, message: Action, token: int, obs: dict[str, np.ndarray], age_steps: int) -> np.ndarray | None:
        if token != self._token:  # a newer chunk arrived: start it from its first action
            self._token, self._index = token, 0
        if self._index >= message.actions.shape[0]:
            return None
        action = np.asarray(message.actions[self._index], dtype=np.float32)
        self._index += 1
        return action
