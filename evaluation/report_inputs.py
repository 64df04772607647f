"""The records one report is made of, read from one or more results dirs.

Several dirs are how a report combines sweeps: the baselines of one sweep with a re-swept CloudEdge
head of another, say.  Reading them is checked, so a report never silently mixes heads:

* an episode (the store's key) held by two dirs is counted once when both name the same weights
  and outcome, and is an error otherwise;
* every method's records must name one set of weights (`evaluation.weights_id`); where two dirs ran
  a method with different weights, `take={method: dir}` says which dir that method comes from.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evaluation.errors import EvalConfigError
from evaluation.runtime import RUNTIME_FILE, RUNTIME_KEYS
from evaluation.store import KEY_FIELDS, RESULTS_FILE, read_records, record_key


@dataclass(frozen=True)
class StoreKind:
    """What a results dir of one kind holds: its file, the key of a record, the field naming the
    method (a sweep's `method`, a runtime trial's `policy`) and the command that writes it."""

    results_file: str
    key_fields: tuple[str, ...]
    method_field: str
    written_by: str


SWEEP = StoreKind(RESULTS_FILE, KEY_FIELDS, "method", "cloudedge eval sweep")
RUNTIME = StoreKind(RUNTIME_FILE, RUNTIME_KEYS, "policy", "cloudedge eval runtime")


def gather_records(dirs: Sequence[Path], take: Mapping[str, Path] | None = None,
                   suites: Sequence[str] | None = None, kind: StoreKind = SWEEP,
                   methods: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Records of `dirs` (in order), plus any dir of `take` not among them.  A method named in
    `take` is read only from its dir there; `suites`, when given, keeps those suites only (sweeps);
    `methods`, when given, keeps those methods only, before the weights are checked, so a method
    left out needs no `--from` (each must be in the dirs: an error lists the ones there)."""
    from evaluation.weights_id import WeightsId, distinct_weights, record_id

    take = {m: Path(d) for m, d in (take or {}).items()}
    take_real = {m: os.path.realpath(d) for m, d in take.items()}
    order: dict[str, Path] = {}  # each dir once (by its real path), as first spelled, in order
    for d in [*map(Path, dirs), *take.values()]:
        order.setdefault(os.path.realpath(d), d)
    kept: dict[tuple[Any, ...], tuple[dict[str, Any], Path]] = {}
    taken: dict[str, int] = {m: 0 for m in take}
    present: dict[Path, set[str]] = {}
    for real, d in order.items():
        path = d / kind.results_file
        if not path.is_file():
            raise EvalConfigError(f"--results {d}: no {kind.results_file} there (run `{kind.written_by}` first)")
        present[d] = set()
        for r in read_records(path, kind.key_fields):
            m = r[kind.method_field]
            present[d].add(m)
            if methods is not None and m not in methods:
                continue
            if m in take and take_real[m] != real:
                continue
            if suites is not None and r["suite"] not in suites:
                continue
            if m in take:
                taken[m] += 1
            key = record_key(r, kind.key_fields)
            if key in kept:
                prev, prev_dir = kept[key]
                a, b = record_id(prev), record_id(r)
                if prev["success"] != r["success"] or (a is not None and b is not None and not a.same_as(b)):
                    episode = ", ".join(f"{f} {v}" for f, v in zip(kind.key_fields, key))
                    raise EvalConfigError(f"{prev_dir} and {d} both hold the episode ({episode}) with different "
                                          f"weights or outcome; choose one dir for {m} with --from {m}=DIR")
                continue
            kept[key] = (r, d)
    for m, n in taken.items():
        if n == 0 and (methods is None or m in methods):
            d = order[take_real[m]]
            raise EvalConfigError(f"--from {m}={take[m]}: no {m} records there"
                                  f"{' in the chosen suites' if suites is not None and m in present[d] else ''}; "
                                  f"methods there: {sorted(present[d])}")
    if methods is not None:
        everywhere = sorted(set().union(*present.values()))
        unknown = [m for m in methods if m not in everywhere]
        if unknown or not methods:
            raise EvalConfigError(f"--methods {','.join(methods)!r}: {unknown or 'none given'} not in the results; "
                                  f"valid: {everywhere}")
    found: dict[str, dict[WeightsId, Path]] = {}
    for r, d in kept.values():
        rid = record_id(r)
        if rid is not None:
            found.setdefault(r[kind.method_field], {}).setdefault(rid, d)
    for m, ids in sorted(found.items()):
        distinct = distinct_weights(ids)
        if len(distinct) > 1:
            raise EvalConfigError(f"method {m}: the results ran different weights "
                                  f"({', '.join(f'{i} in {ids[i]}' for i in distinct)}); "
                                  f"choose one dir for it with --from {m}=DIR")
    return [r for r, _ in kept.values()]


def parse_take(items: Sequence[str]) -> dict[str, Path]:
    """`--from METHOD=DIR` (or POLICY=DIR) values as {method: dir}; a method named twice is an error."""
    out: dict[str, Path] = {}
    for text in items:
        m, sep, d = text.partition("=")
        if not sep or not m.strip() or not d.strip():
            raise EvalConfigError(f"--from {text!r}: expected METHOD=DIR")
        if m.strip() in out:
            raise EvalConfigError(f"--from: method {m.strip()!r} named twice")
        out[m.strip()] = Path(d.strip())
    return out
