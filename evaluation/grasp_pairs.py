"""What became of each grasp outcome when one head replaced another: a paired cross-table.

`cloudedge eval compare --grasp` pairs the base group's heads with another group's head by head
(as its McNemar test does) and, over the pick episodes both records of a pair carry a grasp summary
for, counts each (base category, this category) of evaluation.grasp.  A head that fails in a new way
can have lost successes or relabelled old failures; the cross-table says which (the thirty-sixth
session's question about the W = 41 head's never-closed picks, docs/training.md)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

from evaluation.compare import Group, GroupRecords, group_records
from evaluation.errors import EvalConfigError


@dataclass(frozen=True)
class GraspTransitions:
    """One group against the base on their paired pick episodes, summed over head pairs."""

    name: str
    base: str
    episodes: int  # paired pick episodes with a grasp summary in both records, over all head pairs
    counts: dict[tuple[str, str], int]  # (base category, this category) -> episodes

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "base": self.base, "episodes": self.episodes,
                "counts": [{"base": b, "this": t, "episodes": n} for (b, t), n in sorted(self.counts.items())]}


def is_pick_record(record: dict[str, Any]) -> bool:
    """The record has a grasp summary and its first goal is a pick (a push closes in the air on purpose;
    the report's grasp table counts the same episodes)."""
    grasp = record.get("grasp")
    return bool(grasp) and grasp.get("goal") != "PushTo"


def grasp_transitions(groups: Sequence[Group], method: str | None = None,
                      d_max: Collection[int] | None = None,
                      records: GroupRecords | None = None) -> list[GraspTransitions]:
    """Every group of the base's size against the base (the first), head i with base head i, on the
    episodes every head of every group finished (as compare_groups counts them, d_max filter included).
    `records`: load_group_records(groups, method, d_max), where the caller has it already."""
    from evaluation.grasp import classify

    if len(groups) < 2:
        raise EvalConfigError("--grasp needs a base and at least one other results dir or group")
    records = group_records(groups, method, d_max, records)
    common = set.intersection(*(set(head) for heads in records for head in heads))
    base = records[0]
    out = []
    for group, heads in zip(groups[1:], records[1:]):
        if len(heads) != len(base):
            continue
        counts: Counter[tuple[str, str]] = Counter()
        for b, h in zip(base, heads):
            for k in common:
                rb, rh = b[k], h[k]
                if is_pick_record(rb) and is_pick_record(rh):
                    counts[(classify(bool(rb["success"]), rb["grasp"]),
                            classify(bool(rh["success"]), rh["grasp"]))] += 1
        out.append(GraspTransitions(group.name, groups[0].name, sum(counts.values()), dict(counts)))
    if not out:
        raise EvalConfigError("--grasp pairs heads: no group has as many heads as the base "
                              f"({len(base)})")
    if not any(t.episodes for t in out):
        raise EvalConfigError("--grasp: no paired pick episode has a grasp summary in both records "
                              "(records made before the grasp diagnostic, or push tasks only)")
    return out


def format_grasp_transitions(rows: Sequence[GraspTransitions]) -> str:
    """One markdown cross-table per group: the base's category down, this group's across."""
    from evaluation.grasp import CATEGORIES, CATEGORY_LABELS

    parts = []
    for t in rows:
        used_b = [c for c in CATEGORIES if any(t.counts.get((c, x), 0) for x in CATEGORIES)]
        used_t = [c for c in CATEGORIES if any(t.counts.get((x, c), 0) for x in CATEGORIES)]
        lines = [f"Grasp outcome of {t.name} (across) where {t.base} had each (down), {t.episodes} paired "
                 "pick episodes (evaluation/grasp.py categories; pushes left out):", "",
                 f"| {t.base} \\ {t.name} | " + " | ".join(CATEGORY_LABELS[c] for c in used_t) + " | total |",
                 "|" + "---|" * (len(used_t) + 2)]
        for b in used_b:
            cells = [t.counts.get((b, c), 0) for c in used_t]
            lines.append(f"| {CATEGORY_LABELS[b]} | " + " | ".join(map(str, cells)) + f" | {sum(cells)} |")
        totals = [sum(t.counts.get((b, c), 0) for b in used_b) for c in used_t]
        lines.append("| total | " + " | ".join(map(str, totals)) + f" | {t.episodes} |")
        parts.append("\n".join(lines))
    return "\n\n".join(parts)
