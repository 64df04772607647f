"""The console script builds its parser from every package's `commands` module."""

from __future__ import annotations

import subprocess
import sys

from cloudedge.cli import build_parser


def test_help_lists_registered_commands() -> None:
    parser = build_parser()
    help_text = parser.format_help()
    assert "cloudedge" in help_text


def test_no_command_prints_help_and_fails() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "cloudedge"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert "usage: cloudedge" in proc.stdout


_SIGTERM_CHILD = r"""
import sys, time
from pathlib import Path
import cloudedge.cli as cli

out = Path(sys.argv[1])

def handler(_args):
    try:
        out.joinpath("ready").touch()
        time.sleep(60)
    finally:  # a command's cleanup (stopping its child processes, closing files)
        out.joinpath("cleaned").touch()
    return 0

parser = cli.build_parser()
parser.set_defaults(handler=handler)
cli.build_parser = lambda: parser  # main() with this one fake command
sys.exit(cli.main([]))
"""


def test_sigterm_runs_the_command_cleanup_and_exits_143(tmp_path) -> None:
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-c", _SIGTERM_CHILD, str(tmp_path)])
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "ready").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "child did not start"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 128 + signal.SIGTERM
    finally:
        proc.kill()
    assert (tmp_path / "cleaned").exists()


def test_a_closed_stdout_pipe_ends_the_command_with_141_and_no_traceback(tmp_path) -> None:
    """`cloudedge … | head` closes the pipe early: the command stops quietly, as a shell tool does."""
    import json
    import os

    store = tmp_path / "run"
    store.mkdir()
    (store / "results.jsonl").write_text(json.dumps({"method": "cloudedge", "suite": "goal", "task": "goal/t",
                                                     "d_max": 0, "seed": 0, "episode": 0, "success": True}) + "\n")
    read_end, write_end = os.pipe()
    os.close(read_end)  # no reader: the first write fails with EPIPE
    try:
        proc = subprocess.run([sys.executable, "-m", "cloudedge", "eval", "compare", str(store), str(store)],
                              stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(write_end)
    assert proc.returncode == 141, proc.stderr
    assert "Traceback" not in proc.stderr and "BrokenPipeError" not in proc.stderr
