"""Where each head's first grasps land, task by task.

`cloudedge eval compare --landing` reads, for every head and task, the first close of each paired
pick episode (evaluation/grasp.py's ground truth): how many episodes closed at all, how many of
those first closes were within NEAR_M of the target, the median distance from it, and the per-axis
median of the target's offset from the hand (target − EE, world x and y).  A task one head solves
and another does not can be the same landing with a bias added, a wider scatter, or closes
withheld; the suite-level grasp table of `eval report` pools the tasks and cannot tell these apart
(the thirty-seventh session's question about `pick_cube_in_front_of_bowl_onto_plate`,
docs/training.md)."""

from __future__ import annotations

import statistics
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

from evaluation.compare import EPISODE_FIELDS, Group, load_head_records
from evaluation.errors import EvalConfigError
from evaluation.grasp_pairs import is_pick_record

_TASK = EPISODE_FIELDS.index("task")


@dataclass(frozen=True)
class TaskLanding:
    """One head's first closes on one task's paired pick episodes."""

    group: str
    head: int  # index of the head in its group
    task: str
    episodes: int  # paired pick episodes with a grasp summary
    successes: int
    closes: int  # episodes that commanded the gripper closed at least once
    near: int  # first closes within NEAR_M of the target (xy)
    median_cm: float | None  # median xy distance of the first close from the target; None for no close
    offset_median_cm: tuple[float, float] | None  # per-axis median of target − hand at the first close

    @property
    def label(self) -> str:
        return f"{self.group} #{self.head}"

    def to_dict(self) -> dict[str, Any]:
        return {"group": self.group, "head": self.head, "task": self.task, "episodes": self.episodes,
                "successes": self.successes, "closes": self.closes, "near": self.near,
                "median_cm": self.median_cm,
                "offset_median_cm": None if self.offset_median_cm is None else list(self.offset_median_cm)}


def task_landings(groups: Sequence[Group], method: str | None = None,
                  d_max: Collection[int] | None = None) -> list[TaskLanding]:
    """Every head of every group, every task, on the episodes every head of every group finished (as
    compare_groups counts them, d_max filter included) whose records of all heads carry a pick's grasp
    summary."""
    from evaluation.grasp import NEAR_M

    if not groups:
        raise EvalConfigError("--landing needs at least one results dir or group")
    records = [[load_head_records(h, method, d_max) for h in g.heads] for g in groups]
    heads = [head for group_heads in records for head in group_heads]
    common = set.intersection(*(set(head) for head in heads))
    picks = sorted(k for k in common if all(is_pick_record(head[k]) for head in heads))
    if not picks:
        raise EvalConfigError("--landing: no paired pick episode has a grasp summary in every record "
                              "(records made before the grasp diagnostic, or push tasks only)")
    tasks = sorted({k[_TASK] for k in picks})
    out = []
    for group, group_heads in zip(groups, records):
        for i, head in enumerate(group_heads):
            for task in tasks:
                recs = [head[k] for k in picks if k[_TASK] == task]
                firsts = [r["grasp"]["first_close"] for r in recs if r["grasp"].get("first_close")]
                dists = [f["target_xy_m"] for f in firsts]
                offsets = [f["offset_xy_m"] for f in firsts if "offset_xy_m" in f]
                out.append(TaskLanding(
                    group.name, i, task, len(recs), sum(bool(r["success"]) for r in recs), len(firsts),
                    sum(d <= NEAR_M for d in dists),
                    round(100.0 * statistics.median(dists), 2) if dists else None,
                    (round(100.0 * statistics.median(o[0] for o in offsets), 2),
                     round(100.0 * statistics.median(o[1] for o in offsets), 2)) if offsets else None))
    return out


def format_task_landings(rows: Sequence[TaskLanding]) -> str:
    """One markdown table, a row per task and head."""
    from evaluation.grasp import NEAR_M

    def cm(v: float | None) -> str:
        return "–" if v is None else f"{v:.1f} cm"

    lines = ["Where the first closes land, per task (paired pick episodes; target − hand in world x, y: x away "
             "from the robot's base, y to its left; evaluation/grasp.py):", "",
             f"| task | head | pick episodes | successes | closed | first close within {NEAR_M * 100:.1f} cm "
             "| first close from target, median | target − hand x / y, median |",
             "|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: r.task):
        bias = "–" if r.offset_median_cm is None else f"{r.offset_median_cm[0]:+.1f} / {r.offset_median_cm[1]:+.1f} cm"
        lines.append(f"| {r.task} | {r.label} | {r.episodes} | {r.successes} | {r.closes} | {r.near} | "
                     f"{cm(r.median_cm)} | {bias} |")
    return "\n".join(lines)
