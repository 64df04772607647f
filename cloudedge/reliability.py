"""Fault injection and soak runs of the real distributed system (issue 7).

Every role is its own OS process, exactly as `cloudedge demo` runs them: a router
(`cloudedge router`), the netem proxy (`cloudedge netem`), the cloud server and one or more
robots, all zenoh clients of the router. The harness injects faults (signals to processes,
netem profile switches through the proxy's admin key), then reads every robot's MCAP tick
log to measure what the edge did around each fault:

* the loop kept its period (period error percentiles, overruns);
* the TTL fallback engaged (first `fallback` tick after the fault, measured from the fault)
  and released (first `nominal` tick after the link/process came back);
* no process crashed (every process still running at the end exits 0 on SIGINT);
* every MCAP file reads back, or is recoverable with `common.mcap_log.recover` when its
  writer was SIGKILLed.

The robots here are *synthetic* (`SyntheticScene` + `FeatureCheckActor`, run by the real
`edge_client.runner.EdgeRunner` loop): they measure the runtime, not the policy, and cost
≈ 1 ms a tick, so eight of them fit on a 2-core machine. The cloud is `cloudedge cloud` with
a trained checkpoint when one is given, otherwise `SyntheticBackbone` behind the real
`cloud_server.server.CloudServer` (`python -m cloudedge.reliability cloud`).

Times: fault instants are wall-clock ns (`time.time_ns()`); tick stamps are the edge's
Zenoh HLC (`HlcClock`), which on one host tracks the same system clock to within µs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cloudedge.launch import LaunchError, ManagedProcess, cloudedge_argv, wait_for_port

logger = logging.getLogger(__name__)

PERIOD_MS = 50.0  # 20 Hz robots
SYNTHETIC_FEATURE_SHAPE = (56, 16)
PARTITION_PROFILE = json.dumps({"name": "partition", "both": {"loss": {"kind": "bernoulli", "probability": 1.0}}})
DOWN_LOSS_PROFILE = json.dumps({"name": "down-loss-burst", "down": {"loss": {"kind": "bernoulli", "probability": 1.0}}})
HEALTHY_PROFILE = "rtt0"


# -- synthetic robot and backbone (runtime benchmarks, not policy quality) -------------------


class SyntheticScene:
    """An env with the `sim.env.FrankaEnv` interface the edge loop uses, without physics or
    rendering: a fixed textured image whose brightness follows the step count."""

    task_id = "synthetic/static"
    instruction = "hold still"

    def __init__(self, max_steps: int, image_px: int = 128) -> None:
        import numpy as np

        self.max_steps = max_steps
        yy, xx = np.mgrid[0:image_px, 0:image_px]
        self._base = ((xx * 2 + yy) % 200).astype(np.uint8)[..., None].repeat(3, axis=2)
        self._step = 0

    def _obs(self) -> dict[str, np.ndarray]:
        import numpy as np

        shift = np.uint8(self._step % 50)
        image = self._base + shift
        proprio = np.zeros(8, np.float32)
        proprio[0] = self._step
        return {"agentview": image, "wrist": image, "proprio": proprio}

    def reset(self, seed: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        self._step = 0
        return self._obs(), {"success": False}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        import numpy as np

        if not (action.shape == (7,) and np.isfinite(action).all()):
            raise ValueError(f"invalid action {action!r}")
        self._step += 1
        return self._obs(), 0.0, False, self._step >= self.max_steps, {"success": False}

    def close(self) -> None:
        pass

    def __enter__(self) -> SyntheticScene:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class FeatureCheckActor:
    """Acts on features of a fixed shape: zero motion, after checking they are finite."""

    def __init__(self, feature_shape: tuple[int, int]) -> None:
        from common.messages import Feature

        self.expects = Feature
        self.expected_shape = tuple(feature_shape)
        self.used = 0

    def reset(self) -> None:
        pass

    def act(self, message: Any, token: int, obs: dict[str, np.ndarray], age_steps: int) -> np.ndarray:
        import numpy as np

        if not np.isfinite(message.features).all():  # the runner's validation makes this unreachable
            raise ValueError("non-finite feature reached the actor")
        self.used += 1
        action = np.zeros(7, np.float32)
        action[6] = -1.0
        return action


class SyntheticBackbone:
    """A deterministic stand-in for f_θ: mean image intensity + proprio[0], tiled to (L, D)."""

    model_version = "synthetic-1"

    def __init__(self, feature_shape: tuple[int, int] = SYNTHETIC_FEATURE_SHAPE) -> None:
        self.feature_shape = tuple(feature_shape)

    def encode(self, frames: dict[str, np.ndarray], instructions: Sequence[str], proprio: np.ndarray) -> np.ndarray:
        import numpy as np

        n = len(instructions)
        mean = frames["agentview"].reshape(n, -1).mean(axis=1) / 255.0
        return np.tile((mean + proprio[:, 0] * 1e-3)[:, None, None], (1, *self.feature_shape)).astype(np.float32)


# -- child roles: python -m cloudedge.reliability {cloud,robot} ------------------------------


def _session_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", required=True, help="router endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--root", default="cloudedge", help="key-space root")


def _cloud_main(args: argparse.Namespace) -> int:
    from cloud_server.batcher import BatchConfig
    from cloud_server.config import CloudConfig
    from cloud_server.planner import FeaturePlanner
    from cloud_server.server import CloudServer
    from common.keys import KeySpace, Side
    from common.session import SessionConfig
    from common.shutdown import stop_event_on_signals, wait_for_stop

    stop = stop_event_on_signals()
    if args.rt_priority:
        from common.os_scheduling import enter_realtime

        enter_realtime(args.rt_priority)  # before the session: its threads inherit the policy
    shape = tuple(int(x) for x in args.feature_shape.split(","))
    config = CloudConfig(server_id=args.server_id, checkpoint_dir="(synthetic)", side=Side.CLOUD,
                         keys=KeySpace(args.root), session=SessionConfig(mode="client", connect=(args.connect,)),
                         batch=BatchConfig(max_batch=8, max_wait_ms=2.0))
    with CloudServer(config, FeaturePlanner(SyntheticBackbone(shape))) as server:  # type: ignore[arg-type]
        wait_for_stop(stop)
        stats = server.close()
    if args.stats_json:
        Path(args.stats_json).write_text(json.dumps(dataclasses.asdict(stats), indent=2))
    return 0


def _robot_main(args: argparse.Namespace) -> int:
    from common.keys import KeySpace
    from common.session import SessionConfig
    from common.shutdown import stop_event_on_signals
    from edge_client.config import EdgeConfig
    from edge_client.fallback import FallbackConfig
    from edge_client.runner import EdgeRunner

    stop = stop_event_on_signals()
    if args.rt_priority:
        from common.os_scheduling import enter_realtime

        enter_realtime(args.rt_priority)  # before the session: its threads inherit the policy
    shape = tuple(int(x) for x in args.feature_shape.split(","))
    config = EdgeConfig(robot_id=args.robot_id, task_id=SyntheticScene.task_id, seed=args.seed,
                        episodes=args.episodes, fallback=FallbackConfig(ttl_ms=args.ttl_ms), keys=KeySpace(args.root),
                        session=SessionConfig(mode="client", connect=(args.connect,)), log_dir=args.log_dir,
                        video=False, max_steps=args.steps, start_timeout_s=args.wait_cloud_s)
    env = SyntheticScene(args.steps)
    summaries = []
    with EdgeRunner(config, env, FeatureCheckActor(shape)) as runner:  # type: ignore[arg-type]
        if not runner.wait_for_cloud(args.wait_cloud_s):
            logger.warning("no cloud within %.0f s; starting anyway", args.wait_cloud_s)
        for k in range(args.episodes):
            if stop.is_set():
                break
            summaries.append(dataclasses.asdict(runner.run_episode(args.seed + k, stop)))
        out = {"robot_id": args.robot_id, "episodes": summaries, "rejected": runner.rejected(),
               "mailbox": runner.mailbox_counts()}
    out["frames"] = runner.frame_counts()  # after close(): the sender has flushed its slot
    out["superseded_frame_seqs"] = runner.superseded_frame_seqs()
    if args.summary:
        Path(args.summary).write_text(json.dumps(out, indent=2))
    return 0


def child_main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m cloudedge.reliability",
                                description="Roles the reliability harness runs as processes.")
    sub = p.add_subparsers(dest="role", required=True)
    c = sub.add_parser("cloud", help="CloudServer with the synthetic backbone")
    _session_args(c)
    c.add_argument("--server-id", default="cloud0")
    c.add_argument("--feature-shape", default="56,16", help="L,D of the features")
    c.add_argument("--stats-json", default=None)
    c.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority of the whole process (0: off)")
    c.set_defaults(fn=_cloud_main)
    r = sub.add_parser("robot", help="EdgeRunner on a synthetic scene")
    _session_args(r)
    r.add_argument("--robot-id", required=True)
    r.add_argument("--steps", type=int, required=True, help="steps per episode")
    r.add_argument("--episodes", type=int, default=1)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--ttl-ms", type=float, default=300.0)
    r.add_argument("--feature-shape", default="56,16")
    r.add_argument("--log-dir", required=True)
    r.add_argument("--wait-cloud-s", type=float, default=60.0)
    r.add_argument("--summary", default=None)
    r.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority of the whole process (0: off)")
    r.set_defaults(fn=_robot_main)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return int(args.fn(args))


def reliability_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "cloudedge.reliability", *args]


# -- the system under test ------------------------------------------------------------------


@dataclass(frozen=True)
class SystemConfig:
    out_dir: Path  # logs, MCAP files and summaries go here
    robots: int = 1  # synthetic robots
    steps: int = 400  # steps per robot episode
    episodes: int = 1  # episodes per robot
    ttl_ms: float = 300.0  # edge feature TTL
    checkpoint: str | None = None  # serve this trained checkpoint (cloudedge cloud) instead of the synthetic backbone
    feature_shape: tuple[int, int] = SYNTHETIC_FEATURE_SHAPE  # what the robots expect
    root: str = "cefault"  # key-space root (isolates concurrent runs on one router)
    record: bool = True  # run `cloudedge record` as well
    lease_ms: int = 2000  # zenoh lease of the cloud (a frozen cloud is dropped after this)
    rt_priority: int = 0  # SCHED_FIFO priority of the robots' loops and the proxy (0: normal scheduling)


class System:
    """Router, netem proxy, cloud, recorder and robots as processes; `close()` stops them all."""

    def __init__(self, cfg: SystemConfig) -> None:
        from common.session import free_tcp_port

        self.cfg = cfg
        cfg.out_dir.mkdir(parents=True, exist_ok=True)
        self.port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.events: list[dict[str, Any]] = []
        self.processes: dict[str, ManagedProcess] = {}
        self.retired: list[tuple[str, ManagedProcess, str]] = []  # (name, process, how it ended)
        self._incarnation: dict[str, int] = {}
        self._session: Any = None

    # -- processes ----------------------------------------------------------------------------
    def _argv(self, role: str) -> list[str]:
        cfg, ep = self.cfg, self.endpoint
        client = ["--mode", "client", "--connect", ep]
        n = self._incarnation.get(role, 0)
        if role == "router":
            # under --rt-priority the router runs one SCHED_FIFO level below the robots (it stands
            # for a dedicated zenohd host; a starved router stalls every stream at once).  Not *at*
            # their level: FIFO threads of equal priority never preempt each other, and a restarted
            # router's start-up work on both cores of this box held a robot's loop 32-57 ms late
            # (2 of 2 runs; 0 of 3 one level below, runs/s4/faults_rr_*.json)
            chrt = ["chrt", "-f", str(max(1, cfg.rt_priority - 1))] if cfg.rt_priority else []
            return chrt + cloudedge_argv("router", "--listen", ep)
        if role == "netem":
            return cloudedge_argv("netem", "--profile", HEALTHY_PROFILE, "--root", cfg.root, "--stats-period-s", "0",
                                  "--json-stats", str(cfg.out_dir / f"netem.{n}.json"),
                                  "--rt-priority", str(cfg.rt_priority), *client)
        if role == "recorder":
            return cloudedge_argv("record", "--out", str(cfg.out_dir / f"recorder.{n}.mcap"), "--keys",
                                  f"{cfg.root}/**", "--json", "--no-views", *client)
        if role == "cloud":
            stats = str(cfg.out_dir / f"cloud.{n}.json")
            cloud_rt = str(max(0, cfg.rt_priority - 1))  # one below the robots, as `cloudedge demo` runs it
            if cfg.checkpoint:
                return cloudedge_argv("cloud", "--checkpoint", cfg.checkpoint, "--root", cfg.root, "--stats-json",
                                      stats, "--lease-ms", str(cfg.lease_ms), "--rt-priority", cloud_rt, *client)
            return reliability_argv("cloud", "--connect", ep, "--root", cfg.root, "--stats-json", stats,
                                    "--feature-shape", ",".join(map(str, cfg.feature_shape)), "--rt-priority", cloud_rt)
        if role.startswith("robot"):
            log_dir = cfg.out_dir / f"{role}.{n}"
            return reliability_argv(
                "robot", "--connect", ep, "--root", cfg.root, "--robot-id", role, "--steps", str(cfg.steps),
                "--episodes", str(cfg.episodes), "--ttl-ms", str(cfg.ttl_ms), "--log-dir", str(log_dir),
                "--feature-shape", ",".join(map(str, cfg.feature_shape)), "--summary", str(log_dir / "summary.json"),
                "--rt-priority", str(cfg.rt_priority), "--seed", "0")  # a restarted edge runs the same episode id, as `cloudedge edge` with the same arguments would
        raise ValueError(f"unknown role {role!r}")

    def start(self, role: str) -> ManagedProcess:
        n = self._incarnation.get(role, 0)
        process = ManagedProcess(role, self._argv(role), self.cfg.out_dir / f"{role}.{n}.log")
        process.start(env={"MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"})
        self.processes[role] = process
        self._incarnation[role] = n + 1
        if role == "router":
            wait_for_port(self.port, 60, process)
        return process

    @property
    def robot_names(self) -> list[str]:
        return [f"robot{i}" for i in range(self.cfg.robots)]

    def start_all(self, ready_timeout_s: float = 120.0) -> None:
        """Router, recorder, proxy and cloud; the robots only once the proxy answers and the cloud
        is alive (a robot that starts first sends its first frames to a proxy not yet subscribed)."""
        self.start("router")
        for role in (["recorder"] if self.cfg.record else []) + ["netem", "cloud"]:
            self.start(role)
        self.wait_ready(ready_timeout_s)
        for role in self.robot_names:
            self.start(role)

    def wait_ready(self, timeout_s: float) -> None:
        """Wait until the proxy answers its stats query and a cloud liveliness token exists."""
        from common.keys import KeySpace
        from netem.proxy import stats_key

        keys = KeySpace(self.cfg.root)
        deadline = time.monotonic() + timeout_s
        while not any(r.ok is not None for r in self.session().get(stats_key(keys, "netem"), timeout=2.0)):
            if time.monotonic() > deadline or not self.processes["netem"].running:
                raise LaunchError("the netem proxy never answered:\n" + self.processes["netem"].log_tail())
            time.sleep(0.1)
        alive = threading.Event()
        sub = self.session().liveliness().declare_subscriber(keys.cloud_alive(), lambda s: alive.set(), history=True)
        try:
            if not alive.wait(max(0.0, deadline - time.monotonic())):
                raise LaunchError("the cloud never declared its liveliness token:\n" + self.processes["cloud"].log_tail())
        finally:
            sub.undeclare()
        self.mark("ready")

    def mark(self, what: str, **info: Any) -> int:
        now = time.time_ns()
        self.events.append({"event": what, "wall_ns": now, **info})
        logger.info("fault harness: %s %s", what, info or "")
        return now

    def kill(self, role: str) -> int:
        process = self.processes.pop(role)
        t = self.mark(f"kill {role}")
        assert process.popen is not None
        process.popen.send_signal(signal.SIGKILL)
        process.popen.wait()
        self.retired.append((role, process, "killed"))
        return t

    def freeze(self, role: str) -> int:
        os.kill(self.processes[role].popen.pid, signal.SIGSTOP)  # type: ignore[union-attr]
        return self.mark(f"freeze {role}")

    def thaw(self, role: str) -> int:
        os.kill(self.processes[role].popen.pid, signal.SIGCONT)  # type: ignore[union-attr]
        return self.mark(f"thaw {role}")

    # -- the harness's own zenoh session (netem admin) -----------------------------------------
    def session(self) -> Any:
        if self._session is None:
            from common.session import SessionConfig, open_session

            self._session = open_session(SessionConfig(mode="client", connect=(self.endpoint,)))
        return self._session

    def set_profile(self, spec: str, timeout_s: float = 10.0) -> int:
        """Switch the proxy's profile through its admin key; returns when the proxy confirmed it."""
        from common.keys import KeySpace
        from netem.proxy import admin_profile_key

        key = admin_profile_key(KeySpace(self.cfg.root), "netem")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            replies = list(self.session().get(key, payload=spec, timeout=2.0))
            if any(r.ok is not None for r in replies):
                return self.mark("profile", spec=json.loads(spec)["name"] if spec.startswith("{") else spec)
            time.sleep(0.1)
        raise LaunchError(f"the netem proxy did not confirm profile {spec!r} within {timeout_s:.0f} s")

    def wait_state(self, robot: str, state: str, timeout_s: float, *, since_ns: int = 0) -> int | None:
        """Wait until `robot` reports `state` in telemetry at or after `since_ns`; its stamp or None."""
        from common.codec import decode
        from common.keys import KeySpace
        from common.messages import Telemetry

        hit = threading.Event()
        stamp: list[int] = []

        def on_sample(sample: Any) -> None:
            try:
                msg = decode(sample.payload.to_bytes(), expect=Telemetry)
            except Exception:
                return
            if msg.values.get("state") == state and msg.stamp_ns >= since_ns and not hit.is_set():
                stamp.append(msg.stamp_ns)
                hit.set()

        sub = self.session().declare_subscriber(KeySpace(self.cfg.root).telemetry(robot), on_sample)
        try:
            return stamp[0] if hit.wait(timeout_s) else None
        finally:
            sub.undeclare()

    # -- shutdown ---------------------------------------------------------------------------
    def close(self, timeout_s: float = 15.0) -> dict[str, int | None]:
        """Stop robots first (they finish their MCAP), then the rest; exit codes by name."""
        for process in self.processes.values():  # never leave a frozen process behind
            if process.running:
                os.kill(process.popen.pid, signal.SIGCONT)  # type: ignore[union-attr]
        if self._session is not None:
            self._session.close()
            self._session = None
        order = [*self.robot_names, "cloud", "netem", "recorder", "router"]
        codes: dict[str, int | None] = {}
        for role in order:
            process = self.processes.pop(role, None)
            if process is not None:
                codes[role] = process.stop(timeout_s)
                self.retired.append((role, process, "stopped"))
        return codes

    def wait_robots(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for robot in self.robot_names:
            process = self.processes.get(robot)
            if process is not None and process.popen is not None:
                process.popen.wait(max(0.1, deadline - time.monotonic()))

    def __enter__(self) -> System:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


# -- reading back what happened -------------------------------------------------------------


@dataclass(frozen=True)
class Tick:
    stamp_ns: int  # edge HLC stamp of the tick's log record
    state: str
    period_ms: float
    feature_age_ms: float  # -1: no feature held
    step: int
    late_ms: float = 0.0  # how late the tick started after its deadline (scheduling, not the fallback)
    feature_age_steps: int = -1  # frames since the one the held feature answers; -1: none held


@dataclass
class McapCheck:
    path: str
    messages: int
    valid: bool  # read to the end without damage
    recovered: bool = False  # damaged tail, recovered by common.mcap_log.recover
    recovered_messages: int = 0
    error: str = ""


def read_ticks(path: Path) -> tuple[list[Tick], McapCheck]:
    """The robot's tick records from its MCAP log, plus whether the file is valid/recoverable."""
    from common.errors import McapLogError
    from common.mcap_log import iter_messages, recover

    ticks: list[Tick] = []
    count = 0
    check = McapCheck(str(path), 0, True)
    try:
        for m in iter_messages(path):
            count += 1
            if m.topic.endswith("/tick"):
                v = m.value
                ticks.append(Tick(m.log_time_ns, str(v["state"]), float(v["period_ms"]), float(v["feature_age_ms"]),
                                  int(v["step"]), float(v.get("late_ms", 0.0)), int(v.get("feature_age_steps", -1))))
    except McapLogError as exc:
        report = recover(path, path.with_suffix(".recovered.mcap"))
        check = McapCheck(str(path), count, False, recovered=report.messages >= count, recovered_messages=report.messages,
                          error=str(exc)[:200])
    check.messages = count
    return ticks, check


def check_mcap(path: Path) -> McapCheck:
    _, check = read_ticks(path)
    return check


def _pct(values: Sequence[float], q: float) -> float | None:
    import numpy as np

    return round(float(np.percentile(values, q)), 3) if len(values) else None


def loop_stats(ticks: Sequence[Tick], period_ms: float = PERIOD_MS) -> dict[str, Any]:
    periods = [t.period_ms for t in ticks if t.period_ms > 0]
    errors = [abs(p - period_ms) for p in periods]
    ages = [t.feature_age_ms for t in ticks if t.feature_age_ms >= 0]
    return {
        "ticks": len(ticks), "period_ms_p50": _pct(periods, 50), "period_ms_p99": _pct(periods, 99),
        "period_error_ms_p50": _pct(errors, 50), "period_error_ms_p99": _pct(errors, 99),
        "period_error_ms_max": round(max(errors), 3) if errors else None,
        "late_ticks_over_1_period": sum(p > 2 * period_ms for p in periods),
        "feature_age_ms_p50": _pct(ages, 50), "feature_age_ms_p95": _pct(ages, 95), "feature_age_ms_p99": _pct(ages, 99),
        "ticks_nominal": sum(t.state == "nominal" for t in ticks),
        "ticks_fallback": sum(t.state == "fallback" for t in ticks),
        "ticks_waiting": sum(t.state == "waiting" for t in ticks),
    }


def fault_window(ticks: Sequence[Tick], fault_ns: int, restored_ns: int, *, ttl_ms: float,
                 period_ms: float = PERIOD_MS) -> dict[str, Any]:
    """What the edge did between a fault at `fault_ns` and the first nominal tick after `restored_ns`."""
    after = [t for t in ticks if t.stamp_ns >= fault_ns]
    first_fallback = next((t for t in after if t.state == "fallback"), None)
    release = next((t for t in after if t.stamp_ns >= restored_ns and t.state == "nominal"), None)
    end_ns = release.stamp_ns if release else (after[-1].stamp_ns if after else fault_ns)
    window = [t for t in after if t.stamp_ns <= end_ns]
    engage_ms = None if first_fallback is None else (first_fallback.stamp_ns - fault_ns) / 1e6
    stale_nominal = sum(t.state == "nominal" and t.feature_age_ms > ttl_ms for t in ticks)
    # the same, less the lateness of that tick's start: what the fallback logic itself took
    on_schedule_ms = None if first_fallback is None else engage_ms - first_fallback.late_ms  # type: ignore[operator]
    return {
        "engage_ms": None if engage_ms is None else round(engage_ms, 1),
        "engage_on_schedule_ms": None if on_schedule_ms is None else round(on_schedule_ms, 1),
        "engage_bound_ms": ttl_ms + period_ms,
        "engaged_within_bound": engage_ms is not None and engage_ms <= ttl_ms + period_ms,
        "release_ms": None if release is None else round((release.stamp_ns - restored_ns) / 1e6, 1),
        "released": release is not None,
        "fallback_ticks": sum(t.state == "fallback" for t in window),
        "stale_ticks_acted_on": stale_nominal,
        "loop": loop_stats(window, period_ms),
    }


# -- scenarios ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Durations:
    """How long each fault lasts (the suite uses short ones, `cloudedge bench faults` the issue's)."""

    freeze_s: float = 5.0  # cloud SIGSTOP
    partition_short_s: float = 2.0
    partition_long_s: float = 30.0
    loss_burst_s: float = 1.0  # 100% loss, features direction
    down_s: float = 1.0  # how long a killed process stays down before its restart
    settle_s: float = 1.0  # nominal time between faults


SCENARIOS: tuple[str, ...] = (
    "cloud-kill", "cloud-freeze", "proxy-kill", "router-restart", "partition-short", "partition-long",
    "loss-burst", "edge-restart",
)


def _restart_after(system: System, role: str, down_s: float) -> int:
    time.sleep(down_s)
    system.start(role)
    return system.mark(f"restart {role}")


def inject(system: System, scenario: str, d: Durations) -> tuple[int, int]:
    """Apply one fault; returns (fault wall ns, restored wall ns)."""
    if scenario == "cloud-kill":
        t0 = system.kill("cloud")
        return t0, _restart_after(system, "cloud", d.down_s)
    if scenario == "cloud-freeze":
        t0 = system.freeze("cloud")
        time.sleep(d.freeze_s)
        return t0, system.thaw("cloud")
    if scenario == "proxy-kill":
        t0 = system.kill("netem")
        return t0, _restart_after(system, "netem", d.down_s)
    if scenario == "router-restart":
        if system._session is not None:
            system._session.close()
            system._session = None
        t0 = system.kill("router")
        return t0, _restart_after(system, "router", d.down_s)
    if scenario in ("partition-short", "partition-long", "loss-burst"):
        spec = DOWN_LOSS_PROFILE if scenario == "loss-burst" else PARTITION_PROFILE
        hold_s = {"partition-short": d.partition_short_s, "partition-long": d.partition_long_s}.get(scenario, d.loss_burst_s)
        t0 = system.set_profile(spec)
        time.sleep(hold_s)
        return t0, system.set_profile(HEALTHY_PROFILE)
    raise ValueError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")


def run_faults(cfg: SystemConfig, scenarios: Sequence[str], durations: Durations, *,
               progress: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """One system, the faults one after another on robot0, each given time to recover.

    `edge-restart` SIGKILLs robot0 and starts a new robot0 process while the cloud keeps
    running; it is measured on the new process's log (time to its first nominal tick).
    """
    unknown = [s for s in scenarios if s not in SCENARIOS]
    if unknown:
        raise ValueError(f"unknown scenario(s) {unknown}; valid: {', '.join(SCENARIOS)}")
    windows: list[dict[str, Any]] = []
    t_start = time.monotonic()
    with System(cfg) as system:
        system.start_all()
        if system.wait_state("robot0", "nominal", 120) is None:
            raise LaunchError("robot0 never reached nominal:\n" + system.processes["robot0"].log_tail())
        for scenario in scenarios:
            progress(scenario)
            if scenario == "edge-restart":
                time.sleep(1.2)  # the edge's MCAP writer flushes once a second: earlier windows reach the disk first
                t0 = system.kill("robot0")
                time.sleep(durations.down_s)
                system.start("robot0")
                t1 = system.mark("restart robot0")
                windows.append({"scenario": scenario, "fault_ns": t0, "restored_ns": t1, "incarnation": 1})
                nominal = system.wait_state("robot0", "nominal", 60, since_ns=t1)
                windows[-1]["nominal_ns"] = nominal
            else:
                t0, t1 = inject(system, scenario, durations)
                windows.append({"scenario": scenario, "fault_ns": t0, "restored_ns": t1})
                system.wait_state("robot0", "nominal", 60, since_ns=t1)
            time.sleep(durations.settle_s)
        alive_before_stop = {name: p.running for name, p in system.processes.items()}
        codes = system.close()
    return analyse_faults(cfg, system, windows, codes, alive_before_stop, time.monotonic() - t_start)


def analyse_faults(cfg: SystemConfig, system: System, windows: list[dict[str, Any]], codes: dict[str, int | None],
                   alive: dict[str, bool], wall_s: float) -> dict[str, Any]:
    logs: dict[int, tuple[list[Tick], McapCheck]] = {}
    for n in range(system._incarnation.get("robot0", 0)):
        logs[n] = read_ticks(cfg.out_dir / f"robot0.{n}" / "edge-robot0.mcap")
    rows = []
    for w in windows:
        ticks = logs[w.get("incarnation", 0) if w["scenario"] == "edge-restart" else _incarnation_at(system, w)][0]
        if w["scenario"] == "edge-restart":
            first_nominal = next((t for t in ticks if t.state == "nominal"), None)
            row = {"scenario": w["scenario"], "engage_ms": None, "engaged_within_bound": None,
                   "release_ms": None if first_nominal is None else round((first_nominal.stamp_ns - w["restored_ns"]) / 1e6, 1),
                   "released": first_nominal is not None, "loop": loop_stats(ticks),
                   "stale_ticks_acted_on": sum(t.state == "nominal" and t.feature_age_ms > cfg.ttl_ms for t in ticks)}
        else:
            row = {"scenario": w["scenario"], **fault_window(ticks, w["fault_ns"], w["restored_ns"], ttl_ms=cfg.ttl_ms)}
        row["fault_s"] = round((w["restored_ns"] - w["fault_ns"]) / 1e9, 2)
        rows.append(row)
    mcaps = [dataclasses.asdict(check) for _, check in logs.values()]
    for path in sorted(cfg.out_dir.glob("recorder.*.mcap")):
        mcaps.append(dataclasses.asdict(check_mcap(path)))
    robot_summaries = {}
    for n in logs:
        summary = cfg.out_dir / f"robot0.{n}" / "summary.json"
        if summary.exists():
            data = json.loads(summary.read_text())
            robot_summaries[n] = {"rejected": data["rejected"], "mailbox": data["mailbox"], "frames": data.get("frames")}
    return {
        "scenarios": rows, "exit_codes": codes, "running_before_stop": alive,
        "killed": [name for name, _, how in system.retired if how == "killed"],
        "mcap": mcaps, "robot0": robot_summaries, "events": system.events, "ttl_ms": cfg.ttl_ms,
        "period_ms": PERIOD_MS, "wall_s": round(wall_s, 1), "cloud": "checkpoint " + cfg.checkpoint if cfg.checkpoint
        else "synthetic backbone",
    }


def _incarnation_at(system: System, window: dict[str, Any]) -> int:
    """Which robot0 process was running at a window's fault time."""
    restarts = [e["wall_ns"] for e in system.events if e["event"] == "restart robot0"]
    return sum(r <= window["fault_ns"] for r in restarts)


# -- soak -----------------------------------------------------------------------------------


def rss_kib(pid: int) -> int | None:
    """Resident set size of a process, KiB (from /proc/<pid>/status)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


@dataclass(frozen=True)
class SoakConfig:
    system: SystemConfig
    duration_s: float = 600.0  # how long the robots run
    sample_s: float = 5.0  # RSS sampling period
    warmup_s: float = 60.0  # memory growth is measured from the end of this


def run_soak(cfg: SoakConfig, *, progress: Callable[[float], None] = lambda f: None) -> dict[str, Any]:
    """N robots against one cloud through the proxy; memory, loop period, drops, feature age."""
    import numpy as np

    scfg = cfg.system
    steps = scfg.steps
    episodes = max(1, int(np.ceil(cfg.duration_s * 1000 / PERIOD_MS / steps)))
    scfg = dataclasses.replace(scfg, episodes=episodes)
    samples: dict[str, list[tuple[float, int]]] = {}
    t_start = time.monotonic()
    with System(scfg) as system:
        system.start_all()
        for robot in system.robot_names:
            if system.wait_state(robot, "nominal", 180) is None:
                raise LaunchError(f"{robot} never reached nominal:\n" + system.processes[robot].log_tail())
        t0 = time.monotonic()
        while any(system.processes[r].running for r in system.robot_names):
            now = time.monotonic() - t0
            for name, process in system.processes.items():
                value = rss_kib(process.popen.pid) if process.running else None  # type: ignore[union-attr]
                if value is not None:
                    samples.setdefault(name, []).append((now, value))
            progress(min(1.0, now / cfg.duration_s))
            if now > cfg.duration_s * 1.5 + 120:
                logger.warning("robots overran the soak by 50%%; stopping them")
                break
            time.sleep(cfg.sample_s)
        alive = {name: p.running for name, p in system.processes.items() if not name.startswith("robot")}
        codes = system.close()
    wall_s = time.monotonic() - t_start
    memory = {}
    for name, series in samples.items():
        after = [v for t, v in series if t >= cfg.warmup_s]
        base = after[0] if after else None
        memory[name] = {
            "rss_mib_start": round(series[0][1] / 1024, 1), "rss_mib_after_warmup": None if base is None else round(base / 1024, 1),
            "rss_mib_end": round(series[-1][1] / 1024, 1), "rss_mib_max": round(max(v for _, v in series) / 1024, 1),
            "growth_after_warmup_pct": None if not base else round(100 * (after[-1] - base) / base, 2),
            "samples": len(series),
        }
    robots: dict[str, Any] = {}
    all_ticks: list[Tick] = []
    mcaps = []
    for robot in system.robot_names:
        path = scfg.out_dir / f"{robot}.0" / f"edge-{robot}.mcap"
        ticks, check = read_ticks(path)
        mcaps.append(dataclasses.asdict(check))
        all_ticks += ticks
        summary_path = scfg.out_dir / f"{robot}.0" / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        robots[robot] = {**loop_stats(ticks), "rejected": summary.get("rejected"), "mailbox": summary.get("mailbox"),
                         "frames_sent": len(ticks), "frame_sender": summary.get("frames"),
                         # features the cloud may still have been answering when the robot exited: frames
                         # newer than the one its last tick's feature came from
                         "features_in_flight_at_exit": max(0, ticks[-1].feature_age_steps) if ticks else 0}
    for path in sorted(scfg.out_dir.glob("recorder.*.mcap")):
        mcaps.append(dataclasses.asdict(check_mcap(path)))
    cloud = _read_json(scfg.out_dir / "cloud.0.json")
    netem = _read_json(scfg.out_dir / "netem.0.json")
    frames_sent = sum(r["frames_sent"] for r in robots.values())
    features_received = sum(sum((r["mailbox"] or {}).values()) + sum((r["rejected"] or {}).values())
                            for r in robots.values())
    return {
        "robots": scfg.robots, "duration_s": cfg.duration_s, "wall_s": round(wall_s, 1), "ttl_ms": scfg.ttl_ms,
        "cloud": "checkpoint " + scfg.checkpoint if scfg.checkpoint else "synthetic backbone",
        "loop_all_robots": loop_stats(all_ticks), "per_robot": robots, "memory": memory,
        "drops": {
            "frames_sent": frames_sent,
            "frames_received_by_cloud": None if cloud is None else cloud.get("frames_received"),
            "frames_superseded_in_cloud": None if cloud is None else cloud.get("frames_superseded"),
            "frames_rejected_by_cloud": None if cloud is None else cloud.get("frames_rejected"),
            "features_published": None if cloud is None else cloud.get("outputs_published"),
            "features_received_by_edges": features_received,  # accepted + dropped as older/duplicate + rejected
            "netem": _netem_dropped(netem),  # up = frames, down = features
            "lost_per_hop": _hops(frames_sent, cloud, features_received, _netem_dropped(netem)),
            "attribution": attribute_losses(frames_sent, cloud, features_received, _netem_dropped(netem),
                                            list(robots.values())),
        },
        "mcap": mcaps, "exit_codes": codes, "running_before_stop": alive, "netem": netem, "cloud_stats": cloud,
    }


def _netem_dropped(netem: Any) -> Any:
    """Per direction, summed over profile epochs: samples the proxy received, released and dropped."""
    if not isinstance(netem, dict):
        return None
    out: dict[str, dict[str, Any]] = {}
    for epoch in netem.get("epochs") or []:
        for direction, d in (epoch.get("directions") or {}).items():
            total = out.setdefault(direction, {"received": 0, "released": 0, "dropped": 0})
            total["received"] += int(d.get("received", 0))
            total["released"] += int(d.get("released", 0))
            total["dropped"] += sum(int(v) for v in (d.get("dropped") or {}).values())
            detail = out.setdefault(f"{direction}_detail", {})
            for reason, v in (d.get("dropped") or {}).items():
                detail[reason] = detail.get(reason, 0) + int(v)
            detail["pending"] = detail.get("pending", 0) + int(d.get("pending", 0))
    return out or None


def _hops(frames_sent: int, cloud: Any, features_received: int, netem: Any) -> Any:
    """Samples lost on each hop (sent by one process, never received by the next)."""
    if not isinstance(cloud, dict) or not netem or "up" not in netem or "down" not in netem:
        return None
    return {
        "frames_edge_to_proxy": frames_sent - netem["up"]["received"],
        "frames_in_proxy": netem["up"]["received"] - netem["up"]["released"],
        "frames_proxy_to_cloud": netem["up"]["released"] - cloud["frames_received"],
        "features_cloud_to_proxy": cloud["outputs_published"] - netem["down"]["received"],
        "features_in_proxy": netem["down"]["received"] - netem["down"]["released"],
        "features_proxy_to_edges": netem["down"]["released"] - features_received,
    }


HOPS: tuple[str, ...] = ("frames_edge_to_proxy", "frames_in_proxy", "frames_proxy_to_cloud",
                         "features_cloud_to_proxy", "features_in_proxy", "features_proxy_to_edges")


def attribute_losses(frames_sent: int, cloud: Any, features_received: int, netem: Any,
                     robots: Sequence[dict[str, Any]]) -> Any:
    """Each hop's lost samples split into counted causes; `unexplained` is what no counter covers.

    Causes (each counted by a process, never inferred from the gap itself):
    * `sender_superseded` — an edge's frame replaced in its sender slot before the sender thread
      put it (`NewestWinsSender.counts()["superseded"]`);
    * `put_unmatched` — put while no subscriber matched the frame key (zenoh routes it nowhere);
    * `sender_errors` — the put raised;
    * `netem_<reason>` — dropped by the proxy's profile or queues (its stats JSON), `netem_pending`
      still queued when it stopped;
    * `exit_in_flight` — features for frames newer than the one the robot's last tick acted on:
      the robot had exited before they could arrive (at most that many per robot).
    Frames superseded or rejected in the cloud are not losses of a hop: they arrived and are
    counted by the cloud (`frames_superseded`, `frames_rejected`).
    A count can exceed its hop's loss (an unmatched put a router still delivered): the
    attribution takes at most the loss, in the order listed.
    """
    hops = _hops(frames_sent, cloud, features_received, netem)
    if hops is None:
        return None
    sender = {k: sum(int((r.get("frame_sender") or {}).get(k, 0)) for r in robots) for k in ("superseded", "unmatched", "errors")}
    causes: dict[str, dict[str, int]] = {
        "frames_edge_to_proxy": {"sender_superseded": sender["superseded"], "put_unmatched": sender["unmatched"],
                                 "sender_errors": sender["errors"]},
        "frames_in_proxy": _netem_causes(netem.get("up_detail")),
        "frames_proxy_to_cloud": {},
        "features_cloud_to_proxy": {},
        "features_in_proxy": _netem_causes(netem.get("down_detail")),
        "features_proxy_to_edges": {"exit_in_flight": sum(int(r.get("features_in_flight_at_exit", 0)) for r in robots)},
    }
    out: dict[str, Any] = {}
    for hop in HOPS:
        left = hops[hop]
        explained: dict[str, int] = {}
        for cause, count in causes[hop].items():
            take = max(0, min(count, left))
            if take:
                explained[cause] = take
            left -= take
        out[hop] = {"lost": hops[hop], "explained": explained, "unexplained": left}
    out["unexplained_total"] = sum(out[h]["unexplained"] for h in HOPS)
    out["sender_counts"] = sender
    return out


def _netem_causes(detail: Any) -> dict[str, int]:
    return {f"netem_{k}": int(v) for k, v in (detail or {}).items() if int(v)}


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


if __name__ == "__main__":
    sys.exit(child_main())
