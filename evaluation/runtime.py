"""The paper's real-robot table through the real distributed runtime: router, netem proxy, cloud
and edge as separate processes (cloudedge/launch.py), the bear-into-box pilot task static and
dynamic, added RTT 0 / 400 / 1000 ms (netem profiles rtt0 / rtt400 / rtt1000), CloudEdge vs the
single-path baseline (the runtime's other edge policy), N trials each.

One process set per (policy, RTT, variant) runs its N episodes back to back; every trial lands in
runtime.jsonl (keyed by policy, variant, rtt_ms, episode), so a re-run resumes; each record names
the weights it ran (checkpoint, weights_sha, weights_file_sha, gripper_output), and a resume with
other weights is refused."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from common.progress_log import ProgressLog
from evaluation.errors import EvalConfigError, EvaluationError, ResultsStoreError
from evaluation.store import ResultsStore

logger = logging.getLogger(__name__)

RUNTIME_KEYS: tuple[str, ...] = ("policy", "variant", "rtt_ms", "episode")
RUNTIME_FILE = "runtime.jsonl"
PROFILES: dict[int, str] = {0: "rtt0", 400: "rtt400", 1000: "rtt1000"}
POLICIES: tuple[str, ...] = ("cloudedge", "single-path")
VARIANTS: tuple[str, ...] = ("static", "dynamic")
FIRST_SEED = 1_000_000  # disjoint from the demo seeds


class RuntimeCellError(EvaluationError):
    """A runtime cell's processes did not come up or produced no summary."""


@dataclass(frozen=True)
class RuntimeConfig:
    """One runtime experiment."""

    policies: tuple[str, ...] = POLICIES  # edge policies (cloud serves the matching kind)
    rtt_ms: tuple[int, ...] = (0, 400, 1000)  # added RTT, one netem profile each
    variants: tuple[str, ...] = VARIANTS  # pilot task variants
    trials: int = 10  # episodes per cell (the paper: 10)
    ttl_ms: int = 3000  # edge feature time-to-live (above the largest RTT + inference, so no fallback by design)
    max_steps: int | None = None  # cap on steps per episode (default: the task's 300)
    checkpoints: tuple[tuple[str, str], ...] = ()  # (policy, checkpoint dir) overrides

    def __post_init__(self) -> None:
        for p in self.policies:
            if p not in POLICIES:
                raise EvalConfigError(f"policy {p!r} unknown; valid: {list(POLICIES)}")
        for r in self.rtt_ms:
            if r not in PROFILES:
                raise EvalConfigError(f"rtt {r} ms has no netem profile; valid: {sorted(PROFILES)}")
        for v in self.variants:
            if v not in VARIANTS:
                raise EvalConfigError(f"variant {v!r} unknown; valid: {list(VARIANTS)}")
        for p, _ in self.checkpoints:
            if p not in POLICIES:
                raise EvalConfigError(f"--ckpt {p}=…: policy {p!r} unknown; valid: {list(POLICIES)}")
        if self.trials < 1 or self.ttl_ms < 1:
            raise EvalConfigError("trials and ttl_ms must be >= 1")


