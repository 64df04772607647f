"""Benchmark the frozen EfficientNet-Lite trunk: stride-2 blocks padding before the expand conv
(the shipped order) against padding the expanded tensor (the plain order), interleaved iteration
by iteration so machine noise hits both alike.  Both give the same output bit for bit (checked
here and in tests/policy/test_policy_pretrained.py).

Usage: .venv/bin/python bench/bench_encoder.py [--variant lite0] [--batches 1,2,6,12] [--iters 80]
           [--threads 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variant", default="lite0", choices=["lite0", "lite1", "lite2"], help="encoder variant")
    ap.add_argument("--batches", default="1,2,6,12", help="comma-separated batch sizes of 128² images")
    ap.add_argument("--iters", type=int, default=80, help="timed iterations per order and batch size")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = ap.parse_args(argv)
    import torch

    from common.machine import machine_info
    from policy.efficientnet_lite import load_efficientnet_lite

    torch.set_num_threads(args.threads)
    model = load_efficientnet_lite(args.variant).to(memory_format=torch.channels_last)
    blocks = [b for b in model._blocks if b.pad_before_expand]

    def set_order(before: bool) -> None:
        for b in blocks:
            b.pad_before_expand = before

    rows = []
    rng = np.random.default_rng(0)
    for n in (int(v) for v in args.batches.split(",")):
        imgs = torch.from_numpy(rng.integers(0, 256, (n, 128, 128, 3), dtype=np.uint8))
        x = model.preprocess(imgs).contiguous(memory_format=torch.channels_last)
        times: dict[bool, list[float]] = {True: [], False: []}
        with torch.inference_mode():
            outs = {}
            for before in (True, False):
                set_order(before)
                outs[before] = model.trunk(x).clone()
            for _ in range(args.iters):
                for before in (True, False):
                    set_order(before)
                    t0 = time.perf_counter()
                    model.trunk(x)
                    times[before].append(time.perf_counter() - t0)
        set_order(True)
        fast, plain = (1000 * float(np.median(times[b])) for b in (True, False))
        rows.append({"batch": n, "pad_before_expand_ms": round(fast, 3), "pad_expanded_ms": round(plain, 3),
                     "speedup": round(plain / fast, 3), "identical": bool(torch.equal(outs[True], outs[False]))})
    out = {"machine": machine_info(), "variant": args.variant, "threads": args.threads, "iters": args.iters, "rows": rows}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{args.variant}, {args.threads} thread(s), median of {args.iters} interleaved passes")
        print(f"{'batch':>5s} {'pad before expand ms':>21s} {'pad expanded ms':>16s} {'speedup':>8s}  identical")
        for r in rows:
            print(f"{r['batch']:5d} {r['pad_before_expand_ms']:21.2f} {r['pad_expanded_ms']:16.2f} "
                  f"{r['speedup']:8.3f}  {r['identical']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
