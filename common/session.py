"""Zenoh sessions from one small, validated configuration shared by every process.

    with open_session(SessionConfig(mode="peer", connect=("tcp/127.0.0.1:7447",))) as session:
        ...

`LocalRouter` is a Zenoh session in router mode (a stand-in for `zenohd`, which no PyPI
package ships) for single-machine runs and tests; `cloudedge router --listen ...` runs one.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from typing import Any

from common.errors import SessionConfigError

logger = logging.getLogger(__name__)

MODES: tuple[str, ...] = ("peer", "client", "router")
_ENDPOINT = re.compile(r"(tcp|udp|tls|quic|ws|unixsock-stream)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})(#.*)?")
_UNIX_ENDPOINT = re.compile(r"unixsock-stream/\S+")
MAX_DROP_WAIT_US = 1_000_000  # a DROP put that may wait a second is a BLOCK put in disguise


def _check_endpoints(name: str, endpoints: Any) -> tuple[str, ...]:
    if isinstance(endpoints, str) or not isinstance(endpoints, (tuple, list)):
        raise SessionConfigError(f"{name} must be a tuple of endpoints, got {endpoints!r}")
    for endpoint in endpoints:
        ok = isinstance(endpoint, str) and (_ENDPOINT.fullmatch(endpoint) or _UNIX_ENDPOINT.fullmatch(endpoint))
        if not ok or (_ENDPOINT.fullmatch(endpoint) and int(_ENDPOINT.fullmatch(endpoint).group(3)) > 65535):
            raise SessionConfigError(
                f"{name} endpoint {endpoint!r} is not valid; use <proto>/<host>:<port> with proto one of "
                "tcp, udp, tls, quic, ws (e.g. tcp/127.0.0.1:7447)"
            )
    return tuple(endpoints)


@dataclass(frozen=True)
class SessionConfig:
    """How a process joins the Zenoh network."""

    mode: str = "peer"  # "peer", "client" (needs a router in `connect`) or "router"
    listen: tuple[str, ...] = ()  # endpoints to accept connections on, e.g. ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()  # endpoints to dial, e.g. a router's
    scouting: bool = False  # multicast + gossip discovery; off = only the endpoints above
    lease_ms: int = 10_000  # a silent peer is dropped after this long (kill -9 is seen faster)
    timestamping: bool = True  # stamp every published sample with the session's HLC
    # zenoh transport/link/tx/queue/size/data (batches). zenoh's default of 2 made DROP
    # publishers lose 654 of 8000 samples of 20 Hz × 8-robot traffic on this machine; 16 lost
    # none (bench/bench_recorder.py --congestion drop [--tx-queue-batches 16])
    tx_queue_batches: int = 16
    # zenoh transport/link/tx/queue/congestion_control/drop/wait_before_drop (µs): how long a
    # CongestionControl.DROP put (and a router forwarding one) waits for room in a full transmit
    # queue before dropping; once a queue has dropped, zenoh drops further DROP samples at once
    # until it drains (a put loop to a SIGSTOPped peer ran 342 000 puts in 3 s), so a frozen
    # peer costs one wait, not one per sample. In 1-minute 8-robot soaks under load, 10 000 still
    # lost frames before the router (the recorder missed them too); 50 000 (one 20 Hz period)
    # lost none there (zenoh's default is 1000). The edge puts frames from a sender thread
    # (zenoh releases the GIL while it waits), so the wait never lands on its control loop
    # (docs/reliability.md, "Every lost sample counted and attributed").
    drop_wait_us: int = 50_000
    extra: tuple[tuple[str, str], ...] = field(default=())  # raw (json5 path, json5 value) overrides

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise SessionConfigError(f"mode {self.mode!r} is not valid; valid modes: {', '.join(MODES)}")
        object.__setattr__(self, "listen", _check_endpoints("listen", self.listen))
        object.__setattr__(self, "connect", _check_endpoints("connect", self.connect))
        if self.mode == "client" and not self.connect and not self.scouting:
            raise SessionConfigError("a client needs at least one connect endpoint (or scouting on)")
        if not isinstance(self.lease_ms, int) or isinstance(self.lease_ms, bool) or not 100 <= self.lease_ms <= 3_600_000:
            raise SessionConfigError(f"lease_ms must be an int in [100, 3600000], got {self.lease_ms!r}")
        if not isinstance(self.tx_queue_batches, int) or isinstance(self.tx_queue_batches, bool) \
                or not 1 <= self.tx_queue_batches <= 1024:
            raise SessionConfigError(f"tx_queue_batches must be an int in [1, 1024], got {self.tx_queue_batches!r}")
        if not isinstance(self.drop_wait_us, int) or isinstance(self.drop_wait_us, bool) \
                or not 0 <= self.drop_wait_us <= MAX_DROP_WAIT_US:
            raise SessionConfigError(f"drop_wait_us must be an int in [0, {MAX_DROP_WAIT_US}], got {self.drop_wait_us!r}")
        for item in self.extra:
            if not (isinstance(item, tuple) and len(item) == 2 and all(isinstance(x, str) for x in item)):
                raise SessionConfigError(f"extra entries must be (path, json5 value) string pairs, got {item!r}")

    def to_zenoh(self) -> Any:
        """The equivalent `zenoh.Config`."""
        import zenoh

        config = zenoh.Config()
        settings: list[tuple[str, Any]] = [
            ("mode", self.mode),
            ("listen/endpoints", list(self.listen)),
            ("connect/endpoints", list(self.connect)),
            ("scouting/multicast/enabled", self.scouting),
            ("scouting/gossip/enabled", self.scouting),
            ("transport/link/tx/lease", self.lease_ms),
            ("timestamping/enabled", self.timestamping),
            ("transport/link/tx/queue/size/data", self.tx_queue_batches),
            ("transport/link/tx/queue/congestion_control/drop/wait_before_drop", self.drop_wait_us),
        ]
        try:
            for path, value in settings:
                config.insert_json5(path, json.dumps(value))
            for path, value in self.extra:
                config.insert_json5(path, value)
        except Exception as exc:  # zenoh.ZError
            raise SessionConfigError(f"zenoh rejected the configuration: {exc}") from exc
        return config


def loopback_config(*, mode: str = "peer", listen_port: int | None = None, connect_ports: tuple[int, ...] = ()) -> SessionConfig:
    """A scouting-off config on tcp/127.0.0.1 (tests, single-machine runs)."""
    return SessionConfig(
        mode=mode,
        listen=(f"tcp/127.0.0.1:{listen_port}",) if listen_port is not None else (),
        connect=tuple(f"tcp/127.0.0.1:{port}" for port in connect_ports),
        scouting=False,
    )


def open_session(config: SessionConfig) -> Any:
    """Open a `zenoh.Session` (a context manager: `with open_session(cfg) as session:`)."""
    import zenoh

    try:
        session = zenoh.open(config.to_zenoh())
    except SessionConfigError:
        raise
    except Exception as exc:  # zenoh.ZError: port in use, unreachable router, ...
        raise SessionConfigError(f"cannot open a zenoh {config.mode} session ({config}): {exc}") from exc
    logger.debug("zenoh %s session %s open (listen %s, connect %s)", config.mode, session.zid(), config.listen, config.connect)
    return session


class LocalRouter:
    """A Zenoh router inside this process. Use as a context manager or call `close()`."""

    def __init__(self, listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",), *, lease_ms: int = 10_000) -> None:
        if not listen:
            raise SessionConfigError("a router needs at least one listen endpoint")
        self.config = SessionConfig(mode="router", listen=tuple(listen), scouting=False, lease_ms=lease_ms)
        self.session = open_session(self.config)
        logger.info("zenoh router %s listening on %s", self.session.zid(), ", ".join(listen))

    def close(self) -> None:
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> LocalRouter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (tests and benchmarks)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def declare_stream_publisher(
    session: Any, key_expr: str, *, express: bool = True, drop_when_congested: bool = True
) -> Any:
    """Publisher for latest-value streams (frames, features): by default drop rather than
    block when the transmit queue stays full (zenoh waits `SessionConfig.drop_wait_us` first,
    50 ms by default; a put can therefore take that long: keep it off control loops), and send without batching delay
    (`express`). `drop_when_congested=False` blocks instead (logs, tests, replays)."""
    import zenoh

    congestion = zenoh.CongestionControl.DROP if drop_when_congested else zenoh.CongestionControl.BLOCK
    return session.declare_publisher(key_expr, congestion_control=congestion, express=express)


def wait_for_matching(publisher: Any, timeout_s: float) -> bool:
    """Wait until at least one subscriber matches `publisher`; False on timeout.

    Subscriptions propagate asynchronously: publishing right after declaring can reach nobody.
    """
    import threading

    matched = threading.Event()
    listener = publisher.declare_matching_listener(lambda status: matched.set() if status.matching else None)
    try:
        if publisher.matching_status.matching:
            return True
        return matched.wait(timeout_s)
    finally:
        listener.undeclare()


def add_session_arguments(parser: Any, *, default_mode: str = "peer") -> None:
    """Add --mode/--listen/--connect/--scouting/--lease-ms/--drop-wait-us and the --tls-* options to an argparse parser."""
    group = parser.add_argument_group("zenoh session")
    group.add_argument("--mode", default=default_mode, choices=MODES, help=f"zenoh session mode (default: {default_mode})")
    group.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    group.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to connect to, e.g. a router's tcp/127.0.0.1:7447 (repeatable)")
    group.add_argument("--scouting", action="store_true", help="enable multicast and gossip scouting (default: off)")
    group.add_argument("--lease-ms", type=int, default=10_000, help="transport lease, ms (default: 10000)")
    group.add_argument("--drop-wait-us", type=int, default=SessionConfig.drop_wait_us, metavar="US",
                       help="how long a drop-when-congested put waits for a full transmit queue before dropping, µs "
                            f"(0..{MAX_DROP_WAIT_US}; default: {SessionConfig.drop_wait_us})")
    tls = parser.add_argument_group("zenoh TLS (for tls/<host>:<port> endpoints; see common/security.py)")
    tls.add_argument("--tls-ca", default=None, metavar="PEM", help="CA certificate that signed the peers' certificates")
    tls.add_argument("--tls-cert", default=None, metavar="PEM", help="this process's certificate (its CN is its identity)")
    tls.add_argument("--tls-key", default=None, metavar="PEM", help="private key of --tls-cert")
    tls.add_argument("--tls-server-auth-only", action="store_true",
                     help="no client certificates (default: mutual TLS, which needs --tls-cert/--tls-key)")


def session_config_from_args(args: Any) -> SessionConfig:
    """The SessionConfig for arguments added by `add_session_arguments`."""
    extra: tuple[tuple[str, str], ...] = ()
    if getattr(args, "tls_ca", None) or getattr(args, "tls_cert", None) or getattr(args, "tls_key", None):
        from common.security import TlsConfig

        if not getattr(args, "tls_ca", None):
            raise SessionConfigError("--tls-cert/--tls-key need --tls-ca (the CA certificate that signed the peers')")
        extra = TlsConfig(ca_path=args.tls_ca, cert_path=args.tls_cert or "", key_path=args.tls_key or "",
                          mutual=not getattr(args, "tls_server_auth_only", False)).extra()
    return SessionConfig(
        mode=args.mode, listen=tuple(args.listen), connect=tuple(args.connect), scouting=args.scouting, lease_ms=args.lease_ms,
        drop_wait_us=getattr(args, "drop_wait_us", SessionConfig.drop_wait_us), extra=extra,
    )
