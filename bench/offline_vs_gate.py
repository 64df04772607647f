"""Does an offline error rank policy heads as the closed-loop gate does?

Reads `cloudedge policy offline-eval --json` outputs (one per held-out demo set) and one gate
results dir per checkpoint (`cloudedge eval sweep --out DIR`, all on the same episodes), and prints,
per offline metric, each head's value beside its gate successes and the Pearson and Spearman
correlation across heads.  A metric that predicted the gate would correlate *negatively* (lower
error, more successes).  Metrics: E_demo over all states, on the closing states only (the target
chunk opens, then closes the gripper), of the gripper dimension and of the position dimensions
(mean of x, y, z), each at the delays the offline eval ran.

Usage: .venv/bin/python bench/offline_vs_gate.py --offline clean=runs/s16/offline10b.json
           [--offline dart=runs/s16/offline10_dart.json] --gate CKPT=GATE_DIR [--gate ...] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def average_ranks(values: np.ndarray) -> np.ndarray:
    """Ranks 0..n-1, ties sharing their mean rank (what Spearman's rho needs)."""
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values), dtype=float)
    ranks[order] = np.arange(len(values), dtype=float)
    for v in np.unique(values):
        tied = values == v
        ranks[tied] = ranks[tied].mean()
    return ranks


def correlations(x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """Pearson and Spearman correlation of two equal-length vectors (NaN if either is constant)."""
    def pearson(a: np.ndarray, b: np.ndarray) -> float:
        if a.std() == 0 or b.std() == 0:
            return float("nan")
        return float(np.corrcoef(a, b)[0, 1])
    return {"pearson": pearson(x, y), "spearman": pearson(average_ranks(x), average_ranks(y))}


def head_metrics(model: dict[str, Any]) -> dict[str, float | None]:
    """The offline metrics of one model entry of an offline-eval JSON, named metric@d."""
    out: dict[str, float | None] = {}
    for d, row in model["per_delay"].items():
        per_dim = row.get("e_demo_per_dim")
        out[f"E@{d}"] = row["e_demo"]
        out[f"E_closing@{d}"] = row.get("e_demo_closing")
        out[f"E_gripper@{d}"] = per_dim[-1] if per_dim else None
        out[f"E_position@{d}"] = float(np.mean(per_dim[:3])) if per_dim else None
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--offline", action="append", required=True, metavar="NAME=JSON",
                    help="an offline-eval --json output, named for its held-out demo set")
    ap.add_argument("--gate", action="append", required=True, metavar="CKPT=DIR",
                    help="a checkpoint dir as the offline eval names it, and its gate results dir")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    args = ap.parse_args(argv)
    from evaluation.compare import load_outcomes

    gates: dict[str, int] = {}
    episodes = set()
    for spec in args.gate:
        ckpt, sep, directory = spec.partition("=")
        if not sep:
            ap.error(f"--gate {spec!r}: expected CKPT=DIR")
        outcomes = load_outcomes(Path(directory))
        episodes.add(frozenset(outcomes))
        gates[ckpt] = sum(outcomes.values())
    if len(episodes) != 1:
        ap.error("the gate dirs do not hold the same episodes")
    result: dict[str, Any] = {"gate_episodes": len(next(iter(episodes))), "gate": gates, "offline": {}}
    for spec in args.offline:
        name, sep, path = spec.partition("=")
        if not sep:
            ap.error(f"--offline {spec!r}: expected NAME=JSON")
        data = json.loads(Path(path).read_text())
        models = {m["checkpoint"]: head_metrics(m) for m in data["models"]}
        missing = sorted(set(gates) - set(models))
        if missing:
            ap.error(f"--offline {path}: no entry for {', '.join(missing)}")
        heads = list(gates)
        success = np.array([gates[h] for h in heads], dtype=float)
        block: dict[str, Any] = {"states": data["states"], "closing_states": data["models"][0].get("closing_states"),
                                 "metrics": {}}
        for metric in models[heads[0]]:
            values = [models[h][metric] for h in heads]
            if any(v is None for v in values):
                continue
            v = np.array(values, dtype=float)
            block["metrics"][metric] = {"values": dict(zip(heads, values)), **correlations(success, v)}
        result["offline"][name] = block
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"{len(gates)} heads, gate of {result['gate_episodes']} episodes each; successes: "
          + ", ".join(f"{h} {n}" for h, n in sorted(gates.items(), key=lambda kv: -kv[1])))
    for name, block in result["offline"].items():
        print(f"\nheld-out set {name}: {block['states']} states ({block['closing_states']} closing)")
        print(f"{'metric':16s} {'Pearson':>8s} {'Spearman':>9s}   lowest error: head (gate successes)")
        for metric, row in block["metrics"].items():
            best = min(row["values"], key=row["values"].get)
            print(f"{metric:16s} {row['pearson']:+8.2f} {row['spearman']:+9.2f}   {best} ({gates[best]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
