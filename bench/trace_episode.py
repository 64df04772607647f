"""Trace chosen evaluation episodes of a vision-head checkpoint: where the arm, the target and the
place site were, and what every predicted chunk said about the gripper (a diagnostic, not a feature).

For each episode TASK:SEED:EPISODE (the evaluator's job key: `cloudedge eval sweep`'s records
carry them) it re-runs the episode on the evaluator (`evaluation.rollout.run_episodes`, one env,
`trace=True`) and prints its grasp category and approach (evaluation/grasp.py), then

* for the gripper channel of every predicted chunk: the largest value per chunk entry before the
  first close command, and at how many of those steps the last entry said "close" (>= 0);
* every N-th step's geometry: EE position, target − EE, site − target in xy (the first goal's
  receptacle, plate or base), the executed gripper command and the finger opening.

Usage: .venv/bin/python bench/trace_episode.py --ckpt checkpoints/candidates/cloudedge_dartg \\
           [--d-max 0] [--every 6] [--json OUT.json] spatial/pick_cube_right_of_bowl_onto_plate:0:2 ...
A batch of one env is not the sweep's batch of several, so a borderline episode can come out
differently from its sweep record (the evaluator is reproducible for a fixed plan, not across
plans).  Results: docs/training.md, "Why the DART head hovers".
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
    p.add_argument("episodes", nargs="+", metavar="TASK:SEED:EPISODE")
    args = p.parse_args(argv)
    if args.d_max < 0 or args.every < 0:
        p.error("--d-max and --every must be >= 0")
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
    from evaluation.rollout import EnvPool, EpisodeJob, PolicyRunner, run_episodes

    log: list[dict[str, Any]] = []

    GeometryEnv = geometry_env(log)

    runner = PolicyRunner(MethodSpec("cloudedge", args.ckpt, "vision"))
    report: dict[str, Any] = {}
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
        for e in log[::args.every] if args.every else []:
            ee, tgt = np.array(e["ee_m"]), np.array(e["target_m"])
            site = f" site-target_xy={np.round(np.array(e['site_m'])[:2] - tgt[:2], 3)}"
            print(f"  t={e['t']:3d} ee={np.round(ee, 3)} target-ee={np.round(tgt - ee, 3)}{site} "
                  f"grip={e['grip']:+.2f} fingers={e['fingers_m']:.3f}")
        report[spec] = {"success": rec["success"], "category": category, "grasp": rec["grasp"],
                        "chunk_gripper": grip.round(4).tolist(), "log": list(log)}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(report, fh)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
