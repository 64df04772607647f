"""Do the feature cache's frozen features depend on torch's thread count?

Encodes the first frames of one demo task's episodes with the cache's own functions
(`encode_images`: stride-32 tokens and pooled embeddings; `encode_map_tokens`: stride-16 tokens)
at each thread count given, and reports per camera and output the fraction of fp16 entries that
differ from the first count's, and the largest difference.  A training whose cache was built at
another thread count trains on these inputs (docs/training.md, "A binary gripper").

Usage: .venv/bin/python bench/cache_threads.py [--demos data/demos/pick_cube_left_of_bowl_onto_plate]
           [--frames 150] [--threads 1,2] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def thread_counts(ap: argparse.ArgumentParser, text: str, at_least: int = 1) -> list[int]:
    """`--threads` "1,2" → [1, 2]; a bad value exits through `ap.error` naming the flag."""
    try:
        counts = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        ap.error(f"--threads {text!r}: expected comma-separated integers, e.g. 1,2")
    if len(counts) < at_least or min(counts, default=0) < 1:
        ap.error(f"--threads {text!r}: needs at least {at_least} count(s), each >= 1")
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", default="data/demos/pick_cube_left_of_bowl_onto_plate",
                    help="a demo dir (`cloudedge demos` output; its first two episodes are read)")
    ap.add_argument("--frames", type=int, default=150, help="frames per camera to encode")
    ap.add_argument("--threads", default="1,2", help="comma-separated torch thread counts; the first is the reference")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    args = ap.parse_args(argv)
    counts = thread_counts(ap, args.threads, at_least=2)
    if args.frames < 1:
        ap.error("--frames must be >= 1")
    import numpy as np
    import torch

    from policy.efficientnet_lite import encode_images, encode_map_tokens, load_efficientnet_lite
    from sim.demos import load_demos

    demos = load_demos(args.demos, max_episodes_per_task=2)
    model = load_efficientnet_lite("lite0")
    rows: list[dict[str, Any]] = []
    with torch.inference_mode():
        for cam in ("agentview", "wrist"):
            images = np.asarray(getattr(demos, cam)[:args.frames])
            outs = {}
            for t in counts:
                torch.set_num_threads(t)
                tokens, pooled = encode_images(model, images)
                outs[t] = {"tokens32": tokens, "pooled": pooled, "tokens16": encode_map_tokens(model, images, 16)}
            ref = outs[counts[0]]
            for t in counts[1:]:
                for name, a in outs[t].items():
                    b = ref[name]
                    rows.append({"camera": cam, "output": name, "threads": t, "reference_threads": counts[0],
                                 "frames": len(images), "differing_fraction": float(np.mean(a != b)),
                                 "max_abs_diff": float(np.abs(a.astype(np.float32) - b.astype(np.float32)).max())})
    if args.json:
        print(json.dumps({"demos": args.demos, "rows": rows}, indent=1))
    else:
        for r in rows:
            print(f"{r['camera']:9s} {r['output']:8s} {r['threads']} vs {r['reference_threads']} threads: "
                  f"{r['differing_fraction']:.2e} of entries differ, max {r['max_abs_diff']:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