def run_cell(policy: str, rtt_ms: int, variant: str, episodes: list[int], cfg: RuntimeConfig,
             log_dir: Path) -> list[dict[str, Any]]:
    """One process set; returns one record per episode."""
    from cloudedge.launch import LaunchError, ManagedProcess, cloudedge_argv, stop_all, wait_for_port
    from common.session import free_tcp_port

    log_dir.mkdir(parents=True, exist_ok=True)
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    client = ["--mode", "client", "--connect", ep]
    # the same dir the trial records name (policy_weights), passed explicitly rather than left to
    # each process's default
    ck_args = ["--checkpoint", str(policy_checkpoint(policy, cfg))]
    task = f"pilot/bear_in_box_{variant}"
    summary_path = log_dir / "edge.json"
    summary_path.unlink(missing_ok=True)
    edge_args = ["edge", "--task", task, "--policy", policy, "--episodes", str(len(episodes)),
                 "--seed", str(FIRST_SEED + episodes[0]), "--no-video", "--ttl-ms", str(cfg.ttl_ms),
                 "--json", str(summary_path), "--wait-cloud-s", "180", *client]
    if policy == "cloudedge":
        edge_args += ck_args
    if cfg.max_steps:
        edge_args += ["--max-steps", str(cfg.max_steps)]
    procs = [ManagedProcess("router", cloudedge_argv("router", "--listen", ep), log_dir / "router.log"),
             ManagedProcess("netem", cloudedge_argv("netem", "--profile", PROFILES[rtt_ms], "--stats-period-s", "0",
                                                    *client), log_dir / "netem.log"),
             ManagedProcess("cloud", cloudedge_argv("cloud", "--policy", policy, *ck_args, *client),
                            log_dir / "cloud.log"),
             ManagedProcess("edge", cloudedge_argv(*edge_args), log_dir / "edge.log")]
    t0 = time.monotonic()
    try:
        procs[0].start()
        try:
            wait_for_port(port, 30, procs[0])
        except LaunchError as exc:
            raise RuntimeCellError(f"runtime cell {policy}/{variant}/rtt{rtt_ms}: {exc}") from exc
        for p in procs[1:]:
            p.start(env={"MUJOCO_GL": "egl"})
        procs[-1].popen.wait()  # type: ignore[union-attr]
    finally:
        stop_all(procs)
    if not summary_path.is_file():
        raise RuntimeCellError(f"runtime cell {policy}/{variant}/rtt{rtt_ms}: edge wrote no summary; see "
                              f"{log_dir / 'edge.log'}:\n{procs[-1].log_tail()}")
    summary = json.loads(summary_path.read_text())
    wall = time.monotonic() - t0
    out = []
    for i, e in zip(episodes, summary["per_episode"]):
        out.append({"policy": policy, "variant": variant, "rtt_ms": rtt_ms, "episode": i, "task": task,
                    "seed": e.get("seed"), "success": bool(e["success"]), "steps": e["steps"],
                    "feature_age_ms_p50": e.get("feature_age_ms_p50"), "feature_age_ms_p95": e.get("feature_age_ms_p95"),
                    "ticks_fallback": e.get("ticks_fallback"), "overruns": e.get("overruns"),
                    "period_error_ms_p99": e.get("period_error_ms_p99"), "cell_wall_s": round(wall, 1)})
    return out


def policy_checkpoint(policy: str, cfg: RuntimeConfig) -> Path:
    """The checkpoint dir a policy's processes load (its --ckpt, else the cloud's default)."""
    from cloud_server.config import POLICY_CHECKPOINTS

    return Path(dict(cfg.checkpoints).get(policy, POLICY_CHECKPOINTS[policy]))


def policy_weights(policy: str, cfg: RuntimeConfig) -> dict[str, Any]:
    """What a trial record says about the weights it ran: checkpoint dir, the tensors' and the
    file's digests (evaluation.weights_id) and how the gripper entry is executed."""
    from evaluation.weights_id import checkpoint_id
    from policy.checkpoint import read_model_config

    ckpt = policy_checkpoint(policy, cfg)
    if not (ckpt / "config.json").is_file():
        raise EvalConfigError(f"policy {policy}: checkpoint {ckpt} has no config.json; pass --ckpt {policy}=DIR")
    ident = checkpoint_id(ckpt)
    return {"checkpoint": str(ckpt), "weights_sha": ident.tensors, "weights_file_sha": ident.file,
            "gripper_output": read_model_config(ckpt).gripper_output}


