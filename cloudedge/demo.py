"""`cloudedge demo`: the whole distributed system on one machine, end to end.

Starts, as separate processes: a Zenoh router, the cloud server, the netem proxy, a recorder
and the edge — cloud, proxy, recorder and edge are clients of the router, so every sample
crosses real sockets and the proxy sits on both directions.  Runs the episodes in real time,
stops everything cleanly (SIGINT; SIGKILL only if a process hangs), and reports success,
loop timing, feature age, the proxy's achieved delay and the recorder's counts (each process
writes its final stats to a JSON file in the log directory; the summary reads those).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cloudedge.launch import LaunchError, ManagedProcess, cloudedge_argv, stop_all, wait_for_port
from common.session import free_tcp_port

logger = logging.getLogger(__name__)

# What the processes write on exit (--stats-json / --json) and the summary reads.
STATS_FILES: tuple[str, ...] = ("cloud.json", "netem.json", "recorder.json", "edge.json")


@dataclass(frozen=True)
class DemoConfig:
    task_id: str = "pilot/bear_in_box_static"  # task to run
    profile: str = "rtt0"  # netem profile (cloudedge netem --list-profiles)
    episodes: int = 1  # episodes to run
    seed: int = 0  # seed of the first episode
    policy: str = "cloudedge"  # cloudedge | single-path
    log_dir: str = "runs/demo"  # everything the run writes goes here
    ttl_ms: float = 500.0  # edge feature time-to-live
    fallback: str = "hold"  # edge fallback mode
    max_steps: int | None = None  # cap on steps per episode
    video: bool = True  # MP4 per episode
    startup_timeout_s: float = 120.0  # how long the cloud may take to load before the edge gives up waiting
    rt_priority: int = 10  # SCHED_FIFO priority of netem and the edge loop, the cloud's one below (0: normal)


def demo_processes(cfg: DemoConfig, log_dir: Path, router_ep: str) -> list[ManagedProcess]:
    """The demo's processes in start order: router, recorder, netem, cloud, edge."""
    client = ["--mode", "client", "--connect", router_ep]
    router = ManagedProcess("router", cloudedge_argv("router", "--listen", router_ep), log_dir / "router.log")
    # one below the edge: the control loop preempts inference, inference preempts everything else
    cloud_rt = str(max(0, cfg.rt_priority - 1))
    cloud = ManagedProcess("cloud", cloudedge_argv(
        "cloud", "--policy", cfg.policy, "--stats-json", str(log_dir / "cloud.json"), "--rt-priority", cloud_rt,
        *client), log_dir / "cloud.log")
    netem = ManagedProcess("netem", cloudedge_argv(
        "netem", "--profile", cfg.profile, "--seed", str(cfg.seed), "--stats-json", str(log_dir / "netem.json"),
        "--stats-period-s", "0", "--rt-priority", str(cfg.rt_priority), *client), log_dir / "netem.log")
    recorder = ManagedProcess("recorder", cloudedge_argv(
        "record", "--out", str(log_dir / "run.mcap"), "--stats-json", str(log_dir / "recorder.json"),
        "--meta", f"task={cfg.task_id}", "--meta", f"profile={cfg.profile}", "--meta", f"policy={cfg.policy}",
        *client), log_dir / "recorder.log")
    edge_args = [
        "edge", "--task", cfg.task_id, "--episodes", str(cfg.episodes), "--seed", str(cfg.seed),
        "--policy", cfg.policy, "--ttl-ms", str(cfg.ttl_ms), "--fallback", cfg.fallback,
        "--log-dir", str(log_dir), "--json", str(log_dir / "edge.json"),
        "--wait-cloud-s", str(cfg.startup_timeout_s), "--rt-priority", str(cfg.rt_priority), *client,
    ]
    if cfg.max_steps:
        edge_args += ["--max-steps", str(cfg.max_steps)]
    if not cfg.video:
        edge_args.append("--no-video")
    edge = ManagedProcess("edge", cloudedge_argv(*edge_args), log_dir / "edge.log")
    return [router, recorder, netem, cloud, edge]


def run_demo(cfg: DemoConfig) -> dict[str, Any]:
    log_dir = Path(cfg.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    for name in STATS_FILES:  # a previous run's summaries in the same log_dir must not pass for this run's
        (log_dir / name).unlink(missing_ok=True)
    port = free_tcp_port()
    router, *others = demo_processes(cfg, log_dir, f"tcp/127.0.0.1:{port}")
    edge = others[-1]

    started: list[ManagedProcess] = []
    t0 = time.monotonic()
    try:
        router.start()
        started.append(router)
        wait_for_port(port, 30, router)
        for p in others:
            p.start(env={"MUJOCO_GL": "egl"})
            started.append(p)
        edge_rc = edge.popen.wait()  # type: ignore[union-attr]
    except KeyboardInterrupt:
        logger.info("interrupted; stopping every process")
        edge_rc = None
    finally:
        codes = stop_all(started)
    wall_s = time.monotonic() - t0
    if edge_rc != 0:
        raise LaunchError(f"the edge exited with {edge_rc}:\n{edge.log_tail()}")
    return _summary(cfg, log_dir, codes, wall_s)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _summary(cfg: DemoConfig, log_dir: Path, codes: dict[str, int | None], wall_s: float) -> dict[str, Any]:
    edge = _read_json(log_dir / "edge.json") or {}
    netem = _read_json(log_dir / "netem.json")
    return {
        "task": cfg.task_id, "profile": cfg.profile, "policy": cfg.policy, "episodes": edge.get("episodes"),
        "successes": edge.get("successes"), "success_rate": edge.get("success_rate"),
        "loop_period_error_ms_p99_worst": edge.get("period_error_ms_p99_worst"),
        "overruns": edge.get("overruns"),
        "feature_age_ms_p50": edge.get("feature_age_ms_p50_median"),
        "feature_age_ms_p95_worst": edge.get("feature_age_ms_p95_worst"),
        "ticks_fallback": edge.get("ticks_fallback"), "edge_rejected": edge.get("rejected"),
        "per_episode": edge.get("per_episode"), "netem": netem, "cloud": _read_json(log_dir / "cloud.json"),
        "recorder": _read_json(log_dir / "recorder.json"), "exit_codes": codes, "wall_s": round(wall_s, 1),
        "log_dir": str(log_dir), "videos": sorted(str(p) for p in log_dir.glob("*.mp4")),
    }
