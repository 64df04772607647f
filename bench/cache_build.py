"""How fast does the feature cache build at each torch thread count, and are its entries the same?

Builds the cache (`policy.feature_cache.build_cache`, one camera's stride-32 tokens and pooled
embeddings) of the first episodes of one demo task into a fresh temporary folder at each thread
count given, alternating the counts for `--rounds` rounds, and reports the wall time of each
build and whether every array equals the first count's build bit for bit.  With `--reference
DIR` (a cache folder, e.g. data/cache/policy/lite0_wrist) it also compares with the entries of
the same episodes there.  The cache encodes each episode at one torch thread and runs as many
episodes at once as the caller has threads (docs/training.md, "Frozen outputs").

Usage: .venv/bin/python bench/cache_build.py [--demos data/demos/pick_cube_left_of_bowl_onto_plate]
           [--episodes 12] [--camera wrist] [--threads 1,2] [--rounds 2]
           [--reference data/cache/policy/lite0_wrist] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from cache_threads import thread_counts  # noqa: E402  (this script's folder is on sys.path)


def same_entries(a: Path, b: Path) -> tuple[int, int]:
    """(equal, different) arrays over the entries of folder `a` that folder `b` holds too."""
    import numpy as np

    equal = different = 0
    for e in sorted(a.glob("*.npz")):
        if not (b / e.name).exists():
            continue
        with np.load(e) as x, np.load(b / e.name) as y:
            for k in ("tokens", "pooled"):
                if np.array_equal(x[k], y[k]):
                    equal += 1
                else:
                    different += 1
    return equal, different


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", default="data/demos/pick_cube_left_of_bowl_onto_plate",
                    help="a demo dir (`cloudedge demos` output)")
    ap.add_argument("--episodes", type=int, default=12, help="episodes of it to cache")
    ap.add_argument("--camera", default="wrist", choices=("agentview", "wrist"), help="camera to cache")
    ap.add_argument("--threads", default="1,2", help="comma-separated torch thread counts; the first is the reference")
    ap.add_argument("--rounds", type=int, default=2, help="builds per thread count, alternated")
    ap.add_argument("--reference", default=None, help="a cache folder to compare the entries with")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    args = ap.parse_args(argv)
    counts = thread_counts(ap, args.threads)
    if args.episodes < 1 or args.rounds < 1:
        ap.error("--episodes and --rounds must be >= 1")
    import torch

    from policy.feature_cache import build_cache
    from sim.demos import load_demos

    demos = load_demos(args.demos, max_episodes_per_task=args.episodes)
    folder = f"lite0_{args.camera}"
    rows: list[dict[str, Any]] = []
    before = torch.get_num_threads()
    with tempfile.TemporaryDirectory(prefix="cache_build_") as tmp:
        first: Path | None = None
        for r in range(args.rounds):
            for t in counts:
                root = Path(tmp) / f"r{r}_t{t}"
                torch.set_num_threads(t)
                t0 = time.perf_counter()
                build_cache(demos, ["lite0"], ["lite0"], cameras=(args.camera,), root=root, progress=False)
                wall = time.perf_counter() - t0
                torch.set_num_threads(before)
                row: dict[str, Any] = {"round": r, "threads": t, "episodes": args.episodes, "build_s": round(wall, 2)}
                first = first or root / folder
                row["equal_to_first"], row["different_from_first"] = same_entries(root / folder, first)
                if args.reference:
                    row["equal_to_reference"], row["different_from_reference"] = same_entries(
                        root / folder, Path(args.reference))
                rows.append(row)
    if args.json:
        print(json.dumps({"demos": args.demos, "camera": args.camera, "rows": rows}, indent=1))
    else:
        for row in rows:
            ref = (f", reference: {row['equal_to_reference']} equal / {row['different_from_reference']} different"
                   if args.reference else "")
            print(f"round {row['round']} threads {row['threads']}: {row['build_s']:.2f} s for {row['episodes']} "
                  f"episodes; vs first build {row['equal_to_first']} equal / {row['different_from_first']} "
                  f"different{ref}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
