"""The soak's per-hop loss attribution and the edge's frame sender (no processes, fast)."""

from __future__ import annotations

import threading
import time

from cloudedge.reliability import HOPS, attribute_losses
from edge_client.runner import NewestWinsSender


def _netem(up_received: int, up_released: int, down_received: int, down_released: int, **drops: int) -> dict:
    return {"up": {"received": up_received, "released": up_released, "dropped": up_received - up_released},
            "down": {"received": down_received, "released": down_released, "dropped": down_received - down_released},
            "up_detail": {"loss": drops.get("up_loss", 0), "pending": 0},
            "down_detail": {"loss": drops.get("down_loss", 0), "pending": 0}}


def test_every_counted_cause_is_attributed_and_the_rest_is_unexplained() -> None:
    cloud = {"frames_received": 985, "outputs_published": 980}
    robots = [{"frame_sender": {"superseded": 3, "unmatched": 4, "errors": 0}, "features_in_flight_at_exit": 1},
              {"frame_sender": {"superseded": 0, "unmatched": 2, "errors": 0}, "features_in_flight_at_exit": 1}]
    # 1000 frames sent; 990 reach the proxy (9 counted at the edges, 1 not); the proxy's profile drops 4
    netem = _netem(990, 986, 978, 975, up_loss=4, down_loss=3)
    out = attribute_losses(1000, cloud, 972, netem, robots)
    assert out["frames_edge_to_proxy"] == {"lost": 10, "explained": {"sender_superseded": 3, "put_unmatched": 6},
                                           "unexplained": 1}
    assert out["frames_in_proxy"] == {"lost": 4, "explained": {"netem_loss": 4}, "unexplained": 0}
    assert out["frames_proxy_to_cloud"]["unexplained"] == 1
    assert out["features_cloud_to_proxy"]["unexplained"] == 2
    assert out["features_in_proxy"] == {"lost": 3, "explained": {"netem_loss": 3}, "unexplained": 0}
    assert out["features_proxy_to_edges"] == {"lost": 3, "explained": {"exit_in_flight": 2}, "unexplained": 1}
    assert out["unexplained_total"] == 1 + 1 + 2 + 1
    assert set(HOPS) <= set(out)


def test_a_count_larger_than_the_loss_explains_at_most_the_loss() -> None:
    cloud = {"frames_received": 100, "outputs_published": 100}
    robots = [{"frame_sender": {"superseded": 0, "unmatched": 9, "errors": 0}, "features_in_flight_at_exit": 3}]
    out = attribute_losses(102, cloud, 99, _netem(100, 100, 100, 100), robots)
    assert out["frames_edge_to_proxy"] == {"lost": 2, "explained": {"put_unmatched": 2}, "unexplained": 0}
    assert out["features_proxy_to_edges"] == {"lost": 1, "explained": {"exit_in_flight": 1}, "unexplained": 0}
    assert out["unexplained_total"] == 0


def test_missing_stats_give_no_attribution() -> None:
    assert attribute_losses(10, None, 10, None, []) is None


class _Status:
    def __init__(self, matching: bool) -> None:
        self.matching = matching


class _Listener:
    def undeclare(self) -> None:
        pass


class _SlowPublisher:
    """Stands in for a zenoh publisher whose put waits (a full transmit queue)."""

    def __init__(self, put_s: float, matching: bool = True) -> None:
        self.put_s = put_s
        self.matching_status = _Status(matching)
        self.payloads: list[bytes] = []
        self.release = threading.Event()
        self.callback = None

    def declare_matching_listener(self, callback):  # type: ignore[no-untyped-def]
        self.callback = callback
        return _Listener()

    def put(self, payload: bytes) -> None:
        self.release.wait(self.put_s)
        self.payloads.append(payload)


def test_offer_never_waits_for_a_slow_put_and_supersessions_are_counted() -> None:
    publisher = _SlowPublisher(put_s=5.0)
    sender = NewestWinsSender(publisher)
    t0 = time.monotonic()
    for i in range(10):
        sender.offer(bytes([i]))
    assert time.monotonic() - t0 < 0.5  # the loop never waited for the 5 s put
    publisher.release.set()
    sender.close()
    counts = sender.counts()
    assert counts["offered"] == 10
    assert counts["put"] == len(publisher.payloads)
    assert counts["put"] + counts["superseded"] == 10  # every frame either sent or counted
    assert publisher.payloads[-1] == bytes([9])  # newest wins, and close() flushed it


def test_puts_before_any_subscriber_matches_are_counted_unmatched() -> None:
    publisher = _SlowPublisher(put_s=0.0, matching=False)
    sender = NewestWinsSender(publisher)
    sender.offer(b"a")
    deadline = time.monotonic() + 5
    while sender.counts()["put"] < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    publisher.callback(_Status(True))  # type: ignore[misc]
    assert sender.wait_matching(1.0)
    sender.offer(b"b")
    sender.close()
    assert sender.counts() == {"offered": 2, "put": 2, "superseded": 0, "unmatched": 1, "errors": 0}


def test_flush_waits_for_the_last_frame_to_be_put() -> None:
    publisher = _SlowPublisher(put_s=0.2)
    sender = NewestWinsSender(publisher)
    sender.offer(b"last")
    assert sender.flush(5.0)
    assert publisher.payloads == [b"last"]
    publisher.put_s = 5.0
    sender.offer(b"stuck")
    assert not sender.flush(0.05)  # bounded: a put stuck in zenoh does not hold the caller
    publisher.release.set()
    sender.close()
    assert sender.counts()["put"] == 2


def test_superseded_offers_name_the_frames() -> None:
    publisher = _SlowPublisher(put_s=5.0)
    sender = NewestWinsSender(publisher)
    sender.offer(b"0")
    deadline = time.monotonic() + 5
    while sender.counts()["put"] == 0 and not sender._busy and time.monotonic() < deadline:  # the thread took frame 0
        time.sleep(0.01)
    sender.offer(b"1")
    sender.offer(b"2")  # supersedes 1
    sender.offer(b"3")  # supersedes 2
    publisher.release.set()
    sender.close()
    assert sender.superseded_offers() == [1, 2]
    assert publisher.payloads == [b"0", b"3"]
