"""`cloudedge bench faults` and `cloudedge bench soak`: the long reliability runs (issue 7).

Both run the real processes (router, netem proxy, cloud, recorder, synthetic robots; see
`cloudedge.reliability`) and print one JSON object (`--json PATH` also writes it to a file).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

from common.cli_types import positive

logger = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    from cloudedge.reliability import SCENARIOS

    p = subparsers.add_parser("bench", help="reliability benchmarks: fault injection and soak",
                              description="Long reliability runs of the real processes; JSON output.")
    sub = p.add_subparsers(dest="bench", metavar="<bench>", required=True)

    f = sub.add_parser(
        "faults", help="inject every fault into a running system and measure the edge's response",
        description="Router, netem proxy, cloud, recorder and one synthetic robot as processes; the faults "
                    f"run one after another ({', '.join(SCENARIOS)}). Per fault: fallback engage time (bound: "
                    "TTL + one period), release time, loop period error, stale ticks acted on; plus exit codes "
                    "and MCAP validity/recovery.")
    f.add_argument("--scenarios", default=",".join(SCENARIOS),
                   help=f"comma-separated subset, in order (default: all: {','.join(SCENARIOS)})")
    f.add_argument("--freeze-s", type=positive(float), default=5.0, help="cloud SIGSTOP length (default 5)")
    f.add_argument("--partition-short-s", type=positive(float), default=2.0,
                   help="short partition (default 2)")
    f.add_argument("--partition-long-s", type=positive(float), default=30.0,
                   help="long partition (default 30)")
    f.add_argument("--loss-burst-s", type=positive(float), default=1.0,
                   help="100%% loss on the feature direction (default 1)")
    f.add_argument("--down-s", type=positive(float), default=1.0,
                   help="how long a killed process stays down before its restart (default 1)")
    f.add_argument("--settle-s", type=positive(float), default=3.0,
                   help="nominal time between faults (default 3)")
    _common(f)
    f.set_defaults(handler=_faults)

    s = sub.add_parser(
        "soak", help="N synthetic robots against one cloud through the proxy for a long time",
        description="Memory growth of every process (RSS from /proc, after warm-up), loop-period percentiles, "
                    "drops (frames sent/received/superseded, features published/received, netem drops), each "
                    "hop's lost samples attributed to a counted cause (drops.attribution; what no counter covers "
                    "is 'unexplained') and feature-age percentiles. Robots run consecutive episodes of --steps steps.")
    s.add_argument("--robots", type=positive(int), default=8, help="simulated robots (default 8)")
    s.add_argument("--minutes", type=positive(float), default=10.0, help="duration (default 10)")
    s.add_argument("--warmup-s", type=positive(float), default=60.0,
                   help="memory growth is measured from here (default 60)")
    s.add_argument("--sample-s", type=positive(float), default=5.0, help="RSS sampling period (default 5)")
    _common(s, default_steps=600)
    s.set_defaults(handler=_soak)


def _common(p: argparse.ArgumentParser, default_steps: int = 0) -> None:
    from common.os_scheduling import rt_priority_arg

    p.add_argument("--checkpoint", default=None, metavar="DIR",
                   help="serve this trained checkpoint with `cloudedge cloud` (default: the synthetic backbone, "
                        "which measures the runtime, not the policy)")
    p.add_argument("--ttl-ms", type=positive(float), default=300.0, help="edge feature TTL (default 300)")
    if default_steps:
        p.add_argument("--steps", type=positive(int), default=default_steps,
                       help=f"steps per robot episode (default {default_steps} = 30 s)")
    p.add_argument("--out", default="runs/bench_reliability", help="logs and MCAP files go here")
    p.add_argument("--no-record", action="store_true", help="do not run the recorder")
    p.add_argument("--rt-priority", type=rt_priority_arg, default=0, metavar="0..99",
                   help="SCHED_FIFO priority of the robots' loops and the proxy where permitted (default 0 = off)")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the result JSON here")


def _feature_shape(checkpoint: str | None) -> tuple[int, int]:
    from cloudedge.reliability import SYNTHETIC_FEATURE_SHAPE

    if not checkpoint:
        return SYNTHETIC_FEATURE_SHAPE
    from policy.inference import load_cloud_backbone

    return tuple(load_cloud_backbone(checkpoint).feature_shape)  # type: ignore[return-value]


def _emit(result: dict, path: str | None) -> int:
    text = json.dumps(result, indent=2, default=str)
    print(text)
    if path:
        with open(path, "w") as f:
            f.write(text + "\n")
    return 0


def _faults(args: argparse.Namespace) -> int:
    from pathlib import Path

    from cloudedge.launch import LaunchError
    from cloudedge.reliability import SCENARIOS, Durations, SystemConfig, run_faults

    scenarios = [s for s in args.scenarios.split(",") if s]
    unknown = [s for s in scenarios if s not in SCENARIOS]
    if unknown or not scenarios:
        print(f"cloudedge bench faults: --scenarios {unknown or '(empty)'} not valid; valid: {', '.join(SCENARIOS)}",
              file=sys.stderr)
        return 2
    try:
        shape = _feature_shape(args.checkpoint)
    except Exception as exc:  # policy errors, missing files
        print(f"cloudedge bench faults: --checkpoint {args.checkpoint}: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) / time.strftime("faults-%Y%m%d-%H%M%S")
    cfg = SystemConfig(out_dir=out, steps=100_000, ttl_ms=args.ttl_ms, checkpoint=args.checkpoint,
                       rt_priority=args.rt_priority,
                       feature_shape=shape, record=not args.no_record)
    durations = Durations(freeze_s=args.freeze_s, partition_short_s=args.partition_short_s,
                          partition_long_s=args.partition_long_s, loss_burst_s=args.loss_burst_s,
                          down_s=args.down_s, settle_s=args.settle_s)
    from tqdm import tqdm

    bar = tqdm(total=len(scenarios), desc="faults", unit="fault", file=sys.stderr)

    seen: list[str] = []

    def step(name: str) -> None:
        if seen:
            bar.update(1)
        seen.append(name)
        bar.set_postfix_str(name)

    try:
        result = run_faults(cfg, scenarios, durations, progress=step)
    except LaunchError as exc:
        bar.close()
        print(f"cloudedge bench faults: {exc}", file=sys.stderr)
        return 1
    bar.update(1)
    bar.close()
    result["out_dir"] = str(out)
    return _emit(result, args.json)


def _soak(args: argparse.Namespace) -> int:
    from pathlib import Path

    from cloudedge.launch import LaunchError
    from cloudedge.reliability import SoakConfig, SystemConfig, run_soak

    try:
        shape = _feature_shape(args.checkpoint)
    except Exception as exc:
        print(f"cloudedge bench soak: --checkpoint {args.checkpoint}: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) / time.strftime("soak-%Y%m%d-%H%M%S")
    system = SystemConfig(out_dir=out, robots=args.robots, steps=args.steps, ttl_ms=args.ttl_ms,
                          rt_priority=args.rt_priority,
                          checkpoint=args.checkpoint, feature_shape=shape, record=not args.no_record)
    duration_s = args.minutes * 60.0
    from tqdm import tqdm

    bar = tqdm(total=100, desc="soak", unit="%", file=sys.stderr)

    def progress(fraction: float) -> None:
        bar.update(max(0, int(fraction * 100) - bar.n))

    try:
        result = run_soak(SoakConfig(system=system, duration_s=duration_s, sample_s=args.sample_s,
                                     warmup_s=min(args.warmup_s, duration_s / 2)), progress=progress)
    except LaunchError as exc:
        bar.close()
        print(f"cloudedge bench soak: {exc}", file=sys.stderr)
        return 1
    bar.close()
    result["out_dir"] = str(out)
    return _emit(result, args.json)
