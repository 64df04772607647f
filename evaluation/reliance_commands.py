"""`cloudedge eval reliance`: how much a vision head's chunk reads the cloud's h and the current image z_t."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register_reliance(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reliance", help="what a vision head reads: S_h (cloud feature) and S_z (current image)",
                       description="On every state of each task's held-out demo, the mean change of the head's "
                                   "normalised chunk when h_{t-d} (S_h) or z_t (S_z) is swapped for another state's "
                                   "of the same task, at each delay d. Offline: 64 s for twelve heads on two "
                                   "suites, one thread. Writes reliance.json, reliance_table.md and reliance.png.")
    p.add_argument("--checkpoints", nargs="+", default=["checkpoints/cloudedge"],
                   help="vision-head checkpoint dirs with edge vision (default: the shipped head)")
    p.add_argument("--labels", default=None, help="comma-separated row labels, one per checkpoint (default: the "
                   "training preset's name, with the dir where two share one)")
    p.add_argument("--suites", default="spatial,goal", help="comma-separated task suites (default spatial,goal)")
    p.add_argument("--delays", default="0,20,40", help="comma-separated delays d in steps (default 0,20,40)")
    p.add_argument("--demos", default="data/demos", help="demo root holding <suite>/ dirs")
    p.add_argument("--cache-dir", default=None, help="policy feature cache root")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--out", default="runs/eval/reliance", help="output dir")
    p.add_argument("--update-doc", default=None, help="markdown file whose <!-- BEGIN/END reliance-table --> block "
                   "to rewrite (the PNG copied to its results/ dir)")
    p.add_argument("--json", action="store_true", help="print the result JSON")
    p.set_defaults(handler=_reliance)


def _reliance(args: argparse.Namespace) -> int:
    from evaluation.delay import parse_d_max
    from evaluation.errors import EvalConfigError, EvaluationError
    from policy.errors import PolicyError
    from sim.errors import SimError
    from sim.tasks import SUITES

    try:
        suites = [s for s in args.suites.split(",") if s]
        for s in suites:
            if s not in SUITES:
                raise EvalConfigError(f"--suites: unknown suite {s!r}; choose from {', '.join(SUITES)}")
        if not suites:
            raise EvalConfigError(f"--suites {args.suites!r}: name at least one of {', '.join(SUITES)}")
        delays = parse_d_max(args.delays, "--delays")
        labels = None if args.labels is None else [x.strip() for x in args.labels.split(",")]
        if labels is not None and (len(labels) != len(args.checkpoints) or not all(labels)):
            raise EvalConfigError(f"--labels: {len(labels)} labels for {len(args.checkpoints)} --checkpoints; "
                                  "give one non-empty label per checkpoint")
        if args.threads < 1:
            raise EvalConfigError(f"--threads {args.threads} must be >= 1")
        import torch

        from evaluation.diagnose import load_suite_data
        from evaluation.reliance import load_vision_heads, reliance, write_reliance

        torch.set_num_threads(args.threads)
        ckpts = [Path(c) for c in args.checkpoints]
        models = load_vision_heads(ckpts)  # before the demos load: a wrong head fails in a second
        cache = Path(args.cache_dir) if args.cache_dir else None
        data = {s: load_suite_data(Path(args.demos), s, ckpts, cache) for s in suites}
        result = reliance(ckpts, data, delays, labels, models)
        files = write_reliance(result, Path(args.out))
        if args.update_doc:
            from evaluation.report import publish

            publish(Path(args.update_doc), {"reliance-table": (Path(args.out) / "reliance_table.md").read_text()},
                    [Path(args.out) / "reliance.png"], "reliance")
    except (EvaluationError, PolicyError, SimError, ValueError, OSError) as exc:
        print(f"cloudedge eval reliance: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        from evaluation.reliance import table_markdown

        print(table_markdown(result))
        print(f"wrote {', '.join(files)} to {args.out}")
    return 0
