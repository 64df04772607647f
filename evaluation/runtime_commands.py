"""`cloudedge eval runtime`: the real-robot table through the real distributed runtime."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register_runtime(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("runtime", help="bear-into-box static/dynamic at added RTT 0/400/1000 ms, real processes",
                       description="Runs router, netem proxy, cloud and edge as separate processes per "
                                   "(policy, RTT, variant) and records each trial in OUT/runtime.jsonl (resumable).")
    p.add_argument("--policies", default="cloudedge,single-path", help="edge policies, comma-separated")
    p.add_argument("--rtt-ms", default="0,400,1000", help="added RTTs in ms (profiles rtt0/rtt400/rtt1000)")
    p.add_argument("--variants", default="static,dynamic", help="pilot variants")
    p.add_argument("--trials", type=int, default=10, help="trials per cell (default 10, as the paper)")
    p.add_argument("--ttl-ms", type=int, default=3000, help="edge feature TTL before fallback (default 3000)")
    p.add_argument("--max-steps", type=int, default=None, help="cap on steps per episode")
    p.add_argument("--ckpt", action="append", default=[], metavar="POLICY=DIR", help="checkpoint for a policy")
    p.add_argument("--out", default="runs/eval/runtime", help="output dir")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar: a log line with the count, rate and ETA every 5 min instead")
    p.add_argument("--update-doc", default=None, help="markdown file whose <!-- BEGIN/END runtime-table --> block "
                   "to rewrite")
    p.add_argument("--json", action="store_true", help="print the result JSON")
    p.set_defaults(handler=_runtime)


def register_runtime_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("runtime-report", help="the runtime table from stored trials of one or more runtime dirs",
                       description="Rebuild the runtime table (static/dynamic success per policy and added RTT) from "
                                   "OUT/runtime.jsonl of one or more `cloudedge eval runtime` dirs, running nothing: "
                                   "a re-run policy's trials beside another dir's baseline trials, say. A trial two "
                                   "dirs hold is counted once; a policy run with two sets of weights is refused "
                                   "until --from names its dir.")
    p.add_argument("--results", nargs="+", required=True, help="runtime dir(s) holding runtime.jsonl")
    p.add_argument("--from", dest="take", action="append", default=[], metavar="POLICY=DIR",
                   help="read POLICY's trials from DIR only (DIR is read even if not among --results; repeatable)")
    p.add_argument("--out", default=None, help="write runtime_table.md here (default: nowhere)")
    p.add_argument("--update-doc", default=None, help="markdown file whose <!-- BEGIN/END runtime-table --> block "
                   "to rewrite")
    p.add_argument("--json", action="store_true", help="print the table and the trial counts as JSON")
    p.set_defaults(handler=_runtime_report)


def _runtime_report(args: argparse.Namespace) -> int:
    from evaluation.errors import EvaluationError
    from evaluation.report_inputs import RUNTIME, gather_records, parse_take
    from evaluation.runtime import runtime_table

    try:
        records = gather_records([Path(d) for d in args.results], parse_take(args.take), kind=RUNTIME)
        if not records:
            raise EvaluationError(f"--results {' '.join(args.results)}: no trials stored")
        table = runtime_table(records)
        if args.out:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            (Path(args.out) / "runtime_table.md").write_text(table + "\n")
        if args.update_doc:
            from evaluation.report import publish

            publish(Path(args.update_doc), {"runtime-table": table}, [], "runtime")
    except (EvaluationError, OSError) as exc:
        print(f"cloudedge eval runtime-report: {exc}", file=sys.stderr)
        return 2
    if args.json:
        counts: dict[str, int] = {}
        for r in records:
            counts[r["policy"]] = counts.get(r["policy"], 0) + 1
        print(json.dumps({"table": table, "trials": counts}, indent=1))
    else:
        print(table)
    return 0


def _runtime(args: argparse.Namespace) -> int:
    from evaluation.errors import EvalConfigError, EvaluationError
    from evaluation.runtime import RuntimeConfig, run_runtime

    try:
        try:
            rtts = tuple(int(x) for x in args.rtt_ms.split(","))
        except ValueError:
            raise EvalConfigError(f"--rtt-ms {args.rtt_ms!r}: expected comma-separated integers") from None
        ckpts = []
        for item in args.ckpt:
            if "=" not in item:
                raise EvalConfigError(f"--ckpt {item!r}: expected POLICY=DIR")
            ckpts.append(tuple(item.split("=", 1)))
        cfg = RuntimeConfig(policies=tuple(args.policies.split(",")), rtt_ms=rtts,
                            variants=tuple(args.variants.split(",")), trials=args.trials, ttl_ms=args.ttl_ms,
                            max_steps=args.max_steps, checkpoints=tuple(ckpts))
        out = Path(args.out)
        result = run_runtime(cfg, out, progress=not args.no_progress)
        (out / "runtime_table.md").write_text(result["table"] + "\n")
        if args.update_doc:
            from evaluation.report import publish

            publish(Path(args.update_doc), {"runtime-table": result["table"]}, [], "runtime")
    except (EvaluationError, OSError) as exc:
        print(f"cloudedge eval runtime: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(result["table"])
        print(f"{result['ran']} trials in {result['wall_s']} s → {out}")
    return 0
