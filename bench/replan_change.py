"""How much the plan changes at each re-plan, per head and d_max, from sweep records (their `replan`
field, evaluation/rollout.py `ReplanStats`): the mean over episodes of each episode's per-re-plan
translation change and gripper change (action units), the translation change relative to the new
translation command's size (`command`), gripper flips per 100 re-plans, and the same split by
successful and failed episodes.  A diagnostic, not a feature: it asks whether the heads
re-plan more erratically with fresh features than with stale ones.

Usage: .venv/bin/python bench/replan_change.py [--json] NAME=DIR[+DIR...] ...
Records made before the sixteenth session have no `replan` and are skipped (counted).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any


def _mean(values: list[float]) -> float | None:
    return statistics.fmean(values) if values else None


def summarise(records: list[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """Per d_max: episodes, successes, mean translation / gripper change and flips per 100 re-plans,
    overall and for successes and failures apart."""
    out: dict[int, dict[str, Any]] = {}
    for d_max in sorted({r["d_max"] for r in records}):
        rows = [r for r in records if r["d_max"] == d_max and r["replan"]["n"]]
        entry: dict[str, Any] = {"episodes": len(rows), "successes": sum(r["success"] for r in rows)}
        for part, sel in (("all", rows), ("success", [r for r in rows if r["success"]]),
                          ("failure", [r for r in rows if not r["success"]])):
            n = sum(r["replan"]["n"] for r in sel)
            scaled = [r["replan"]["position"] / r["replan"]["command"] for r in sel
                      if r["replan"].get("command")]  # records of the sixteenth session's first sweeps lack it
            entry[part] = {"position": _mean([r["replan"]["position"] for r in sel]),
                           "relative": _mean(scaled),
                           "gripper": _mean([r["replan"]["gripper"] for r in sel]),
                           "flips_per_100": 100.0 * sum(r["replan"]["gripper_flips"] for r in sel) / n if n else None}
        out[d_max] = entry
    return out


def _load(spec: str) -> tuple[str, list[dict[str, Any]], int]:
    """One head's records (NAME=DIR[+DIR...], parsed as `eval compare` parses a head) and how many
    of them predate `replan`."""
    from evaluation.compare import parse_group
    from evaluation.errors import EvaluationError
    from evaluation.store import RESULTS_FILE, read_records

    try:
        group = parse_group(spec)
        if "=" not in spec or len(group.heads) != 1:
            raise EvaluationError(f"{spec!r}: expected NAME=DIR[+DIR...], one head")
        records = [r for d in group.heads[0] for r in read_records(Path(d) / RESULTS_FILE)]
    except (EvaluationError, OSError) as exc:
        raise SystemExit(f"error: {exc}") from None
    with_replan = [r for r in records if "replan" in r]
    return group.name, with_replan, len(records) - len(with_replan)


def _fmt(v: float | None, spec: str = ".3f") -> str:
    return "–" if v is None else format(v, spec)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("heads", nargs="+", metavar="NAME=DIR[+DIR...]")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    args = p.parse_args(argv)
    result = {}
    for spec in args.heads:
        name, records, skipped = _load(spec)
        result[name] = {"skipped_without_replan": skipped, "per_d_max": summarise(records)}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print("| head | d_max | episodes | successes | translation change | relative to the command | gripper change "
          "| flips / 100 re-plans | translation: success / failure | gripper: success / failure |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, res in result.items():
        for d_max, e in res["per_d_max"].items():
            a, s, f = e["all"], e["success"], e["failure"]
            print(f"| {name} | {d_max} | {e['episodes']} | {e['successes']} | {_fmt(a['position'])} | "
                  f"{_fmt(a['relative'])} | {_fmt(a['gripper'])} | {_fmt(a['flips_per_100'], '.2f')} | {_fmt(s['position'])} / "
                  f"{_fmt(f['position'])} | {_fmt(s['gripper'])} / {_fmt(f['gripper'])} |")
        if res["skipped_without_replan"]:
            print(f"({name}: {res['skipped_without_replan']} records without `replan` skipped)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
