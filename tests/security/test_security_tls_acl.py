"""TLS, mutual TLS and per-robot access control on real zenoh sessions over loopback.

A throw-away CA and certificates are generated at test time with the openssl CLI (pki_support.py).
Negative checks are ordered, not timed: a forbidden sample is sent *before* an allowed one
on the same link, so by the time the allowed one arrives the forbidden one would have too.
"""

from __future__ import annotations

import shutil
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from common.errors import SessionConfigError
from common.keys import KeySpace, Side
from common.security import AccessPolicy, TlsConfig
from common.session import SessionConfig, free_tcp_port, open_session, wait_for_matching
from pki_support import client, tls
from runtime_support import wait_until

KEYS = KeySpace("cesec")

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")


@pytest.fixture()
def secured_router(pki: Path) -> Iterator[str]:
    endpoint = f"tls/localhost:{free_tcp_port()}"
    policy = AccessPolicy(keys=KEYS, robots=("robot1", "robot2"), infrastructure=("cloud0",))
    config = SessionConfig(mode="router", listen=(endpoint,), extra=tls(pki, "router").extra() + policy.extra())
    with open_session(config):
        yield endpoint


def test_tls_server_auth_carries_data(pki: Path) -> None:
    endpoint = f"tls/localhost:{free_tcp_port()}"
    server_only = TlsConfig(ca_path=str(pki / "ca.pem"), mutual=False)
    router = SessionConfig(mode="router", listen=(endpoint,), extra=tls(pki, "router", mutual=False).extra())
    got: list[bytes] = []
    with open_session(router), open_session(client(pki, endpoint, server_only)) as a, \
            open_session(client(pki, endpoint, server_only)) as b:
        b.declare_subscriber("cesec/x", lambda s: got.append(s.payload.to_bytes()))
        pub = a.declare_publisher("cesec/x")
        assert wait_for_matching(pub, 5)
        pub.put(b"over tls")
        assert wait_until(lambda: got == [b"over tls"], 5)


def test_mutual_tls_refuses_clients_without_a_trusted_certificate(pki: Path) -> None:
    endpoint = f"tls/localhost:{free_tcp_port()}"
    with open_session(SessionConfig(mode="router", listen=(endpoint,), extra=tls(pki, "router").extra())):
        with open_session(client(pki, endpoint, tls(pki, "robot1"))) as ok:
            assert list(ok.info.routers_zid())
        no_cert = TlsConfig(ca_path=str(pki / "ca.pem"), mutual=False)
        with pytest.raises(SessionConfigError, match="cannot open"):
            open_session(client(pki, endpoint, no_cert))
        impostor = TlsConfig(ca_path=str(pki / "ca.pem"), cert_path=str(pki / "impostor.pem"),
                             key_path=str(pki / "impostor.key"))
        with pytest.raises(SessionConfigError, match="cannot open"):
            open_session(client(pki, endpoint, impostor))
        plain = f"tcp/localhost:{endpoint.rsplit(':', 1)[1]}"  # a plain-TCP client cannot talk to a TLS port
        with pytest.raises(SessionConfigError, match="cannot open"):
            open_session(SessionConfig(mode="client", connect=(plain,)))


def test_an_edge_may_only_publish_its_own_frames_and_read_its_own_features(pki: Path, secured_router: str) -> None:
    import zenoh

    frames: list[str] = []
    features: list[tuple[str, bytes]] = []
    features_at_cloud: list[bytes] = []  # what reached the router from elsewhere on robot1's feature key
    with open_session(client(pki, secured_router, tls(pki, "cloud0"))) as cloud, \
            open_session(client(pki, secured_router, tls(pki, "robot1"))) as edge:
        cloud.declare_subscriber(KEYS.frames(Side.EDGE), lambda s: frames.append(str(s.key_expr)))
        cloud.declare_subscriber(KEYS.features(Side.EDGE, "robot1"), lambda s: features_at_cloud.append(s.payload.to_bytes()),
                                 allowed_origin=zenoh.Locality.REMOTE)
        # robot1 asks for robot2's features first, then for its own
        for robot in ("robot2", "robot1"):
            edge.declare_subscriber(KEYS.features(Side.EDGE, robot),
                                    lambda s: features.append((str(s.key_expr), s.payload.to_bytes())))
        own_frames = edge.declare_publisher(KEYS.frames(Side.EDGE, "robot1"))
        assert wait_for_matching(own_frames, 5)
        edge.put(KEYS.frames(Side.EDGE, "robot2"), b"forged frame")
        # an edge never writes features: the router must refuse it (REMOTE: zenoh would otherwise
        # also hand the sample to this session's own subscriber, which no router can stop)
        edge.put(KEYS.features(Side.EDGE, "robot1"), b"forged feature", allowed_destination=zenoh.Locality.REMOTE)
        own_frames.put(b"own frame")
        assert wait_until(lambda: KEYS.frames(Side.EDGE, "robot1") in frames, 5)
        assert frames == [KEYS.frames(Side.EDGE, "robot1")]
        # the forged feature went out before the own frame on the same link: it was refused
        assert features_at_cloud == []

        feature_pub = cloud.declare_publisher(KEYS.features(Side.EDGE, "robot1"))
        assert wait_for_matching(feature_pub, 5)
        cloud.put(KEYS.features(Side.EDGE, "robot2"), b"robot2's feature")
        feature_pub.put(b"robot1's feature")
        assert wait_until(lambda: features != [], 5)
        # the router refused the forged feature, so robot1's own one is the first and only sample
        assert features == [(KEYS.features(Side.EDGE, "robot1"), b"robot1's feature")]


