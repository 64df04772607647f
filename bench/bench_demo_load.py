"""Benchmark what a training pays to load its demos: wall time and peak memory, JPEG-kept vs decoded.

`sim.demos.load_demos` keeps camera images as JPEG bytes (`sim.jpeg_frames.JpegFrames`) and the
frozen-feature cache decodes only what it reads; `decode_images=True` decodes every image at load
(what it did before the seventh session).  Each mode runs in its own child process, doing what
`cloudedge train` does before its first step: `load_demos`, then `prepare_data` for the given
policy presets (a cache hit, if the cache is built).  Reported per mode: seconds for each part,
peak resident memory of the child (ru_maxrss), and whether the cache keys and the demo
fingerprint agree across modes.

Usage: .venv/bin/python bench/bench_demo_load.py [--demos data/demos] [--max-episodes-per-task 40]
           [--config single_path,cloudedge] [--modes jpeg,decoded] [--json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _child(demos: str, per_task: int, configs: list[str], decode: bool) -> dict[str, Any]:
    import hashlib
    import resource
    import time

    sys.path.insert(0, str(ROOT))
    from policy.config import preset
    from policy.training import prepare_data
    from sim.demos import load_demos

    cfgs = [preset(c) for c in configs]
    t0 = time.perf_counter()
    d = load_demos(demos, max_episodes_per_task=per_task or None, decode_images=decode)
    t1 = time.perf_counter()
    data = prepare_data(d, [c.model for c in cfgs], cfgs[0].holdout_every, progress=False, release_images=True)
    t2 = time.perf_counter()
    return {"frames": len(d), "load_s": round(t1 - t0, 1), "prepare_s": round(t2 - t1, 1),
            "peak_rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2),
            "fingerprint": data.fingerprint,  # the loaded cache entries, by content (pooled arrays are small)
            "cache": {k: hashlib.sha256(v.tobytes()).hexdigest()[:16] for k, v in sorted(data.cache.pooled.items())}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", default="data/demos", help="demo dir")
    ap.add_argument("--max-episodes-per-task", type=int, default=40, help="as `cloudedge train` (0 = all)")
    ap.add_argument("--config", default="single_path,cloudedge", help="policy presets whose cache is prepared")
    ap.add_argument("--modes", default="jpeg,decoded", help="jpeg (shipped), decoded (decode_images=True)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("--child", choices=["jpeg", "decoded"], help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    configs = [c.strip() for c in args.config.split(",") if c.strip()]
    if args.child:
        print(json.dumps(_child(args.demos, args.max_episodes_per_task, configs, args.child == "decoded")))
        return 0
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in ("jpeg", "decoded")]
    if bad or not modes:
        ap.error(f"--modes {args.modes!r}: valid modes are jpeg, decoded")
    out: dict[str, Any] = {"demos": args.demos, "max_episodes_per_task": args.max_episodes_per_task,
                           "config": configs, "modes": {}}
    for mode in modes:
        proc = subprocess.run([sys.executable, __file__, "--child", mode, "--demos", args.demos,
                               "--max-episodes-per-task", str(args.max_episodes_per_task), "--config", args.config],
                              capture_output=True, text=True, cwd=ROOT)
        if proc.returncode != 0:
            print(proc.stderr[-2000:], file=sys.stderr)
            return 1
        out["modes"][mode] = json.loads(proc.stdout.strip().splitlines()[-1])
    rows = list(out["modes"].values())
    out["same_cache_and_fingerprint"] = all((r["fingerprint"], r["cache"]) == (rows[0]["fingerprint"], rows[0]["cache"])
                                            for r in rows)
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{'mode':8s} {'frames':>7s} {'load s':>7s} {'prepare s':>10s} {'peak RSS GB':>12s}")
        for mode, r in out["modes"].items():
            print(f"{mode:8s} {r['frames']:7d} {r['load_s']:7.1f} {r['prepare_s']:10.1f} {r['peak_rss_gb']:12.2f}")
        print(f"same cache keys and fingerprint: {out['same_cache_and_fingerprint']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
