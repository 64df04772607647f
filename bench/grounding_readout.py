"""Does a checkpoint's h say where the instruction's object is?  (frozen h, fresh readout)

For each checkpoint given, computes h (the feature the cloud sends) on the grounding scenes of
`policy.grounding` (rendered reset layouts; every single-goal instruction of a scene's suite
paired with it; built and cached as `cloudedge train --grounding-weight` does), fits a fresh copy
of the grounding MLP (`PolicyModel.grounding_head`) on the frozen h of the training pairs and
scores it on the held-out tenth: the fraction whose predicted object xy is nearest the named
object, and the median object / site errors.  A checkpoint trained with the auxiliary also reports
its own head.  This separates "the backbone's h holds the grounding" from "the auxiliary head
learned it": the shipped single-path backbone never saw the auxiliary.

Usage: .venv/bin/python bench/grounding_readout.py --checkpoints checkpoints/single_path DIR...
           [--scenes 1500] [--steps 2000] [--threads 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def fit_readout(model: Any, data: Any, steps: int, seed: int) -> dict[str, Any]:
    """Fit model's grounding MLP (a fresh one) on frozen h of the training pairs; score held-out."""
    import numpy as np
    import torch
    from torch import nn

    from policy.grounding import grounding_eval, make_grounding_batch

    torch.manual_seed(seed)
    d, hidden = model.cfg.d_model, model.cfg.head_hidden
    head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, hidden), nn.GELU(), nn.Linear(hidden, 4))
    pairs = data.train_pairs
    with torch.no_grad():
        feats = []
        for i in range(0, len(pairs), 512):
            b = make_grounding_batch(data, pairs[i:i + 512])
            feats.append(model.encode(b.tokens, b.lang, model.normalize_proprio(b.proprio)).mean(1))
        h = torch.cat(feats)
    target = torch.from_numpy(data.target[pairs])
    opt = torch.optim.AdamW(head.parameters(), lr=1e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        i = torch.from_numpy(rng.integers(0, len(pairs), 256))
        loss = (head(h[i]) - target[i]).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return grounding_eval(model, data, ground=lambda hh: head(hh.mean(1)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoints", nargs="+", required=True, help="checkpoint dirs (any head)")
    ap.add_argument("--scenes", type=int, default=1500, help="grounding scenes per scene group (cached)")
    ap.add_argument("--steps", type=int, default=2000, help="readout training steps (batch 256)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    import torch

    from policy.checkpoint import load_checkpoint
    from policy.commands import load_grounding_data
    from policy.config import preset
    from policy.grounding import grounding_eval

    torch.set_num_threads(args.threads)
    rows = []
    for ckpt in args.checkpoints:
        t0 = time.perf_counter()
        model, _ = load_checkpoint(Path(ckpt))
        model.eval()
        data = load_grounding_data(model.cfg.image_trunk, tuple(model.cfg.backbone_cameras),
                                   tuple(preset("single_path_ground").grounding_suites), args.scenes,
                                   progress=not args.json)
        row: dict[str, Any] = {"checkpoint": ckpt, "readout": fit_readout(model, data, args.steps, args.seed)}
        if model.cfg.grounding_aux:
            row["own_head"] = grounding_eval(model, data)
        row["seconds"] = round(time.perf_counter() - t0, 1)
        rows.append(row)
        if not args.json:
            for k in ("readout", "own_head"):
                if k in row:
                    r = row[k]
                    print(f"{ckpt} {k}: nearest the named object {r['nearest_named']:.1%}, object error "
                          f"{r['object_error_cm_median']:.1f} cm, site {r['site_error_cm_median']:.1f} cm "
                          f"({r['pairs']} held-out pairs)", flush=True)
    if args.json:
        print(json.dumps({"scenes_per_group": args.scenes, "steps": args.steps, "rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
