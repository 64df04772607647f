"""bench/offline_vs_gate.py: average ranks with ties, the correlations, and a run on hand-made inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench_support import load_bench


def _bench():
    return load_bench("offline_vs_gate")


def _gate(d: Path, successes: int, episodes: int = 6) -> Path:
    d.mkdir(parents=True)
    with open(d / "results.jsonl", "w") as fh:
        for e in range(episodes):
            fh.write(json.dumps({"method": "cloudedge", "suite": "goal", "task": "goal/t", "d_max": 0, "seed": 0,
                                 "episode": e, "success": e < successes}) + "\n")
    return d


def test_ranks_share_ties_and_correlations_are_the_textbook_ones() -> None:
    bench = _bench()
    np.testing.assert_array_equal(bench.average_ranks(np.array([3.0, 1.0, 3.0, 2.0])), [2.5, 0.0, 2.5, 1.0])
    x = np.array([1.0, 2.0, 3.0, 4.0])
    c = bench.correlations(x, x ** 3)  # monotone but not linear
    assert c["spearman"] == pytest.approx(1.0) and 0.9 < c["pearson"] < 1.0
    assert bench.correlations(x, -x)["spearman"] == pytest.approx(-1.0)
    assert np.isnan(bench.correlations(x, np.ones(4))["pearson"])


def test_a_metric_that_orders_heads_as_the_gate_does_correlates_negatively(tmp_path: Path, capsys) -> None:
    bench = _bench()
    gates = [f"ck{i}={_gate(tmp_path / f'g{i}', n)}" for i, n in enumerate((1, 3, 5))]
    models = []
    for i, err in enumerate((0.3, 0.2, 0.1)):  # more successes, lower error
        row = {"e_demo": err, "e_demo_closing": 0.5 - err, "e_demo_per_dim": [err] * 7}
        models.append({"checkpoint": f"ck{i}", "closing_states": 4, "per_delay": {"0": row}})
    path = tmp_path / "offline.json"
    path.write_text(json.dumps({"states": 10, "models": models}))
    args = ["--offline", f"clean={path}"] + [a for g in gates for a in ("--gate", g)]
    assert bench.main(args + ["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    metrics = out["offline"]["clean"]["metrics"]
    assert out["gate"] == {"ck0": 1, "ck1": 3, "ck2": 5} and out["gate_episodes"] == 6
    assert metrics["E@0"]["spearman"] == pytest.approx(-1.0)
    assert metrics["E_closing@0"]["spearman"] == pytest.approx(1.0)
    assert bench.main(args) == 0
    assert "ck2 (5)" in capsys.readouterr().out  # the lowest-error head and its successes
    with pytest.raises(SystemExit):
        bench.main(["--offline", f"clean={path}", "--gate", f"absent={tmp_path / 'g0'}"])
