"""`cloudedge eval diagnose`: D_h, D_a, κ, E_demo with 95% CIs, tables and figures."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register_diagnose(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("diagnose", help="mechanism diagnostics D_h, D_a, kappa, E_demo (paper §5, supplement)",
                       description="Feed the backbone o_{t-d} at fixed offsets d (proprio current) over N states of "
                                   "one held-out demo per task of a suite; 95%% CIs across task means; writes "
                                   "diagnose.json, diag_table.md and the supplement's figures.")
    p.add_argument("--suite", default="spatial", help="task suite (default spatial)")
    p.add_argument("--checkpoints", nargs="+", default=["checkpoints/single_path", "checkpoints/cloudedge"],
                   help="checkpoint dirs, baseline first, CloudEdge last (default: the shipped two)")
    p.add_argument("--demos", default="data/demos", help="demo root (holding <suite>/) or a suite dir")
    p.add_argument("--delays", default="0,1,3,5,8,10,15,20", help="offsets d in steps, must include 0")
    p.add_argument("--states-per-task", type=int, default=8, help="states per task (default 8)")
    p.add_argument("--out", default="runs/eval/diagnose", help="output dir")
    p.add_argument("--cache-dir", default=None, help="policy feature cache root")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--update-doc", default=None, help="markdown file whose <!-- BEGIN/END diagnose-table --> block "
                   "to rewrite (PNGs copied to its results/ dir)")
    p.add_argument("--json", action="store_true", help="print the result JSON")
    p.set_defaults(handler=_diagnose)


def _diagnose(args: argparse.Namespace) -> int:
    import torch

    from evaluation.delay import parse_d_max
    from evaluation.diagnose import diagnose, load_suite_data, table_markdown, write_diagnostics
    from evaluation.errors import EvalConfigError, EvaluationError
    from policy.errors import PolicyError
    from sim.errors import SimError

    torch.set_num_threads(args.threads)
    try:
        delays = parse_d_max(args.delays, "--delays")
        if 0 not in delays:
            raise EvalConfigError(f"--delays {args.delays!r} must include 0")
        if args.states_per_task < 1:
            raise EvalConfigError("--states-per-task must be >= 1")
        data = load_suite_data(Path(args.demos), args.suite, [Path(c) for c in args.checkpoints],
                               Path(args.cache_dir) if args.cache_dir else None)
        result = diagnose([Path(c) for c in args.checkpoints], data, args.states_per_task, delays)
        files = write_diagnostics(result, Path(args.out))
        if args.update_doc:
            from evaluation.report import publish

            publish(Path(args.update_doc), {"diagnose-table": (Path(args.out) / "diag_table.md").read_text()},
                    [Path(args.out) / f for f in files if f.endswith(".png")], "diagnose")
    except (EvaluationError, PolicyError, SimError, ValueError, OSError) as exc:
        print(f"cloudedge eval diagnose: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(table_markdown(result))
        print(f"wrote {', '.join(files)} to {args.out}")
    return 0
