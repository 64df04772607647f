"""`cloudedge record`, `replay`, `logs info|recover` and `router` (cheap to import: the heavy
modules load inside the handlers)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

from common.cli_types import positive
from common.shutdown import stop_event_on_signals, wait_for_stop

if TYPE_CHECKING:  # annotations only: this module stays cheap to import
    from common.security import AccessPolicy
    from common.session import SessionConfig

logger = logging.getLogger(__name__)


def _parse_meta(items: list[str]) -> dict[str, str]:
    meta: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--meta expects KEY=VALUE, got {item!r}")
        meta[key] = value
    return meta


def _print(obj: dict[str, Any], as_json: bool, text: str) -> None:
    print(json.dumps(obj, indent=2, sort_keys=True) if as_json else text)


# -- record -------------------------------------------------------------------------------------


def _check_output_path(option: str, path: str) -> str | None:
    """Why `path` cannot be written as a file, or None (checked before any work starts)."""
    import os

    directory = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        return f"{option} {path} is a directory; give a file path"
    if not os.path.isdir(directory):
        return f"{option} {path}: directory {directory} does not exist"
    if not os.access(directory, os.W_OK):
        return f"{option} {path}: directory {directory} is not writable"
    return None


def _record(args: argparse.Namespace) -> int:
    from common.errors import CommonError
    from common.recorder import Recorder, RecorderConfig, write_stats_json
    from common.session import session_config_from_args

    if args.stats_json is not None:
        problem = _check_output_path("--stats-json", args.stats_json)
        if problem:
            print(f"cloudedge record: {problem}", file=sys.stderr)
            return 2
    try:
        config = RecorderConfig(
            out_path=args.out, key_expr=args.keys, session=session_config_from_args(args),
            queue_size=args.queue_size, flush_interval_s=args.flush_interval_s, views=not args.no_views,
            metadata=_parse_meta(args.meta),
        )
        stop = stop_event_on_signals()
        recorder = Recorder(config)
    except (CommonError, OSError) as exc:
        print(f"cloudedge record: {exc}", file=sys.stderr)
        return 2
    deadline = None if args.duration_s is None else time.monotonic() + args.duration_s
    next_status = time.monotonic() + args.status_interval_s
    try:
        while True:
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            if stop.wait(max(0.0, min(next_status, deadline or next_status) - now)):
                break
            if time.monotonic() >= next_status:
                next_status += args.status_interval_s
                s = recorder.stats()
                print(f"record: {s.written} written, {s.dropped_queue_full} dropped, {s.undecodable} undecodable, "
                      f"{s.seq_gaps} seq gaps, {s.bytes_written / 1e6:.1f} MB", file=sys.stderr, flush=True)
    finally:
        stats = recorder.close()  # SIGINT/SIGTERM end the loop above, so this runs on them too
    code = 0
    if args.stats_json is not None:
        try:
            write_stats_json(args.stats_json, stats)
        except OSError as exc:
            print(f"cloudedge record: --stats-json: cannot write {args.stats_json}: {exc}", file=sys.stderr)
            code = 1
    _print(asdict(stats), args.json,
           f"recorded {stats.written} samples ({stats.bytes_written / 1e6:.2f} MB) in {stats.elapsed_s:.1f} s; "
           f"dropped {stats.dropped_queue_full}, undecodable {stats.undecodable}, seq gaps {stats.seq_gaps} -> {config.out_path}")
    return code


# -- replay -------------------------------------------------------------------------------------


def _replay(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from common.errors import CommonError
    from common.replay import ReplayConfig, Replayer
    from common.session import open_session, session_config_from_args, wait_for_matching

    try:
        config = ReplayConfig(
            path=args.file, rate=args.rate, start_s=args.start, end_s=args.end, include=tuple(args.topics),
            exclude=tuple(args.exclude), loop=args.loop, spin_ns=int(args.spin_us * 1000),
            realtime_priority=args.realtime_priority,
        )
        session_config = session_config_from_args(args)
    except CommonError as exc:
        print(f"cloudedge replay: {exc}", file=sys.stderr)
        return 2
    stop = stop_event_on_signals()
    with open_session(session_config) as session, Replayer(config, session) as replayer:
        if args.wait_subscribers_s > 0:
            for publisher in replayer.declare_publishers():
                if not wait_for_matching(publisher, args.wait_subscribers_s):
                    logger.warning("no subscriber for %s after %.1f s; replaying anyway", publisher.key_expr, args.wait_subscribers_s)
        watcher = threading.Thread(target=lambda: (stop.wait(), replayer.stop()), daemon=True)
        watcher.start()
        with tqdm(desc="replay", unit="msg", file=sys.stderr, disable=args.json or not sys.stderr.isatty()) as bar:
            try:
                stats = replayer.run(progress=bar.update)
            except CommonError as exc:  # e.g. a killed, unrecovered file: damaged tail
                print(f"cloudedge replay: {exc}", file=sys.stderr)
                return 1
    _print(asdict(stats), args.json,
           f"replayed {stats.published} samples in {stats.duration_s:.2f} s ({stats.passes} pass(es)); lateness "
           f"p50 {stats.lateness_p50_us:.0f} µs, p99 {stats.lateness_p99_us:.0f} µs, max {stats.lateness_max_us:.0f} µs")
    return 0


# -- logs -------------------------------------------------------------------------------------


def _logs_info(args: argparse.Namespace) -> int:
    import os

    from common.log_info import format_log_info, log_info, log_info_dict

    if not os.path.isfile(args.file):
        print(f"cloudedge logs info: no such file: {args.file}", file=sys.stderr)
        return 2
    info = log_info(args.file)
    _print(log_info_dict(info), args.json, format_log_info(info))
    return 1 if info.damaged else 0


def _logs_recover(args: argparse.Namespace) -> int:
    import os

    from common.errors import McapLogError
    from common.mcap_log import recover

    if not os.path.isfile(args.broken):
        print(f"cloudedge logs recover: no such file: {args.broken}", file=sys.stderr)
        return 2
    try:
        report = recover(args.broken, args.out)
    except (McapLogError, OSError) as exc:
        print(f"cloudedge logs recover: {exc}", file=sys.stderr)
        return 2
    _print(asdict(report), args.json,
           f"recovered {report.messages} messages on {report.channels} channels, {report.metadata} metadata records "
           f"-> {args.out}" + (f" (input damaged: {report.error})" if report.damaged else " (input was intact)"))
    return 0


# -- router -------------------------------------------------------------------------------------


ACCESS_POLICY_FIELDS: tuple[str, ...] = ("root", "robots", "infrastructure")


def load_access_policy(path: str) -> AccessPolicy:
    """The `common.security.AccessPolicy` in a JSON file (`cloudedge router --access-policy`):

        {"root": "cloudedge", "robots": ["robot0", "robot1"], "infrastructure": ["cloud0", "netem", "recorder"]}

    `root` (optional, default "cloudedge") is the key-space root; `robots` are robot ids, each the
    certificate CN of its edge; `infrastructure` are the CNs of cloud servers, proxies, recorders.
    Raises SessionConfigError naming the file, the field and what is valid."""
    from common.errors import CommonError, SessionConfigError
    from common.keys import KeySpace
    from common.security import AccessPolicy

    def bad(message: str) -> SessionConfigError:
        return SessionConfigError(f"--access-policy {path}: {message}")

    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except OSError as exc:
        raise bad(f"cannot read: {exc.strerror or exc}") from exc
    except ValueError as exc:  # json.JSONDecodeError, UnicodeDecodeError
        raise bad(f"not valid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise bad(f"must be a JSON object with fields {', '.join(ACCESS_POLICY_FIELDS)}, got {type(data).__name__}")
    unknown = sorted(set(data) - set(ACCESS_POLICY_FIELDS))
    if unknown:
        raise bad(f"unknown field(s) {', '.join(map(repr, unknown))}; valid fields: {', '.join(ACCESS_POLICY_FIELDS)}")
    root = data.get("root", "cloudedge")
    if not isinstance(root, str):
        raise bad(f"field 'root' must be a string (the key-space root, e.g. \"cloudedge\"), got {root!r}")
    try:
        keys = KeySpace(root)
    except CommonError as exc:
        raise bad(f"field 'root': {exc}") from exc
    names: dict[str, tuple[str, ...]] = {}
    for name in ("robots", "infrastructure"):
        value = data.get(name, [])
        if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
            raise bad(f"field {name!r} must be a list of strings (certificate common names), got {value!r}")
        if len(set(value)) != len(value):
            raise bad(f"field {name!r} lists a name twice: {value!r}")
        if value:
            try:  # each list on its own first, so the message names the field at fault
                AccessPolicy(keys=keys, **{name: tuple(value)})
            except CommonError as exc:
                raise bad(f"field {name!r}: {exc}") from exc
        names[name] = tuple(value)
    try:
        return AccessPolicy(keys=keys, robots=names["robots"], infrastructure=names["infrastructure"])
    except CommonError as exc:  # both lists empty, or a name in both
        raise bad(f"fields 'robots' and 'infrastructure': {exc}") from exc


def router_session_config(args: argparse.Namespace) -> SessionConfig:
    """The router's SessionConfig for `cloudedge router` arguments (TLS and access control
    validated together: a secured router listens only on tls/ endpoints, and an access policy
    needs mutual TLS, since identities are certificate common names)."""
    import dataclasses
    import os

    from common.errors import SessionConfigError
    from common.session import session_config_from_args

    listen = list(args.listen or ["tcp/127.0.0.1:7447"])
    tls_options = [name for name in ("tls_ca", "tls_cert", "tls_key") if getattr(args, name)]
    if args.tls_server_auth_only and not tls_options:
        raise SessionConfigError("--tls-server-auth-only needs --tls-ca, --tls-cert and --tls-key")
    for name in tls_options:
        if not os.path.isfile(getattr(args, name)):
            raise SessionConfigError(f"--{name.replace('_', '-')}: no such file: {getattr(args, name)}")
    tls_endpoints = [e for e in listen if e.startswith("tls/")]
    if tls_options:
        if not (args.tls_ca and args.tls_cert and args.tls_key):
            missing = [f"--{n.replace('_', '-')}" for n in ("tls_ca", "tls_cert", "tls_key") if not getattr(args, n)]
            raise SessionConfigError(f"a TLS router needs --tls-ca, --tls-cert and --tls-key; missing {', '.join(missing)}")
        plain = [e for e in listen if not e.startswith("tls/")]
        if plain:
            raise SessionConfigError(
                f"--listen {', '.join(plain)}: a TLS router listens only on tls/<host>:<port> endpoints "
                "(a plain listener next to a TLS one would accept unauthenticated clients)")
    elif tls_endpoints:
        raise SessionConfigError(f"--listen {', '.join(tls_endpoints)} needs --tls-ca, --tls-cert and --tls-key")
    policy = None
    if args.access_policy is not None:
        if not tls_options or args.tls_server_auth_only:
            raise SessionConfigError(
                "--access-policy needs mutual TLS (--tls-ca, --tls-cert, --tls-key, no --tls-server-auth-only): "
                "the policy's identities are client certificate common names")
        policy = load_access_policy(args.access_policy)
    config = session_config_from_args(argparse.Namespace(**{**vars(args), "listen": listen}))
    if policy is not None:
        config = dataclasses.replace(config, extra=config.extra + policy.extra())
    return config


def _router(args: argparse.Namespace) -> int:
    from common.errors import CommonError
    from common.session import open_session

    stop = stop_event_on_signals()
    try:
        config = router_session_config(args)
        session = open_session(config)
    except CommonError as exc:
        print(f"cloudedge router: {exc}", file=sys.stderr)
        return 2
    with session:
        security = "plain"
        if args.tls_cert:
            security = "TLS, server-auth only" if args.tls_server_auth_only else "mutual TLS"
        if args.access_policy:
            security += f", access policy {args.access_policy}"
        print(f"zenoh router listening on {', '.join(config.listen)} ({security})", file=sys.stderr, flush=True)
        # timed: an untimed stop.wait() here ignored SIGINT in 1 of 10 TLS starts, this in 0 of 20
        wait_for_stop(stop)
    return 0


def register(subparsers: Any) -> None:
    from common.session import add_session_arguments

    p = subparsers.add_parser(
        "record", help="record Zenoh samples to an MCAP file",
        description="Subscribe to a key expression and write every sample to MCAP (exact wire bytes plus "
                    "Foxglove-viewable images/JSON/arrays). Stops on SIGINT/SIGTERM or after --duration-s.",
    )
    p.add_argument("--out", required=True, help="MCAP file to write")
    p.add_argument("--keys", default="cloudedge/**", help="key expression to record (default: cloudedge/**)")
    p.add_argument("--duration-s", type=positive(float), default=None, help="stop after this many seconds")
    p.add_argument("--queue-size", type=int, default=65_536, help="samples buffered before dropping (default: 65536)")
    p.add_argument("--flush-interval-s", type=positive(float), default=1.0, help="MCAP flush period, s (default: 1)")
    p.add_argument("--no-views", action="store_true", help="write only the wire channels (no JSON/image/array views)")
    p.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE", help="run metadata to store (repeatable)")
    p.add_argument("--status-interval-s", type=positive(float), default=5.0, help="progress line period, s (default: 5)")
    p.add_argument("--json", action="store_true", help="print the final statistics as JSON")
    p.add_argument("--stats-json", default=None, metavar="PATH",
                   help="also write the final statistics as JSON to PATH, atomically (temp file + rename), "
                        "on --duration-s and on SIGINT/SIGTERM")
    add_session_arguments(p)
    p.set_defaults(handler=_record)

    p = subparsers.add_parser(
        "replay", help="re-publish a recorded MCAP file onto Zenoh",
        description="Publish the recorded wire samples with their original relative timing (payload bytes, "
                    "stamps and seq unchanged).",
    )
    p.add_argument("file", help="MCAP file written by `cloudedge record`")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor, 0 = as fast as possible (default: 1)")
    p.add_argument("--start", type=float, default=0.0, help="start offset from the first sample, s")
    p.add_argument("--end", type=float, default=None, help="end offset from the first sample, s")
    p.add_argument("--topics", action="append", default=[], metavar="KEYEXPR", help="only keys matching (repeatable)")
    p.add_argument("--exclude", action="append", default=[], metavar="KEYEXPR", help="skip keys matching (repeatable)")
    p.add_argument("--loop", action="store_true", help="start over at the end until interrupted")
    p.add_argument("--spin-us", type=float, default=0.0,
                   help="busy-wait this long before each due time, µs (default: 0 = sleep only, best p99 "
                        "on a busy machine; 200 lowers p50 on an idle one)")
    p.add_argument("--realtime-priority", type=int, default=0, metavar="1-99",
                   help="SCHED_FIFO priority for the publishing thread (Linux, needs CAP_SYS_NICE; default 0 = off)")
    p.add_argument("--wait-subscribers-s", type=float, default=0.0,
                   help="wait up to this long for a subscriber on every key before starting (default: 0)")
    p.add_argument("--json", action="store_true", help="print the statistics as JSON")
    add_session_arguments(p)
    p.set_defaults(handler=_replay)

    p = subparsers.add_parser("logs", help="inspect or repair MCAP logs", description="Inspect or repair MCAP logs.")
    logs = p.add_subparsers(dest="logs_command", metavar="<logs command>", required=True)
    q = logs.add_parser("info", help="duration, topics, counts, rates, feature age",
                        description="Summarise an MCAP log (works on damaged files up to the damage; exit 1 then).")
    q.add_argument("file", help="MCAP file")
    q.add_argument("--json", action="store_true", help="machine-readable output")
    q.set_defaults(handler=_logs_info)
    q = logs.add_parser("recover", help="salvage a killed/truncated MCAP file",
                        description="Copy every complete record of a damaged MCAP file into a new, valid one.")
    q.add_argument("broken", help="damaged MCAP file")
    q.add_argument("out", help="output MCAP file")
    q.add_argument("--json", action="store_true", help="machine-readable output")
    q.set_defaults(handler=_logs_recover)

    p = subparsers.add_parser(
        "router", help="run a local zenoh router (optionally TLS / mutual TLS with an access policy)",
        description="A zenoh session in router mode (stand-in for zenohd). With --tls-* it listens on "
                    "tls/<host>:<port> endpoints; with --access-policy it enforces per-robot access control "
                    "on the clients' certificate common names. See docs/deployment.md.",
    )
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447; tls/<host>:<port> with --tls-*)")
    p.add_argument("--lease-ms", type=int, default=10_000, help="transport lease, ms (default: 10000)")
    tls = p.add_argument_group("TLS (same options as every other process; see common/security.py)")
    tls.add_argument("--tls-ca", default=None, metavar="PEM", help="CA certificate that signed the clients' certificates")
    tls.add_argument("--tls-cert", default=None, metavar="PEM", help="the router's certificate (SAN = its host name)")
    tls.add_argument("--tls-key", default=None, metavar="PEM", help="private key of --tls-cert")
    tls.add_argument("--tls-server-auth-only", action="store_true",
                     help="accept clients without a certificate (default: mutual TLS, clients must present one "
                          "signed by --tls-ca)")
    p.add_argument("--access-policy", default=None, metavar="JSON",
                   help='per-robot access control, a JSON file {"root": "cloudedge", "robots": [...], '
                        '"infrastructure": [...]} (needs mutual TLS; see docs/deployment.md)')
    # what session_config_from_args reads besides the options above: a router dials nobody
    p.set_defaults(handler=_router, mode="router", connect=[], scouting=False)
