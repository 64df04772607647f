"""`cloudedge eval train-vlash`: the VLASH-like baseline's offset fine-tuning."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register_train_vlash(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-vlash", help="fine-tune the single-path checkpoint with image/state offsets (VLASH-like)",
                       description="Image from t-d (d ~ U{0..max_offset}), proprio and action targets from t; every "
                                   "parameter of the single-path checkpoint is fine-tuned (evaluation/vlash.py). "
                                   "Ctrl-C or SIGTERM stops at the end of the step under way and saves a resumable "
                                   "state (exit 130 / 143); a second signal stops at once.")
    p.add_argument("--init", default="checkpoints/single_path", help="single-path checkpoint dir")
    p.add_argument("--demos", default="data/demos", help="demo dir (the one the init checkpoint was trained on)")
    p.add_argument("--max-episodes-per-task", type=int, default=None,
                   help="use the first N episodes of each task, 0 = all (default: the policy CLI's default)")
    p.add_argument("--out", default="runs/eval/vlash", help="output checkpoint dir (default runs/eval/vlash)")
    p.add_argument("--steps", type=int, default=1000, help="optimiser steps (default 1000)")
    p.add_argument("--batch-size", type=int, default=64, help="batch size (default 64)")
    p.add_argument("--lr", type=float, default=3e-4, help="learning rate (default 3e-4)")
    p.add_argument("--max-offset", type=int, default=20, help="largest image offset d in steps (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--cache-dir", default=None, help="policy feature cache root")
    p.add_argument("--resume", action="store_true",
                   help="continue from the state in --out (saved every 250 steps, on Ctrl-C/SIGTERM and at the "
                        "end; the same flags, --steps may be larger)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the checkpoint summary as JSON")
    p.set_defaults(handler=_train_vlash)


def _train_vlash(args: argparse.Namespace) -> int:
    import torch

    from evaluation.errors import EvaluationError
    from evaluation.vlash import VlashConfig, train_vlash
    from policy.errors import PolicyError, TrainingInterrupted
    from sim.errors import SimError

    torch.set_num_threads(args.threads)
    try:
        cfg = VlashConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, max_offset=args.max_offset,
                          seed=args.seed)
        from policy.commands import DEFAULT_MAX_EPISODES_PER_TASK
        from sim.demos import load_demos

        n = DEFAULT_MAX_EPISODES_PER_TASK if args.max_episodes_per_task is None else args.max_episodes_per_task
        if n < 0 or not Path(args.demos).is_dir():
            raise EvaluationError(f"--demos {args.demos} must be a directory and --max-episodes-per-task >= 0")
        demos = load_demos(args.demos, max_episodes_per_task=n or None)
        meta = train_vlash(Path(args.init), demos, Path(args.out), cfg,
                           Path(args.cache_dir) if args.cache_dir else None, progress=not args.no_progress,
                           demos_path=f"{args.demos} (max {n or 'all'} episodes/task)", resume=args.resume)
    except (EvaluationError, PolicyError, SimError, OSError) as exc:
        print(f"cloudedge eval train-vlash: {exc}", file=sys.stderr)
        return 2
    except TrainingInterrupted as stop:
        import signal

        print(f"cloudedge eval train-vlash: stopped by {signal.Signals(stop.signum).name} at step {stop.step} of "
              f"{stop.steps}, its state saved in {stop.out_dir}; resume with the same command and --resume",
              file=sys.stderr)
        return 128 + stop.signum
    if args.json:
        print(json.dumps(meta, indent=1))
    else:
        s = meta["summary"]
        print(f"vlash: {s['steps']} steps in {s['train_time_s']} s, final loss {s['final_loss_last100']:.4f} → {args.out}")
    return 0