def test_an_edge_sees_cloud_liveliness_and_its_own_token_but_no_other_robot(pki: Path, secured_router: str) -> None:
    seen = threading.Event()
    edges_seen: list[str] = []
    with open_session(client(pki, secured_router, tls(pki, "cloud0"))) as cloud, \
            open_session(client(pki, secured_router, tls(pki, "robot1"))) as edge:
        cloud.liveliness().declare_subscriber(KEYS.edge_alive(), lambda s: edges_seen.append(str(s.key_expr)))
        cloud_token = cloud.liveliness().declare_token(KEYS.cloud_alive("cloud0"))  # kept: dropping undeclares
        edge.liveliness().declare_subscriber(KEYS.cloud_alive(), lambda s: seen.set(), history=True)
        assert seen.wait(5)  # what EdgeRunner.wait_for_cloud relies on
        forged = edge.liveliness().declare_token(KEYS.edge_alive("robot2"))  # not its identity: dropped
        own = edge.liveliness().declare_token(KEYS.edge_alive("robot1"))
        assert wait_until(lambda: edges_seen != [], 5)
        assert edges_seen == [KEYS.edge_alive("robot1")]
        for token in (own, forged, cloud_token):
            token.undeclare()


def test_config_validation() -> None:
    with pytest.raises(SessionConfigError, match="mutual TLS needs"):
        TlsConfig(ca_path="ca.pem")
    with pytest.raises(SessionConfigError, match="go together"):
        TlsConfig(ca_path="ca.pem", cert_path="a.pem", mutual=False)
    with pytest.raises(SessionConfigError, match="must match"):
        AccessPolicy(robots=("bad/robot",))
    with pytest.raises(SessionConfigError, match="both robots and infrastructure"):
        AccessPolicy(robots=("a",), infrastructure=("a",))
    extra = dict(TlsConfig(ca_path="ca.pem", cert_path="c.pem", key_path="k.pem").extra())
    assert extra["transport/link/tls/enable_mtls"] == "true"
    assert extra["transport/link/tls/connect_certificate"] == '"c.pem"'
    SessionConfig(mode="client", connect=("tls/localhost:7447",), extra=tuple(extra.items())).to_zenoh()


def test_cli_tls_options_build_a_working_mutual_tls_client(pki: Path) -> None:
    import argparse

    from common.session import add_session_arguments, session_config_from_args

    parser = argparse.ArgumentParser()
    add_session_arguments(parser)
    endpoint = f"tls/localhost:{free_tcp_port()}"
    args = parser.parse_args(["--mode", "client", "--connect", endpoint, "--tls-ca", str(pki / "ca.pem"),
                              "--tls-cert", str(pki / "robot1.pem"), "--tls-key", str(pki / "robot1.key")])
    config = session_config_from_args(args)
    assert dict(config.extra)["transport/link/tls/enable_mtls"] == "true"
    with open_session(SessionConfig(mode="router", listen=(endpoint,), extra=tls(pki, "router").extra())), \
            open_session(config) as session:
        assert list(session.info.routers_zid())
    assert session_config_from_args(parser.parse_args([])).extra == ()  # no TLS options: unchanged
    with pytest.raises(SessionConfigError, match="mutual TLS needs"):
        session_config_from_args(parser.parse_args(["--tls-ca", "ca.pem"]))
    with pytest.raises(SessionConfigError, match="need --tls-ca"):
        session_config_from_args(parser.parse_args(["--tls-cert", "c.pem", "--tls-key", "k.pem"]))
