"""Paired comparison of evaluation results.

Heads evaluated by `cloudedge eval sweep` with the same suites, d_max, evaluation seeds and
episodes saw the same initial states and delay streams, so they can be compared episode by
episode: McNemar's test on the episodes only one of them solved.  One recipe trained with several
seeds is a *group* of heads; two groups of equal size are paired head i with head i, every head's
episodes pooled.  One head's episodes may be spread over several sweeps (`DIR+DIR`, say one per
d_max or evaluation seed); they are merged, and an episode two of them disagree on is an error.
Only the episodes every compared head finished are counted."""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.machine import NO_HOST, host_label
from evaluation.errors import EvalConfigError, ResultsStoreError
from evaluation.store import KEY_FIELDS, RESULTS_FILE, read_records, record_key

EPISODE_FIELDS: tuple[str, ...] = tuple(f for f in KEY_FIELDS if f != "method")  # one episode, any head
EpisodeKey = tuple[Any, ...]  # values of EPISODE_FIELDS
_D_MAX = EPISODE_FIELDS.index("d_max")
_SUITE = EPISODE_FIELDS.index("suite")
_TASK = EPISODE_FIELDS.index("task")


@dataclass(frozen=True)
class Group:
    """A named set of heads (one recipe's training seeds), each head one or more results dirs."""

    name: str
    heads: tuple[tuple[Path, ...], ...]


@dataclass(frozen=True)
class GroupComparison:
    """A group against the base group on their common episodes."""

    name: str
    episodes: int  # common episodes per head
    successes: tuple[int, ...]  # per head
    only_base: int | None  # paired (not the base; equal group sizes only): successes of base heads alone
    only_this: int | None
    z: float | None  # McNemar's z, (only_this - only_base) / sqrt(only_this + only_base)
    p_value: float | None  # exact two-sided McNemar (binomial) p
    per_d_max: dict[int, tuple[int, ...]]  # successes per head at each d_max
    # paired groups only: (only_base, only_this, exact p) over each d_max's episodes
    paired_per_d_max: dict[int, tuple[int, int, float]] | None = None
    per_suite: dict[str, tuple[int, ...]] | None = None  # successes per head in each suite (all d_max)
    # paired groups only: (only_base, only_this, exact p) over each suite's episodes
    paired_per_suite: dict[str, tuple[int, int, float]] | None = None
    hosts: tuple[str, ...] = ()  # the kinds of host (host_label) its heads' compared records ran on, sorted
    # both groups of >= 2 heads (not the base itself): (p, smallest p possible) of training_permutation_p
    permutation: tuple[float, float] | None = None
    per_task: dict[str, tuple[int, ...]] | None = None  # successes per head in each task (all d_max)
    # as `permutation`, on each d_max's successes per head
    permutation_per_d_max: dict[int, tuple[float, float]] | None = None
    # paired groups only: (only_base, only_this, exact p) over each task's episodes
    paired_per_task: dict[str, tuple[int, int, float]] | None = None

    @property
    def mean(self) -> float:
        return statistics.fmean(self.successes)

    @property
    def std(self) -> float | None:
        """Sample std over the heads; None for one head (undefined)."""
        return statistics.stdev(self.successes) if len(self.successes) > 1 else None

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "episodes": self.episodes, "successes": list(self.successes),
                "mean": self.mean, "std": self.std, "only_base": self.only_base, "only_this": self.only_this,
                "z": self.z, "p_value": self.p_value,
                "per_d_max": {str(d): list(v) for d, v in sorted(self.per_d_max.items())},
                "paired_per_d_max": None if self.paired_per_d_max is None else {
                    str(d): {"only_base": a, "only_this": b, "p_value": pv}
                    for d, (a, b, pv) in sorted(self.paired_per_d_max.items())},
                "per_suite": None if self.per_suite is None else {s: list(v) for s, v in self.per_suite.items()},
                "paired_per_suite": None if self.paired_per_suite is None else {
                    s: {"only_base": a, "only_this": b, "p_value": pv}
                    for s, (a, b, pv) in self.paired_per_suite.items()},
                "hosts": list(self.hosts),
                "training_permutation_p": None if self.permutation is None else self.permutation[0],
                "training_permutation_min_p": None if self.permutation is None else self.permutation[1],
                "training_permutation_p_per_d_max": None if self.permutation_per_d_max is None else {
                    str(d): pv for d, (pv, _) in sorted(self.permutation_per_d_max.items())},
                "per_task": None if self.per_task is None else {t: list(v) for t, v in self.per_task.items()},
                "paired_per_task": None if self.paired_per_task is None else {
                    t: {"only_base": a, "only_this": b, "p_value": pv}
                    for t, (a, b, pv) in self.paired_per_task.items()}}


