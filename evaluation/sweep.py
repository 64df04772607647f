"""Closed-loop delay sweep: plan (method × suite × task × d_max × seed × episode), skip what the
results store already holds, run the rest on worker processes (or in-process), store each
episode as it finishes."""

from __future__ import annotations

import json
import logging
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.progress_log import ProgressLog
from evaluation.delay import D_MAX_VALUES, check_d_max
from evaluation.errors import EvalConfigError, WorkerError
from evaluation.methods import MethodSpec
from evaluation.rollout import EpisodeJob
from evaluation.errors import ResultsStoreError
from evaluation.store import RESULTS_FILE, ResultsStore

logger = logging.getLogger(__name__)

_POLL_S = 0.5  # the parent's wait for worker messages, between checks for a pending signal

SUITES: tuple[str, ...] = ("spatial", "object", "goal", "long")  # the paper's four LIBERO suites


@dataclass(frozen=True)
class SweepConfig:
    """One sweep."""

    methods: tuple[MethodSpec, ...]  # what is compared
    suites: tuple[str, ...] = SUITES  # task suites (sim.tasks)
    d_max: tuple[int, ...] = D_MAX_VALUES  # delay windows, control steps
    episodes_per_task: int = 5  # per (method, task, d_max, seed)
    tasks_per_suite: int = 0  # 0 = every task of the suite; n = the first n
    max_steps: int | None = None  # cap below each task's own limit (smoke runs / tests)
    workers: int = 2  # rollout processes (0 = in this process)
    envs_per_worker: int = 6  # episodes stepped in lock-step per worker (batched model passes)
    group_size: int = 12  # episodes handed to a worker at a time (load balancing granularity)
    drift: bool = False  # vision heads' records carry closed-loop drift (evaluation.rollout.DriftStats)

    def __post_init__(self) -> None:
        if not self.methods:
            raise EvalConfigError("methods: at least one method is needed")
        names = [m.name for m in self.methods]
        if len(set(names)) != len(names):
            raise EvalConfigError(f"methods: duplicate names in {names}")
        check_d_max(self.d_max)
        for name in ("episodes_per_task", "envs_per_worker", "group_size"):
            if getattr(self, name) < 1:
                raise EvalConfigError(f"{name}={getattr(self, name)} must be >= 1")
        if self.workers < 0 or self.tasks_per_suite < 0:
            raise EvalConfigError("workers and tasks_per_suite must be >= 0")
        if self.max_steps is not None and self.max_steps < 1:
            raise EvalConfigError(f"max_steps={self.max_steps} must be >= 1")
        from sim.tasks import SUITES as SIM_SUITES

        for s in self.suites:
            if s not in SIM_SUITES:
                raise EvalConfigError(f"suite {s!r} unknown; valid: {list(SIM_SUITES)}")

    def to_dict(self) -> dict[str, Any]:
        return {"methods": [m.to_dict() for m in self.methods], "suites": list(self.suites),
                "d_max": list(self.d_max), "episodes_per_task": self.episodes_per_task,
                "tasks_per_suite": self.tasks_per_suite, "max_steps": self.max_steps, "workers": self.workers,
                "envs_per_worker": self.envs_per_worker, "drift": self.drift}


def plan(cfg: SweepConfig) -> list[tuple[MethodSpec, EpisodeJob]]:
    """Every episode of the sweep, grouped by method (models load once per group)."""
    from sim.tasks import suite_tasks

    out = []
    for m in cfg.methods:
        for suite in cfg.suites:
            tasks = suite_tasks(suite)
            if cfg.tasks_per_suite:
                tasks = tasks[:cfg.tasks_per_suite]
            for d in cfg.d_max:
                for seed in m.seeds:
                    for t in tasks:
                        for e in range(cfg.episodes_per_task):
                            out.append((m, EpisodeJob(suite, t.task_id, d, seed, e)))
    return out


def step_limit(cfg: SweepConfig, task_id: str) -> int:
    """The most control steps an episode of `task_id` can take: the task's limit, capped by `cfg.max_steps`."""
    from sim.tasks import get_task

    limit = get_task(task_id).max_steps
    return limit if cfg.max_steps is None else min(limit, cfg.max_steps)


def _key(m: MethodSpec, j: EpisodeJob) -> tuple[str, str, str, int, int, int]:
    return (m.name, j.suite, j.task, j.d_max, j.seed, j.episode)


def _groups(todo: list[tuple[MethodSpec, EpisodeJob]], size: int) -> list[tuple[MethodSpec, list[EpisodeJob]]]:
    by_method: dict[str, tuple[MethodSpec, list[EpisodeJob]]] = {}
    for m, j in todo:
        by_method.setdefault(m.name, (m, []))[1].append(j)
    groups = []
    for m, jobs in by_method.values():
        # long-suite episodes first keeps the tail short; by task within, so workers reuse their envs
        jobs.sort(key=lambda j: (j.suite != "long", j.task, -j.d_max, j.seed, j.episode))
        for s in range(0, len(jobs), size):
            groups.append((m, jobs[s:s + size]))
    return groups


