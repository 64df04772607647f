"""`cloudedge eval dagger`: demos in which a trained policy drives in bursts and the expert labels."""

from __future__ import annotations

import argparse
import sys

from common.cli_types import bounded, positive

DEFAULT_PHASES = "approach,descend"
DEFAULT_DESCEND_FROM_BELOW_M = 0.025


def register_dagger(sub: argparse._SubParsersAction) -> None:
    from sim.commands import PHASE_CHOICES, add_close_xy_tol, add_task_selection, int_range

    p = sub.add_parser(
        "dagger", help="collect on-policy recovery demos: a checkpoint drives in bursts, the expert labels",
        description=("Like `cloudedge demos`, but in bursts the executed translation and rotation come from a "
                     "trained checkpoint (synchronous CloudEdge: h from the current frame, chunk entry 0, "
                     "re-planned every step), so the demos visit the states that policy reaches; the gripper "
                     "and every recorded label stay the scripted expert's (DAgger, Ross et al. 2011; "
                     "evaluation/dagger.py). Writes OUT/<task name>/seed_<seed>.mcap; only episodes the "
                     "expert completes are kept, episodes already in OUT count toward --episodes, and seeds that failed "
                     "with the same settings (OUT/.failed_seeds.jsonl) are not run again."))
    add_task_selection(p)
    p.add_argument("--ckpt", required=True, metavar="DIR", help="the checkpoint that drives in the bursts")
    p.add_argument("--episodes", type=positive(int), required=True, help="successful episodes per task")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--rate", type=bounded(float, 0, 1, lo_open=True), default=0.1, metavar="RATE",
                   help="per-step probability (0..1] that a burst starts while none runs (default 0.1)")
    p.add_argument("--burst-steps", type=int_range, default=(10, 30), metavar="LO-HI",
                   help="length of a burst in control steps, drawn uniformly (default 10-30)")
    p.add_argument("--burst-phases", default=DEFAULT_PHASES, metavar="P1,P2",
                   help=f"expert phases in which the policy drives, comma-separated (default {DEFAULT_PHASES}); "
                        "valid: " + ", ".join(PHASE_CHOICES))
    p.add_argument("--descend-from-below", type=bounded(float, 0, 0.1), default=DEFAULT_DESCEND_FROM_BELOW_M,
                   metavar="M",
                   help="expert: on the way to a grasp with the EE already below the hover height and within "
                        f"M metres of the grasp point in xy, descend from there instead of rising first "
                        f"(0..0.1; default {DEFAULT_DESCEND_FROM_BELOW_M}; 0 = the clean demos' expert)")
    add_close_xy_tol(p)
    p.add_argument("--chunk-labels", type=bounded(int, 0, 64), default=8, metavar="H",
                   help="per step, the H actions the clean expert takes from that state (default 8, the "
                        "policies' chunk; 0 = none)")
    p.add_argument("--max-attempts", type=positive(int), default=None, metavar="N",
                   help="episodes run per task at most, kept or not (default 2 x --episodes + 5): a weak policy "
                        "driving often can leave the expert short of time")
    p.add_argument("--jpeg-quality", type=int, default=90, choices=range(1, 101), metavar="1..100",
                   help="JPEG quality (default 90)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=_dagger)


def _dagger(args: argparse.Namespace) -> int:
    from evaluation.dagger import PolicyBursts
    from evaluation.errors import EvaluationError
    from sim.collection import collect_demos
    from sim.commands import print_demo_report, selected_tasks
    from sim.errors import SimError
    from sim.expert import ExpertConfig

    phases = tuple(x.strip() for x in args.burst_phases.split(",") if x.strip())
    try:
        lo, hi = args.burst_steps
        bursts = PolicyBursts.for_checkpoint(args.ckpt, args.rate, steps_min=lo, steps_max=hi, phases=phases)
        task_ids = selected_tasks(args)
        report = collect_demos(task_ids, args.episodes, args.out, workers=args.workers,
                               seed_start=args.seed_start, jpeg_quality=args.jpeg_quality,
                               max_attempts_per_task=args.max_attempts, progress=not args.no_progress,
                               noise=bursts, chunk_horizon=args.chunk_labels,
                               expert_config=ExpertConfig(descend_from_below_m=args.descend_from_below,
                                                          close_xy_tol_m=args.close_xy_tol))
    except (EvaluationError, SimError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report["expert"] = {"descend_from_below_m": args.descend_from_below, "close_xy_tol_m": args.close_xy_tol}
    return print_demo_report(report, args.episodes, args.workers, args.json)
