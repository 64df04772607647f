"""CLI: `cloudedge netem` — run the delay proxy between the edge and cloud key spaces.

Cheap to import: zenoh and the proxy load inside the handler.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    from common.session import add_session_arguments  # light: no zenoh import at module level

    p = subparsers.add_parser(
        "netem",
        help="network-emulation proxy between edge and cloud (delay, jitter, loss, reorder, bandwidth)",
        description=(
            "Forward <root>/edge/<robot>/frames to <root>/cloud/<robot>/frames and "
            "<root>/cloud/<robot>/features to <root>/edge/<robot>/features, delaying, dropping "
            "and reordering each sample per the profile. Switch profile at runtime by putting a "
            "name or JSON spec on <root>/netem/<id>/admin/profile; get <root>/netem/<id>/stats for "
            "achieved-vs-requested figures. See docs/netem.md."
        ),
    )
    p.add_argument(
        "--profile",
        default=None,
        help="profile name (see --list-profiles; steps-dmax{N} for any N >= 1) or a JSON spec",
    )
    p.add_argument("--profile-file", default=None, help="read the profile JSON spec from this file")
    p.add_argument("--list-profiles", action="store_true", help="print the named profiles with their sources")
    p.add_argument("--seed", type=int, default=0, help="seed of every random decision (default 0)")
    p.add_argument("--root", default="cloudedge", help="key-space root (default cloudedge)")
    p.add_argument("--id", dest="proxy_id", default="netem", help="proxy id in the admin/stats keys (default netem)")
    p.add_argument("--robots", nargs="+", default=["*"], metavar="ROBOT",
                   help="robot ids to proxy (default: all, '*')")
    p.add_argument("--spin-us", type=float, default=200.0,
                   help="busy-wait this long before each due time for precision (default 200; 0 = never spin)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="run the proxy under SCHED_FIFO priority N (1-99; needs CAP_SYS_NICE): keeps release "
                        "error sub-millisecond when other processes load the CPU (default 0 = off)")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this many seconds (default: run until signalled)")
    p.add_argument("--stats-period-s", type=float, default=10.0,
                   help="log a summary and put stats on the stats key this often (default 10; 0 = never)")
    p.add_argument("--decision-log", default=None, metavar="PATH",
                   help="write every decision (seq, due, released, dropped, reason) as JSON lines")
    # --json-stats is the old spelling, kept (same dest) for existing scripts
    p.add_argument("--stats-json", "--json-stats", dest="stats_json", default=None, metavar="PATH",
                   help="write the final stats as JSON to PATH (--json-stats: old name, still accepted)")
    p.add_argument("--json", action="store_true", help="machine output: profiles / final stats as JSON on stdout")
    add_session_arguments(p)
    p.set_defaults(handler=_netem)


def _fail(message: str) -> int:
    print(f"cloudedge netem: {message}", file=sys.stderr)
    return 2


def _list_profiles(as_json: bool) -> int:
    from netem.profiles import STEPS_PATTERN, listed_profiles

    profiles = listed_profiles()
    if as_json:
        print(json.dumps({"profiles": [p.to_dict() for p in profiles], "parametric": [STEPS_PATTERN]}, indent=2))
        return 0
    for profile in profiles:
        print(f"{profile.name}: {profile.summary}")
        print(f"    up:     {profile.up.describe()}")
        print(f"    down:   {profile.down.describe()}")
        print(f"    source: {profile.source}")
    print(f"{STEPS_PATTERN}: any N >= 1 (the two steps entries above are examples)")
    return 0


def _summary_line(stats: dict[str, Any]) -> str:
    current = stats["epochs"][-1]["directions"]
    parts = []
    for direction, s in current.items():
        achieved = s["achieved_delay_ms"]
        error = s["release_error_ms"]
        dropped = sum(s["dropped"].values())
        if achieved["p50"] is None:
            parts.append(f"{direction}: {s['received']} in, 0 out, {dropped} dropped")
            continue
        parts.append(
            f"{direction}: {s['received']} in, {s['released']} out, {dropped} dropped, delay p50 "
            f"{achieved['p50']:.2f} p99 {achieved['p99']:.2f} ms, release error p50 {error['p50']:.3f} "
            f"p99 {error['p99']:.3f} ms, KS {s['ks']['achieved']:.3f}"
        )
    return f"netem [{stats['profile']}] " + " | ".join(parts)


def _netem(args: argparse.Namespace) -> int:
    from netem.errors import ProfileSpecError
    from netem.profiles import profile_from_spec

    if args.list_profiles:
        return _list_profiles(args.json)
    if (args.profile is None) == (args.profile_file is None):
        return _fail("give exactly one of --profile NAME|JSON or --profile-file PATH (see --list-profiles)")
    try:
        if args.profile_file is not None:
            spec = Path(args.profile_file).read_text(encoding="utf-8")
        else:
            spec = args.profile
        profile = profile_from_spec(spec)
    except OSError as exc:
        return _fail(f"--profile-file: cannot read {args.profile_file}: {exc}")
    except ProfileSpecError as exc:
        return _fail(f"--profile: {exc}")
    if args.spin_us < 0:
        return _fail(f"--spin-us must be >= 0, got {args.spin_us}")
    if args.duration_s is not None and args.duration_s <= 0:
        return _fail(f"--duration-s must be > 0, got {args.duration_s}")
    if args.stats_period_s < 0:
        return _fail(f"--stats-period-s must be >= 0, got {args.stats_period_s}")
    if not 0 <= args.rt_priority <= 99:
        return _fail(f"--rt-priority must be in [0, 99] (0 = off), got {args.rt_priority}")

    from common.errors import CommonError
    from common.keys import KeySpace
    from common.session import session_config_from_args
    from netem.errors import ProxyConfigError
    from netem.proxy import check_proxy_id

    try:
        check_proxy_id(args.proxy_id)
    except ProxyConfigError as exc:
        return _fail(f"--id: {exc}")
    try:
        keys = KeySpace(root=args.root)
        for robot in args.robots:
            keys.frames("edge", robot)
        session_config = session_config_from_args(args)
    except CommonError as exc:
        return _fail(str(exc))
    return _serve(args, profile, keys, session_config)


def _serve(args: argparse.Namespace, profile: Any, keys: Any, session_config: Any) -> int:
    from common.session import open_session
    from netem.decision_log import DecisionLog
    from common.os_scheduling import enter_realtime
    from netem.proxy import NetemProxy, admin_profile_key, stats_key

    if args.rt_priority:
        # Before the session exists: zenoh's threads and the release thread inherit the policy.
        enter_realtime(args.rt_priority)

    from common.errors import SessionConfigError

    try:
        decision_log = DecisionLog(args.decision_log) if args.decision_log else None
    except OSError as exc:
        return _fail(f"--decision-log: cannot write {args.decision_log}: {exc}")
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        logger.info("netem: signal %d, stopping", signum)
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            session = open_session(session_config)
        except SessionConfigError as exc:  # port in use, router unreachable, ...
            print(f"cloudedge netem: {exc}", file=sys.stderr)
            return 1
        with session:
            proxy = NetemProxy(
                session,
                profile,
                keys=keys,
                seed=args.seed,
                spin_ns=int(args.spin_us * 1000),
                proxy_id=args.proxy_id,
                robots=tuple(args.robots),
                decision_log=decision_log,
            )
            try:
                logger.info(
                    "netem proxy %r ready: profile %r, admin %s, stats %s",
                    args.proxy_id, profile.name, admin_profile_key(keys, args.proxy_id), stats_key(keys, args.proxy_id),
                )
                deadline = None if args.duration_s is None else time.monotonic() + args.duration_s
                while not stop.is_set():
                    timeout = args.stats_period_s or 0.5  # timed: see common.shutdown.wait_for_stop
                    if deadline is not None:
                        remaining = deadline - time.monotonic()
                        if remaining <= 0:
                            break
                        timeout = min(timeout, remaining)
                    if stop.wait(timeout):
                        break
                    if args.stats_period_s and (deadline is None or time.monotonic() < deadline):
                        proxy.publish_stats()
                        logger.info(_summary_line(proxy.stats()))
            finally:
                proxy.close()
            stats = proxy.stats()
    finally:
        if decision_log is not None:
            decision_log.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if args.stats_json:
        Path(args.stats_json).write_text(json.dumps(stats, indent=2), encoding="utf-8")
    if args.json:
        print(json.dumps(stats, indent=2))
    else:
        print(_summary_line(stats))
    return 0