def parse_group(text: str) -> Group:
    """`HEAD` (a group of one, named after it) or `NAME=HEAD[,HEAD...]`; a HEAD is `DIR[+DIR...]`."""
    name, sep, rest = text.partition("=")
    heads = [h for h in (rest if sep else text).split(",") if h.strip()]
    parts = [h.split("+") for h in heads]
    if not heads or (sep and not name.strip()) or any(not d.strip() for h in parts for d in h):
        raise EvalConfigError(f"{text!r}: expected HEAD or NAME=HEAD[,HEAD...], a HEAD being DIR[+DIR...]")
    return Group(name.strip() if sep else text, tuple(tuple(Path(d.strip()) for d in h) for h in parts))


def parse_d_max_filter(text: str | None) -> frozenset[int] | None:
    """`--d-max 0,40` as a set of delay bounds in steps; None (no filter) for None."""
    if text is None:
        return None
    try:
        values = frozenset(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise EvalConfigError(f"--d-max {text!r}: expected comma-separated integers (steps), e.g. 0,40") from None
    if not values or min(values) < 0:
        raise EvalConfigError(f"--d-max {text!r}: expected one or more d_max values >= 0")
    return values


def choose_method(methods: Iterable[str], method: str | None, where: str) -> str:
    """`method` if `where` holds it, else the only method there; EvalConfigError naming the choices."""
    names = sorted(set(methods))
    if method is None:
        if len(names) != 1:
            raise EvalConfigError(f"{where} holds methods {names}; pass --method (one of them)")
        return names[0]
    if method not in names:
        raise EvalConfigError(f"--method {method!r} is not in {where}; valid: {', '.join(names)}")
    return method


def _method_records(results_dir: Path, method: str | None) -> list[dict[str, Any]]:
    """The records of one method in a results dir (the only method there, or `method`)."""
    path = Path(results_dir) / RESULTS_FILE
    if not path.is_file():
        raise ResultsStoreError(f"{path}: no results file (run `cloudedge eval sweep --out {results_dir}`)")
    records = list(read_records(path))
    method = choose_method({r["method"] for r in records}, method, str(results_dir))
    chosen = [r for r in records if r["method"] == method]
    for r in chosen:
        if not isinstance(r.get("success"), bool):
            raise ResultsStoreError(f"{path}: a record of episode {r['episode']} has no boolean 'success'")
    return chosen


def load_outcomes(results_dir: Path, method: str | None = None) -> dict[EpisodeKey, bool]:
    """Success per episode of one method in a results dir (the only method there, or `method`)."""
    return {record_key(r, EPISODE_FIELDS): r["success"] for r in _method_records(results_dir, method)}


def load_head_records(dirs: Sequence[Path], method: str | None = None,
                      d_max: Collection[int] | None = None) -> dict[EpisodeKey, dict[str, Any]]:
    """One head's episode records from the sweeps it was run in, keyed by episode (only those at the
    given d_max values, if any).  The sweeps must have run the same weights (each record's
    `weights_sha`, evaluation.weights_id), and an episode two of them hold must have the same outcome
    (the first sweep's record is kept)."""
    from evaluation.weights_id import WeightsId, distinct_weights, record_id

    merged: dict[EpisodeKey, dict[str, Any]] = {}
    found: dict[WeightsId, Path] = {}
    for d in dirs:
        for r in _method_records(d, method):
            if d_max is not None and int(r["d_max"]) not in d_max:
                continue
            rid = record_id(r)
            if rid is not None:
                found.setdefault(rid, d)
            key = record_key(r, EPISODE_FIELDS)
            if merged.setdefault(key, r)["success"] != r["success"]:
                episode = ", ".join(f"{f} {v}" for f, v in zip(EPISODE_FIELDS, key))
                raise EvalConfigError(f"{' + '.join(map(str, dirs))}: the sweeps disagree on the episode "
                                      f"({episode}); are they the same head?")
    distinct = distinct_weights(found)
    if len(distinct) > 1:
        raise EvalConfigError(f"{' + '.join(map(str, dirs))}: one head's sweeps ran different weights "
                              f"({', '.join(f'{i} in {found[i]}' for i in distinct)})")
    return merged


GroupRecords = list[list[dict[EpisodeKey, dict[str, Any]]]]  # per group, per head: load_head_records' result


def load_group_records(groups: Sequence[Group], method: str | None = None,
                       d_max: Collection[int] | None = None) -> GroupRecords:
    """Every head's records of every group (load_head_records, its checks and d_max filter): what
    compare_groups, grasp_transitions and task_landings read, loaded once for all three."""
    return [[load_head_records(h, method, d_max) for h in g.heads] for g in groups]


def group_records(groups: Sequence[Group], method: str | None, d_max: Collection[int] | None,
                  records: GroupRecords | None) -> GroupRecords:
    """`records` if given (one list of heads per group, as many as each group has), else loaded."""
    if records is None:
        return load_group_records(groups, method, d_max)
    if [len(heads) for heads in records] != [len(g.heads) for g in groups]:
        raise EvalConfigError(f"records: {[len(h) for h in records]} heads per group, the groups have "
                              f"{[len(g.heads) for g in groups]}")
    return records


def load_head(dirs: Sequence[Path], method: str | None = None) -> dict[EpisodeKey, bool]:
    """Success per episode of one head (load_head_records' checks)."""
    return {k: r["success"] for k, r in load_head_records(dirs, method).items()}


def host_warning(hosts: dict[str, list[str]]) -> str | None:
    """A warning when the compared records ran on more than one kind of host: an episode is bit for bit
    reproducible only on one (docs/design-notes.md), so the pairs then mix a head change with a host
    change.  None when every record names the same host (or none names one)."""
    known = sorted({h for hs in hosts.values() for h in hs if h != NO_HOST})
    if len(known) < 2:
        return None
    per = "; ".join(f"{name}: {', '.join(hs)}" for name, hs in hosts.items())
    return (f"the compared records ran on {len(known)} kinds of host ({per}). An episode is reproducible only "
            f"on one kind, so small differences may be the host's (measured in docs/training.md, the host check)")


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p: the binomial(n, 1/2) tail of the smaller discordant count, doubled."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def training_permutation_p(base: Sequence[int], other: Sequence[int]) -> tuple[float, float]:
    """Two-sided permutation test between recipes, each head (training) one unit: the share of the ways
    to split the pooled heads' success counts into groups of these sizes whose difference of means is
    at least the observed one (trainings are exchangeable when the recipe has no effect), and the
    smallest p any outcome could give with this many heads (2 / C(n, k) for equal groups, whose most
    extreme split has a mirror; 1 / C(n, k) otherwise).  Unlike McNemar's test on pooled episodes it
    counts the spread between trainings, and so it needs several trainings per recipe: with 2 and 2
    heads the smallest p is 1/3, with 4 and 4 it is 1/35."""
    if len(base) < 2 or len(other) < 2:
        raise EvalConfigError("a permutation test between trainings needs at least 2 heads in each group")
    pooled = [*base, *other]
    n, k = len(pooled), len(other)
    observed = abs(statistics.fmean(other) - statistics.fmean(base))
    splits = extreme = 0
    for chosen in itertools.combinations(range(n), k):
        picked = set(chosen)
        diff = abs(statistics.fmean(pooled[i] for i in chosen)
                   - statistics.fmean(pooled[i] for i in range(n) if i not in picked))
        splits += 1
        extreme += diff >= observed - 1e-9
    return extreme / splits, (2 if 2 * k == n else 1) / splits


def compare_groups(groups: Sequence[Group], method: str | None = None,
                   d_max: Collection[int] | None = None, records: GroupRecords | None = None) -> list[GroupComparison]:
    """Every group against the first, on the episodes every head of every group finished (only those at
    the given d_max values, if any).  `records`: load_group_records(groups, method, d_max), where the
    caller has it already."""
    if len(groups) < 2:
        raise EvalConfigError("compare needs a base and at least one other results dir or group")
    records = group_records(groups, method, d_max, records)
    outcomes = [[{k: r["success"] for k, r in head.items()} for head in heads] for heads in records]
    common = set.intersection(*(set(o) for heads in outcomes for o in heads))
    if not common:
        at = "" if d_max is None else f" at d_max {', '.join(map(str, sorted(d_max)))}"
        raise EvalConfigError(f"the results share no episode{at} (same suites, tasks, d_max, seeds and episodes)")
    keys = sorted(common)
    base = outcomes[0]
    rows = []
    for group, heads, head_records in zip(groups, outcomes, records):
        per_d: dict[int, list[int]] = {}
        per_s: dict[str, list[int]] = {}
        per_t: dict[str, list[int]] = {}
        for k in keys:
            per_d.setdefault(k[_D_MAX], [0] * len(heads))
            per_s.setdefault(k[_SUITE], [0] * len(heads))
            per_t.setdefault(k[_TASK], [0] * len(heads))
            for i, head in enumerate(heads):
                per_d[k[_D_MAX]][i] += head[k]
                per_s[k[_SUITE]][i] += head[k]
                per_t[k[_TASK]][i] += head[k]
        only_base = only_this = None
        z = p = None
        paired_d: dict[int, tuple[int, int, float]] | None = None
        paired_s: dict[str, tuple[int, int, float]] | None = None
        paired_t: dict[str, tuple[int, int, float]] | None = None
        if heads is not base and len(heads) == len(base):
            # discordant episodes per d_max and per suite (head i against base head i); the overall
            # test sums them
            discordant = {d_max: [0, 0] for d_max in per_d}
            discordant_s = {suite: [0, 0] for suite in per_s}
            discordant_t = {task: [0, 0] for task in per_t}
            for k in keys:
                for b, h in zip(base, heads):
                    if b[k] != h[k]:
                        discordant[k[_D_MAX]][h[k]] += 1
                        discordant_s[k[_SUITE]][h[k]] += 1
                        discordant_t[k[_TASK]][h[k]] += 1
            paired_d = {d: (a, c, mcnemar_exact_p(a, c)) for d, (a, c) in sorted(discordant.items())}
            paired_s = {s: (a, c, mcnemar_exact_p(a, c)) for s, (a, c) in discordant_s.items()}
            paired_t = {t: (a, c, mcnemar_exact_p(a, c)) for t, (a, c) in sorted(discordant_t.items())}
            only_base = sum(a for a, _ in discordant.values())
            only_this = sum(c for _, c in discordant.values())
            n = only_base + only_this
            z = (only_this - only_base) / math.sqrt(n) if n else 0.0
            p = mcnemar_exact_p(only_base, only_this)
        totals = tuple(sum(h[k] for k in keys) for h in heads)
        permutation = permutation_d = None
        if heads is not base and len(heads) >= 2 and len(base) >= 2:
            permutation = training_permutation_p([sum(h[k] for k in keys) for h in base], totals)
            base_d = {d: [sum(h[k] for k in keys if k[_D_MAX] == d) for h in base] for d in per_d}
            permutation_d = {d: training_permutation_p(base_d[d], per_d[d]) for d in sorted(per_d)}
        rows.append(GroupComparison(group.name, len(keys), totals,
                                    only_base, only_this, z, p, {d: tuple(v) for d, v in per_d.items()}, paired_d,
                                    {s: tuple(per_s[s]) for s in _in_suite_order(per_s)}, paired_s,
                                    tuple(sorted({host_label(h[k].get("host")) for h in head_records for k in keys})),
                                    permutation=permutation, per_task={t: tuple(per_t[t]) for t in sorted(per_t)},
                                    paired_per_task=paired_t, permutation_per_d_max=permutation_d))
    return rows


def comparison_hosts(rows: Sequence[GroupComparison]) -> dict[str, list[str]]:
    """Per compared group, the kinds of host of its compared records (host_warning's input)."""
    return {r.name: list(r.hosts) for r in rows}


def _in_suite_order(suites: Iterable[str]) -> list[str]:
    """The suites as sim.tasks lists them (spatial, object, goal, long, pilot), any other after."""
    from sim.tasks import SUITES

    return sorted(suites, key=lambda s: (SUITES.index(s) if s in SUITES else len(SUITES), s))


def _paired_cell(successes: tuple[int, ...], paired: tuple[int, int, float] | None) -> str:
    """A per-suite or per-task cell: successes per head, then (only base / only this, exact p) when paired."""
    cell = " / ".join(map(str, successes))
    if paired is not None:
        a, c, pv = paired
        cell += f" ({a} / {c}, p {pv:.3f})"
    return cell


def format_comparison(rows: Sequence[GroupComparison], per_task: bool = False) -> str:
    """A markdown table: successes per head, mean ± std, and the paired test against the first row;
    with `per_task`, also a table of each task's successes per head (a head's gain can be one task's)."""
    base = rows[0]
    d_values = sorted(base.per_d_max)
    head = ("| results | heads | successes per head (of {n}) | mean ± std | "
            + " | ".join(f"d_max {d}" for d in d_values)
            + f" | paired with {base.name}: only it / only this | z | exact p |").format(n=base.episodes)
    lines = [head, "|" + "---|" * (7 + len(d_values))]
    for i, r in enumerate(rows):
        per_d = " | ".join(" / ".join(str(v) for v in r.per_d_max[d]) for d in d_values)
        if i == 0:
            paired = "– | – | –"
        elif r.z is None:
            paired = "– (group sizes differ) | – | –"
        else:
            paired = f"{r.only_base} / {r.only_this} | {r.z:+.1f} | {r.p_value:.3f}"
        lines.append(f"| {r.name} | {len(r.successes)} | {' / '.join(map(str, r.successes))} | "
                     f"{r.mean:.1f}{'' if r.std is None else f' ± {r.std:.1f}'} | {per_d} | {paired} |")
    permuted = [r for r in rows[1:] if r.permutation is not None]
    if permuted:
        lines += ["", f"Between trainings (each head one unit, exchangeable under no recipe effect; "
                  f"two-sided permutation p of the difference of mean successes against {base.name}):", ""]
        for r in permuted:
            assert r.permutation is not None
            per_d = ""
            if r.permutation_per_d_max and len(r.permutation_per_d_max) > 1:
                per_d = "; per d_max: " + ", ".join(f"{d}: {pv:.3f}" for d, (pv, _) in
                                                    sorted(r.permutation_per_d_max.items()))
            lines.append(f"* {r.name}: p {r.permutation[0]:.3f} (the smallest {len(base.successes)} and "
                         f"{len(r.successes)} heads can give: {r.permutation[1]:.3f}){per_d}")
    paired_rows = [r for r in rows[1:] if r.paired_per_d_max]
    if paired_rows and len(d_values) > 1:
        lines += ["", f"Paired with {base.name} per d_max (only it / only this, exact p):", "",
                  "| results | " + " | ".join(f"d_max {d}" for d in d_values) + " |",
                  "|" + "---|" * (1 + len(d_values))]
        for r in paired_rows:
            cells = " | ".join(f"{a} / {c}, p {pv:.3f}" for a, c, pv in
                               (r.paired_per_d_max[d] for d in d_values))
            lines.append(f"| {r.name} | {cells} |")
    suites = list(base.per_suite or {})
    if len(suites) > 1:
        lines += ["", "Per suite, every d_max (successes per head; paired with "
                  f"{base.name}: only it / only this, exact p):", "",
                  "| results | " + " | ".join(suites) + " |", "|" + "---|" * (1 + len(suites))]
        for i, r in enumerate(rows):
            assert r.per_suite is not None
            cells = [_paired_cell(r.per_suite[s_name], r.paired_per_suite.get(s_name)
                                  if i and r.paired_per_suite else None) for s_name in suites]
            lines.append(f"| {r.name} | {' | '.join(cells)} |")
    if per_task and base.per_task:
        lines += ["", "Per task, every d_max (successes per head; paired with "
                  f"{base.name}: only it / only this, exact p):", "",
                  "| task | " + " | ".join(r.name for r in rows) + " |", "|" + "---|" * (1 + len(rows))]
        for task in base.per_task:
            cells = [_paired_cell((r.per_task or {})[task], r.paired_per_task.get(task)
                                  if i and r.paired_per_task else None) for i, r in enumerate(rows)]
            lines.append(f"| {task} | {' | '.join(cells)} |")
    return "\n".join(lines)