def check_resume(policy: str, weights: dict[str, Any], stored: list[dict[str, Any]], path: Path) -> None:
    """Refuse to add trials of `policy` to stored ones run with other weights or another gripper
    execution; trials made before records named their weights (twenty-first session) are taken
    to be this checkpoint's, with a warning."""
    from evaluation.weights_id import WeightsId, record_id

    now = WeightsId(weights["weights_sha"], weights["weights_file_sha"])
    named = [(r, i) for r in stored if (i := record_id(r)) is not None]
    other = sorted({str(i) for _, i in named if not i.same_as(now)})
    if other:
        raise ResultsStoreError(f"{path}: policy {policy} has trials from weights {other}, its checkpoint "
                                f"{weights['checkpoint']} is now {now}; use another --out")
    grippers = {r["gripper_output"] for r, _ in named}
    if grippers - {weights["gripper_output"]}:
        raise ResultsStoreError(f"{path}: policy {policy} has trials with gripper_output {sorted(grippers)}, its "
                                f"checkpoint now says {weights['gripper_output']!r}; use another --out")
    if len(named) < len(stored):
        logger.warning("%s: %d stored %s trials name no weights (made before records carried them); they are "
                       "taken to be %s's (%s)", path, len(stored) - len(named), policy, weights["checkpoint"], now)


def run_runtime(cfg: RuntimeConfig, out_dir: Path, progress: bool = True,
                on_record: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    from tqdm import tqdm

    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    cells = [(p, r, v) for p in cfg.policies for r in cfg.rtt_ms for v in cfg.variants]
    weights = {p: policy_weights(p, cfg) for p in cfg.policies}
    with ResultsStore(out_dir / RUNTIME_FILE, RUNTIME_KEYS) as store:
        for p in cfg.policies:
            check_resume(p, weights[p], [r for r in store.records.values() if r["policy"] == p], store.path)
        bar = tqdm(total=len(cells) * cfg.trials, desc="runtime", unit="trial", disable=not progress,
                   dynamic_ncols=True)
        stored = sum(1 for p, r, v in cells for i in range(cfg.trials) if (p, v, r, i) in store)
        # without the bar (--no-progress, nohup), a log line every few minutes instead
        lines = None if progress else ProgressLog(logger, "runtime", len(cells) * cfg.trials, stored)
        ran = 0
        for p, r, v in cells:
            todo = [i for i in range(cfg.trials) if (p, v, r, i) not in store]
            bar.update(cfg.trials - len(todo))
            # contiguous runs of missing episodes (the edge runs consecutive seeds)
            while todo:
                run = [todo[0]]
                while len(run) < len(todo) and todo[len(run)] == run[-1] + 1:
                    run.append(todo[len(run)])
                todo = todo[len(run):]
                for rec in run_cell(p, r, v, run, cfg, out_dir / "logs" / f"{p}_{v}_rtt{r}"):
                    rec.update(weights[p])
                    store.add(rec)
                    ran += 1
                    bar.update(1)
                    if lines is not None:
                        lines.update()
                    bar.set_postfix(cell=f"{p}/{v}/rtt{r}")
                    if on_record:
                        on_record(rec)
        bar.close()
        records = list(store.records.values())
    return {"ran": ran, "wall_s": round(time.monotonic() - t0, 1), "table": runtime_table(records)}


def runtime_table(records: list[dict[str, Any]]) -> str:
    """The paper's Table 2b layout: rows = policy, columns = added RTT, cells = static/dynamic success %."""
    rtts = sorted({r["rtt_ms"] for r in records})
    pols = [p for p in POLICIES if any(r["policy"] == p for r in records)]
    lines = ["| Policy | " + " | ".join(f"RTT +{r} ms" for r in rtts) + " |", "|" + "---|" * (1 + len(rtts))]
    for p in pols:
        cells = []
        for rtt in rtts:
            parts = []
            for v in VARIANTS:
                rs = [x for x in records if (x["policy"], x["rtt_ms"], x["variant"]) == (p, rtt, v)]
                parts.append(f"{100.0 * sum(x['success'] for x in rs) / len(rs):.0f}" if rs else "not run")
            n = sorted({c for v in VARIANTS
                        if (c := sum(1 for x in records if (x['policy'], x['rtt_ms'], x['variant']) == (p, rtt, v)))})
            cells.append("/".join(parts) + f" (n={','.join(map(str, n))})")
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    lines += ["", "static/dynamic success %, n trials per variant; real processes (router, netem proxy, cloud, edge) "
              "on this machine, added RTT from the netem proxy."]
    return "\n".join(lines)
