"""Does a stale plan make a hovering head close?  A counterfactual on synchronous episodes.

At d_max = 0 many episodes of the CloudEdge heads end with the open fingers around the target and
the gripper never closing ("no_close", docs/training.md "Why the DART head hovers"), while the
same heads close more often under delay.  This script re-runs chosen d_max 0 episodes of a sweep
with the evaluator's trace (`evaluation.rollout.run_episodes`, one env), finds the *hover steps*
(before the first close command, hand within `--radius-m` of the target in xy and `--dz-m` in
height, fingers open) and, at each, asks the head again with the backbone feature h of the frame
k steps old, keeping the current edge embedding z_t and proprio: what the head would have
commanded had the cloud feature been k steps stale in that very state.  k = 0 is what it did
(checked against the trace).  Printed per k: hover steps, how many would have commanded "close"
(gripper entry 0 >= 0), the mean entry-0 gripper command, and how many chunks say "close" in any
entry.  The state is held fixed, so it measures the head's response, not a closed-loop outcome.

Usage: .venv/bin/python bench/hover_counterfactual.py --ckpt DIR --results SWEEP_DIR
           [--category no_close] [--episodes 8] [--k 1,3,5,10,20] [--json OUT.json]
A batch of one env is not the sweep's batch, so a borderline episode can come out differently
from its record (bench/trace_episode.py's note); the rerun's own category is printed and used.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

GRIPPER = 6  # action channel: < 0 open, >= 0 close


class Actor(Protocol):
    def act(self, h: np.ndarray, z: Sequence[np.ndarray] | None, proprio: Sequence[np.ndarray],
            age_steps: Sequence[int] | None = None) -> np.ndarray: ...


def hover_steps(log: Sequence[dict[str, Any]], radius_m: float, dz_m: float, open_fingers_m: float) -> list[int]:
    """Query steps t (state at t, i.e. the log entry written after step t − 1) before the first
    executed close, with the hand within `radius_m` (xy) and `dz_m` (z) of the target's centre and
    the fingers at least `open_fingers_m` apart."""
    out = []
    for e in log:
        if e["grip"] >= 0:  # the first executed close: the hover is over
            break
        ee, tgt = np.asarray(e["ee_m"]), np.asarray(e["target_m"])
        if (np.hypot(*(tgt[:2] - ee[:2])) <= radius_m and abs(tgt[2] - ee[2]) <= dz_m
                and e["fingers_m"] >= open_fingers_m):
            out.append(int(e["t"]))
    return out


def counterfactual(actor: Actor, trace: Sequence[dict[str, Any]], steps: Sequence[int],
                   ks: Sequence[int]) -> dict[int, dict[str, Any]]:
    """Per k (0 included): the head's chunks at `steps` with h from query t − k and z_t, proprio
    from query t.  Steps with t − k < 0 are left out of that k.  The k = 0 row also says whether
    the head gave the trace's chunks again (`same_as_trace`)."""
    by_t = {q["t"]: q for q in trace}
    out: dict[int, dict[str, Any]] = {}
    for k in sorted({0, *ks}):
        use = [t for t in steps if t in by_t and t - k in by_t]
        if not use:
            out[k] = {"steps": 0}
            continue
        z = [by_t[t]["z"] for t in use] if by_t[use[0]]["z"] is not None else None
        ages = [t - by_t[t - k]["src"] for t in use]  # h's age at t: query t − k's own age plus k
        chunks = actor.act(np.stack([by_t[t - k]["h"] for t in use]), z, [by_t[t]["proprio"] for t in use], ages)
        g = chunks[:, :, GRIPPER]
        out[k] = {"steps": len(use), "close_now": int((g[:, 0] >= 0).sum()), "grip0_mean": float(g[:, 0].mean()),
                  "close_in_chunk": int((g.max(1) >= 0).sum())}
        if k == 0:  # asked again as it was: the trace's own chunks, bit for bit
            out[k]["same_as_trace"] = all(np.array_equal(c, by_t[t]["chunk"]) for c, t in zip(chunks, use))
    return out


def _pick(results: Path, category: str, n: int) -> list[dict[str, Any]]:
    from evaluation.grasp import classify
    from evaluation.store import RESULTS_FILE, read_records

    recs = [r for r in read_records(results / RESULTS_FILE) if r["d_max"] == 0 and r["method"] == "cloudedge"
            and "grasp" in r and classify(r["success"], r["grasp"]) == category]
    recs.sort(key=lambda r: (r["suite"], r["task"], r["seed"], r["episode"]))
    return recs[:n]


