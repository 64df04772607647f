"""The edge process: a deadline-paced control loop that never waits for the cloud.

Every tick (DESIGN.md §1, paper §3.4):
1. wait for the tick's deadline (`DeadlinePacer`);
2. stamp the current observation as a Frame (JPEG) and hand it to the frame sender: its own
   thread puts it (CongestionControl.DROP, so a congested link drops frames rather than
   blocking) while the loop goes on; a frame still waiting when the next one comes is
   superseded and counted (`frame_counts()`), never silently lost;
3. take the newest cloud output from the mailbox (newest by *source capture stamp*);
4. decide the link state (`FallbackMonitor`: waiting / nominal / fallback on TTL);
5. nominal: the actor computes the action from that output + the current observation;
   otherwise the zero-motion hold action;
6. step the robot, then publish telemetry and log the tick to MCAP.

Cloud outputs arrive on Zenoh threads and go through `_on_output`, which validates them
(kind, robot, episode, shape, stamps) before they can reach the mailbox: a bad message is
counted and dropped, never acted on.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.clock import HlcClock, monotonic_ns
from common.codec import decode, encode
from common.errors import WireError
from common.jpeg import encode_jpeg
from common.messages import Frame, Telemetry
from common.rejects import Rejects
from common.session import declare_stream_publisher, open_session
from edge_client.actor import Actor
from edge_client.config import EdgeConfig
from edge_client.fallback import FallbackMonitor, LinkState, hold_action
from edge_client.mailbox import LatestMailbox
from edge_client.pacer import DeadlinePacer
from edge_client.stats import EpisodeSummary, TickRecord, summarise_episode

logger = logging.getLogger(__name__)

WIRE_ENCODING = "cloudedge.wire.v1"
_MAX_SUPERSEDED_KEPT = 10_000
GRIP_OPEN = -1.0


class NewestWinsSender:
    """Puts payloads on `publisher` from its own thread through a one-slot, newest-wins mailbox.

    `offer` never waits on zenoh: a DROP put can wait up to `SessionConfig.drop_wait_us` for a
    full transmit queue, which must not land on the control loop. Counts: `offered`, `put`,
    `superseded` (replaced in the slot before the thread took it), `unmatched` (put while no
    subscriber matched the key: zenoh routes it nowhere), `errors` (put raised). `close()` sends
    what is still in the slot first.
    """

    def __init__(self, publisher: Any, name: str = "frame-sender") -> None:
        self._publisher = publisher
        self._cond = threading.Condition()
        self._slot: bytes | None = None
        self._busy = False  # the thread is inside a put
        self._closed = False
        self._counts = {"offered": 0, "put": 0, "superseded": 0, "unmatched": 0, "errors": 0}
        self._superseded_offers: deque[int] = deque(maxlen=_MAX_SUPERSEDED_KEPT)  # 0-based offer indices
        self._matching = threading.Event()
        self._listener = publisher.declare_matching_listener(self._on_matching)
        if publisher.matching_status.matching:
            self._matching.set()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _on_matching(self, status: Any) -> None:
        (self._matching.set if status.matching else self._matching.clear)()

    def wait_matching(self, timeout_s: float) -> bool:
        """Wait until a subscriber matches the key (routes are set up asynchronously)."""
        return self._matching.wait(max(0.0, timeout_s))

    def offer(self, payload: bytes) -> None:
        with self._cond:
            if self._closed:
                raise RuntimeError("offer on a closed NewestWinsSender")
            self._counts["offered"] += 1
            if self._slot is not None:
                self._counts["superseded"] += 1
                self._superseded_offers.append(self._counts["offered"] - 2)
            self._slot = payload
            self._cond.notify_all()

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._slot is None and not self._closed:
                    self._cond.wait()
                if self._slot is None:
                    return
                payload, self._slot = self._slot, None
                self._busy = True
            matched = self._matching.is_set()
            try:
                self._publisher.put(payload)
                ok = True
            except Exception as exc:  # zenoh.ZError: session closing
                ok = False
                logger.warning("frame put failed: %s", exc)
            with self._cond:
                self._busy = False
                if not ok:
                    self._counts["errors"] += 1
                else:
                    self._counts["put"] += 1
                    if not matched:
                        self._counts["unmatched"] += 1
                self._cond.notify_all()

    def flush(self, timeout_s: float) -> bool:
        """Wait until the slot is empty and no put is in progress (between episodes, never in one)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._slot is None and not self._busy, timeout_s)

    def counts(self) -> dict[str, int]:
        with self._cond:
            return dict(self._counts)

    def superseded_offers(self) -> list[int]:
        """0-based indices of the last superseded offers (for the edge: frame seqs)."""
        with self._cond:
            return list(self._superseded_offers)

    def close(self, timeout_s: float = 2.0) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout_s)
        self._listener.undeclare()


