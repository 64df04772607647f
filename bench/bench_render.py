"""Benchmark offscreen camera renders against llvmpipe's thread count (LP_NUM_THREADS).

Mesa's software rasteriser (llvmpipe) starts one render thread per CPU by default.  A 128² camera
image is small, and the sweep and demo workers render in one process per core beside torch, so
one render thread per process looked cheaper.  This bench times both cameras of one task over a
scripted random-action rollout in fresh child processes, with LP_NUM_THREADS set to each value
asked for, with 1 and with `--concurrent` processes rendering at the same time (what a 2-worker
sweep does), optionally beside `--load` processes of one-thread torch convolutions, settings
interleaved round by round so machine noise hits them alike.  Every child hashes the images it
drew: "same_pixels" says whether every setting drew the same pixels.  Measured (docs/sim.md,
"Rendering"): no gain from one thread, so nothing sets LP_NUM_THREADS.

Usage: .venv/bin/python bench/bench_render.py [--threads 1,2] [--concurrent 2] [--renders 200]
           [--rounds 3] [--load 0] [--json]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _child(renders: int, task_index: int) -> dict[str, Any]:
    """Render `renders` images (both cameras, alternating) along a seeded random rollout."""
    import numpy as np

    from evaluation.rollout import CameraEnv
    from sim.tasks import suite_tasks

    env = CameraEnv(suite_tasks("spatial")[task_index].task_id)
    frame, _ = env.reset(0)
    rng = np.random.default_rng(0)
    digest = hashlib.sha256()
    times: list[float] = []
    while len(times) < renders:
        frame, *_ = env.step(rng.uniform(-1, 1, 7).astype(np.float32))
        for cam in ("agentview", "wrist"):
            t0 = time.perf_counter()
            image = frame[cam]
            times.append(time.perf_counter() - t0)
            digest.update(image.tobytes())
    env.close()
    return {"ms": [1000 * t for t in times[:renders]], "sha256": digest.hexdigest(),
            "lp_num_threads": os.environ.get("LP_NUM_THREADS")}


def _load() -> None:
    """A CPU load like a policy process's: one torch thread of convolutions, until killed."""
    import torch

    torch.set_num_threads(1)
    conv = torch.nn.Conv2d(32, 32, 3, padding=1)
    x = torch.randn(4, 32, 64, 64)
    with torch.inference_mode():
        while True:
            conv(x)


def _spawn(threads: str, renders: int, n: int) -> list[dict[str, Any]]:
    """Start `n` children at once with LP_NUM_THREADS=`threads` ('' = unset)."""
    env = dict(os.environ)
    env.pop("LP_NUM_THREADS", None)
    if threads:
        env["LP_NUM_THREADS"] = threads
    procs = [subprocess.Popen([sys.executable, __file__, "--child", "--renders", str(renders)],
                              env=env, stdout=subprocess.PIPE, text=True) for _ in range(n)]
    out = []
    for p in procs:
        stdout, _ = p.communicate(timeout=600)
        if p.returncode != 0:
            raise SystemExit(f"bench child failed (rc {p.returncode}) with LP_NUM_THREADS={threads!r}")
        out.append(json.loads(stdout.strip().splitlines()[-1]))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", default=f"1,{os.cpu_count() or 1}",
                    help="comma-separated LP_NUM_THREADS values to time; 'default' = unset, Mesa's "
                         "own choice (default: 1 and this machine's CPU count)")
    ap.add_argument("--concurrent", type=int, default=2, help="processes rendering at once in the loaded case")
    ap.add_argument("--renders", type=int, default=200, help="renders per child")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds per setting")
    ap.add_argument("--load", type=int, default=0,
                    help="processes of one-thread torch convolutions running throughout (default 0), "
                         "the contention of a runtime whose cloud and edge share the cores")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--load-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    if args.child:
        print(json.dumps(_child(args.renders, 0)))
        return 0
    if args.load_child:
        _load()
    if args.concurrent < 1 or args.renders < 1 or args.rounds < 1 or args.load < 0:
        ap.error("--concurrent, --renders and --rounds must be >= 1, --load >= 0")
    settings = [s.strip() for s in args.threads.split(",") if s.strip()]
    from common.machine import machine_info

    res: dict[tuple[str, int], list[dict[str, Any]]] = {(s, n): [] for s in settings for n in (1, args.concurrent)}
    load = [subprocess.Popen([sys.executable, __file__, "--load-child"]) for _ in range(args.load)]
    try:
        for _ in range(args.rounds):
            for n in sorted({1, args.concurrent}):
                for s in settings:
                    res[(s, n)] += _spawn("" if s == "default" else s, args.renders, n)
    finally:
        for p in load:
            p.kill()
            p.wait()
    hashes = {c["sha256"] for runs in res.values() for c in runs}
    rows = []
    for (s, n), runs in res.items():
        ms = sorted(t for c in runs for t in c["ms"])
        rows.append({"lp_num_threads": s, "processes": n, "renders": len(ms),
                     "p50_ms": round(statistics.median(ms), 2), "p90_ms": round(ms[int(0.9 * (len(ms) - 1))], 2),
                     "mean_ms": round(statistics.fmean(ms), 2),
                     "child_env": sorted({str(c["lp_num_threads"]) for c in runs})})
    out = {"renders_per_child": args.renders, "rounds": args.rounds, "load_processes": args.load, "same_pixels": len(hashes) == 1,
           "machine": machine_info(), "rows": rows}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{'LP_NUM_THREADS':>14s} {'processes':>9s} {'p50 ms':>7s} {'p90 ms':>7s} {'mean ms':>8s}")
        for r in rows:
            print(f"{r['lp_num_threads']:>14s} {r['processes']:9d} {r['p50_ms']:7.2f} {r['p90_ms']:7.2f} {r['mean_ms']:8.2f}")
        print(f"same pixels in every setting: {out['same_pixels']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
