"""`cloudedge cloud`: run the cloud server until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import json
import logging

logger = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    from common.os_scheduling import rt_priority_arg
    from cloud_server.config import POLICY_CHECKPOINTS
    from common.session import add_session_arguments

    p = subparsers.add_parser(
        "cloud", help="run the cloud server (backbone for every robot)",
        description="Subscribe to every robot's frames, batch them across robots, run the backbone and "
                    "publish each robot's planning features (--policy cloudedge) or action chunks "
                    "(--policy single-path). Runs until SIGINT/SIGTERM.")
    p.add_argument("--policy", default="cloudedge", choices=sorted(POLICY_CHECKPOINTS),
                   help="what to serve: cloudedge = features for the edge head; single-path = action chunks "
                        "(default: cloudedge)")
    p.add_argument("--checkpoint", default=None, metavar="DIR",
                   help="checkpoint directory (default: the shipped one for --policy)")
    p.add_argument("--server-id", default="cloud0", help="server id (liveliness key, telemetry)")
    p.add_argument("--direct", action="store_true",
                   help="talk to edges directly on the edge-side keys (no netem proxy in between)")
    p.add_argument("--root", default="cloudedge", help="key-space root (default: cloudedge)")
    p.add_argument("--max-batch", type=int, default=8, help="most robots per backbone batch (default 8)")
    p.add_argument("--max-wait-ms", type=float, default=2.0,
                   help="how long a frame waits for others to batch with (default 2.0)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    p.add_argument("--stats-json", default=None, metavar="PATH", help="write final stats as JSON here")
    p.add_argument("--rt-priority", type=rt_priority_arg, default=0, metavar="0..99",
                   help="run the whole process under SCHED_FIFO priority N where permitted (default 0 = off). "
                        "On a host shared with the edge keep it below the edge's priority")
    add_session_arguments(p)
    p.set_defaults(handler=_cloud)


def _cloud(args: argparse.Namespace) -> int:
    import dataclasses

    from cloud_server.batcher import BatchConfig
    from cloud_server.config import POLICY_CHECKPOINTS, CloudConfig
    from cloud_server.errors import CloudError
    from common.errors import CommonError
    from common.keys import KeySpace, Side
    from common.session import session_config_from_args
    from common.shutdown import stop_event_on_signals, wait_for_stop

    try:
        config = CloudConfig(
            server_id=args.server_id,
            checkpoint_dir=args.checkpoint or POLICY_CHECKPOINTS[args.policy],
            output="actions" if args.policy == "single-path" else "features",
            side=Side.EDGE if args.direct else Side.CLOUD,
            keys=KeySpace(args.root),
            session=session_config_from_args(args),
            batch=BatchConfig(max_batch=args.max_batch, max_wait_ms=args.max_wait_ms),
            torch_threads=args.threads,
        )
    except (CloudError, CommonError) as exc:
        logger.error("%s", exc)
        return 2
    stop = stop_event_on_signals()
    if args.rt_priority:
        from common.os_scheduling import enter_realtime

        enter_realtime(args.rt_priority)  # before torch and zenoh start their threads
    import torch

    from cloud_server.planner import load_planner
    from cloud_server.server import CloudServer

    from policy.errors import PolicyError

    torch.set_num_threads(config.torch_threads)
    try:
        planner = load_planner(config.checkpoint_dir, config.output)
    except (PolicyError, CloudError, OSError) as exc:
        logger.error("cannot load --checkpoint %s: %s", config.checkpoint_dir, exc)
        return 2
    with CloudServer(config, planner) as server:
        wait_for_stop(stop)
        stats = server.close()
    if args.stats_json:
        with open(args.stats_json, "w") as f:
            json.dump(dataclasses.asdict(stats), f, indent=2)
    return 0
