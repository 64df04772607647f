"""Trace chosen evaluation episodes of a vision-head checkpoint: where the arm, the target and the
place site were, and what every predicted chunk said about the gripper (a diagnostic, not a feature).

For each episode TASK:SEED:EPISODE (the evaluator's job key: `cloudedge eval sweep`'s records
carry them) it re-runs the episode on the evaluator (`evaluation.rollout.run_episodes`, one env,
`trace=True`) and prints its grasp category and approach (evaluation/grasp.py), then

* for the gripper channel of every predicted chunk: the largest value per chunk entry before the
  first close command, and at how many of those steps the last entry said "close" (>= 0);
* while the lifted target is carried (away from the place site), how many steps executed an open
  command, split by the cloud feature's age (k <= 20 and k > 20 by default; with several episodes
  also summed);
* every N-th step's geometry: the age k of the cloud feature the step was planned with (steps; the
  delay stream of the episode's d_max), EE position, target − EE, site − target in xy (the first
  goal's receptacle, plate or base), the executed gripper command and the finger opening.

Usage: .venv/bin/python bench/trace_episode.py --ckpt checkpoints/candidates/cloudedge_dartg \\
           [--d-max 0] [--every 6] [--json OUT.json] spatial/pick_cube_right_of_bowl_onto_plate:0:2 ...
It runs at the sweep workers' torch thread count ($CLOUDEDGE_EVAL_THREADS, default 1), where an
episode does not depend on the others in its lock-step batch (evaluation/rollout.py), so on the same
kind of host it re-runs a sweep record step for step; it prints whether the outcome, step count and
approach match the record when given `--results DIR`.  Results: docs/training.md, "Why the DART head
hovers", and "The W = 41 head's never-closed picks".
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", required=True, help="a vision-head (CloudEdge) checkpoint dir")
    p.add_argument("--d-max", type=int, default=0, help="delay bound of the episodes (default 0)")
    p.add_argument("--every", type=int, default=6, help="print every N-th step's geometry (0 = none)")
    p.add_argument("--json", help="write the full per-step log to this file")
    p.add_argument("--results", help="a sweep's results dir holding these episodes (this checkpoint, method "
                   "cloudedge): say whether the re-run matches each record")
    p.add_argument("--split-k", type=int, default=20,
                   help="feature age (steps) that splits the carry-phase open counts (default 20, the paper's "
                        "window: W = 21 trains on k <= 20)")
    p.add_argument("episodes", nargs="+", metavar="TASK:SEED:EPISODE")
    args = p.parse_args(argv)
    if args.d_max < 0 or args.every < 0 or args.split_k < 0:
        p.error("--d-max, --every and --split-k must be >= 0")
    jobs = []
    for spec in args.episodes:
        try:
            task, seed, ep = spec.rsplit(":", 2)
            jobs.append((spec, task, int(seed), int(ep)))
        except ValueError:
            p.error(f"episode {spec!r}: expected TASK:SEED:EPISODE, e.g. goal/put_red_cube_on_plate:0:4")

    from evaluation.grasp import classify
    from evaluation.methods import MethodSpec
    from evaluation.geometry_log import geometry_env
    from evaluation.rollout import EnvPool, EpisodeJob, PolicyRunner, eval_threads, run_episodes

    import torch

    # the sweep workers' thread count ($CLOUDEDGE_EVAL_THREADS, default 1): at torch's default of
    # two threads the trunk's batch-1 convolutions differ by ~1e-7 and a borderline episode can
    # come out other than its sweep record (evaluation/rollout.py)
    torch.set_num_threads(eval_threads())

    stored: dict[tuple[str, int, int], dict[str, Any]] = {}
    if args.results:
        from pathlib import Path

        from evaluation.compare import load_head_records

        for r in load_head_records([Path(args.results)], "cloudedge").values():
            if r["d_max"] == args.d_max:
                stored[(r["task"], r["seed"], r["episode"])] = r

    log: list[dict[str, Any]] = []

    GeometryEnv = geometry_env(log)

    runner = PolicyRunner(MethodSpec("cloudedge", args.ckpt, "vision"))
    report: dict[str, Any] = {}
    total = {f"k<={args.split_k}": [0, 0], f"k>{args.split_k}": [0, 0]}
    for spec, task, seed, ep in jobs:
        log.clear()
        with EnvPool(env_factory=GeometryEnv) as pool:
            rec = next(run_episodes(runner, [EpisodeJob(task.split("/")[0], task, args.d_max, seed, ep)], pool,
                                    n_envs=1, trace=True))
        grip = np.array([q["chunk"][:, 6] for q in rec["trace"]])  # (steps, chunk_len)
        first = rec["grasp"]["first_close"]
        before = grip[:first["step"]] if first else grip
        category = classify(rec["success"], rec["grasp"])
        print(f"{spec}: {category}, approach {rec['grasp'].get('approach')}")
        if len(before):
            print("  gripper, largest per chunk entry before the first close:", np.round(before.max(0).astype(float), 2).tolist())
            print(f"  last entry says close at {int((before[:, -1] >= 0).sum())} of {len(before)} steps")
        if args.results:
            print("  " + record_match(stored.get((task, seed, ep)), rec))
        ages = [int(q["k"]) for q in rec["trace"]]  # the cloud feature's age in steps at each query
        for i in range(0, len(log), args.every) if args.every else []:
            e = log[i]
            ee, tgt = np.array(e["ee_m"]), np.array(e["target_m"])
            site = f" site-target_xy={np.round(np.array(e['site_m'])[:2] - tgt[:2], 3)}"
            age = f" k={ages[i]:2d}" if i < len(ages) else ""
            print(f"  t={e['t']:3d}{age} ee={np.round(ee, 3)} target-ee={np.round(tgt - ee, 3)}{site} "
                  f"grip={e['grip']:+.2f} fingers={e['fingers_m']:.3f}")
        carry = carry_opens(log, ages, args.split_k)
        for name, (opens, steps) in carry.items():
            total[name][0] += opens
            total[name][1] += steps
        print("  carrying the lifted target away from the site, open commands: "
              + ", ".join(f"{name} {o} of {n}" for name, (o, n) in carry.items()))
        report[spec] = {"success": rec["success"], "category": category, "grasp": rec["grasp"],
                        "chunk_gripper": grip.round(4).tolist(), "feature_age_steps": ages, "carry_opens": carry,
                        "log": list(log)}
    if len(jobs) > 1:
        print(f"all {len(jobs)} episodes, carrying the lifted target away from the site, open commands: "
              + ", ".join(f"{name} {o} of {n}" for name, (o, n) in total.items()))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({**report, "carry_opens_total": total} if len(jobs) > 1 else report, fh)
    return 0


CARRY_SITE_M = 0.05  # farther than this from the place site in xy, opening lets the lifted target fall off it


def carry_opens(log: list[dict[str, Any]], ages: list[int], split_k: int = 20) -> dict[str, list[int]]:
    """While the target is lifted (evaluation.grasp.LIFTED_M above where it started) and farther than
    CARRY_SITE_M from the place site in xy, how many steps executed an open command, split by the age k
    of the cloud feature they were planned with: {"k<=S": [opens, steps], "k>S": [opens, steps]}.  An
    open there drops the cube; the W = 21 heads do it several times as often on features older than
    their window (docs/training.md, "Where the window acts")."""
    from evaluation.grasp import LIFTED_M

    out = {f"k<={split_k}": [0, 0], f"k>{split_k}": [0, 0]}
    if not log:
        return out
    z0 = log[0]["target_m"][2]
    for e, k in zip(log, ages):
        tgt, site = np.array(e["target_m"]), np.array(e["site_m"])
        if tgt[2] - z0 < LIFTED_M or np.linalg.norm(site[:2] - tgt[:2]) <= CARRY_SITE_M:
            continue
        cell = out[f"k<={split_k}" if k <= split_k else f"k>{split_k}"]
        cell[0] += e["grip"] < 0
        cell[1] += 1
    return out


def record_match(stored: dict[str, Any] | None, rec: dict[str, Any]) -> str:
    """One line: whether the re-run episode `rec` is its sweep record (outcome, steps, approach)."""
    if stored is None:
        return "record: none in --results for this episode and d_max"
    fields = {"success": (stored["success"], rec["success"]), "steps": (stored["steps"], rec["steps"]),
              "approach": (stored["grasp"].get("approach"), rec["grasp"].get("approach"))}
    differ = {k: v for k, v in fields.items() if v[0] != v[1]}
    if not differ:
        return "record: matches (outcome, steps, approach)"
    return "record differs: " + "; ".join(f"{k} {a} stored, {b} now" for k, (a, b) in differ.items())


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
