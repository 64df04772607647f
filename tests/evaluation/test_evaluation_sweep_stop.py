"""Stopping a sweep: SIGTERM/SIGINT end it within seconds, its workers with it, the finished
episodes stored whole; and a worker whose parent was killed exits by itself."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from runtime_support import wait_until

from evaluation.store import RESULTS_FILE, read_records, record_key

ROOT = Path(__file__).resolve().parents[2]


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        out |= {int(c) for c in (task / "children").read_text().split()}
    return out


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _sweep_cmd(ckpt: Path, out: Path) -> list[str]:
    # 2 seeds × 2 d_max × 6 episodes of up to 400 steps: minutes of work, so it is busy when stopped
    return [sys.executable, "-m", "cloudedge", "eval", "sweep", "--methods", "cloudedge", "--ckpt", f"cloudedge={ckpt}",
            "--suites", "pilot", "--tasks-per-suite", "1", "--d-max", "0,5", "--episodes", "6", "--seeds", "0,1",
            "--max-steps", "400", "--workers", "2", "--envs-per-worker", "1", "--out", str(out), "--no-progress",
            "--no-report"]


def test_sigterm_stops_the_sweep_and_its_workers_keeping_finished_episodes(tiny_checkpoints, tmp_path) -> None:
    out = tmp_path / "stopped"
    proc = subprocess.Popen(_sweep_cmd(tiny_checkpoints["cloudedge"], out), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
    try:
        store = out / RESULTS_FILE
        assert wait_until(lambda: store.is_file() and store.read_text().count("\n") >= 1, timeout_s=240, poll_s=0.2), \
            "no episode finished"
        workers = _children(proc.pid)
        assert len(workers) == 2, workers
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)  # before: the parent waited up to 30 s for each busy worker
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert "run the same command again to resume" in err
    assert wait_until(lambda: not any(map(_alive, workers)), timeout_s=10), "a worker outlived the sweep"
    records = list(read_records(out / RESULTS_FILE))
    assert 1 <= len(records) < 24, len(records)  # stopped part way, every stored line whole
    assert len({record_key(r) for r in records}) == len(records)
    assert all(json.loads(line) for line in (out / RESULTS_FILE).read_text().splitlines())


def test_a_worker_exits_when_its_parent_is_killed(tmp_path) -> None:
    # the test keeps the worker's stdin open, so only the orphan watch can end it (not EOF)
    read_fd, write_fd = os.pipe()
    launcher = ("import subprocess, sys, time\n"
                "w = subprocess.Popen([sys.executable, '-m', 'evaluation.worker'], stdin=int(sys.argv[1]),\n"
                "                     pass_fds=(int(sys.argv[1]),))\n"
                "print(w.pid, flush=True)\n"
                "time.sleep(600)\n")
    parent = subprocess.Popen([sys.executable, "-c", launcher, str(read_fd)], pass_fds=(read_fd,),
                              stdout=subprocess.PIPE, text=True, env=_env(), cwd=ROOT)
    os.close(read_fd)
    try:
        assert parent.stdout is not None
        worker = int(parent.stdout.readline())
        ready = parent.stdout.readline()  # the worker's protocol line, through the inherited stdout
        assert json.loads(ready)["type"] == "ready"
        parent.kill()
        parent.wait(timeout=10)
        assert wait_until(lambda: not _alive(worker), timeout_s=15, poll_s=0.1), "the orphaned worker kept running"
    finally:
        os.close(write_fd)
        if parent.poll() is None:
            parent.kill()
            parent.wait()
