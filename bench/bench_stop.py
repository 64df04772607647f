"""How long a long command takes to stop on a signal, and what it keeps.

    .venv/bin/python bench/bench_stop.py [--what sweep,train,vlash] [--signal SIGTERM] [--rounds 3] [--json]

`sweep`: `cloudedge eval sweep` of checkpoints/cloudedge on the pilot suite (2 workers, episodes of
up to 400 steps); once its first episode is stored, the signal goes to the sweep (SIGINT: to its
whole process group, as Ctrl-C in a terminal would).  `train`: `cloudedge train --config single_path`
on one demo per task of data/demos (its feature cache built on the first round); once three log
lines are written, the signal goes to it.  `vlash`: `cloudedge eval train-vlash` from
checkpoints/single_path on the same demos, stopped the same way.  Reported per round: seconds from the signal to the exit,
the exit code, and what was kept (episodes stored; the step the resumable state holds).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "cloudedge"]


def _wait_for(predicate: Any, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if proc.poll() is not None:
            raise SystemExit(f"the command ended (code {proc.returncode}) before it could be stopped")
        if time.monotonic() > deadline:
            proc.kill()
            raise SystemExit(f"nothing to stop after {timeout_s} s")
        time.sleep(0.1)


def _stop(proc: subprocess.Popen, sig: signal.Signals) -> tuple[float, int]:
    t0 = time.monotonic()
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    proc.wait(timeout=300)
    return time.monotonic() - t0, proc.returncode


def _lines(path: Path) -> int:
    return path.read_text().count("\n") if path.is_file() else 0


def sweep_round(tmp: Path, sig: signal.Signals) -> dict[str, Any]:
    out = tmp / "sweep"
    cmd = [*CLI, "eval", "sweep", "--methods", "cloudedge", "--ckpt", "cloudedge=checkpoints/cloudedge",
           "--suites", "pilot", "--d-max", "0,5", "--episodes", "6", "--seeds", "0,1", "--max-steps", "400",
           "--workers", "2", "--out", str(out), "--no-progress", "--no-report"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    _wait_for(lambda: _lines(out / "results.jsonl") >= 1, proc, 600)
    wall, code = _stop(proc, sig)
    return {"what": "sweep", "exit_s": round(wall, 2), "code": code, "episodes_stored": _lines(out / "results.jsonl")}


def train_round(tmp: Path, sig: signal.Signals) -> dict[str, Any]:
    out = tmp / "train"
    cmd = [*CLI, "train", "--config", "single_path", "--demos", "data/demos", "--max-episodes-per-task", "1",
           "--steps", "400", "--threads", "1", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    _wait_for(lambda: _lines(out / "train_log.jsonl") >= 3, proc, 600)
    logged = json.loads((out / "train_log.jsonl").read_text().splitlines()[-1])["step"]
    wall, code = _stop(proc, sig)
    state = out / "train_state.json"
    saved = json.loads(state.read_text())["step"] if state.is_file() else None
    return {"what": "train", "exit_s": round(wall, 2), "code": code, "last_logged_step": logged,
            "state_step": saved}


def vlash_round(tmp: Path, sig: signal.Signals) -> dict[str, Any]:
    from safetensors import safe_open

    out = tmp / "vlash"
    cmd = [*CLI, "eval", "train-vlash", "--demos", "data/demos", "--max-episodes-per-task", "1", "--steps", "400",
           "--threads", "1", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    _wait_for(lambda: _lines(out / "train_log.jsonl") >= 3, proc, 600)
    logged = json.loads((out / "train_log.jsonl").read_text().splitlines()[-1])["step"]
    wall, code = _stop(proc, sig)
    state, saved = out / "vlash_state.safetensors", None
    if state.is_file():
        with safe_open(str(state), "pt") as f:
            saved = json.loads(f.metadata()["cloudedge_vlash_state"])["step"]
    return {"what": "vlash", "exit_s": round(wall, 2), "code": code, "last_logged_step": logged,
            "state_step": saved}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--what", default="sweep,train", help="comma-separated: sweep, train, vlash (default sweep,train)")
    ap.add_argument("--signal", default="SIGTERM", choices=["SIGTERM", "SIGINT"])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    runs = {"sweep": sweep_round, "train": train_round, "vlash": vlash_round}
    what = [w.strip() for w in args.what.split(",") if w.strip()]
    bad = [w for w in what if w not in runs]
    if bad or not what:
        ap.error(f"--what {args.what!r}: unknown {bad}; valid: {', '.join(runs)}")
    sig = signal.Signals[args.signal]
    rows = []
    for w in what:
        for _ in range(args.rounds):
            with tempfile.TemporaryDirectory(prefix="bench_stop_") as tmp:
                rows.append(runs[w](Path(tmp), sig))
            if not args.json:
                print(json.dumps(rows[-1]), file=sys.stderr)
    if args.json:
        print(json.dumps({"signal": args.signal, "rounds": rows}))
    else:
        for w in what:
            mine = [r for r in rows if r["what"] == w]
            print(f"{w}: {args.signal} → exit in {', '.join(str(r['exit_s']) for r in mine)} s "
                  f"(codes {sorted({r['code'] for r in mine})})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
