"""`cloudedge eval drift`: closed-loop D_h, D_a, κ from sweeps run with `--drift`."""

from __future__ import annotations

import argparse
import json
import sys


def register_drift(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("drift", help="closed-loop drift (D_h, D_a, kappa) from sweeps run with --drift",
                       description="Per head and d_max: the mean over episodes of D_h = 1 - cos(h_{t-k}, h_t), "
                                   "D_a = mean |a_stale - a_fresh| over the chunk (normalised action units) and "
                                   "kappa = D_a / D_h, each episode's over its stale queries, on the states the "
                                   "policy visited (the plan from the current frame's feature is computed beside "
                                   "the executed one, same z_t and proprio), with 95%% t-intervals across "
                                   "episodes; D_a split by outcome.")
    p.add_argument("heads", nargs="+", metavar="DIR|NAME=DIR[+DIR...]",
                   help="results dirs of `cloudedge eval sweep --drift` (several merged with +)")
    p.add_argument("--method", default=None, help="the method when a dir holds several (default: the only one)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.set_defaults(handler=_drift)


def _drift(args: argparse.Namespace) -> int:
    from evaluation.drift import format_rows, head_records, parse_head, summarise
    from evaluation.errors import EvaluationError

    rows = []
    try:
        for text in args.heads:
            name, dirs = parse_head(text)
            rows += summarise(name, head_records(dirs, args.method))
    except EvaluationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps([r.to_dict() for r in rows], indent=2) if args.json else format_rows(rows))
    return 0
