"""Benchmark the rollout evaluator: env-steps per second per method, lazy vs eager camera frames.

The evaluator renders a camera image only when a query reads it (`evaluation.rollout.CameraFrame`).
This times the same episodes both ways in one process, alternating method by method and round by
round so machine noise hits both alike: "eager" renders every camera the policy reads at every
step (what the evaluator did before), "lazy" is the shipped evaluator.  The bench checks that both
end every episode alike (success and step count; column "same").

`--unblocked` adds a third mode, "unblocked": lazy frames, but backbone / head passes over exactly
the rows asked for instead of the evaluator's fixed blocks of `MODEL_BLOCK_ROWS` (what the
evaluator did before the seventh session; its outcomes may differ, so "same" then compares eager
with lazy only).  Its column is the fixed blocks' cost: unblocked ms/step ÷ lazy ms/step.

Usage: .venv/bin/python bench/bench_eval.py [--methods cloudedge,single_path,single_path_replan,vlash]
           [--ckpt vlash=runs/s3/vlash] [--d-max 20] [--episodes 6] [--max-steps 100] [--rounds 2]
           [--unblocked] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _eager_pool(cameras: tuple[str, ...]) -> Any:
    """An EnvPool whose envs render `cameras` at every step, as the evaluator did before lazy frames."""
    from evaluation.rollout import CameraEnv, EnvPool

    class EagerEnv(CameraEnv):
        def _frame(self, obs):  # type: ignore[no-untyped-def]
            frame = super()._frame(obs)
            for c in cameras:
                frame[c]
            return frame

    return EnvPool(env_factory=EagerEnv)


def _run(runner: Any, jobs: list[Any], eager: bool, n_envs: int, max_steps: int) -> dict[str, Any]:
    from evaluation.rollout import EnvPool, run_episodes

    pool = _eager_pool(runner.cameras) if eager else EnvPool()
    with pool:
        # build every env the lock-step batch will hold outside the timed part (both ways alike)
        for env in [pool.get(job.task) for job in jobs[:n_envs]]:
            pool.put(env)
        t0 = time.perf_counter()
        recs = list(run_episodes(runner, jobs, pool, n_envs=n_envs, max_steps=max_steps))
        wall = time.perf_counter() - t0
        renders = sum(env.renders for env in pool.envs)
    steps = sum(r["steps"] for r in recs)
    return {"wall_s": wall, "steps": steps, "renders": renders,
            "outcome": [(r["task"], r["episode"], r["success"], r["steps"]) for r in sorted(
                recs, key=lambda r: (r["task"], r["episode"]))]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", default="cloudedge,single_path,single_path_replan,vlash",
                    help="built-in method names (evaluation/methods.py)")
    ap.add_argument("--ckpt", action="append", default=[], metavar="NAME=DIR", help="checkpoint override per method")
    ap.add_argument("--suite", default="spatial", help="task suite; the first two tasks are used")
    ap.add_argument("--d-max", type=int, default=20, help="delay window, control steps")
    ap.add_argument("--episodes", type=int, default=6, help="episodes per method (split over two tasks)")
    ap.add_argument("--max-steps", type=int, default=100, help="cap per episode")
    ap.add_argument("--rounds", type=int, default=2, help="eager/lazy alternations per method")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the sweep's workers use 1)")
    ap.add_argument("--unblocked", action="store_true",
                    help="also time backbone/head passes without the fixed row blocks (their cost)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    from evaluation.methods import resolve_methods
    from evaluation.rollout import MODEL_BLOCK_ROWS, EpisodeJob, PolicyRunner
    from common.machine import machine_info
    from sim.tasks import suite_tasks

    torch.set_num_threads(args.threads)
    overrides = dict(kv.split("=", 1) for kv in args.ckpt)
    overrides.setdefault("vlash", "runs/s3/vlash")
    tasks = [t.task_id for t in suite_tasks(args.suite)[:2]]
    jobs = [EpisodeJob(args.suite, tasks[e % 2], args.d_max, 0, e // 2) for e in range(args.episodes)]
    out: dict[str, Any] = {"d_max": args.d_max, "episodes": args.episodes, "max_steps": args.max_steps,
                           "rounds": args.rounds, "machine": machine_info(), "methods": {}}
    for spec in resolve_methods(args.methods.split(","), overrides=overrides):
        runner = PolicyRunner(spec)
        modes = ("eager", "lazy") + (("unblocked",) if args.unblocked else ())
        res: dict[str, list[dict[str, Any]]] = {mode: [] for mode in modes}
        for _ in range(args.rounds):
            for mode in modes:
                runner.block_rows = None if mode == "unblocked" else MODEL_BLOCK_ROWS
                res[mode].append(_run(runner, jobs, mode == "eager", n_envs=6, max_steps=args.max_steps))
        runner.block_rows = MODEL_BLOCK_ROWS
        same = all(r["outcome"] == res["eager"][0]["outcome"] for m in ("eager", "lazy") for r in res[m])
        row: dict[str, Any] = {"identical_outcomes": same}
        for mode, runs in res.items():
            steps = sum(r["steps"] for r in runs)
            wall = sum(r["wall_s"] for r in runs)
            row[mode] = {"ms_per_env_step": round(1000 * wall / steps, 2),
                         "renders_per_step": round(sum(r["renders"] for r in runs) / steps, 2)}
        row["speedup"] = round(row["eager"]["ms_per_env_step"] / row["lazy"]["ms_per_env_step"], 2)
        if args.unblocked:
            row["block_cost"] = round(row["lazy"]["ms_per_env_step"] / row["unblocked"]["ms_per_env_step"], 2)
        out["methods"][spec.name] = row
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{'method':20s} {'eager ms/step':>14s} {'lazy ms/step':>13s} {'renders/step':>13s} {'speedup':>8s}  same")
        for name, row in out["methods"].items():
            print(f"{name:20s} {row['eager']['ms_per_env_step']:14.2f} {row['lazy']['ms_per_env_step']:13.2f} "
                  f"{row['eager']['renders_per_step']:6.2f}→{row['lazy']['renders_per_step']:<6.2f} "
                  f"{row['speedup']:8.2f}  {row['identical_outcomes']}"
                  + (f"  fixed blocks cost {row['block_cost']:.2f}× (unblocked "
                     f"{row['unblocked']['ms_per_env_step']:.2f} ms/step)" if args.unblocked else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
