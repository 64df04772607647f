"""`cloudedge router` secured from the command line: TLS / mutual TLS and an access-policy file.

The router runs as a real subprocess (`python -m cloudedge router ...`) with certificates from
the test-time CA (pki_support.py); clients are in-process zenoh sessions over TLS on loopback.
As in test_security_tls_acl.py, the denied publication is sent *before* the allowed one on the
same link, so once the allowed one has arrived the denied one would have too.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from cloudedge.cli import build_parser
from cloudedge.launch import ManagedProcess, cloudedge_argv
from common.commands import load_access_policy, router_session_config
from common.errors import SessionConfigError
from common.keys import KeySpace, Side
from common.security import AccessPolicy, TlsConfig
from common.session import free_tcp_port, open_session, wait_for_matching
from pki_support import client, tls
from runtime_support import wait_until

KEYS = KeySpace("cerouter")

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")


def _tls_args(pki: Path) -> list[str]:
    return ["--tls-ca", str(pki / "ca.pem"), "--tls-cert", str(pki / "router.pem"), "--tls-key", str(pki / "router.key")]


def _policy_file(directory: Path, content: object) -> Path:
    path = directory / "acl.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return path


def _router_args(*argv: str):  # noqa: ANN202 - argparse.Namespace
    return build_parser().parse_args(["router", *argv])


def test_cloudedge_router_subprocess_serves_mutual_tls_and_enforces_the_policy(pki: Path, tmp_path: Path) -> None:
    endpoint = f"tls/localhost:{free_tcp_port()}"
    policy = _policy_file(tmp_path, {"root": KEYS.root, "robots": ["robot1", "robot2"], "infrastructure": ["cloud0"]})
    router = ManagedProcess("router", cloudedge_argv("router", "--listen", endpoint, *_tls_args(pki),
                                                     "--access-policy", str(policy)), tmp_path / "router.log")
    router.start()
    try:
        # the router prints this line once its session is open, i.e. once it listens
        assert wait_until(lambda: not router.running or "zenoh router listening" in router.log_tail(), 30), \
            router.log_tail()
        assert router.running, router.log_tail()
        assert f"listening on {endpoint} (mutual TLS, access policy {policy})" in router.log_tail()

        frames: list[tuple[str, bytes]] = []
        with open_session(client(pki, endpoint, tls(pki, "cloud0"))) as cloud, \
                open_session(client(pki, endpoint, tls(pki, "robot1"))) as edge:
            cloud.declare_subscriber(KEYS.frames(Side.EDGE), lambda s: frames.append((str(s.key_expr),
                                                                                      s.payload.to_bytes())))
            own = edge.declare_publisher(KEYS.frames(Side.EDGE, "robot1"))
            assert wait_for_matching(own, 10)
            edge.put(KEYS.frames(Side.EDGE, "robot2"), b"forged by robot1")  # denied: not its identity
            own.put(b"robot1's frame")  # allowed
            assert wait_until(lambda: frames != [], 10)
            assert frames == [(KEYS.frames(Side.EDGE, "robot1"), b"robot1's frame")]

        # mutual TLS: no client certificate, or one from another CA, cannot even connect
        with pytest.raises(SessionConfigError, match="cannot open"):
            open_session(client(pki, endpoint, TlsConfig(ca_path=str(pki / "ca.pem"), mutual=False)))
        impostor = TlsConfig(ca_path=str(pki / "ca.pem"), cert_path=str(pki / "impostor.pem"),
                             key_path=str(pki / "impostor.key"))
        with pytest.raises(SessionConfigError, match="cannot open"):
            open_session(client(pki, endpoint, impostor))
    finally:
        code = router.stop(15)  # SIGINT: a clean exit
    assert code == 0, router.log_tail()


def test_router_arguments_build_the_tls_and_access_control_config(pki: Path, tmp_path: Path) -> None:
    policy = _policy_file(tmp_path, {"robots": ["robot0"], "infrastructure": ["cloud0", "netem"]})
    config = router_session_config(_router_args("--listen", "tls/localhost:7447", *_tls_args(pki),
                                                "--access-policy", str(policy)))
    extra = dict(config.extra)
    assert config.mode == "router" and config.listen == ("tls/localhost:7447",) and not config.scouting
    assert extra["transport/link/tls/enable_mtls"] == "true"
    assert extra["transport/link/tls/listen_certificate"] == json.dumps(str(pki / "router.pem"))
    expected = AccessPolicy(keys=KeySpace(), robots=("robot0",), infrastructure=("cloud0", "netem"))
    assert json.loads(extra["access_control"]) == expected.to_dict()
    config.to_zenoh()  # zenoh accepts it

    plain = router_session_config(_router_args())  # no options: the old plain router
    assert plain.listen == ("tcp/127.0.0.1:7447",) and plain.extra == ()
    server_only = router_session_config(_router_args("--listen", "tls/localhost:7447", *_tls_args(pki),
                                                     "--tls-server-auth-only"))
    assert dict(server_only.extra)["transport/link/tls/enable_mtls"] == "false"


@pytest.mark.parametrize(("argv", "message"), [
    (["--listen", "tls/localhost:7447"], "needs --tls-ca, --tls-cert and --tls-key"),
    (["TLS"], "tcp/127.0.0.1:7447: a TLS router listens only on tls/"),
    (["--listen", "tls/localhost:7447", "TLS", "--listen", "tcp/0.0.0.0:7448"], "tcp/0.0.0.0:7448: a TLS router"),
    (["--listen", "tls/localhost:7447", "--tls-ca", "CA"], "missing --tls-cert, --tls-key"),
    (["--listen", "tls/localhost:7447", "--tls-ca", "CA", "--tls-cert", "CA", "--tls-key", "/nonexistent.key"],
     "--tls-key: no such file"),
    (["--tls-server-auth-only"], "--tls-server-auth-only needs"),
    (["--access-policy", "ACL"], "--access-policy needs mutual TLS"),
    (["--listen", "tls/localhost:7447", "TLS", "--tls-server-auth-only", "--access-policy", "ACL"],
     "--access-policy needs mutual TLS"),
])
def test_router_argument_combinations_fail_fast(pki: Path, tmp_path: Path, argv: list[str], message: str) -> None:
    acl = str(_policy_file(tmp_path, {"robots": ["robot0"]}))
    expanded: list[str] = []
    for item in argv:
        expanded += _tls_args(pki) if item == "TLS" else [{"CA": str(pki / "ca.pem"), "ACL": acl}.get(item, item)]
    with pytest.raises(SessionConfigError, match=message.replace("(", r"\(")):
        router_session_config(_router_args(*expanded))


@pytest.mark.parametrize(("content", "message"), [
    ('{"robots": ["robot0"', "not valid JSON"),
    ('["robot0"]', "must be a JSON object with fields root, robots, infrastructure"),
    ({"robots": ["robot0"], "admins": ["x"]}, "unknown field\\(s\\) 'admins'; valid fields: root, robots, infrastructure"),
    ({"root": 7, "robots": ["robot0"]}, "field 'root' must be a string"),
    ({"root": "a/b", "robots": ["robot0"]}, "field 'root': root 'a/b' must match"),
    ({"robots": "robot0"}, "field 'robots' must be a list of strings"),
    ({"robots": ["bad/robot"]}, "field 'robots': robot id 'bad/robot' must match"),
    ({"robots": ["robot0", "robot0"]}, "field 'robots' lists a name twice"),
    ({"infrastructure": ["cloud 0"]}, "field 'infrastructure': infrastructure common name 'cloud 0' must match"),
    ({"robots": ["a"], "infrastructure": ["a"]}, "are both robots and infrastructure"),
    ({}, "needs at least one robot or infrastructure name"),
])
def test_access_policy_file_errors_name_the_field(tmp_path: Path, content: object, message: str) -> None:
    path = _policy_file(tmp_path, content)
    with pytest.raises(SessionConfigError, match=f"--access-policy {path}: .*{message}"):
        load_access_policy(str(path))
    with pytest.raises(SessionConfigError, match="cannot read"):
        load_access_policy(str(tmp_path / "missing.json"))


def test_cli_reports_a_bad_policy_and_exits_2(pki: Path, tmp_path: Path) -> None:
    path = _policy_file(tmp_path, {"robots": ["robot0"], "admins": []})
    proc = subprocess.run(cloudedge_argv("router", "--listen", f"tls/localhost:{free_tcp_port()}", *_tls_args(pki),
                                         "--access-policy", str(path)), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert f"cloudedge router: --access-policy {path}: unknown field(s) 'admins'" in proc.stderr
