"""Where a rollout's time goes: the evaluator's lock-step loop under cProfile, grouped by part.

Runs one method's episodes as a sweep worker does (one process, one torch thread, `--envs`
lock-step slots) and splits the profiled wall time into the parts a speed-up would have to cut:
camera rendering (MuJoCo's scene update, draw and pixel read-back on the software rasteriser),
the frozen image trunk, the cloud backbone, the action head, and physics + IK. The rest is
Python glue. cProfile adds its own overhead (≈ 1.3× here), so read the shares, not the times.

Usage: .venv/bin/python bench/profile_rollout.py [--method cloudedge] [--suite spatial] [--d-max 10]
           [--episodes 6] [--envs 6] [--max-steps 100] [--json]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# part → (file suffix, function name) of the calls whose cumulative time is the part's; the parts
# do not nest in one another (checked: a part's functions do not call another part's)
PARTS: dict[str, tuple[tuple[str, str], ...]] = {
    "render": (("evaluation/rollout.py", "render"),),
    "image trunk": (("policy/efficientnet_lite.py", "trunk_maps"), ("policy/efficientnet_lite.py", "preprocess")),
    "cloud backbone": (("evaluation/rollout.py", "encode"),),
    "action head": (("evaluation/rollout.py", "act"),),
    "physics + IK": (("sim/env.py", "step"),),
}


def _part_seconds(stats: pstats.Stats) -> dict[str, float]:
    out = {part: 0.0 for part in PARTS}
    for (filename, _, func), (_, _, _, cumtime, _) in stats.stats.items():  # type: ignore[attr-defined]
        for part, keys in PARTS.items():
            if any(filename.endswith(f) and func == fn for f, fn in keys):
                out[part] += cumtime
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--method", default="cloudedge", help="built-in method name (evaluation/methods.py)")
    ap.add_argument("--suite", default="spatial", help="task suite; its first two tasks are used")
    ap.add_argument("--d-max", type=int, default=10, help="delay window, control steps")
    ap.add_argument("--episodes", type=int, default=6, help="episodes (split over two tasks)")
    ap.add_argument("--envs", type=int, default=6, help="lock-step slots (the sweep's default per worker: 6)")
    ap.add_argument("--max-steps", type=int, default=100, help="cap per episode")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = ap.parse_args(argv)
    if min(args.episodes, args.envs, args.max_steps) < 1:
        ap.error("--episodes, --envs and --max-steps must be >= 1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    from common.machine import machine_info
    from evaluation.methods import resolve_methods
    from evaluation.rollout import EnvPool, EpisodeJob, PolicyRunner, run_episodes
    from sim.tasks import suite_tasks

    torch.set_num_threads(1)
    tasks = [t.task_id for t in suite_tasks(args.suite)[:2]]
    jobs = [EpisodeJob(args.suite, tasks[e % 2], args.d_max, 0, e // 2) for e in range(args.episodes)]
    runner = PolicyRunner(resolve_methods([args.method])[0])
    with EnvPool() as pool:
        for env in [pool.get(job.task) for job in jobs[:args.envs]]:  # build the envs outside the profile
            pool.put(env)
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        recs = list(run_episodes(runner, jobs, pool, n_envs=args.envs, max_steps=args.max_steps))
        prof.disable()
        wall = time.perf_counter() - t0
    steps = sum(r["steps"] for r in recs)
    parts = _part_seconds(pstats.Stats(prof))
    parts["other (Python glue)"] = max(wall - sum(parts.values()), 0.0)
    out: dict[str, Any] = {"method": args.method, "suite": args.suite, "d_max": args.d_max, "episodes": args.episodes,
                           "envs": args.envs, "env_steps": steps, "wall_s": round(wall, 2),
                           "ms_per_env_step_profiled": round(1000 * wall / steps, 2), "machine": machine_info(),
                           "parts": {k: {"s": round(v, 2), "share": round(v / wall, 3),
                                         "ms_per_env_step": round(1000 * v / steps, 2)} for k, v in parts.items()}}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{args.method}: {steps} env-steps in {wall:.1f} s profiled ({out['ms_per_env_step_profiled']} ms each)")
        for k, v in out["parts"].items():
            print(f"  {k:22s} {v['share'] * 100:5.1f} %  {v['ms_per_env_step']:6.2f} ms/env-step")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
