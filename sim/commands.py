"""`cloudedge demos` and `cloudedge expert`: collect expert demonstrations, measure the expert.

Cheap to import: MuJoCo and the sim modules load inside the handlers.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from typing import Any

from common.cli_types import bounded, positive

logger = logging.getLogger(__name__)

SUITE_CHOICES = ("spatial", "object", "goal", "long", "pilot")  # == sim.tasks.SUITES (checked in tests)
PHASE_CHOICES = ("approach", "descend", "close", "reopen", "lift", "carry", "lower", "release", "retreat", "push",
                 "backoff")  # == sim.expert.EXPERT_PHASES (checked in tests)


def selected_tasks(args: argparse.Namespace) -> list[str]:
    """Task ids from --suite (repeatable, or 'all') and --task (repeatable)."""
    from sim.tasks import SUITES, get_task, suite_tasks

    ids: list[str] = []
    for suite in args.suite or []:
        for name in SUITES if suite == "all" else [suite]:
            ids += [t.task_id for t in suite_tasks(name)]
    for task_id in args.task or []:
        ids.append(get_task(task_id).task_id)
    if not ids:
        raise SystemExit("error: give --suite (one of: " + ", ".join(SUITES + ("all",)) + ") or --task")
    return list(dict.fromkeys(ids))


def int_range(text: str) -> tuple[int, int]:
    """'LO-HI' (or one number) as a pair of positive ints with LO <= HI."""
    lo, _, hi = text.partition("-")
    try:
        pair = (int(lo), int(hi or lo))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LO-HI, two positive integers such as 3-8") from None
    if not 1 <= pair[0] <= pair[1]:
        raise argparse.ArgumentTypeError(f"{text!r}: need 1 <= LO <= HI")
    return pair


def add_task_selection(p: argparse.ArgumentParser) -> None:
    p.add_argument("--suite", action="append", choices=SUITE_CHOICES + ("all",),
                   help="task suite (repeatable; 'all' = every suite)")
    p.add_argument("--task", action="append", metavar="SUITE/NAME",
                   help="a single task id such as pilot/bear_in_box_dynamic (repeatable)")
    p.add_argument("--workers", type=positive(int), default=min(2, os.cpu_count() or 1),
                   help="worker processes (default: 2, or 1 on a 1-core machine)")
    p.add_argument("--seed-start", type=bounded(int, 0), default=0, help="first seed (default 0)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")


def _run_demos(args: argparse.Namespace) -> int:
    from sim.collection import ActionNoise, DriftBursts, Perturbation, collect_demos
    from sim.errors import SimError
    from sim.expert import ExpertConfig

    if args.action_noise > 0 and args.drift_bursts > 0:
        print("error: --action-noise and --drift-bursts are two perturbations; give one of them", file=sys.stderr)
        return 2
    if args.burst_phases and not args.drift_bursts:
        print("error: --burst-phases needs --drift-bursts", file=sys.stderr)
        return 2
    noise: Perturbation | None = None
    try:
        if args.action_noise > 0:
            noise = ActionNoise(sigma=args.action_noise, rho=args.noise_rho)
        elif args.drift_bursts > 0:
            lo, hi = args.burst_steps
            noise = DriftBursts(rate=args.drift_bursts, steps_min=lo, steps_max=hi, speed=args.burst_speed,
                                phases=tuple(x.strip() for x in args.burst_phases.split(",") if x.strip()))
    except ValueError as exc:  # a perturbation setting the parser cannot check alone, named in the message
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        task_ids = selected_tasks(args)
        report = collect_demos(task_ids, args.episodes, args.out, workers=args.workers,
                               seed_start=args.seed_start, jpeg_quality=args.jpeg_quality,
                               progress=not args.no_progress, noise=noise, chunk_horizon=args.chunk_labels,
                               expert_config=ExpertConfig(close_xy_tol_m=args.close_xy_tol))
    except SimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return print_demo_report(report, args.episodes, args.workers, args.json)


def print_demo_report(report: dict[str, Any], episodes: int, workers: int, as_json: bool) -> int:
    """Print a collect_demos report (a table, or JSON); exit code 1 when a task is short."""
    if as_json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{'task':58s} {'kept':>5s} {'new':>5s} {'failed':>6s}")
        for row in report["tasks"]:
            print(f"{row['task_id']:58s} {row['kept']:5d} {row['kept'] - row['already_present']:5d} "
                  f"{len(row['failed_seeds']):6d}")
        perturbed = report.get("perturbed_steps_written", 0)
        share = f", {perturbed} of {report['steps_written']} steps written perturbed" if perturbed else ""
        print(f"{report['episodes_run']} episodes run in {report['wall_s']:.1f} s "
              f"({report['episodes_per_min']:.1f} episodes/min, {workers} workers{share}); "
              f"demos in {report['out_dir']}")
    short = [r["task_id"] for r in report["tasks"] if r["kept"] < episodes]
    if short:
        print(f"warning: fewer than {episodes} successful episodes for: {', '.join(short)}", file=sys.stderr)
        return 1
    return 0


def _run_expert(args: argparse.Namespace) -> int:
    from sim.collection import evaluate_expert
    from sim.errors import SimError
    from sim.expert import ExpertConfig

    try:
        task_ids = selected_tasks(args)
        report = evaluate_expert(task_ids, args.episodes, seed_start=args.seed_start,
                                 workers=args.workers, progress=not args.no_progress,
                                 expert_config=ExpertConfig(close_xy_tol_m=args.close_xy_tol))
    except SimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report["min_success"] = args.min_success
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"| task | success | episodes | mean steps |\n|---|---:|---:|---:|")
        for row in report["tasks"]:
            steps = f"{row['mean_steps_success']:.0f}" if row["mean_steps_success"] is not None else "-"
            print(f"| {row['task_id']} | {100 * row['success_rate']:.0f}% | {row['episodes']} | {steps} |")
        print(f"({report['wall_s']:.1f} s, {args.workers} workers)")
    below = [r["task_id"] for r in report["tasks"] if r["success_rate"] < args.min_success]
    if below:
        print(f"below {args.min_success:.0%}: {', '.join(below)}", file=sys.stderr)
        return 1
    return 0


def add_close_xy_tol(p: argparse.ArgumentParser) -> None:
    """The expert's `--close-xy-tol` option (ExpertConfig.close_xy_tol_m)."""
    p.add_argument("--close-xy-tol", type=bounded(float, 0, 0.03), default=0.0, metavar="M",
                   help="the expert also closes the gripper once the hand is at or below grasp height "
                        "within this xy distance (metres, 0..0.03) of the grasp point, a rule a "
                        "policy can learn (default 0 = only within 5 mm in 3-D)")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demos", help="collect scripted-expert demonstrations as MCAP files",
        description=("Run the scripted expert on every task of the chosen suites (rendering both "
                     "128x128 cameras) and write each successful episode to "
                     "OUT/<task name>/seed_<seed>.mcap (JPEG images, proprio, actions, instruction, "
                     "task id, seed). Failed expert episodes are not kept; the next seed replaces "
                     "them. Episodes already in OUT count toward --episodes; failed seeds are noted in "
                     "OUT/.failed_seeds.jsonl and a later run with the same settings skips them."))
    add_task_selection(p)
    p.add_argument("--episodes", type=positive(int), required=True, help="successful episodes per task")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--jpeg-quality", type=int, default=90, choices=range(1, 101), metavar="1..100",
                   help="JPEG quality (default 90)")
    p.add_argument("--action-noise", type=bounded(float, 0, 1), default=0.0, metavar="SIGMA",
                   help="DART: add AR(1) Gaussian noise of this std (normalised units, 0..1; 1 = 15 mm "
                        "per step) to the executed translation; the recorded actions stay the expert's "
                        "clean labels (default 0 = clean demos)")
    p.add_argument("--noise-rho", type=bounded(float, 0, 1, hi_open=True), default=0.5, metavar="RHO",
                   help="step-to-step correlation of that noise, 0..<1 (default 0.5)")
    p.add_argument("--drift-bursts", type=bounded(float, 0, 1), default=0.0, metavar="RATE",
                   help="DART with excursions: per-step probability (0..1) of a burst in which the "
                        "executed dx, dy are a constant random direction instead of the expert's "
                        "(default 0 = none); pair it with --chunk-labels")
    p.add_argument("--burst-steps", type=int_range, default=(3, 8), metavar="LO-HI",
                   help="length of a burst in control steps, drawn uniformly (default 3-8)")
    p.add_argument("--burst-speed", type=bounded(float, 0, 1, lo_open=True), default=0.4, metavar="SPEED",
                   help="normalised speed of a burst, 0..1 (1 = 15 mm per step; default 0.4)")
    p.add_argument("--burst-phases", default="", metavar="P1,P2",
                   help="expert phases in which bursts run, comma-separated, e.g. approach,descend (the "
                        "way to a grasp); valid: " + ", ".join(PHASE_CHOICES) + " (default: all)")
    p.add_argument("--chunk-labels", type=bounded(int, 0, 64), default=0, metavar="H",
                   help="also record, per step, the H actions the clean expert takes from that state "
                        "(a noise-free look-ahead from a copy of the simulation), the chunk labels "
                        "training uses for perturbed demos (0..64; default 0 = none; the policies' "
                        "chunk is 8)")
    add_close_xy_tol(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=_run_demos)

    p = subparsers.add_parser(
        "expert", help="measure the scripted expert's success rate per task (no rendering)",
        description=("Run the scripted expert for --episodes seeded episodes per task with "
                     "rendering off and report the success rate per task. Exit code 1 when a "
                     "task falls below --min-success."))
    add_task_selection(p)
    p.add_argument("--episodes", type=positive(int), default=50, help="episodes per task (default 50)")
    p.add_argument("--min-success", type=float, default=0.95,
                   help="success rate every task must reach for exit code 0 (default 0.95)")
    add_close_xy_tol(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=_run_expert)