def main(argv: list[str]) -> int:
    from evaluation.grasp import CATEGORIES

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", required=True, help="the vision-head checkpoint the sweep ran")
    p.add_argument("--results", required=True, type=Path, help="a sweep's results dir with d_max 0 episodes")
    p.add_argument("--category", default="no_close", choices=CATEGORIES,
                   help="grasp category of the episodes to re-run (default no_close)")
    p.add_argument("--episodes", type=int, default=8, help="at most this many episodes (default 8)")
    p.add_argument("--k", default="1,3,5,10,20", help="staleness of h in steps, comma-separated (default 1,3,5,10,20)")
    p.add_argument("--radius-m", type=float, default=0.025, help="xy distance to the target's centre (default 0.025)")
    p.add_argument("--dz-m", type=float, default=0.03, help="height difference to the target's centre (default 0.03)")
    p.add_argument("--open-fingers-m", type=float, default=0.03, help="finger opening at least (default 0.03)")
    p.add_argument("--json", help="write the per-episode results to this file")
    args = p.parse_args(argv)
    try:
        ks = sorted({int(k) for k in args.k.split(",") if k.strip()})
    except ValueError:
        p.error(f"--k {args.k!r}: expected comma-separated integers, e.g. 1,3,5")
    if not ks or min(ks) < 1 or args.episodes < 1:
        p.error("--k needs integers >= 1 and --episodes must be >= 1")
    if not (args.results / "results.jsonl").is_file():
        p.error(f"--results {args.results}: no results.jsonl there")

    import torch

    from evaluation.geometry_log import geometry_env
    from evaluation.grasp import classify
    from evaluation.methods import MethodSpec
    from evaluation.rollout import EnvPool, EpisodeJob, PolicyRunner, eval_threads, run_episodes

    torch.set_num_threads(eval_threads())  # the sweep workers' count, so that the rerun is theirs
    log: list[dict[str, Any]] = []
    GeometryEnv = geometry_env(log)

    picked = _pick(args.results, args.category, args.episodes)
    if not picked:
        print(f"no d_max 0 CloudEdge episode of category {args.category!r} in {args.results}", file=sys.stderr)
        return 1
    from evaluation.errors import EvalConfigError
    from policy.errors import PolicyError

    try:
        runner = PolicyRunner(MethodSpec("cloudedge", args.ckpt, "vision"))
    except (EvalConfigError, PolicyError, OSError) as exc:
        print(f"--ckpt {args.ckpt}: {exc}", file=sys.stderr)
        return 2
    report: list[dict[str, Any]] = []
    totals: dict[int, dict[str, float]] = {}
    for r in picked:
        log.clear()
        with EnvPool(env_factory=GeometryEnv) as pool:
            rec = next(run_episodes(runner, [EpisodeJob(r["suite"], r["task"], 0, r["seed"], r["episode"])], pool,
                                    n_envs=1, trace=True))
        steps = hover_steps(log, args.radius_m, args.dz_m, args.open_fingers_m)
        cf = counterfactual(runner, rec["trace"], steps, ks)
        category = classify(rec["success"], rec["grasp"])
        name = f"{r['task']}:{r['seed']}:{r['episode']}"
        print(f"{name}: rerun {category}, {len(steps)} hover steps")
        for k, row in cf.items():
            if row["steps"]:
                print(f"  k={k:2d}: close now {row['close_now']:3d} / {row['steps']}, mean grip0 {row['grip0_mean']:+.2f}, "
                      f"close in chunk {row['close_in_chunk']}" + ("" if row.get("same_as_trace", True) else "  (k=0 != trace!)"))
                t = totals.setdefault(k, {"steps": 0, "close_now": 0, "close_in_chunk": 0, "grip0_sum": 0.0})
                t["steps"] += row["steps"]
                t["close_now"] += row["close_now"]
                t["close_in_chunk"] += row["close_in_chunk"]
                t["grip0_sum"] += row["grip0_mean"] * row["steps"]
        report.append({"episode": name, "recorded": args.category, "rerun": category, "hover_steps": steps,
                       "counterfactual": {str(k): v for k, v in cf.items()}})
    print("\n| k | hover steps | close now | mean grip0 | close anywhere in chunk |\n|---|---|---|---|---|")
    for k, t in sorted(totals.items()):
        print(f"| {k} | {t['steps']} | {t['close_now']} ({100 * t['close_now'] / t['steps']:.1f} %) | "
              f"{t['grip0_sum'] / t['steps']:+.3f} | {t['close_in_chunk']} ({100 * t['close_in_chunk'] / t['steps']:.1f} %) |")
    if args.json:
        Path(args.json).write_text(json.dumps({"episodes": report, "totals": {str(k): v for k, v in totals.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
