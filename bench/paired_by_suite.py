"""Two sweeps of one method, paired episode by episode, per suite and d_max, with wrong-object closes.

`cloudedge eval compare` gives the paired totals and McNemar's test per d_max; this splits the
same pairing by suite as well, and counts per head the episodes whose first close was nearest
another movable object (`grasp.first_close.nearest` ≠ `grasp.target`, evaluation/grasp.py).  Only
episodes both stores hold count (the base may be a larger sweep, e.g. the full one).

Usage: .venv/bin/python bench/paired_by_suite.py BASE_DIR OTHER_DIR [--method cloudedge] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def load(d: Path, method: str) -> dict[tuple[Any, ...], dict[str, Any]]:
    """`method`'s records in store `d`, keyed by episode (evaluation.store's reader and key)."""
    from evaluation.store import RESULTS_FILE, read_records, record_key

    path = d / RESULTS_FILE
    if not path.is_file():
        raise SystemExit(f"{d}: no {RESULTS_FILE}")
    out = {record_key(r): r for r in read_records(path) if r.get("method") == method}
    if not out:
        raise SystemExit(f"{d}: no {method} records")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base", type=Path, help="results dir of the base head")
    ap.add_argument("other", type=Path, help="results dir of the other head")
    ap.add_argument("--method", default="cloudedge", help="method of both stores (default cloudedge)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    a, b = load(args.base, args.method), load(args.other, args.method)
    from evaluation.compare import mcnemar_exact_p
    from evaluation.grasp import first_close_wrong

    keys = sorted(set(a) & set(b))
    if not keys:
        raise SystemExit("the two stores share no episode")
    cells: dict[tuple[str, Any], dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for k in keys:
        suite, d_max = k[1], k[3]  # record_key: method, suite, task, d_max, seed, episode
        for cell in ((suite, d_max), (suite, "all"), ("all", "all")):
            c = cells[cell]
            c["episodes"] += 1
            c["base"] += a[k]["success"]
            c["other"] += b[k]["success"]
            c["base_wrong_object"] += first_close_wrong(a[k].get("grasp"))
            c["other_wrong_object"] += first_close_wrong(b[k].get("grasp"))
            c["only_base"] += a[k]["success"] and not b[k]["success"]
            c["only_other"] += b[k]["success"] and not a[k]["success"]
    rows = [{"suite": s, "d_max": d, **c, "exact_p": round(mcnemar_exact_p(c["only_base"], c["only_other"]), 4)}
            for (s, d), c in sorted(cells.items(), key=lambda kv: (kv[0][0] == "all", kv[0][0], str(kv[0][1])))]
    if args.json:
        print(json.dumps({"base": str(args.base), "other": str(args.other), "method": args.method, "rows": rows}))
        return 0
    print(f"| suite | d_max | episodes | {args.base} | {args.other} | first close nearest another object "
          f"(base / other) | only base / only other, exact p |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['suite']} | {r['d_max']} | {r['episodes']} | {r['base']} | {r['other']} | "
              f"{r['base_wrong_object']} / {r['other_wrong_object']} | {r['only_base']} / {r['only_other']}, "
              f"p {r['exact_p']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
