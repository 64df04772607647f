"""Can the frozen image features tell the named object apart?  (object suite, first frame)

The object suite's four tasks share one scene (red cube, blue cube, yellow cylinder, toy bear,
basket; `sim.tasks._object_layout`), so a seed gives the same layout for all four and only the
instruction says which object to take.  The policy takes the wrong object in about half its
episodes (docs/results.md, "Where the grasps go").  This probe asks whether that is the
features' fault or the policy's: it renders the reset agentview of `--scenes` seeds, encodes it
with the frozen Lite0 trunk at output stride 32 (the backbone's 4×4×320 tokens) and 16 (the edge's
8×8×112 map), and trains a small instruction-queried attention readout on each (one learned query
per object, attention over the map's tokens plus position embeddings, an MLP to the object's
world xy) on the first `--train` seeds, every seed with all four targets.  On the held-out
seeds it reports the fraction whose prediction is nearest the named object (chance 25 %), and
the median xy error.  `--train` values below the seed count show how the readout scales with
scenes (the demos hold 36 training scenes per task, 144 in the suite).

Usage: .venv/bin/python bench/grounding_probe.py [--scenes 800] [--test 160] [--train 144,640]
           [--steps 3000] [--targets-per-scene 4] [--strides 32,16] [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

OBJECTS = ("red_cube", "blue_cube", "yellow_cylinder", "bear")


def render_scenes(seeds: range) -> tuple[Any, Any]:
    """(images (N,128,128,3) uint8, object xy (N,4,2) world m) at reset of the object suite."""
    import numpy as np

    from sim.env import FrankaEnv

    images, xy = [], []
    with FrankaEnv("object/pick_red_cube_into_basket") as env:
        for s in seeds:
            obs, _ = env.reset(s)
            images.append(obs["agentview"])
            xy.append([env.world.pos(o)[:2] for o in OBJECTS])
    return np.stack(images), np.asarray(xy, dtype=np.float32)


def encode(images: Any, strides: list[int]) -> dict[int, Any]:
    """Stride → (N, P, C) float32 tokens of the frozen Lite0 trunk, as the cache stores them."""
    import numpy as np

    from policy.efficientnet_lite import encode_map_tokens, load_efficientnet_lite

    model = load_efficientnet_lite("lite0")
    return {s: encode_map_tokens(model, images, s).astype(np.float32) for s in strides}


def train_probe(tokens: Any, xy: Any, train: int, test: slice, steps: int, seed: int,
                targets_per_scene: int = 4) -> dict[str, float]:
    """Fit the attention readout on scenes [0, train), each with all four targets
    (`targets_per_scene` 4) or with only target `scene % 4` (1, as the demos of a suite whose tasks
    use distinct seeds would label it); score all four targets of scenes `test`."""
    import numpy as np
    import torch
    from torch import nn

    torch.manual_seed(seed)
    n, p, c = tokens.shape
    d = 64
    tok = torch.from_numpy(tokens)
    tgt = torch.from_numpy(xy)
    mu, sd = tok[:train].mean((0, 1)), tok[:train].std((0, 1)) + 1e-3

    class Probe(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.proj = nn.Linear(c, d)
            self.pos = nn.Parameter(torch.randn(p, d) * 0.1)
            self.query = nn.Parameter(torch.randn(len(OBJECTS), d) * 0.1)
            self.key = nn.Linear(d, d)
            self.out = nn.Sequential(nn.Linear(d, 128), nn.GELU(), nn.Linear(128, 2))

        def forward(self, t: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
            x = torch.relu(self.proj((t - mu) / sd)) + self.pos
            att = torch.softmax((self.key(x) @ self.query[k].unsqueeze(-1)).squeeze(-1) / d ** 0.5, -1)
            return self.out((att.unsqueeze(-1) * x).sum(1))

    probe = Probe()
    opt = torch.optim.AdamW(probe.parameters(), lr=3e-3, weight_decay=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        i = torch.randint(0, train, (128,), generator=g)
        k = torch.randint(0, len(OBJECTS), (128,), generator=g) if targets_per_scene == 4 else i % len(OBJECTS)
        loss = (probe(tok[i], k) - tgt[i, k]).abs().sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        idx = torch.arange(n)[test]
        hits, errs = [], []
        for k in range(len(OBJECTS)):
            pred = probe(tok[idx], torch.full((len(idx),), k))
            dist = (pred.unsqueeze(1) - tgt[idx]).norm(dim=-1)  # (B, 4)
            hits.append((dist.argmin(1) == k).float())
            errs.append(dist[:, k])
    return {"nearest_named": float(torch.cat(hits).mean()), "median_error_cm": float(torch.cat(errs).median() * 100),
            "train_loss_m": float(loss.detach())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=800, help="seeds rendered (0 .. N-1)")
    ap.add_argument("--test", type=int, default=160, help="the last so many seeds are held out")
    ap.add_argument("--train", default="144,640", help="comma-separated training scene counts")
    ap.add_argument("--steps", type=int, default=3000, help="readout training steps (batch 128)")
    ap.add_argument("--targets-per-scene", type=int, default=4, choices=(1, 4),
                    help="4: every training scene with each object named; 1: scene i names object i %% 4 only")
    ap.add_argument("--strides", default="32,16", help="comma-separated trunk output strides to probe (16, 32)")
    ap.add_argument("--seed", type=int, default=0, help="readout initialisation and sampling seed")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    try:
        trains = [int(v) for v in args.train.split(",")]
        strides = [int(v) for v in args.strides.split(",")]
    except ValueError:
        ap.error(f"--train and --strides must be comma-separated ints, got {args.train!r}, {args.strides!r}")
    if any(s not in (16, 32) for s in strides):
        ap.error(f"--strides: valid values are 16 and 32, got {args.strides!r}")
    if args.test < 1 or any(t < 1 or t > args.scenes - args.test for t in trains):
        ap.error(f"--train values must be in 1..{args.scenes - args.test} (--scenes minus --test)")
    import torch

    torch.set_num_threads(2)
    t0 = time.perf_counter()
    images, xy = render_scenes(range(args.scenes))
    t_render = time.perf_counter() - t0
    maps = encode(images, strides)
    t_encode = time.perf_counter() - t0 - t_render
    test = slice(args.scenes - args.test, args.scenes)
    rows = []
    for stride, tokens in maps.items():
        for train in trains:
            r = train_probe(tokens, xy, train, test, args.steps, args.seed, args.targets_per_scene)
            rows.append({"stride": stride, "tokens": list(tokens.shape[1:]), "train_scenes": train,
                         "targets_per_scene": args.targets_per_scene, **r})
            if not args.json:
                print(f"stride {stride:2d} ({tokens.shape[1]}×{tokens.shape[2]}), {train:4d} scenes × {args.targets_per_scene} target(s): "
                      f"nearest the named object {r['nearest_named']:.1%}, median error {r['median_error_cm']:.1f} cm",
                      flush=True)
    out = {"scenes": args.scenes, "test_scenes": args.test, "steps": args.steps, "seed": args.seed,
           "render_s": round(t_render, 1), "encode_s": round(t_encode, 1),
           "total_s": round(time.perf_counter() - t0, 1), "rows": rows}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"render {t_render:.0f} s, encode {t_encode:.0f} s, total {out['total_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
