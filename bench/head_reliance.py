"""What does a vision head read: the cloud's plan h, or the current image z_t?  (offline, held-out demos)

For each checkpoint, on the held-out demonstration of every task of the given suites (the one
`cloudedge eval diagnose` reads; every state with step >= the largest delay), computes the head's
normalised chunk â(h_{t-d}, z_t, proprio_t, age d), h_{t-d} from frame t − d's image with the current
proprio (as diagnose's chunk-drift map), and the same with one input taken from another state of
the same task (a fixed derangement: each task's states shifted by half their number):

  S_h(d) = mean |â(h', z) − â(h, z)|   the chunk's dependence on the cloud feature
  S_z(d) = mean |â(h, z') − â(h, z)|   its dependence on the edge's current image features

in normalised action units, averaged over states and then over tasks.  A head that reads z_t less
at d = 0 relies on the plan where the current image should steer the grasp.  (A head with
model.feature_age_max_steps gets age d; others ignore it.)

Usage: .venv/bin/python bench/head_reliance.py --checkpoints DIR... [--suites spatial,goal]
           [--delays 0,20,40] [--demos data/demos] [--threads 1] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def partner(groups: np.ndarray) -> np.ndarray:
    """Per row, the index of another row of the same group: each group's rows (in order) shifted by
    half the group's size, so no row is its own partner (a group of one is left out: -1)."""
    out = np.full(len(groups), -1)
    for g in dict.fromkeys(groups.tolist()):
        rows = np.flatnonzero(groups == g)
        if len(rows) > 1:
            out[rows] = np.roll(rows, -(len(rows) // 2))
    return out


def sensitivities(model: Any, data: Any, frames: np.ndarray, tasks: np.ndarray, delays: list[int],
                  batch: int = 256) -> dict[int, dict[str, Any]]:
    """Per d: S_h and S_z, over states then tasks (and per task)."""
    import torch

    from policy.training import make_batch

    single = [t for t, n in zip(*np.unique(tasks, return_counts=True)) if n == 1]
    keep = ~np.isin(tasks, single)  # a task with one state has no partner
    frames, tasks = frames[keep], tasks[keep]
    mate = partner(tasks)
    out: dict[int, dict[str, Any]] = {}
    with torch.inference_mode():
        fresh = make_batch(data, model.cfg, frames, None)
        p_now = model.normalize_proprio(fresh.proprio)
        z = model.edge_z(fresh.z, fresh.edge_images)
        for d in delays:
            stale = make_batch(data, model.cfg, frames - d, None)
            h = torch.cat([model.encode(stale.tokens[s:s + batch], fresh.lang[s:s + batch], p_now[s:s + batch],
                                        model.keypoints(None if stale.images is None else stale.images[s:s + batch]))
                           for s in range(0, len(frames), batch)])
            age = torch.full((len(frames),), int(d))
            m = torch.as_tensor(mate)
            a = model.act(h, z, p_now, age)
            s_h = (model.act(h[m], z, p_now, age) - a).abs().mean(dim=(1, 2)).numpy()
            s_z = (model.act(h, z[m], p_now, age) - a).abs().mean(dim=(1, 2)).numpy()
            per_task = {t: {"s_h": float(s_h[tasks == t].mean()), "s_z": float(s_z[tasks == t].mean()),
                            "states": int((tasks == t).sum())} for t in dict.fromkeys(tasks.tolist())}
            out[int(d)] = {"s_h": float(np.mean([v["s_h"] for v in per_task.values()])),
                           "s_z": float(np.mean([v["s_z"] for v in per_task.values()])), "per_task": per_task}
    return out


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoints", nargs="+", required=True, help="vision-head checkpoint dirs")
    p.add_argument("--suites", default="spatial,goal", help="comma-separated task suites (default spatial,goal)")
    p.add_argument("--delays", default="0,20,40", help="comma-separated delays d in steps (default 0,20,40)")
    p.add_argument("--demos", default="data/demos", help="demo root (holding <suite>/ or the task dirs)")
    p.add_argument("--cache-dir", default=None, help="feature cache root")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--json", help="write the full result here")
    args = p.parse_args(argv)

    import torch

    from evaluation.delay import parse_d_max
    from evaluation.diagnose import load_suite_data, select_states
    from evaluation.errors import EvaluationError
    from policy.checkpoint import load_checkpoint

    torch.set_num_threads(args.threads)
    delays = list(parse_d_max(args.delays))
    models = [load_checkpoint(Path(c))[0].eval() for c in args.checkpoints]
    for c, m in zip(args.checkpoints, models):
        if not m.cfg.uses_edge_vision:
            p.error(f"--checkpoints {c}: not a vision head with edge vision (head={m.cfg.head!r})")
    result: dict[str, Any] = {"delays": delays, "suites": args.suites.split(","), "models": []}
    per_model: list[dict[str, dict[int, dict[str, Any]]]] = [{} for _ in models]
    for suite in args.suites.split(","):
        try:
            data = load_suite_data(Path(args.demos), suite, [Path(c) for c in args.checkpoints],
                                   Path(args.cache_dir) if args.cache_dir else None)
        except EvaluationError as exc:
            p.error(str(exc))
        states = select_states(data, 10 ** 6, max(delays))  # every state of each task's held-out demo
        frames = np.concatenate(list(states.values()))
        tasks = np.concatenate([[t] * len(f) for t, f in states.items()])
        for i, m in enumerate(models):
            per_model[i][suite] = sensitivities(m, data, frames, tasks, delays)
    for c, suites in zip(args.checkpoints, per_model):
        mean = {d: {k: float(np.mean([suites[s][d][k] for s in suites])) for k in ("s_h", "s_z")} for d in delays}
        result["models"].append({"checkpoint": c, "mean": mean, "suites": suites})
    print(f"| checkpoint | {' | '.join(f'S_h({d}) | S_z({d})' for d in delays)} |")
    print(f"|---|{'---|---|' * len(delays)}")
    for m in result["models"]:
        print(f"| {m['checkpoint']} | " + " | ".join(f"{m['mean'][d]['s_h']:.4f} | {m['mean'][d]['s_z']:.4f}"
                                                   for d in delays) + " |")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
