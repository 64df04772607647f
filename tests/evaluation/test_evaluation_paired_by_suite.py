"""bench/paired_by_suite.py: two stores paired episode by episode, with first-close detail."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from bench_support import load_bench

ROOT = Path(__file__).resolve().parents[2]


def _rec(task: str, episode: int, ok: bool, offset_xy_m: tuple[float, float] | None,
         nearest: str = "cube_a") -> dict:
    first = None if offset_xy_m is None else {"target_xy_m": float(sum(v * v for v in offset_xy_m)) ** 0.5,
                                               "nearest": nearest, "offset_xy_m": list(offset_xy_m)}
    return {"method": "cloudedge", "suite": task.split("/")[0], "task": task, "d_max": 0, "seed": 0,
            "episode": episode, "success": ok,
            "grasp": {"goal": "PlaceOn", "target": "cube_a", "first_close": first, "target_lift_max_m": 0.0}}


def _store(path: Path, records: list[dict]) -> Path:
    path.mkdir()
    (path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


def _rows(tmp_path: Path) -> list[dict]:
    t = "spatial/pick_cube_left_of_bowl_onto_plate"
    base = _store(tmp_path / "base", [_rec(t, 0, True, (0.01, 0.0)), _rec(t, 1, False, (0.03, -0.02)),
                                      _rec(t, 2, True, (0.02, 0.01)), _rec(t, 3, False, None),
                                      _rec(t, 9, True, (0.0, 0.0))])  # episode 9: only in base
    other = _store(tmp_path / "other", [_rec(t, 0, False, (0.0, -0.06), nearest="cube_b"),
                                        _rec(t, 1, False, (-0.02, -0.04)), _rec(t, 2, True, (0.01, -0.05)),
                                        _rec(t, 3, True, (0.0, -0.01))])
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "paired_by_suite.py"), str(base), str(other),
                          "--by", "task", "--json"], capture_output=True, text=True, timeout=60, check=True)
    return json.loads(out.stdout)["rows"]


def test_pairs_only_shared_episodes_and_counts_discordant(tmp_path: Path) -> None:
    row = next(r for r in _rows(tmp_path) if r["suite"] == "all")
    assert row["episodes"] == 4  # episode 9 is in one store only
    assert (row["base"], row["other"]) == (2, 2)
    assert (row["only_base"], row["only_other"]) == (1, 1)
    assert row["exact_p"] == 1.0
    assert (row["base_wrong_object"], row["other_wrong_object"]) == (0, 1)


def test_first_close_medians_per_axis(tmp_path: Path) -> None:
    row = next(r for r in _rows(tmp_path) if r["suite"] == "spatial" and r["task"] != "all")
    # base closes: offsets (1, 0), (3, -2), (2, 1) cm; other: (0, -6), (-2, -4), (1, -5), (0, -1) cm
    assert (row["base_first_close_dx_cm"], row["base_first_close_dy_cm"]) == (2.0, 0.0)
    assert (row["other_first_close_dx_cm"], row["other_first_close_dy_cm"]) == (0.0, -4.5)
    assert row["base_first_close_cm"] == 2.2  # median of 1.0, 3.6, 2.2 cm


def test_markdown_row_text(tmp_path: Path, capsys) -> None:
    t = "spatial/x"
    base = _store(tmp_path / "b", [_rec(t, 0, True, (0.01, -0.03))])
    other = _store(tmp_path / "o", [_rec(t, 0, False, (0.02, 0.04))])
    load_bench("paired_by_suite").main([str(base), str(other), "--by", "task"])
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("| spatial | x |"))
    assert "| 1.0, -3.0 / 2.0, 4.0 |" in line and "| 1 / 0, p 1.000 |" in line


def test_warns_when_the_stores_ran_on_two_kinds_of_host(tmp_path: Path) -> None:
    t = "spatial/x"
    recs = [_rec(t, 0, True, (0.01, -0.03))]
    base = _store(tmp_path / "b", [{**r, "host": {"cpu_model": "AMD EPYC", "cpu_capability": "AVX2"}} for r in recs])
    other = _store(tmp_path / "o", [{**r, "host": {"cpu_model": "AMD EPYC", "cpu_capability": "AVX512"}} for r in recs])
    cmd = [sys.executable, str(ROOT / "bench" / "paired_by_suite.py"), str(base), str(other), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True)
    assert "2 kinds of host" in out.stderr
    same = subprocess.run(cmd[:2] + [str(base), str(base), "--json"], capture_output=True, text=True, timeout=60,
                          check=True)
    assert "warning" not in same.stderr
