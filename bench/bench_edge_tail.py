"""What fine-tuning the edge-encoder tail costs per training step (docs/training.md, "A fine-tuned
edge-encoder tail"): the forward + backward of `policy.edge_tail.EdgeTail` on one stage-2 batch of
stride-16 maps (batch × 2 cameras, random inputs: the cost does not depend on the values), for each
number of trainable blocks, at one torch thread; the median of `--reps` repetitions after a warm-up.

Usage: .venv/bin/python bench/bench_edge_tail.py [--batch 64] [--reps 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=64, help="stage-2 samples per batch (default 64)")
    ap.add_argument("--reps", type=int, default=3, help="timed repetitions per setting (default 3)")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    if args.batch < 1 or args.reps < 1:
        ap.error("--batch and --reps must be >= 1")

    import torch

    from common.machine import machine_info
    from policy.edge_tail import EdgeTail

    torch.set_num_threads(1)
    torch.manual_seed(0)
    rows = []
    for trainable in range(1, 6):
        tail = EdgeTail("lite0", n_cameras=2, image_size_px=128, trainable_blocks=trainable)
        z16 = torch.randn(args.batch, tail.in_features)

        def step() -> None:
            tail.zero_grad(set_to_none=True)
            tail(z16).square().mean().backward()

        step()  # warm-up
        times = []
        for _ in range(args.reps):
            t0 = time.perf_counter()
            step()
            times.append(time.perf_counter() - t0)
        with torch.no_grad():
            t0 = time.perf_counter()
            tail(z16)
            fwd = time.perf_counter() - t0
        rows.append({"trainable_blocks": trainable, "forward_backward_s": statistics.median(times),
                     "forward_only_s": fwd,
                     "trainable_params": sum(p.numel() for p in tail.parameters() if p.requires_grad)})
    result = {"machine": machine_info(), "batch": args.batch, "cameras": 2, "threads": 1, "rows": rows}
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for r in rows:
            print(f"{r['trainable_blocks']} trainable blocks: forward+backward {r['forward_backward_s']:.2f} s "
                  f"(forward alone {r['forward_only_s']:.2f} s), {r['trainable_params']} trainable weights")
    return 0


if __name__ == "__main__":
    sys.exit(main())
