"""CLI: `cloudedge eval sweep | report | compare | train-vlash | diagnose | reliance | runtime | dagger | drift`.  Cheap to import:
torch, mujoco and the evaluation modules load inside the handlers."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    ev = subparsers.add_parser("eval", help="closed-loop delay sweeps, diagnostics, runtime experiment, reports",
                               description="Reproduce the paper's evaluation (docs/results.md).")
    sub = ev.add_subparsers(dest="eval_command", metavar="<eval command>", required=True)
    _register_sweep(sub)
    _register_report(sub)
    _register_compare(sub)
    from evaluation.vlash_commands import register_train_vlash
    register_train_vlash(sub)
    from evaluation.diagnose_commands import register_diagnose
    register_diagnose(sub)
    from evaluation.reliance_commands import register_reliance
    register_reliance(sub)
    from evaluation.runtime_commands import register_runtime, register_runtime_report
    register_runtime(sub)
    register_runtime_report(sub)
    from evaluation.dagger_commands import register_dagger
    register_dagger(sub)
    from evaluation.drift_commands import register_drift
    register_drift(sub)


def _register_sweep(sub: argparse._SubParsersAction) -> None:
    from evaluation.methods import DEFAULT_ENSEMBLE_DECAY
    from evaluation.presets import PRESETS

    p = sub.add_parser(
        "sweep", help="closed-loop success under uniform observation delay (Table 1, Fig. 3-4, Table 2a)",
        description="At each query step the cloud feature comes from the frame k steps old, k ~ U{1..d_max} "
                    "(d_max=0: synchronous). Runs in-process simulations on worker processes; results go to "
                    "OUT/results.jsonl one episode at a time, and a re-run resumes (finished episodes are skipped; "
                    "Ctrl-C or SIGTERM stops within seconds, exit 130/143, keeping every finished episode). "
                    "Presets: " + "; ".join(f"{k}: {v.description}" for k, v in PRESETS.items()))
    p.add_argument("--preset", default="full", help=f"named preset {sorted(PRESETS)} (default full)")
    p.add_argument("--quick", action="store_true", help="shorthand for --preset quick")
    p.add_argument("--methods", default=None, help="comma-separated built-in methods (default: the preset's)")
    p.add_argument("--suites", default=None, help="comma-separated suites (default: the preset's)")
    p.add_argument("--d-max", default=None, help="comma-separated d_max in steps (default: the preset's)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per task per point (default: the preset's)")
    p.add_argument("--tasks-per-suite", type=int, default=0, help="use only the first N tasks of each suite (0 = all)")
    p.add_argument("--seeds", default=None, help="evaluation seeds of CloudEdge and the ablate_* methods, "
                   "comma-separated (default: the preset's; the baselines run seed 0)")
    p.add_argument("--ckpt-root", default="checkpoints", help="where checkpoints/<method> live (default checkpoints)")
    p.add_argument("--ckpt", action="append", default=[], metavar="METHOD=DIR",
                   help="checkpoint dir for one method (repeatable), e.g. vlash=runs/eval/vlash "
                        "(default: CKPT_ROOT/<method>)")
    p.add_argument("--skip-missing", action="store_true", help="drop methods whose checkpoint dir is missing")
    p.add_argument("--ensemble-decay", type=float, default=None, metavar="M",
                   help="the cloudedge_ensemble method's temporal-ensembling decay in [0, 1]: a chunk predicted "
                        f"`age` steps ago weighs M**age in the executed action (default {DEFAULT_ENSEMBLE_DECAY:g}; "
                        "docs/results.md)")
    p.add_argument("--max-steps", type=int, default=None, help="cap episode length (smoke runs)")
    p.add_argument("--drift", action="store_true",
                   help="also measure closed-loop drift: each vision-head record gets D_h, D_a and kappa of its "
                        "stale queries against the plan from the current frame's feature, on the policy's own "
                        "states (one more head pass per stale query, plus a backbone pass for a current frame not yet "
                        "encoded; outcomes unchanged; `cloudedge eval drift` "
                        "summarises; episodes already in OUT are not re-run)")
    p.add_argument("--workers", type=int, default=2, help="rollout processes (0 = in this process; default 2)")
    p.add_argument("--envs-per-worker", type=int, default=6, help="episodes stepped together per worker (default 6)")
    p.add_argument("--out", default=None, help="results dir (default runs/eval/<preset>)")
    p.add_argument("--no-report", action="store_true", help="do not write tables/plots after the sweep")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar: a log line with the count, rate and ETA every 5 min instead")
    p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    p.set_defaults(handler=_sweep)


def _register_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="tables and plots from a sweep's results.jsonl",
                       description="Regenerate summary.csv/json, table1.md, curves.md, ablation.md and the PNG "
                                   "figures from one or more results dirs; optionally rewrite the marked blocks of "
                                   "a markdown doc (docs/results.md) and copy the PNGs beside it.")
    p.add_argument("--results", nargs="+", required=True,
                   help="results dir(s) holding results.jsonl; an episode two of them hold is counted once, and "
                        "must have the same weights and outcome in both")
    p.add_argument("--from", dest="take", action="append", default=[], metavar="METHOD=DIR",
                   help="read METHOD's records from DIR only (DIR is read even if not among --results), e.g. "
                        "the baselines of one sweep with CloudEdge re-swept in another; needed where two dirs "
                        "ran a method with different weights (repeatable)")
    p.add_argument("--suites", default=None,
                   help="comma-separated suites to report (default: every suite in the results), e.g. Table 2a's "
                        "one suite out of a four-suite sweep")
    p.add_argument("--out", default=None, help="output dir (default: the first results dir)")
    p.add_argument("--ablation-d-max", type=int, default=10, help="d_max of Table 2a (default 10)")
    p.add_argument("--methods", default=None,
                   help="comma-separated methods to report (default: every method in the results), e.g. to "
                        "leave out one whose episodes are still running")
    p.add_argument("--update-doc", default=None,
                   help="markdown file whose <!-- BEGIN/END PREFIX-* --> blocks to rewrite: PREFIX-table1, "
                        "PREFIX-curves, PREFIX-grasp (records that keep grasps), PREFIX-ablation (ablate_* ran)")
    p.add_argument("--doc-prefix", default="sweep", help="block name prefix in --update-doc (default sweep)")
    p.add_argument("--no-doc-figures", action="store_true",
                   help="with --update-doc: rewrite the tables only, do not copy the PNGs beside the doc")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(handler=_report)


def _register_compare(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="paired comparison of heads (or groups of training seeds) on the same episodes",
                       description="Compare sweeps of different checkpoints run with the same suites, d_max, "
                                   "evaluation seeds and episodes, episode by episode: successes per head, "
                                   "mean ± std over a group's heads, and McNemar's test (z and exact p) against "
                                   "the first. A group NAME=DIR1,DIR2 is one recipe trained with several seeds; "
                                   "two groups of equal size are paired head by head (McNemar on the pooled "
                                   "episodes), and two groups of at least two heads each also get a "
                                   "permutation test between trainings, each head one unit. A head whose episodes "
                                   "were swept in several runs (one per d_max or evaluation seed, say) is "
                                   "DIR1+DIR2: merged, after checking they ran the same weights. Only the "
                                   "episodes every head finished count.")
    p.add_argument("results", nargs="+", metavar="HEAD|NAME=HEAD[,HEAD...]",
                   help="heads or groups, a HEAD being a results dir or DIR+DIR...; the first is the base")
    p.add_argument("--method", default=None,
                   help="the method to compare when a results dir holds several (default: the only one)")
    p.add_argument("--grasp", action="store_true",
                   help="also cross-tabulate the grasp outcome (evaluation/grasp.py) of each paired pick "
                        "episode: the base's category against this head's, so a new failure mode reads as "
                        "lost successes or relabelled failures (JSON: each paired row's 'grasp')")
    p.add_argument("--per-task", action="store_true",
                   help="also a table of each task's successes per head and paired test (the JSON always has them)")
    p.add_argument("--landing", action="store_true",
                   help="also, per task and head, where the first closes of the paired pick episodes land: "
                        "how many closed, how many within 2.5 cm of the target, the median distance and the "
                        "median target - hand offset; and how many lifted the target, let it go and did not "
                        "finish, released how far from the place site (evaluation/landing.py; JSON: each row's "
                        "'landing')")
    p.add_argument("--d-max", default=None,
                   help="comma-separated d_max values: compare only the episodes at these (default: every d_max "
                        "the heads share), e.g. --d-max 0 for the synchronous episodes' --landing")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    p.set_defaults(handler=_compare)


def _compare(args: argparse.Namespace) -> int:
    from evaluation.compare import (compare_groups, comparison_hosts, format_comparison, host_warning,
                                    load_group_records, parse_d_max_filter, parse_group)
    from evaluation.errors import EvaluationError

    try:
        groups = [parse_group(t) for t in args.results]
        d_max = parse_d_max_filter(args.d_max)
        records = load_group_records(groups, args.method, d_max)  # once, for all the tables below
        rows = compare_groups(groups, args.method, d_max, records)
        warning = host_warning(comparison_hosts(rows))
        transitions = []
        if args.grasp:
            from evaluation.grasp_pairs import grasp_transitions

            transitions = grasp_transitions(groups, args.method, d_max, records)
        landings = []
        if args.landing:
            from evaluation.landing import task_landings

            landings = task_landings(groups, args.method, d_max, records)
    except EvaluationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    if args.json:
        by_name = {t.name: t.to_dict() for t in transitions}
        out = []
        for r in rows:
            d = r.to_dict()
            if r.name in by_name and r is not rows[0]:
                d["grasp"] = by_name[r.name]
            if landings:
                d["landing"] = [x.to_dict() for x in landings if x.group == r.name]
            out.append(d)
        print(json.dumps(out, indent=2))
    else:
        print(format_comparison(rows, per_task=args.per_task))
        if transitions:
            from evaluation.grasp_pairs import format_grasp_transitions

            print()
            print(format_grasp_transitions(transitions))
        if landings:
            from evaluation.landing import format_task_landings

            print()
            print(format_task_landings(landings))
    return 0


def _csv(text: str | None, kind: type = str) -> list[Any] | None:
    if text is None:
        return None
    return [kind(x.strip()) for x in text.split(",") if x.strip()]


def _sweep(args: argparse.Namespace) -> int:
    import time

    from evaluation.delay import parse_d_max
    from evaluation.errors import EvaluationError
    from evaluation.methods import DEFAULT_ENSEMBLE_DECAY, resolve_methods
    from evaluation.presets import get_preset
    from evaluation.sweep import SweepConfig, run_sweep

    try:
        name = "quick" if args.quick else args.preset
        pre = get_preset(name)
        overrides = {}
        for item in args.ckpt:
            if "=" not in item:
                raise _cli_error(f"--ckpt {item!r}: expected METHOD=DIR")
            k, v = item.split("=", 1)
            overrides[k] = v
        try:
            seeds = tuple(_csv(args.seeds, int) or pre.cloudedge_seeds)
        except ValueError:
            raise _cli_error(f"--seeds {args.seeds!r}: expected comma-separated integers") from None
        names = _csv(args.methods) or list(pre.methods)
        if args.ensemble_decay is not None and "cloudedge_ensemble" not in names:
            raise _cli_error("--ensemble-decay sets the cloudedge_ensemble method's decay; add it to --methods")
        decay = DEFAULT_ENSEMBLE_DECAY if args.ensemble_decay is None else args.ensemble_decay
        methods = resolve_methods(names, args.ckpt_root, overrides, seeds, decay)
        d_max = parse_d_max(args.d_max) if args.d_max else pre.d_max
        missing = [m for m in methods if not (Path(m.checkpoint) / "config.json").is_file()]
        if missing and not args.skip_missing:
            hint = " (train it with `cloudedge eval train-vlash`)" if any(m.name == "vlash" for m in missing) else ""
            raise _cli_error("checkpoint missing for " + ", ".join(f"{m.name}: {m.checkpoint}" for m in missing)
                             + f"{hint}; pass --ckpt METHOD=DIR or --skip-missing")
        methods = [m for m in methods if m not in missing]
        cfg = SweepConfig(methods=tuple(methods), suites=tuple(_csv(args.suites) or pre.suites),
                          d_max=d_max,
                          episodes_per_task=args.episodes or pre.episodes_per_task,
                          tasks_per_suite=args.tasks_per_suite, max_steps=args.max_steps, workers=args.workers,
                          envs_per_worker=args.envs_per_worker, drift=args.drift)
        out = Path(args.out or f"runs/eval/{name}")
        t0 = time.monotonic()
        result = run_sweep(cfg, out, progress=not args.no_progress)
        result.update({"preset": name, "out": str(out), "skipped_methods": [m.name for m in missing]})
        if not args.no_report:
            from evaluation.report import write_report
            from evaluation.store import RESULTS_FILE, read_records

            rep = write_report(list(read_records(out / RESULTS_FILE)), out)
            result["files"] = rep["files"]
            result["curves"] = rep["summary"]["curves"]
        result["total_wall_s"] = round(time.monotonic() - t0, 1)
    except (EvaluationError, _CliError) as exc:
        print(f"cloudedge eval sweep: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(f"{result['ran']} episodes run ({result['skipped']} already stored), {result['steps']} steps in "
              f"{result['wall_s']} s ({result['steps_per_s']} steps/s) → {out}")
        if "files" in result:
            print((out / "curves.md").read_text())
    return 0


def _report(args: argparse.Namespace) -> int:
    from evaluation.errors import EvaluationError
    from evaluation.report import (ablation_markdown, curves_markdown, grasp_markdown, has_ablations, publish,
                                   table1_markdown, write_report)
    from evaluation.report_inputs import gather_records, parse_take
    from sim.tasks import SUITES

    try:
        suites = _csv(args.suites)
        if suites is not None:
            unknown = [s for s in suites if s not in SUITES]
            if unknown or not suites:
                raise _cli_error(f"--suites {args.suites!r}: {unknown or 'none given'} unknown; valid: {list(SUITES)}")
        methods = None if args.methods is None else (_csv(args.methods) or [])
        records = gather_records([Path(r) for r in args.results], parse_take(args.take), suites, methods=methods)
        if not records:
            raise _cli_error(f"no records to report (--results {' '.join(args.results)}"
                             f"{f' --suites {args.suites}' if suites is not None else ''}"
                             f"{f' --methods {args.methods}' if methods is not None else ''})")
        out = Path(args.out or args.results[0])
        rep = write_report(records, out, args.ablation_d_max)
        if args.update_doc:
            s = rep["summary"]
            pre = args.doc_prefix
            publish(Path(args.update_doc), {f"{pre}-table1": table1_markdown(s), f"{pre}-curves": curves_markdown(s),
                                            **({f"{pre}-ablation": ablation_markdown(s, args.ablation_d_max)}
                                               if has_ablations(s) else {}),
                                            **({f"{pre}-grasp": grasp_markdown(s)} if s["grasp"] else {})},
                    [] if args.no_doc_figures else [out / f for f in rep["files"] if f.endswith(".png")], pre)
    except (EvaluationError, _CliError, OSError) as exc:
        print(f"cloudedge eval report: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"files": rep["files"], "out": str(out), "summary": rep["summary"]}, indent=1))
    else:
        print(table1_markdown(rep["summary"]))
        print()
        print(curves_markdown(rep["summary"]))
        if rep["summary"]["grasp"]:
            print()
            print(grasp_markdown(rep["summary"]))
        print(f"wrote {', '.join(rep['files'])} to {out}")
    return 0


from evaluation.errors import EvalConfigError as _CliError  # noqa: E402  (cheap: no heavy imports)


def _cli_error(msg: str) -> _CliError:
    return _CliError(msg)
