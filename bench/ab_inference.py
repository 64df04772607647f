"""Closed-loop A/B of inference-side variants of the shipped evaluator (an experiment, not a feature).

Runs `cloudedge eval sweep ARGS...` in this process with one variant patched into the evaluator,
so that a variant's effect on closed-loop success can be measured on exactly the episodes of a
plain run (same env seeds and delay streams; the evaluator is bit-reproducible across plans at one
torch thread).  Variants:

  raw     the shipped evaluator, unchanged
  jpeg    every camera image goes through a JPEG q90 round trip before the policy sees it, as the
          demo images did in training (the evaluator otherwise feeds raw renders)
  bin     the gripper command of every predicted chunk is binarised to ±1 (the expert's is ±1);
          since the nineteenth session a checkpoint says this itself (`cloudedge policy
          gripper-output DIR --set binary`, every shipped one), and this variant is for the others
  gripK   the executed gripper command is the chunk's entry K (1 ..= chunk_len-1) instead of its
          first: a re-planning head whose chunks keep saying "close in 2-3 steps" never closes
          with entry 0 (the edge loop executes one action per step; vision-head methods only)
  gripmean  the executed gripper command is the mean of the chunk's gripper entries
  dwellN  commit to a gripper change the chunk keeps predicting while the arm is still: if for the
          last N steps (default 8) the EE stayed within a 4 mm box while every chunk said the
          same change later than entry 0 (open now, close later: close; closed now, open
          later: open), the executed gripper command is that change for the next 7 steps (the
          expert's close_steps), then the head's own again.  The expert closes after 25 steps in
          "descend" whatever the distance; a memoryless head cannot count, so it hovers with
          "close in 2-3 steps" forever.  `dwellcloseN`: the close only
  ens:DIR[,DIR...]  an ensemble of heads: the `--ckpt` checkpoint and these, all of one
          ModelConfig but for gripper_output, read the same frozen-trunk features; each runs its
          own backbone and head, and the executed chunk is the mean of their denormalised chunks,
          the gripper then executed as the first checkpoint's gripper_output says.  Records keep
          the first checkpoint's digest: give the run its own --out
  te      ACT-style temporal ensembling of the vision head's chunks: the executed action is the
          weighted mean of the predictions for this step from the last chunk_len queries,
          weight exp(−m·i) with i = 0 the oldest (ACT's m = 0.01; `te0.1` sets m = 0.1)

Usage: .venv/bin/python bench/ab_inference.py VARIANT eval sweep --methods cloudedge \\
           --ckpt cloudedge=checkpoints/cloudedge --suites spatial,goal --d-max 0,10 --episodes 5 \\
           --seeds 0 --workers 0 --out runs/ab_VARIANT
(`--workers 0` keeps the rollouts in this process, where the patch applies.)  Results:
docs/training.md, "Closed-loop failures, measured".
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np


def patch(variant: str) -> None:
    import evaluation.rollout as ro

    if variant == "raw":
        return
    if variant == "jpeg":
        from common.jpeg import decode_jpeg, encode_jpeg

        render = ro.CameraEnv.render

        def render_jpeg(self: Any, kinematics: Any, camera: str) -> np.ndarray:
            return decode_jpeg(encode_jpeg(render(self, kinematics, camera), 90))

        ro.CameraEnv.render = render_jpeg  # type: ignore[method-assign]
        return
    if variant == "bin":
        act = ro.PolicyRunner.act

        def act_binary(self: Any, *args: Any, **kwargs: Any) -> np.ndarray:
            out = act(self, *args, **kwargs)
            out[..., 6] = np.where(out[..., 6] >= 0, 1.0, -1.0)
            return out

        ro.PolicyRunner.act = act_binary  # type: ignore[method-assign]
        return
    if variant.startswith("grip"):
        act = ro.PolicyRunner.act
        mode = variant[4:]
        if mode != "mean" and not mode.isdigit():
            raise SystemExit(f"variant {variant!r}: expected gripmean or gripK with K an integer")

        def act_grip(self: Any, *args: Any, **kwargs: Any) -> np.ndarray:
            out = act(self, *args, **kwargs)
            if mode == "mean":
                out[..., 0, 6] = out[..., :, 6].mean(-1)
            else:
                k = int(mode)
                if not 1 <= k < out.shape[-2]:
                    raise SystemExit(f"variant {variant!r}: K must be in 1..{out.shape[-2] - 1}")
                out[..., 0, 6] = out[..., k, 6]
            return out

        ro.PolicyRunner.act = act_grip  # type: ignore[method-assign]
        return
    if variant.startswith("dwell"):
        mode = variant[5:]
        close_only = mode.startswith("close")
        mode = mode[5:] if close_only else mode
        if mode and not mode.isdigit():
            raise SystemExit(f"variant {variant!r}: expected dwell[close][N] with N an integer")
        window = int(mode or 8)
        box_m, latch_steps = 0.004, 7
        answer = ro._answer
        state: dict[int, dict[str, Any]] = {}  # id(slot) → recent EE positions and intents, latch

        def answer_dwell(runner: Any, queries: list) -> None:
            answer(runner, queries)
            for slot, _, _ in queries:
                if slot.t == 0 or id(slot) not in state:
                    state[id(slot)] = {"ee": [], "intent": [], "latch": 0, "cmd": 0.0}  # a new episode
                st = state[id(slot)]
                grip = slot.chunk[:, 6]
                # the change the chunk predicts and entry 0 does not execute: +1 close, -1 open, 0 none
                intent = (1 if grip[0] < 0 and grip.max() >= 0 else
                          -1 if grip[0] >= 0 and grip.min() < 0 and not close_only else 0)
                st["ee"] = (st["ee"] + [slot.history.obs[slot.t]["proprio"][:3].copy()])[-window:]
                st["intent"] = (st["intent"] + [intent])[-window:]
                ee = np.stack(st["ee"])
                if (st["latch"] == 0 and intent != 0 and len(st["ee"]) == window
                        and all(i == intent for i in st["intent"])
                        and float(np.linalg.norm(ee.max(0) - ee.min(0))) < box_m):
                    st["latch"], st["cmd"] = latch_steps, float(intent)
                    st["ee"], st["intent"] = [], []
                if st["latch"] > 0:
                    st["latch"] -= 1
                    slot.chunk = slot.chunk.copy()
                    slot.chunk[0, 6] = st["cmd"]

        ro._answer = answer_dwell  # type: ignore[assignment]
        return
    if variant.startswith("ens:"):
        import dataclasses
        from pathlib import Path

        import torch

        from policy.checkpoint import load_checkpoint

        dirs = [d for d in variant[4:].split(",") if d]
        if not dirs:
            raise SystemExit(f"variant {variant!r}: expected ens:DIR[,DIR...]")
        init, encode_one, act_one = ro.PolicyRunner.__init__, ro.PolicyRunner.encode, ro.PolicyRunner.act

        def init_ens(self: Any, *args: Any, **kwargs: Any) -> None:
            init(self, *args, **kwargs)
            self.members = [self.model]
            for d in dirs:
                m, _ = load_checkpoint(Path(d))
                if dataclasses.replace(m.cfg, gripper_output=self.cfg.gripper_output) != self.cfg:
                    raise SystemExit(f"ensemble member {d}: its ModelConfig differs from {self.spec.checkpoint}'s "
                                     "(beyond gripper_output, which the first checkpoint's decides)")
                self.members.append(m)

        def with_model(self: Any, m: Any, fn: Any, *args: Any) -> np.ndarray:
            first, self.model = self.model, m
            try:
                return fn(self, *args)
            finally:
                self.model = first

        def encode_ens(self: Any, inputs: Any, langs: Any, proprio: Any) -> np.ndarray:
            # (B, L, M·D): every member's backbone features side by side
            return np.concatenate([with_model(self, m, encode_one, inputs, langs, proprio) for m in self.members], -1)

        def act_ens(self: Any, h: np.ndarray, z: Any, proprio: Any) -> np.ndarray:
            d = h.shape[-1] // len(self.members)
            chunks = []
            for i, m in enumerate(self.members):
                m.output_actions = m.denormalize_actions  # each member's chunk in env units, gripper not yet executed
                try:
                    chunks.append(with_model(self, m, act_one, h[..., i * d:(i + 1) * d], z, proprio))
                finally:
                    del m.output_actions
            return self.model.execute_gripper(torch.from_numpy(np.mean(chunks, 0).astype(np.float32))).numpy()

        ro.PolicyRunner.__init__ = init_ens  # type: ignore[method-assign]
        ro.PolicyRunner.encode = encode_ens  # type: ignore[method-assign]
        ro.PolicyRunner.act = act_ens  # type: ignore[method-assign]
        return
    if variant.startswith("te"):
        m = float(variant[2:] or 0.01)
        answer = ro._answer
        history: dict[int, list[np.ndarray]] = {}  # id(slot) → its recent chunks, oldest first

        def answer_ensembled(runner: Any, queries: list) -> None:
            answer(runner, queries)
            for slot, _, _ in queries:
                if slot.t == 0:
                    history[id(slot)] = []  # a new episode (slot ids may be reused)
                buf = history.setdefault(id(slot), [])
                buf.append(slot.chunk.copy())
                del buf[:-len(slot.chunk)]
                preds = np.stack([c[len(buf) - 1 - i] for i, c in enumerate(buf)])  # each chunk's entry for now
                w = np.exp(-m * np.arange(len(preds)))
                slot.chunk = ((w[:, None] * preds).sum(0) / w.sum())[None]

        ro._answer = answer_ensembled  # type: ignore[assignment]
        return
    raise SystemExit(f"variant {variant!r} unknown; valid: raw, jpeg, bin, gripK, gripmean, dwell[close][N], "
                     "ens:DIR[,DIR...], te[M]")


def main(argv: list[str]) -> int:
    if len(argv) < 2 or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    patch(argv[0])
    from cloudedge.cli import main as cli

    return cli(argv[1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
