"""Two sweeps of one method, paired episode by episode, per suite and d_max (or task), with grasp detail.

`cloudedge eval compare` gives the paired totals and McNemar's test per d_max and suite; this
splits the same pairing by suite and d_max (`--by d_max`, the default) or by suite and task
(`--by task`), and gives per head: the episodes whose first close was nearest another movable
object (`grasp.first_close.nearest` ≠ `grasp.target`, evaluation/grasp.py), and over the episodes
that closed, the median distance of the first close from the target and the medians of the
target's x and y offsets from the hand there (target − hand, cm; world x points away from the
robot's base, y to its left).  `--categories` adds a second table: each head's episodes per outcome category of
`evaluation.grasp.classify` (pick tasks; the labels of `grasp.CATEGORY_LABELS`).  Only episodes both
stores hold count (the base may be a larger sweep, e.g. the full one).  Like `eval compare`, it warns
on stderr when the paired records ran on more than one kind of host.

Usage: .venv/bin/python bench/paired_by_suite.py BASE_DIR OTHER_DIR [--method cloudedge] [--by d_max|task]
           [--categories] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def load(d: Path, method: str) -> dict[tuple[Any, ...], dict[str, Any]]:
    """`method`'s records in store `d`, keyed by episode (evaluation.compare's loader and checks)."""
    from evaluation.compare import load_head_records
    from evaluation.errors import EvaluationError

    try:
        return load_head_records([d], method)
    except EvaluationError as exc:
        raise SystemExit(f"error: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base", type=Path, help="results dir of the base head")
    ap.add_argument("other", type=Path, help="results dir of the other head")
    ap.add_argument("--method", default="cloudedge", help="method of both stores (default cloudedge)")
    ap.add_argument("--by", choices=("d_max", "task"), default="d_max",
                    help="split each suite by d_max (default) or by task")
    ap.add_argument("--categories", action="store_true",
                    help="also count each head's episodes per grasp outcome category")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    a, b = load(args.base, args.method), load(args.other, args.method)
    from common.machine import host_label
    from evaluation.compare import EPISODE_FIELDS, host_warning, mcnemar_exact_p
    from evaluation.grasp import CATEGORIES, CATEGORY_LABELS, classify, first_close_wrong

    i_suite, i_task, i_d_max = (EPISODE_FIELDS.index(f) for f in ("suite", "task", "d_max"))
    keys = sorted(set(a) & set(b))
    if not keys:
        raise SystemExit("the two stores share no episode")
    warning = host_warning({str(args.base): sorted({host_label(a[k].get("host")) for k in keys}),
                            str(args.other): sorted({host_label(b[k].get("host")) for k in keys})})
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    cells: dict[tuple[str, Any], dict[str, int]] = defaultdict(lambda: defaultdict(int))
    closes: dict[tuple[str, Any], dict[str, list[tuple[float, float, float]]]] = defaultdict(lambda: defaultdict(list))
    for k in keys:
        suite, split = k[i_suite], (k[i_task].split("/", 1)[-1] if args.by == "task" else k[i_d_max])
        for cell in ((suite, split), (suite, "all"), ("all", "all")):
            c = cells[cell]
            c["episodes"] += 1
            c["base"] += a[k]["success"]
            c["other"] += b[k]["success"]
            c["base_wrong_object"] += first_close_wrong(a[k].get("grasp"))
            c["other_wrong_object"] += first_close_wrong(b[k].get("grasp"))
            c["only_base"] += a[k]["success"] and not b[k]["success"]
            c["only_other"] += b[k]["success"] and not a[k]["success"]
            for side, rec in (("base", a[k]), ("other", b[k])):
                if rec.get("grasp") and rec["grasp"].get("goal") != "PushTo":  # a push closes in the air
                    c[f"{side}_cat_{classify(rec['success'], rec['grasp'])}"] += 1
                first = (rec.get("grasp") or {}).get("first_close")
                if first and "offset_xy_m" in first:
                    closes[cell][side].append((first["target_xy_m"], *first["offset_xy_m"][:2]))
    rows = []
    for (s, d), c in sorted(cells.items(), key=lambda kv: (kv[0][0] == "all", kv[0][0], str(kv[0][1]))):
        row = {"suite": s, args.by: d, **c, "exact_p": round(mcnemar_exact_p(c["only_base"], c["only_other"]), 4)}
        for side in ("base", "other"):
            got = np.array(closes[(s, d)][side]).reshape(-1, 3)
            for col, name in ((0, "first_close_cm"), (1, "first_close_dx_cm"), (2, "first_close_dy_cm")):
                row[f"{side}_{name}"] = round(100 * float(np.median(got[:, col])), 1) if len(got) else None
        rows.append(row)
    for row in rows:
        for side in ("base", "other"):
            row[f"{side}_categories"] = {cat: row.pop(f"{side}_cat_{cat}", 0) for cat in CATEGORIES}
    if args.json:
        print(json.dumps({"base": str(args.base), "other": str(args.other), "method": args.method, "by": args.by,
                          "rows": rows}))
        return 0

    def cm(v: float | None) -> str:
        return "–" if v is None else f"{v:.1f}"

    print(f"| suite | {args.by} | episodes | {args.base} | {args.other} | first close nearest another object "
          f"(base / other) | first close from the target, median cm (base / other) | target − hand x, y there, "
          f"median cm (base / other) | only base / only other, exact p |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['suite']} | {r[args.by]} | {r['episodes']} | {r['base']} | {r['other']} | "
              f"{r['base_wrong_object']} / {r['other_wrong_object']} | {cm(r['base_first_close_cm'])} / "
              f"{cm(r['other_first_close_cm'])} | {cm(r['base_first_close_dx_cm'])}, "
              f"{cm(r['base_first_close_dy_cm'])} / {cm(r['other_first_close_dx_cm'])}, "
              f"{cm(r['other_first_close_dy_cm'])} | {r['only_base']} / {r['only_other']}, p {r['exact_p']:.3f} |")
    if args.categories:
        print(f"\nEpisodes per outcome (pick tasks), base / other\n\n| suite | {args.by} | "
              + " | ".join(CATEGORY_LABELS[c] for c in CATEGORIES) + " |")
        print("|---|---|" + "---|" * len(CATEGORIES))
        for r in rows:
            print(f"| {r['suite']} | {r[args.by]} | " + " | ".join(
                f"{r['base_categories'][c]} / {r['other_categories'][c]}" for c in CATEGORIES) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
