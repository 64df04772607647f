"""A hostile publisher on every key the cloud, the edge and the proxy read.

Each hostile message is counted under its reason and dropped: the cloud never runs the model
on it (the test backbone records every batch), the edge never acts on it (the actor records
every feature it was handed). Real zenoh sessions on loopback; the edge loop runs on a
synthetic scene (`cloudedge.reliability.SyntheticScene`), the cloud on `MeanColourBackbone`.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np

from cloud_server.config import CloudConfig
from cloud_server.planner import FeaturePlanner
from cloud_server.server import CloudServer
from cloudedge.reliability import FeatureCheckActor, SyntheticScene
from common.codec import DEFAULT_LIMITS, encode
from common.jpeg import encode_jpeg
from common.keys import KeySpace, Side
from common.messages import Feature
from common.session import declare_stream_publisher, free_tcp_port, loopback_config, open_session, wait_for_matching
from edge_client.config import EdgeConfig
from edge_client.fallback import FallbackConfig
from edge_client.runner import EdgeRunner
from hostile import oversized, truncated, with_array, with_version
from runtime_support import D, L, MeanColourBackbone, make_frame, wait_until

HOSTILE = "hostile"


def test_the_cloud_counts_and_drops_every_hostile_frame_and_never_runs_the_model_on_one() -> None:
    keys = KeySpace("cebadcloud")
    port = free_tcp_port()
    backbone = MeanColourBackbone()
    with open_session(loopback_config(listen_port=port)) as cloud_s, \
            open_session(loopback_config(connect_ports=(port,))) as hostile_s, \
            CloudServer(CloudConfig(side=Side.EDGE, keys=keys), FeaturePlanner(backbone), session=cloud_s) as server:
        served: list[int] = []
        hostile_s.declare_subscriber(keys.features(Side.EDGE, "r0"), lambda s: served.append(1))
        pub = declare_stream_publisher(hostile_s, keys.frames(Side.EDGE, "r0"), drop_when_congested=False)  # lose nothing
        assert wait_for_matching(pub, 5)
        good = make_frame("r0", 10, 100)
        pub.put(encode(good))
        assert wait_until(lambda: len(served) == 1, 10)
        nan_proprio = np.full(8, np.nan, np.float32)
        bad = {
            "truncated": truncated(good),
            "oversized": oversized(good, DEFAULT_LIMITS.max_message_bytes),
            "wrong-version": with_version(good, 2),
            "wrong-dtype": with_array(good, "proprio", np.zeros(8, np.float64)),
            "nan": with_array(good, "proprio", nan_proprio),
            "inf": with_array(good, "proprio", np.full(8, np.inf, np.float32)),
            "wrong-shape": with_array(good, "proprio", np.zeros(4, np.float32)),
            "wrong-image-size": encode(dataclasses.replace(make_frame("r0", 11, 1),
                                                           agent_jpeg=encode_jpeg(np.zeros((64, 64, 3), np.uint8)))),
            "replayed": encode(good),
            "older-stamp-higher-seq": encode(dataclasses.replace(good, seq=12, stamp_ns=good.stamp_ns - 1)),
            "other-robot": encode(make_frame("r1", 13, 1)),
        }
        for payload in bad.values():
            pub.put(payload)
        expected = {"decode": 7, "image": 1, "replayed-seq": 1, "stale-stamp": 1, "robot-mismatch": 1}
        assert wait_until(lambda: server.stats().frames_rejected == expected, 10), server.stats().frames_rejected
        # a 10x flood of valid frames (200 Hz for 1 s): the model runs on the newest, the rest are superseded
        t0 = time.monotonic()
        for k in range(200):
            pub.put(encode(make_frame("r0", 100 + k, 50)))
            time.sleep(max(0.0, t0 + (k + 1) * 0.005 - time.monotonic()))
        assert wait_until(lambda: server.stats().frames_received == 1 + len(bad) + 200, 10)

        def accounted() -> int:  # accepted frames that are served, superseded or refused at JPEG decode
            s = server.stats()
            return s.frames_served + s.frames_superseded + s.frames_rejected.get("image", 0)

        # an empty inbox is not enough: the worker may have taken the last batch and still be running
        # the model on it, so wait until every accepted frame is accounted for
        # (the good frame, the flood and the wrong-size image, refused when its JPEG is decoded)
        assert wait_until(lambda: accounted() == 1 + 200 + 1, 10), server.stats()
        # and until the last batch's outputs are out (served counts a batch before it is published)
        # (more outputs than served frames would mean an output from a rejected frame: this times out)
        assert wait_until(lambda: server.stats().outputs_published == server.stats().frames_served, 10), server.stats()
        stats = server.stats()
        assert stats.frames_rejected == expected  # the flood itself was valid
        assert len(server._inbox) == 0
        assert sum(backbone.batch_sizes) == stats.frames_served  # the model ran on valid frames only
        assert stats.outputs_published == stats.frames_served  # never an output from a rejected frame


def test_the_edge_counts_and_drops_every_hostile_feature_and_never_acts_on_one() -> None:
    keys = KeySpace("cebadedge")
    port = free_tcp_port()

    class RecordingActor(FeatureCheckActor):
        def __init__(self) -> None:
            super().__init__((L, D))
            self.versions: list[str] = []

        def act(self, message, token, obs, age_steps):  # type: ignore[no-untyped-def]
            self.versions.append(message.model_version)
            return super().act(message, token, obs, age_steps)

    actor = RecordingActor()
    env = SyntheticScene(max_steps=2000)
    stop = threading.Event()
    failures: list[str] = []
    with open_session(loopback_config(listen_port=port)) as cloud_s, \
            open_session(loopback_config(connect_ports=(port,))) as edge_s, \
            CloudServer(CloudConfig(side=Side.EDGE, keys=keys), FeaturePlanner(MeanColourBackbone()), session=cloud_s):
        cfg = EdgeConfig(keys=keys, fallback=FallbackConfig(ttl_ms=300), video=False, max_steps=2000)
        with EdgeRunner(cfg, env, actor, session=edge_s) as runner:

            def attack() -> None:
                try:
                    assert wait_until(lambda: len(actor.versions) > 3, 15), "never nominal"
                    episode = runner._episode_id
                    pub = declare_stream_publisher(cloud_s, keys.features(Side.EDGE, "robot0"), drop_when_congested=False)
                    now = runner._clock.now_ns()
                    good = Feature(robot_id="robot0", episode_id=episode, seq=10**6, stamp_ns=now, source_seq=0,
                                   source_capture_ns=now - 10**6, features=np.zeros((L, D), np.float16),
                                   model_version=HOSTILE, queue_ns=0, inference_ns=0)
                    bad = [
                        truncated(good), oversized(good, DEFAULT_LIMITS.max_message_bytes), with_version(good, 0),
                        with_array(good, "features", np.zeros((L, D), np.float32)),  # wrong dtype
                        with_array(good, "features", np.full((L, D), np.nan, np.float16)),
                        with_array(good, "features", np.full((L, D), np.inf, np.float16)),
                        encode(dataclasses.replace(good, features=np.zeros((4, 4), np.float16))),  # wrong shape
                        encode(dataclasses.replace(good, robot_id="robot9")),
                        encode(dataclasses.replace(good, episode_id="someone-else")),
                        encode(dataclasses.replace(good, source_capture_ns=now + 60 * 10**9)),  # from the future
                        encode(dataclasses.replace(good, source_capture_ns=now - 10 * 10**9)),  # replayed: old source
                    ]
                    for payload in bad:
                        pub.put(payload)
                    expected = {"decode": 6, "shape": 1, "other-robot": 1, "other-episode": 1, "future-stamp": 1}
                    assert wait_until(lambda: runner.rejected() == expected, 10), runner.rejected()
                    assert wait_until(lambda: runner.mailbox_counts()["dropped_older"] >= 1, 10)
                    # a 10x flood (200 Hz for 1 s) of non-finite features: all counted, the loop undisturbed
                    nan = with_array(good, "features", np.full((L, D), np.nan, np.float16))
                    t0 = time.monotonic()
                    for k in range(200):
                        pub.put(nan)
                        time.sleep(max(0.0, t0 + (k + 1) * 0.005 - time.monotonic()))
                    expected["decode"] += 200
                    assert wait_until(lambda: runner.rejected() == expected, 10), runner.rejected()
                except AssertionError as exc:
                    failures.append(str(exc))
                finally:
                    stop.set()

            thread = threading.Thread(target=attack)
            thread.start()
            summary = runner.run_episode(0, stop)
            thread.join(30)
    assert not failures, failures
    # the loop kept its cadence through the flood (the flood shares this process's GIL with the loop,
    # so single late ticks here say more about the test than the edge; the process-level runs bound them).
    # 5 % on the median: on a loaded 2-core VM (a training and a sweep beside the suite) it read 51.1 ms,
    # where a loop stalled by the flood would be far off
    assert summary.steps >= 20 and summary.period_ms_p50 is not None and abs(summary.period_ms_p50 - 50.0) < 2.5
    assert actor.versions and HOSTILE not in actor.versions  # never acted on a hostile feature


def test_the_proxy_survives_garbage_on_its_admin_key_and_keeps_forwarding() -> None:
    from netem.proxy import NetemProxy, admin_profile_key
    from netem.profiles import named_profile

    keys = KeySpace("cebadproxy")
    port = free_tcp_port()
    with open_session(loopback_config(mode="router", listen_port=port)) as proxy_s, \
            open_session(loopback_config(mode="client", connect_ports=(port,))) as hostile_s, \
            NetemProxy(proxy_s, named_profile("rtt0"), keys=keys, proxy_id="p") as proxy:
        got: list[bytes] = []
        hostile_s.declare_subscriber(keys.frames(Side.CLOUD, "r0"), lambda s: got.append(s.payload.to_bytes()))
        admin = admin_profile_key(keys, "p")
        for garbage in (b"\xff\xfe", b"no-such-profile", b'{"up": {"delay": {"kind": "warp"}}}', b"{" * 5000,
                        b'{"both": {"loss": {"kind": "bernoulli", "probability": 7}}}'):
            hostile_s.put(admin, garbage)
        assert wait_until(lambda: proxy.admin_errors == 5, 10), proxy.admin_errors
        hostile_s.put(admin, b'{"up":{"delay":{"kind":{"up":""}}}}')  # TypeError inside netem (see the xfail test)
        pub = hostile_s.declare_publisher(keys.frames(Side.EDGE, "r0"))
        assert wait_for_matching(pub, 5)
        pub.put(b"still forwarding")
        assert wait_until(lambda: got == [b"still forwarding"], 10)
        assert proxy.engine.profile.name == "rtt0"


# A 200-byte JPEG (SOI ... EOI, so a Frame carries it) whose header declares ~4e9 pixels: OpenCV
# raises cv2.error on it, not WireValueError. Found by bench/fuzz_decoders.py (jpeg target).
HUGE_JPEG = __import__("base64").b64decode(
    "/9j/AP/bAEMAAwICAxQUFBQUFBQUFBQUFP/AABEIABAAEAMBIgACEQEDEQFk+Pn6/9oADAMBAAIRAxEAPwDxFBQUFBQUFBQUFBQUFRQUFBQU"
    "FBQUFBQUFBQUFBQUFBT/wAARCPj5+hADASIAAhEBAxEBZPj5+v/aAAwDAQACEQMRAD8A8aooP//Z")


def test_a_hostile_image_costs_only_its_own_frame_not_the_other_robots_in_its_batch() -> None:
    from cloud_server.batcher import BatchConfig

    keys = KeySpace("cebadbatch")
    port = free_tcp_port()
    backbone = MeanColourBackbone()
    cfg = CloudConfig(side=Side.EDGE, keys=keys, batch=BatchConfig(max_batch=2, max_wait_ms=500))
    with open_session(loopback_config(listen_port=port)) as cloud_s, \
            open_session(loopback_config(connect_ports=(port,))) as edge_s, \
            CloudServer(cfg, FeaturePlanner(backbone), session=cloud_s) as server:
        got: list[str] = []
        edge_s.declare_subscriber(keys.features(Side.EDGE), lambda s: got.append(str(s.key_expr)))
        hostile = declare_stream_publisher(edge_s, keys.frames(Side.EDGE, "r0"), drop_when_congested=False)
        honest = declare_stream_publisher(edge_s, keys.frames(Side.EDGE, "r1"), drop_when_congested=False)
        assert wait_for_matching(hostile, 5) and wait_for_matching(honest, 5)
        hostile.put(encode(dataclasses.replace(make_frame("r0", 1, 10), agent_jpeg=HUGE_JPEG)))
        honest.put(encode(make_frame("r1", 1, 10)))
        assert wait_until(lambda: got == [keys.features(Side.EDGE, "r1")], 10), got
        assert server.stats().frames_rejected == {"image": 1}
        assert backbone.batch_sizes == [1]