def episode_id_for(robot_id: str, task_id: str, seed: int) -> str:
    """A key-safe id naming robot, task and seed."""
    return f"{robot_id}.{task_id.replace('/', '.')}.s{seed}"[:64]


@dataclass
class _EpisodeContext:
    episode_id: str = ""
    ticks: list[TickRecord] = field(default_factory=list)
    video_frames: list[tuple[np.ndarray, TickRecord]] = field(default_factory=list)


class EdgeRunner:
    """Runs episodes of one task on one robot; use as a context manager or call `close()`."""

    def __init__(self, config: EdgeConfig, env: Any, actor: Actor, *, session: Any | None = None) -> None:
        self.config = config
        self.env = env
        self.actor = actor
        self._own_session = session is None
        self.session = open_session(config.session) if session is None else session
        self._clock = HlcClock(self.session)
        self._mailbox: LatestMailbox[Any] = LatestMailbox()
        self._rejects = Rejects(logger, "cloud output")
        self._ctx_lock = threading.Lock()
        self._episode_id = ""  # the episode outputs must belong to (read by the callback)
        self._previous_episode_id = ""  # outputs for it still in flight are expected, not hostile
        self._late_outputs = 0  # outputs that arrived after their episode ended
        self._frame_seq = 0
        keys = config.keys
        robot = config.robot_id
        self._frame_pub = declare_stream_publisher(self.session, keys.frames("edge", robot))
        self._frames = NewestWinsSender(self._frame_pub, f"frame-sender-{robot}")
        self._telemetry_pub = self.session.declare_publisher(keys.telemetry(robot))
        # telemetry too leaves the loop through a sender: with the router gone a put waited out the
        # 50 ms drop wait on the loop thread (a 64 ms late tick in the router-restart fault)
        self._telemetry = NewestWinsSender(self._telemetry_pub, f"telemetry-sender-{robot}")
        self._token = self.session.liveliness().declare_token(keys.edge_alive(robot))
        self._log: Any = None
        if config.log_dir:
            from common.mcap_log import McapLogWriter

            Path(config.log_dir).mkdir(parents=True, exist_ok=True)
            self._log = McapLogWriter(
                Path(config.log_dir) / f"edge-{robot}.mcap",
                metadata={"edge_config": {k: str(v) for k, v in asdict(config).items()}},
            )
        self._subscriber = self.session.declare_subscriber(keys.features("edge", robot), self._on_output)

    # -- cloud outputs (zenoh thread) -------------------------------------------------------
    def _on_output(self, sample: Any) -> None:
        arrival_ns = monotonic_ns()
        payload = sample.payload.to_bytes()
        try:
            message = decode(payload)
        except WireError as exc:
            self._rejects.reject("decode", str(exc))
            return
        reason = self._validate_output(message)
        if reason == "after-episode":  # the cloud answered the episode's last frames: normal, not counted as bad
            self._late_outputs += 1
            return
        if reason:
            self._rejects.reject(reason, f"{type(message).__name__} seq {getattr(message, 'seq', '?')}")
            return
        self._mailbox.offer(message, message.source_capture_ns, arrival_ns)
        if self._log is not None:
            self._log.write_raw(str(sample.key_expr), payload, message_encoding=WIRE_ENCODING,
                                log_time_ns=self._clock.now_ns(), publish_time_ns=message.stamp_ns,
                                sequence=message.seq % 2**32)

    def _validate_output(self, message: Any) -> str:
        """'' if the message may be used, else the reject reason."""
        if not isinstance(message, self.actor.expects):
            return "wrong-kind"
        if message.robot_id != self.config.robot_id:
            return "other-robot"
        with self._ctx_lock:
            episode, previous = self._episode_id, self._previous_episode_id
        if message.episode_id != episode:
            return "after-episode" if message.episode_id == previous and previous else "other-episode"
        array = message.features if hasattr(message, "features") else message.actions
        if tuple(array.shape) != tuple(self.actor.expected_shape):
            return "shape"
        if message.source_capture_ns > self._clock.now_ns():
            return "future-stamp"
        return ""

    # -- episodes ---------------------------------------------------------------------------
    def wait_for_cloud(self, timeout_s: float) -> bool:
        """Block (before an episode, never inside one) until a cloud liveliness token exists and
        a subscriber matches the frame key (frames put before that reach nobody)."""
        deadline = monotonic_ns() + int(timeout_s * 1e9)
        event = threading.Event()
        sub = self.session.liveliness().declare_subscriber(
            self.config.keys.cloud_alive(), lambda s: event.set(), history=True)
        try:
            seen = event.wait(timeout_s)
        finally:
            sub.undeclare()
        if seen and not self._frames.wait_matching((deadline - monotonic_ns()) / 1e9):
            logger.warning("cloud alive but no subscriber matches %s yet", self.config.keys.frames("edge", self.config.robot_id))
        return seen

    def run_episode(self, seed: int, stop: threading.Event | None = None) -> EpisodeSummary:
        """Run one episode to success, its step limit, or until `stop` is set."""
        cfg = self.config
        episode_id = episode_id_for(cfg.robot_id, self.env.task_id, seed)
        obs, info = self.env.reset(seed)
        with self._ctx_lock:
            self._episode_id = episode_id
        self._mailbox.clear()
        self.actor.reset()
        monitor = FallbackMonitor(cfg.fallback)
        pacer = DeadlinePacer(cfg.period_ns)
        ctx = _EpisodeContext(episode_id)
        max_steps = min(self.env.max_steps, cfg.max_steps or self.env.max_steps)
        last_grip = GRIP_OPEN
        success = False
        instruction = self.env.instruction
        instruction_id = self.env.task_id.replace("/", ".")[:64]
        logger.info("episode %s: %r (up to %d steps)", episode_id, instruction, max_steps)
        for step in range(max_steps):
            if stop is not None and stop.is_set():
                logger.info("episode %s interrupted at step %d", episode_id, step)
                break
            timing = pacer.wait()
            capture_ns = self._clock.now_ns()
            frame_seq = self._frame_seq
            self._frame_seq += 1
            frame = Frame(robot_id=cfg.robot_id, episode_id=episode_id, seq=frame_seq, stamp_ns=capture_ns,
                          agent_jpeg=encode_jpeg(obs["agentview"]), wrist_jpeg=encode_jpeg(obs["wrist"]),
                          proprio=obs["proprio"], instruction=instruction, instruction_id=instruction_id)
            self._frames.offer(encode(frame))

            held = self._mailbox.latest()
            age_ns = None if held is None else capture_ns - held.source_stamp_ns
            # the feature's age in control steps: frames published since its source frame (one per tick)
            age_steps = None if held is None else max(frame_seq - held.item.source_seq, 0)
            state = monitor.update(timing.start_ns, age_ns)
            action = None
            if state is LinkState.NOMINAL:
                action = self.actor.act(held.item, held.offers, obs, age_steps)  # type: ignore[union-attr,arg-type]
            if action is None:
                action = hold_action(last_grip)
            last_grip = float(action[6])
            compute_ns = monotonic_ns() - timing.start_ns
            obs, _, terminated, truncated, info = self.env.step(action)
            record = TickRecord(
                step=step, period_ns=timing.period_ns, late_ns=timing.late_ns, skipped=timing.skipped,
                compute_ns=compute_ns, tick_ns=monotonic_ns() - timing.start_ns,
                feature_age_ns=age_ns,
                feature_age_steps=age_steps,
                state=state.value, action=action.tolist(), success=bool(info["success"]),
            )
            ctx.ticks.append(record)
            if cfg.video and cfg.log_dir:
                ctx.video_frames.append((obs["agentview"], record))
            self._publish_tick(episode_id, frame_seq, record, pacer.overruns)
            if terminated or truncated:
                success = bool(info["success"])
                break
        if not self._frames.flush(0.5):  # the episode's last frame goes out before the next episode's first
            logger.warning("episode %s: the frame sender did not drain within 0.5 s", episode_id)
        with self._ctx_lock:
            self._episode_id, self._previous_episode_id = "", episode_id
        summary = summarise_episode(
            episode_id=episode_id, task_id=self.env.task_id, seed=seed, success=success, ticks=ctx.ticks,
            period_ns=cfg.period_ns, overruns=pacer.overruns, transitions=len(monitor.transitions),
        )
        if ctx.video_frames:
            from edge_client.video import write_episode_video

            write_episode_video(Path(cfg.log_dir) / f"{episode_id}.mp4", ctx.video_frames, cfg.rate_hz,  # type: ignore[arg-type]
                                ttl_ms=cfg.fallback.ttl_ms)
        logger.info("episode %s: %s in %d steps", episode_id, "success" if success else "failure", len(ctx.ticks))
        return summary

    def _publish_tick(self, episode_id: str, seq: int, record: TickRecord, overruns: int) -> None:
        values: dict[str, bool | int | float | str] = {
            "episode_id": episode_id, "step": record.step, "period_ms": record.period_ns / 1e6,
            "late_ms": record.late_ns / 1e6, "compute_ms": record.compute_ns / 1e6, "overruns": overruns,
            "state": record.state, "feature_age_ms": -1.0 if record.feature_age_ns is None else record.feature_age_ns / 1e6,
            "feature_age_steps": -1 if record.feature_age_steps is None else record.feature_age_steps,
            "rejected": self._rejects.total,
        }
        stamp = self._clock.now_ns()
        self._telemetry.offer(encode(Telemetry(robot_id=self.config.robot_id, seq=seq, stamp_ns=stamp,
                                               source="edge", values=values)))
        if self._log is not None:
            self._log.write_json(f"edge/{self.config.robot_id}/tick", {**values, "action": record.action},
                                 log_time_ns=stamp, publish_time_ns=stamp, sequence=seq % 2**32)

    # -- lifecycle --------------------------------------------------------------------------
    def rejected(self) -> dict[str, int]:
        return self._rejects.counts()

    def frame_counts(self) -> dict[str, int]:
        """The frame sender's counts (see `NewestWinsSender`)."""
        return self._frames.counts()

    def superseded_frame_seqs(self) -> list[int]:
        """Seqs of the (last 10 000) frames superseded in the sender slot."""
        return self._frames.superseded_offers()

    def mailbox_counts(self) -> dict[str, int]:
        return {**asdict(self._mailbox.counts()), "late_after_episode": self._late_outputs}

    def close(self) -> None:
        if self._subscriber is None:
            return
        self._subscriber.undeclare()
        self._subscriber = None
        self._frames.close()
        self._telemetry.close()
        self._token.undeclare()
        if self._log is not None:
            self._log.close()
        if self._own_session:
            self.session.close()

    def __enter__(self) -> EdgeRunner:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
