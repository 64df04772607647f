"""The edge loop against a real cloud server over zenoh on loopback, with the real MuJoCo Franka.

The cloud serves a deterministic test backbone (no trained weights needed); the edge actor
records what it was given. Checks: features come back and are used, the TTL fallback engages
when the cloud stops and releases when a restarted cloud answers, hostile outputs are
counted and never acted on, and the MCAP log + MP4 are written.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from cloud_server.config import CloudConfig
from cloud_server.planner import FeaturePlanner
from cloud_server.server import CloudServer
from common.codec import decode, encode
from common.keys import KeySpace, Side
from common.mcap_log import iter_messages
from common.messages import Feature, Telemetry
from common.session import free_tcp_port, loopback_config, open_session
from edge_client.config import EdgeConfig
from edge_client.fallback import FallbackConfig
from edge_client.runner import EdgeRunner
from runtime_support import D, L, MeanColourBackbone, wait_until
from sim.env import FrankaEnv

KEYS = KeySpace("ceedge")


class RecordingActor:
    """Executes a tiny upward motion and remembers which features it was handed."""

    expects = Feature
    expected_shape = (L, D)

    def __init__(self) -> None:
        self.used: list[tuple[str, int]] = []
        self.frame_seqs: list[int] = []  # the source frame's seq plus the age the runner gave

    def reset(self) -> None:
        pass

    def act(self, message: Feature, token: int, obs: dict[str, np.ndarray], age_steps: int) -> np.ndarray:
        assert np.isfinite(message.features).all()
        assert age_steps >= 0
        self.used.append((message.episode_id, message.source_seq))
        self.frame_seqs.append(message.source_seq + age_steps)
        return np.array([0, 0, 0.05, 0, 0, 0, -1], np.float32)


def test_fallback_engages_on_cloud_loss_and_releases_on_restart(tmp_path: Path) -> None:
    port = free_tcp_port()
    with open_session(loopback_config(listen_port=port)) as cloud_s, \
            open_session(loopback_config(connect_ports=(port,))) as edge_s:
        states: list[str] = []
        edge_s.declare_subscriber(KEYS.telemetry("robot0"),
                                  lambda s: states.append(decode(s.payload.to_bytes(), expect=Telemetry).values["state"]))
        env = FrankaEnv("pilot/bear_in_box_static")
        actor = RecordingActor()
        cfg = EdgeConfig(keys=KEYS, fallback=FallbackConfig(ttl_ms=150), log_dir=str(tmp_path), max_steps=600)
        stop = threading.Event()
        failures: list[str] = []
        servers: list[CloudServer] = []

        def start_cloud(server_id: str) -> None:
            servers.append(CloudServer(CloudConfig(server_id=server_id, side=Side.EDGE, keys=KEYS),
                                       FeaturePlanner(MeanColourBackbone()), session=cloud_s))

        def check(ok: bool, what: str) -> None:
            if not ok:
                failures.append(what)
                raise AssertionError(what)

        def scenario() -> None:
            # runs beside the control loop, which must stay on the thread that owns the EGL context
            try:
                check(wait_until(lambda: states[-1:] == ["nominal"], 15), "never nominal")
                # hostile outputs on the edge's feature key: garbage, other episode, wrong shape
                pub = cloud_s.declare_publisher(KEYS.features(Side.EDGE, "robot0"))
                pub.put(b"\x01\x02garbage")
                bad = Feature(robot_id="robot0", episode_id="someone-else", seq=0, stamp_ns=1, source_seq=0,
                              source_capture_ns=1, features=np.zeros((L, D), np.float16), model_version="x",
                              queue_ns=0, inference_ns=0)
                pub.put(encode(bad))
                pub.put(encode(Feature(**{**vars(bad), "episode_id": actor.used[-1][0],
                                          "features": np.zeros((4, 4), np.float16)})))
                check(wait_until(lambda: sum(runner.rejected().values()) >= 3, 5), "hostile outputs not rejected")
                servers.pop().close()  # the cloud goes away mid-episode
                check(wait_until(lambda: states[-1:] == ["fallback"], 5), "no fallback after cloud loss")
                n_used = len(actor.used)
                start_cloud("c2")
                check(wait_until(lambda: states[-1:] == ["nominal"], 15), "no release after cloud restart")
                check(wait_until(lambda: len(actor.used) > n_used + 3, 5), "new features not used")
            except AssertionError:
                pass
            finally:
                stop.set()

        with env, EdgeRunner(cfg, env, actor, session=edge_s) as runner:
            start_cloud("c1")
            assert runner.wait_for_cloud(5)
            control = threading.Thread(target=scenario)
            control.start()
            summary = runner.run_episode(0, stop)
            control.join(timeout=30)
            for server in servers:
                server.close()
        assert not failures, failures
        assert runner.rejected() == {"decode": 1, "other-episode": 1, "shape": 1}
        assert summary.ticks_fallback > 0 and summary.fallback_transitions >= 3
        assert summary.feature_age_ms_p50 is not None and summary.feature_age_ms_p50 < 500
        episode_id = summary.episode_id
        assert {e for e, _ in actor.used} == {episode_id}  # only this episode's features were used
        seqs = [s for _, s in actor.used]
        assert seqs == sorted(seqs)  # never went back to an older source frame
        # the age is in control steps: source seq + age is the current frame's seq, one per tick (a
        # feature used on several ticks is older on each), so it rises strictly; and no feature can be
        # from the frame captured this tick, so every age is at least 1
        assert all(b > a for a, b in zip(actor.frame_seqs, actor.frame_seqs[1:]))
        assert min(f - s for f, s in zip(actor.frame_seqs, seqs)) >= 1
    log = tmp_path / "edge-robot0.mcap"
    topics = {m.topic for m in iter_messages(log)}
    assert "edge/robot0/tick" in topics and KEYS.features(Side.EDGE, "robot0") in topics
    video = tmp_path / f"{episode_id}.mp4"
    assert video.exists() and video.stat().st_size > 10_000


def test_features_return_through_the_proxy_with_its_delay(tmp_path: Path) -> None:
    from netem.delay import ConstantDelay
    from netem.profiles import DirectionSpec, Profile
    from netem.proxy import NetemProxy

    keys = KeySpace("ceproxy")
    port = free_tcp_port()
    profile = Profile(name="up60-down40", up=DirectionSpec(delay=ConstantDelay(60.0)),
                      down=DirectionSpec(delay=ConstantDelay(40.0)))
    # edge and cloud are clients of the proxy's session, a router as in a deployment (peers behind a
    # router do not see each other's liveliness tokens); their data only crosses through the proxy
    with open_session(loopback_config(mode="router", listen_port=port)) as proxy_s, \
            open_session(loopback_config(mode="client", connect_ports=(port,))) as edge_s, \
            open_session(loopback_config(mode="client", connect_ports=(port,))) as cloud_s, \
            NetemProxy(proxy_s, profile, keys=keys, proxy_id="t"), \
            CloudServer(CloudConfig(side=Side.CLOUD, keys=keys), FeaturePlanner(MeanColourBackbone()),
                        session=cloud_s):
        env = FrankaEnv("pilot/bear_in_box_static")
        cfg = EdgeConfig(keys=keys, fallback=FallbackConfig(ttl_ms=400), max_steps=40, video=False)
        with env, EdgeRunner(cfg, env, RecordingActor(), session=edge_s) as runner:
            assert runner.wait_for_cloud(5)
            summary = runner.run_episode(0)
    assert summary.ticks_nominal > 10
    # a feature can only be used ≥ 100 ms (60 up + 40 down) after its frame was captured
    assert summary.feature_age_ms_p50 is not None and summary.feature_age_ms_p50 >= 100.0
    # never the current frame's; at the nominal 50 ms period, 100 ms is two frames.  A loaded
    # machine stretches the loop's periods (seen: p50 age 1 frame beside a 2-worker evaluation),
    # and then fewer frames span the same delay, so the frame bound holds only when the period did.
    assert summary.feature_age_steps_p50 is not None and summary.feature_age_steps_p50 >= 1
    if summary.period_ms_p99 is not None and summary.period_ms_p99 <= 55.0:
        assert summary.feature_age_steps_p50 >= 2
