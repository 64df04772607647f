"""Where each head's first grasps land and where its lifted targets are let go, task by task.

`cloudedge eval compare --landing` reads, for every head and task, the first close of each paired
pick episode (evaluation/grasp.py's ground truth): how many episodes closed at all, how many of
those first closes were within NEAR_M of the target, the median distance from it, and the per-axis
median of the target's offset from the hand (target − EE, world x and y).  A task one head solves
and another does not can be the same landing with a bias added, a wider scatter, or closes
withheld; the suite-level grasp table of `eval report` pools the tasks and cannot tell these apart.
Then the place phase: how many episodes lifted the target, how many of those let it go and did not
finish (the grasp category "lifted"), and for those the median distance of the target from the
place site at the first release: a head that drops the cube soon after the lift, far from the
plate, fails differently from one that misses the grasp (the thirty-seventh session's reading of
the paired-frame window, docs/training.md, "Where the window acts")."""

from __future__ import annotations

import statistics
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

from evaluation.compare import EPISODE_FIELDS, Group, GroupRecords, group_records
from evaluation.errors import EvalConfigError
from evaluation.grasp_pairs import is_pick_record

_TASK = EPISODE_FIELDS.index("task")
ALL_TASKS = "all pick tasks"  # the task of each head's pooled row (when there is more than one task)


@dataclass(frozen=True)
class TaskLanding:
    """One head's first closes and lifts on one task's paired pick episodes (or all of them, ALL_TASKS)."""

    group: str
    head: int  # index of the head in its group
    task: str
    episodes: int  # paired pick episodes with a grasp summary
    successes: int
    closes: int  # episodes that commanded the gripper closed at least once
    near: int  # first closes within NEAR_M of the target (xy)
    median_cm: float | None  # median xy distance of the first close from the target; None for no close
    offset_median_cm: tuple[float, float] | None  # per-axis median of target − hand at the first close
    lifted: int  # episodes that lifted the target (LIFTED_M)
    dropped: int  # of those, failed ones that opened after the lift (grasp category "lifted")
    release_site_median_cm: float | None  # of the dropped, target from the place site at the first release

    @property
    def label(self) -> str:
        return f"{self.group} #{self.head}"

    def to_dict(self) -> dict[str, Any]:
        return {"group": self.group, "head": self.head, "task": self.task, "episodes": self.episodes,
                "successes": self.successes, "closes": self.closes, "near": self.near,
                "median_cm": self.median_cm,
                "offset_median_cm": None if self.offset_median_cm is None else list(self.offset_median_cm),
                "lifted": self.lifted, "dropped": self.dropped, "release_site_median_cm": self.release_site_median_cm}


def task_landings(groups: Sequence[Group], method: str | None = None,
                  d_max: Collection[int] | None = None, records: GroupRecords | None = None) -> list[TaskLanding]:
    """Every head of every group, every task (then, with more than one task, every pick task pooled as
    ALL_TASKS), on the episodes every head of every group finished (as compare_groups counts them,
    d_max filter included) whose records of all heads carry a pick's grasp summary.  `records`:
    load_group_records(groups, method, d_max), where the caller has it already."""
    if not groups:
        raise EvalConfigError("--landing needs at least one results dir or group")
    records = group_records(groups, method, d_max, records)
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
            for task in tasks + ([ALL_TASKS] if len(tasks) > 1 else []):
                recs = [head[k] for k in picks if task in (ALL_TASKS, k[_TASK])]
                out.append(_landing(group.name, i, task, recs))
    return out


def _landing(group: str, head: int, task: str, recs: Sequence[dict[str, Any]]) -> TaskLanding:
    """One head's TaskLanding over these pick records."""
    from evaluation.grasp import LIFTED_M, NEAR_M, classify

    def cm(values: Sequence[float]) -> float:
        return round(100.0 * statistics.median(values), 2)

    firsts = [r["grasp"]["first_close"] for r in recs if r["grasp"].get("first_close")]
    dists = [f["target_xy_m"] for f in firsts]
    offsets = [f["offset_xy_m"] for f in firsts if "offset_xy_m" in f]
    dropped = [r for r in recs if classify(bool(r["success"]), r["grasp"]) == "lifted"]
    releases = [r["grasp"]["first_release"]["site_xy_m"] for r in dropped if r["grasp"].get("first_release")]
    return TaskLanding(group, head, task, len(recs), sum(bool(r["success"]) for r in recs), len(firsts),
                       sum(d <= NEAR_M for d in dists), cm(dists) if dists else None,
                       (cm([o[0] for o in offsets]), cm([o[1] for o in offsets])) if offsets else None,
                       sum(r["grasp"]["target_lift_max_m"] >= LIFTED_M for r in recs), len(dropped),
                       cm(releases) if releases else None)


def format_task_landings(rows: Sequence[TaskLanding]) -> str:
    """One markdown table, a row per task and head, the pooled rows last."""
    from evaluation.grasp import NEAR_M

    def cm(v: float | None) -> str:
        return "–" if v is None else f"{v:.1f} cm"

    lines = ["Where the first closes land and the lifted targets are let go, per task (paired pick episodes; "
             "target − hand in world x, y: x away from the robot's base, y to its left; evaluation/grasp.py):", "",
             f"| task | head | pick episodes | successes | closed | first close within {NEAR_M * 100:.1f} cm "
             "| first close from target, median | target − hand x / y, median | lifted the target "
             "| let it go, did not finish | those: target from the place site at the release, median |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r.task == ALL_TASKS, r.task)):
        bias = "–" if r.offset_median_cm is None else f"{r.offset_median_cm[0]:+.1f} / {r.offset_median_cm[1]:+.1f} cm"
        lines.append(f"| {r.task} | {r.label} | {r.episodes} | {r.successes} | {r.closes} | {r.near} | "
                     f"{cm(r.median_cm)} | {bias} | {r.lifted} | {r.dropped} | {cm(r.release_site_median_cm)} |")
    return "\n".join(lines)
