"""Rollout worker process: `python -m evaluation.worker`, spoken to in JSON lines.

stdin  ← {"cmd": "run", "method": MethodSpec dict, "jobs": [EpisodeJob dict...], "n_envs": int,
          "max_steps": int | null, "drift": bool (absent = false)}  or  {"cmd": "quit"}
stdout → {"type": "ready"} once, {"type": "result", "record": {...}} per finished episode,
         {"type": "idle"} after each run, {"type": "error", "message": str} on a failed run.
The protocol owns the original stdout; anything else the process prints goes to stderr.  Each
worker owns its environments (EGL contexts live in the thread that made them) and loaded models.
It ignores SIGINT (its parent stops it with SIGTERM) and exits by itself when its parent is gone.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import threading
import time
from typing import Any, TextIO

logger = logging.getLogger(__name__)


def _protocol_stream() -> TextIO:
    """Keep fd 1 for the protocol and point everything else at stderr."""
    fd = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return os.fdopen(fd, "w", buffering=1)


def _exit_when_orphaned(poll_s: float = 1.0) -> None:
    """End this process once its parent is gone (killed, so it could not stop us): a busy worker
    would otherwise run its group of episodes to the end for nobody.  Polls from a daemon thread."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)  # the results it would send have no reader; nothing of ours to flush

    threading.Thread(target=watch, name="orphan-watch", daemon=True).start()


def main() -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    # Ctrl-C reaches the whole process group; the parent sweep decides, and stops us with SIGTERM
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_when_orphaned()
    out = _protocol_stream()
    logging.basicConfig(level=os.environ.get("CLOUDEDGE_EVAL_LOG", "WARNING"), stream=sys.stderr,
                        format="%(asctime)s worker %(process)d %(levelname)s %(name)s: %(message)s")
    import torch

    from evaluation.methods import MethodSpec
    from evaluation.rollout import EnvPool, EpisodeJob, PolicyRunner, eval_threads, run_episodes

    torch.set_num_threads(eval_threads())

    def send(msg: dict[str, Any]) -> None:
        out.write(json.dumps(msg) + "\n")
        out.flush()

    runners: dict[str, PolicyRunner] = {}
    send({"type": "ready", "pid": os.getpid()})
    with EnvPool() as pool:
        for line in sys.stdin:
            msg = json.loads(line)
            if msg.get("cmd") == "quit":
                break
            try:
                spec = MethodSpec.from_dict(msg["method"])
                key = json.dumps(spec.to_dict(), sort_keys=True)
                if key not in runners:
                    runners.clear()  # one model resident at a time
                    runners[key] = PolicyRunner(spec)
                jobs = [EpisodeJob(**j) for j in msg["jobs"]]
                for rec in run_episodes(runners[key], jobs, pool, n_envs=int(msg["n_envs"]),
                                        max_steps=msg.get("max_steps"), drift=bool(msg.get("drift", False))):
                    send({"type": "result", "record": rec})
            except Exception as exc:  # report, then stay available: the parent decides
                logger.exception("run failed")
                send({"type": "error", "message": f"{type(exc).__name__}: {exc}"})
            send({"type": "idle"})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
