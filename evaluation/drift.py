"""Closed-loop drift from sweep records (`cloudedge eval sweep --drift`, summarised by `cloudedge eval
drift`): per head and d_max, the mean over episodes of each episode's D_h, D_a, first-action D_a and
κ (evaluation.rollout.DriftStats: its stale queries against the plan from the current frame's feature,
on the states the policy itself visits), with 95% t-intervals across episodes, and D_a split by the
episode's outcome.  The offline diagnostics (`eval diagnose`) measure the same quantities on demo
states; docs/training.md has where the two disagree."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from evaluation.compare import choose_method, parse_group
from evaluation.diagnose import mean_ci95
from evaluation.errors import EvalConfigError, ResultsStoreError
from evaluation.store import RESULTS_FILE, read_records

METRICS: tuple[str, ...] = ("d_h", "d_a", "d_a_first", "kappa")


@dataclass(frozen=True)
class DriftRow:
    """One head at one d_max: episodes with a stale query, their successes, and per metric (mean, ±95 %)."""

    head: str
    d_max: int
    episodes: int
    successes: int
    stale_queries: int
    d_h: tuple[float, float]
    d_a: tuple[float, float]
    d_a_first: tuple[float, float]
    kappa: tuple[float, float]
    d_a_success: float | None  # mean D_a over the successful episodes (None without one)
    d_a_failure: float | None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def parse_head(text: str) -> tuple[str, tuple[Path, ...]]:
    """`DIR` or `NAME=DIR[+DIR...]` → (name, dirs): `eval compare`'s group syntax, one head only."""
    try:
        group = parse_group(text)
    except EvalConfigError:
        group = None
    if group is None or len(group.heads) != 1:
        raise EvalConfigError(f"{text!r}: expected DIR or NAME=DIR[+DIR...]")
    return group.name, group.heads[0]


def head_records(dirs: Sequence[Path], method: str | None) -> list[dict[str, Any]]:
    """The records of one method (the only one there, or `method`) that carry drift, from `dirs`."""
    records: list[dict[str, Any]] = []
    for d in dirs:
        path = Path(d) / RESULTS_FILE
        if not path.is_file():
            raise ResultsStoreError(f"{path}: no results file (run `cloudedge eval sweep --drift --out {d}`)")
        records += list(read_records(path))
    where = "+".join(map(str, dirs))
    methods = {r["method"] for r in records if "drift" in r}
    if not methods:
        raise EvalConfigError(f"{where}: no record carries drift; sweep a vision head with "
                              f"`cloudedge eval sweep --drift`")
    method = choose_method(methods, method, f"{where} (records with drift)")
    return [r for r in records if r["method"] == method and "drift" in r]


def summarise(head: str, records: Iterable[dict[str, Any]]) -> list[DriftRow]:
    """One row per d_max with at least one stale query (d_max = 0 has none)."""
    by_d: dict[int, list[dict[str, Any]]] = {}
    for r in records:
        if r["drift"]["n"]:
            by_d.setdefault(int(r["d_max"]), []).append(r)
    rows = []
    for d_max, recs in sorted(by_d.items()):
        def mean_of(name: str, rs: list[dict[str, Any]]) -> tuple[float, float]:
            return mean_ci95([r["drift"][name] for r in rs])

        wins = [r for r in recs if r["success"]]
        losses = [r for r in recs if not r["success"]]
        rows.append(DriftRow(head, d_max, len(recs), len(wins), sum(r["drift"]["n"] for r in recs),
                             *(mean_of(m, recs) for m in METRICS),
                             mean_of("d_a", wins)[0] if wins else None,
                             mean_of("d_a", losses)[0] if losses else None))
    return rows


def format_rows(rows: Sequence[DriftRow]) -> str:
    """A markdown table of `rows`."""
    def ci(v: tuple[float, float], digits: int) -> str:
        return f"{v[0]:.{digits}f} ± {v[1]:.{digits}f}"

    def opt(v: float | None) -> str:
        return "–" if v is None else f"{v:.4f}"

    lines = ["| head | d_max | episodes | successes | stale queries | D_h | D_a | D_a (first action) | κ "
             "| D_a, successes | D_a, failures |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.head} | {r.d_max} | {r.episodes} | {r.successes} | {r.stale_queries} | {ci(r.d_h, 4)} "
                     f"| {ci(r.d_a, 4)} | {ci(r.d_a_first, 4)} | {ci(r.kappa, 3)} | {opt(r.d_a_success)} "
                     f"| {opt(r.d_a_failure)} |")
    return "\n".join(lines)
