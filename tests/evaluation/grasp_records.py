"""Hand-made sweep records with grasp summaries (evaluation/grasp.py's shape), for the tests of
`eval compare --grasp` and `--landing`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

NO_CLOSE: dict[str, Any] = {"goal": "PickPlace", "target": "red_cube", "target_lift_max_m": 0.0, "first_close": None}
PUSH: dict[str, Any] = {"goal": "PushTo", "target": "red_cube", "target_lift_max_m": 0.0, "first_close": None}


def write_grasp_records(d: Path, episodes: list[tuple[str, bool, dict[str, Any] | None]]) -> Path:
    """A results dir `d` whose results.jsonl holds one CloudEdge record per (task, success, grasp), the
    episodes numbered in order (suite goal, d_max 0, seed 0); a None grasp writes a record made
    before the grasp summary existed."""
    d.mkdir(parents=True, exist_ok=True)
    with open(d / "results.jsonl", "w") as fh:
        for e, (task, ok, grasp) in enumerate(episodes):
            rec: dict[str, Any] = {"method": "cloudedge", "suite": "goal", "task": task, "d_max": 0,
                                   "seed": 0, "episode": e, "success": ok}
            if grasp is not None:
                rec["grasp"] = grasp
            fh.write(json.dumps(rec) + "\n")
    return d