def run_sweep(cfg: SweepConfig, out_dir: Path, progress: bool = True,
              on_record: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run what the store in `out_dir` lacks.  Returns counts and wall time."""
    from tqdm import tqdm

    from evaluation.rollout import eval_threads

    eval_threads()  # a bad $CLOUDEDGE_EVAL_THREADS fails here, not in every worker
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "sweep_config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
    t0 = time.monotonic()
    with ResultsStore(out_dir / RESULTS_FILE) as store:
        _check_versions(cfg, store)
        here = current_host_label()
        for label, n in other_hosts(store.records.values(), here).items():
            logger.warning("sweep: %d stored records in %s come from %s, this machine is %s: borderline "
                           "episodes can differ between them (the report lists the hosts)", n, out_dir, label, here)
        all_jobs = plan(cfg)
        todo = [(m, j) for m, j in all_jobs if _key(m, j) not in store]
        skipped = len(all_jobs) - len(todo)
        logger.info("sweep: %d episodes planned, %d already stored, %d to run", len(all_jobs), skipped, len(todo))
        bar = tqdm(total=len(all_jobs), initial=skipped, desc="sweep", unit="ep", disable=not progress,
                   dynamic_ncols=True, file=sys.stderr)
        # without the bar (--no-progress, a nohup'd sweep), a log line every few minutes instead, its
        # ETA weighted by step limits: the long suite's 500-step episodes run first
        lines = None if progress else ProgressLog(logger, "sweep", len(all_jobs), skipped,
                                                  work_left=float(sum(step_limit(cfg, j.task) for _, j in todo)))
        done = 0
        steps = 0

        def record(rec: dict[str, Any]) -> None:
            nonlocal done, steps
            store.add(rec)
            done += 1
            steps += int(rec["steps"])
            bar.update(1)
            if lines is not None:
                lines.update(work=float(step_limit(cfg, rec["task"])))
            bar.set_postfix(method=rec["method"], d=rec["d_max"], steps_s=f"{steps / max(1e-9, time.monotonic() - t0):.0f}")
            if on_record is not None:
                on_record(rec)

        groups = _groups(todo, cfg.group_size)
        try:
            if cfg.workers == 0:
                _run_inline(groups, cfg, record)
            else:
                _run_workers(groups, cfg, record)
        except KeyboardInterrupt:  # Ctrl-C, or SIGTERM through cloudedge.cli.terminate_as_interrupt
            bar.close()
            logger.warning("sweep: stopped after %d episodes this run; %s holds %d of the %d planned; "
                           "run the same command again to resume", done, out_dir / RESULTS_FILE,
                           skipped + done, len(all_jobs))
            raise
        bar.close()
    wall = time.monotonic() - t0
    return {"planned": len(all_jobs), "skipped": skipped, "ran": done, "steps": steps,
            "wall_s": round(wall, 1), "steps_per_s": round(steps / wall, 1) if wall > 0 else None}


def current_host_label() -> str:
    """This machine as a record's `host` would describe it, at the workers' thread count."""
    from common.machine import host_label
    from evaluation.rollout import eval_threads, this_host

    return host_label(this_host(eval_threads()))


def other_hosts(records: Iterable[dict[str, Any]], here: str) -> dict[str, int]:
    """{host label: count} of the stored records made on another host than `here` (records made
    before hosts were kept are not counted: nothing says where they ran)."""
    from common.machine import NO_HOST
    from evaluation.report import summarise_hosts

    return {h["host"]: h["records"] for h in summarise_hosts(records) if h["host"] not in (here, NO_HOST)}


def _check_versions(cfg: SweepConfig, store: ResultsStore) -> None:
    """Refuse to resume into results made by other weights (or another temporal-ensembling decay,
    or another gripper_output of the same weights) of the same method name."""
    from evaluation.weights_id import checkpoint_id, record_id
    from policy.checkpoint import read_model_config

    for m in cfg.methods:
        mine = [r for r in store.records.values() if r["method"] == m.name]
        if not mine:
            continue
        now = checkpoint_id(Path(m.checkpoint))
        other = sorted({"none recorded" if i is None else str(i)
                        for i in map(record_id, mine) if i is None or not i.same_as(now)})
        if other:
            raise ResultsStoreError(f"{store.path}: method {m.name} has results from weights {other}, "
                                    f"its checkpoint {m.checkpoint} is now {now}; use another --out")
        grippers = {r.get("gripper_output", "continuous") for r in mine}
        now_gripper = read_model_config(Path(m.checkpoint)).gripper_output
        if grippers != {now_gripper}:
            raise ResultsStoreError(f"{store.path}: method {m.name} has results with gripper_output "
                                    f"{sorted(grippers)}, its checkpoint {m.checkpoint} now says {now_gripper!r} "
                                    f"(same weights, executed differently); use another --out")
        decays = {float(r.get("ensemble_decay", 0.0)) for r in mine}
        if decays != {m.ensemble_decay}:
            raise ResultsStoreError(f"{store.path}: method {m.name} has results with ensemble_decay "
                                    f"{sorted(decays)}, this sweep uses {m.ensemble_decay}; use another --out")


def _run_inline(groups: list[tuple[MethodSpec, list[EpisodeJob]]], cfg: SweepConfig,
                record: Callable[[dict[str, Any]], None]) -> None:
    import torch

    from evaluation.rollout import EnvPool, PolicyRunner, eval_threads, run_episodes

    # the workers' thread count, so that in-process results are the workers' bit for bit
    # (the trunk's batch-1 convolutions differ at two threads; evaluation/rollout.py)
    threads = torch.get_num_threads()
    torch.set_num_threads(eval_threads())
    runners: dict[str, PolicyRunner] = {}
    try:
        with EnvPool() as pool:
            for m, jobs in groups:
                if m.name not in runners:
                    runners.clear()
                    runners[m.name] = PolicyRunner(m)
                for rec in run_episodes(runners[m.name], jobs, pool, cfg.envs_per_worker, cfg.max_steps,
                                        drift=cfg.drift):
                    record(rec)
    finally:
        torch.set_num_threads(threads)


class _Worker:
    """One `python -m evaluation.worker` child and a thread that forwards its lines."""

    def __init__(self, index: int, inbox: "queue.Queue[tuple[int, dict[str, Any] | None]]") -> None:
        self.index = index
        root = Path(__file__).resolve().parents[1]
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen([sys.executable, "-m", "evaluation.worker"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, bufsize=1, env=env, cwd=os.getcwd())
        self.busy = False
        self._thread = threading.Thread(target=self._read, args=(inbox,), daemon=True)
        self._thread.start()

    def _read(self, inbox: "queue.Queue[tuple[int, dict[str, Any] | None]]") -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                inbox.put((self.index, json.loads(line)))
            except json.JSONDecodeError:
                inbox.put((self.index, {"type": "error", "message": f"bad protocol line {line[:200]!r}"}))
        inbox.put((self.index, None))  # EOF: the process ended

    def send(self, msg: dict[str, Any]) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(msg) + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        """Ask an idle worker to quit; kill it if it does not within 30 s."""
        if self.proc.poll() is None:
            try:
                self.send({"cmd": "quit"})
                self.proc.stdin.close()  # type: ignore[union-attr]
                self.proc.wait(timeout=30)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()

    def stop(self, timeout_s: float = 5.0) -> None:
        """End a worker now, busy or not (the sweep was interrupted): its unfinished episodes are
        not stored, so a resume runs them again."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._thread.join(timeout=timeout_s)  # every line it sent before it ended is in the inbox


def _store_finished(inbox: "queue.Queue[tuple[int, dict[str, Any] | None]]",
                    record: Callable[[dict[str, Any]], None]) -> None:
    """Record the episodes the workers finished and sent before they were stopped."""
    while True:
        try:
            _, msg = inbox.get_nowait()
        except queue.Empty:
            return
        if msg is not None and msg.get("type") == "result":
            record(msg["record"])


def _run_workers(groups: list[tuple[MethodSpec, list[EpisodeJob]]], cfg: SweepConfig,
                 record: Callable[[dict[str, Any]], None]) -> None:
    inbox: queue.Queue[tuple[int, dict[str, Any] | None]] = queue.Queue()
    n = min(cfg.workers, max(1, len(groups)))
    workers = [_Worker(i, inbox) for i in range(n)]
    pending = list(groups)
    errors: list[str] = []
    alive = n

    def dispatch(w: _Worker) -> None:
        if pending and not errors:
            m, jobs = pending.pop(0)
            w.send({"cmd": "run", "method": m.to_dict(), "jobs": [j.to_dict() for j in jobs],
                    "n_envs": cfg.envs_per_worker, "max_steps": cfg.max_steps, "drift": cfg.drift})
            w.busy = True
        else:
            w.busy = False

    interrupted = False
    try:
        while alive:
            try:
                # timed, so a signal the kernel delivered to a reader thread still reaches the main
                # thread's handler within a poll (common.shutdown.wait_for_stop has the same reason)
                idx, msg = inbox.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            w = workers[idx]
            if msg is None:
                alive -= 1
                if pending and not errors:
                    errors.append(f"worker {idx} exited with code {w.proc.wait()}")
                continue
            kind = msg.get("type")
            if kind == "result":
                record(msg["record"])
            elif kind in ("ready", "idle"):
                dispatch(w)
                if not w.busy:
                    w.close()
            elif kind == "error":
                errors.append(f"worker {idx}: {msg.get('message')}")
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        if interrupted:
            for w in workers:  # all at once: each takes up to a few tenths of a second to go
                if w.proc.poll() is None:
                    w.proc.terminate()
            for w in workers:
                w.stop()
            _store_finished(inbox, record)
        else:
            for w in workers:
                w.close()
    if errors:
        raise WorkerError("; ".join(errors))
