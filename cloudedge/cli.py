"""The single `cloudedge` console script.

Each package owns its subcommands in a `<package>/commands.py` module exposing
`register(subparsers) -> None`.  Those modules must stay cheap to import: heavy imports
(torch, mujoco, zenoh) happen inside the handler a subcommand runs, so `cloudedge --help`
and light tools (record, replay, netem) start fast.

A handler is stored as `parser.set_defaults(handler=fn)` where `fn(args) -> int` returns
the process exit code.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
from collections.abc import Sequence
from types import FrameType

logger = logging.getLogger(__name__)

# Packages that contribute subcommands, in the order `--help` lists them.  A package whose
# `commands` module does not exist yet is skipped: a subcommand exists only when it works.
COMMAND_MODULES: tuple[str, ...] = (
    "sim.commands",
    "common.commands",
    "policy.commands",
    "cloud_server.commands",
    "edge_client.commands",
    "netem.commands",
    "evaluation.commands",
    "cloudedge.commands",
    "cloudedge.bench_commands",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cloudedge",
        description=(
            "Latency-tolerant cloud/edge VLA runtime over Eclipse Zenoh. "
            "Run `cloudedge <command> --help` for each command."
        ),
    )
    parser.add_argument(
        "--log-level",
        default="INFO",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="logging level for this process (default: INFO)",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="<command>")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name in (name, name.rsplit(".", 1)[0]):
                continue
            raise
        module.register(subparsers)
    return parser


class Terminated(KeyboardInterrupt):
    """Raised in the main thread by the first SIGTERM (see `terminate_as_interrupt`)."""


def _on_sigterm(_signum: int, _frame: FrameType | None) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut the cleanup short
    raise Terminated()


def terminate_as_interrupt() -> None:
    """Make SIGTERM unwind the main thread like Ctrl-C, so every handler's `finally` runs: a command
    that started child processes (`eval runtime`, `demo`, `eval sweep`) stops them instead of leaving
    them orphaned, as Python's default SIGTERM action (exit at once) did.  Commands that install
    their own handler (common.shutdown.stop_event_on_signals) replace this one."""
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _on_sigterm)


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's flush at exit does not raise on the closed pipe again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; its exit code.  A reader that goes away early (`cloudedge eval compare … | head`)
    ends the command with 141 (128 + SIGPIPE, as a shell tool killed by it) and no traceback; the handler's
    own `finally` blocks have run by then."""
    try:
        return _main(argv)
    except BrokenPipeError:
        _quiet_stdout()
        return 128 + signal.SIGPIPE


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    terminate_as_interrupt()
    try:
        return int(handler(args) or 0)
    except Terminated:
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
