"""Aggregation on hand-made records gives the known numbers; doc blocks are regenerated."""

from __future__ import annotations

import pytest

from evaluation.report import bar_top_pct, grasp_markdown, summarise, table1_markdown, update_doc


def _recs(method: str, suite: str, d: int, seed: int, successes: list[bool]) -> list[dict]:
    return [{"method": method, "suite": suite, "task": f"{suite}/t", "d_max": d, "seed": seed, "episode": i,
             "success": s, "steps": 10} for i, s in enumerate(successes)]


def test_summary_numbers() -> None:
    recs = []
    for suite in ("spatial", "goal"):
        recs += _recs("cloudedge", suite, 0, 0, [True] * 4)
        recs += _recs("cloudedge", suite, 0, 1, [True, True, True, False])
        recs += _recs("cloudedge", suite, 40, 0, [True, False, False, False])
        recs += _recs("cloudedge", suite, 40, 1, [True, True, False, False])
    recs += _recs("single_path", "spatial", 0, 0, [True, False])
    s = summarise(recs)
    cell = next(c for c in s["cells"] if (c["method"], c["suite"], c["d_max"]) == ("cloudedge", "goal", 0))
    assert cell["success_pct"] == pytest.approx(87.5) and cell["success_std_pct"] == pytest.approx(12.5)
    assert cell["episodes"] == 8 and cell["seeds"] == 2
    c = s["curves"]["cloudedge"]
    assert c["d_max"] == [0, 40] and c["success_pct"] == pytest.approx([87.5, 37.5])
    assert c["retention_pct"] == pytest.approx(100 * 37.5 / 87.5)
    assert c["auc_norm_pct"] == pytest.approx(100 * (1 + 37.5 / 87.5) / 2)
    assert "auc_norm_pct" not in s["curves"]["single_path"]  # one point only
    md = table1_markdown(s)
    assert "87.5 ± 12.5" in md and "not run" in md  # single_path has no goal / d=40 cells


def test_the_summary_says_which_hosts_the_records_came_from() -> None:
    amd = {"cpu_model": "AMD EPYC", "cpu_capability": "AVX2", "torch_threads": 1}
    recs = _recs("cloudedge", "spatial", 0, 0, [True, False, True])
    for r in recs[:2]:
        r["host"] = amd
    s = summarise(recs)
    assert s["hosts"] == [{"host": "AMD EPYC (AVX2, 1 torch thread)", "records": 2},
                          {"host": "host not recorded", "records": 1}]
    md = table1_markdown(s)
    assert "Records from: AMD EPYC (AVX2, 1 torch thread) ×2; host not recorded ×1. Mixed hosts" in md
    one = summarise(recs[:2])
    assert "Records from: AMD EPYC (AVX2, 1 torch thread) ×2." in table1_markdown(one)
    assert "Mixed" not in table1_markdown(one)
    from common.machine import host_label

    assert host_label(dict(amd, torch_threads=2)) == "AMD EPYC (AVX2, 2 torch threads)"
    assert host_label({"cpu_model": "X"}) == "X" and host_label(None) == "host not recorded"


def test_update_doc_rewrites_only_marked_blocks(tmp_path) -> None:
    doc = tmp_path / "r.md"
    doc.write_text("intro\n<!-- BEGIN a -->\nold\n<!-- END a -->\nkeep me\n")
    update_doc(doc, {"a": "new table", "missing": "x"})
    assert doc.read_text() == "intro\n<!-- BEGIN a -->\nnew table\n<!-- END a -->\nkeep me\n"


def test_report_cli_methods_filter(tmp_path) -> None:
    import json
    import subprocess
    import sys

    from evaluation.store import RESULTS_FILE

    recs = _recs("cloudedge", "spatial", 0, 0, [True, False]) + _recs("vlash", "spatial", 0, 0, [True])
    (tmp_path / RESULTS_FILE).write_text("".join(json.dumps(r) + "\n" for r in recs))
    base = [sys.executable, "-m", "cloudedge", "eval", "report", "--results", str(tmp_path), "--json"]
    res = subprocess.run(base + ["--methods", "cloudedge"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    assert set(json.loads(res.stdout)["summary"]["curves"]) == {"cloudedge"}
    bad = subprocess.run(base + ["--methods", "cloudedge,nope"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "nope" in bad.stderr and "valid: ['cloudedge', 'vlash']" in bad.stderr
    doc = tmp_path / "doc.md"
    doc.write_text("".join(f"<!-- BEGIN x-{b} -->\n<!-- END x-{b} -->\n" for b in ("curves", "ablation")))
    res = subprocess.run(base + ["--update-doc", str(doc), "--doc-prefix", "x", "--no-doc-figures",
                                 "--out", str(tmp_path / "rep")], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "| CloudEdge |" in doc.read_text() and not (tmp_path / "results").exists()  # tables, no PNG copies
    assert "Variant" not in doc.read_text()  # no ablate_* method ran: Table 2a's block is left alone
    recs += _recs("ablate_stale_only", "spatial", 10, 0, [True])
    (tmp_path / RESULTS_FILE).write_text("".join(json.dumps(r) + "\n" for r in recs))
    res = subprocess.run(base + ["--update-doc", str(doc), "--doc-prefix", "x", "--no-doc-figures",
                                 "--out", str(tmp_path / "rep")], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "| L_stale only | 100.0 | `ablate_stale_only` | spatial | 1 |" in doc.read_text()


def test_bar_top_leaves_room_above_values_over_100() -> None:
    # retention / normalised AUC above 100 % (a method better delayed than synchronous) must not be
    # clipped off the top of figure 4
    assert bar_top_pct([34.4, 83.6]) == 110.0
    assert bar_top_pct([]) == 110.0
    assert bar_top_pct([46.9, 181.2]) > 181.2 + 5


def test_grasp_breakdown_counts_pick_episodes_by_category() -> None:
    def first(dist_m: float, nearest: str = "cube_a") -> dict:
        return {"step": 3, "ee_m": [0.5, 0.0, 0.02], "target_xy_m": dist_m, "nearest": nearest}

    def rec(success: bool, first_close, lift: float = 0.0, goal: str = "PlaceOn", d: int = 0) -> dict:
        r = _recs("cloudedge", "spatial", d, 0, [success])[0]
        r["grasp"] = {"target": "cube_a", "goal": goal, "closes": int(first_close is not None),
                      "first_close": first_close, "target_lift_max_m": lift}
        return r

    recs = [rec(True, first(0.01), 0.15), rec(False, None), rec(False, first(0.05, "cube_b")),
            rec(False, first(0.04), d=10), rec(False, first(0.08), d=10), rec(False, first(0.01)),
            rec(False, first(0.01), 0.12),
            rec(False, first(0.3), goal="PushTo"),  # a push: not counted
            *_recs("cloudedge", "spatial", 0, 0, [False])]  # made before the grasp summary: not counted
    rows = summarise(recs)["grasp"]
    assert len(rows) == 1 and rows[0]["episodes"] == 7 and rows[0]["d_max"] == [0, 10]
    assert rows[0]["counts"] == {"success": 1, "no_close": 1, "wrong_object": 1, "missed": 2, "closed_near": 1,
                                 "held": 0, "lifted": 1}
    # failed episodes with a close: 5, 4, 8, 1, 1 cm → median 4 cm
    assert rows[0]["failed_first_close_median_cm"] == pytest.approx(4.0)
    md = grasp_markdown(summarise(recs))
    assert "| CloudEdge | spatial | 7 | 1 | 1 | 1 | 2 | 1 | 0 | 1 | 4.0 cm | – | – |" in md  # no approach kept
    # the never-closed split: two hovered within 2.5 cm (1.5, 2.0), one stayed 6 cm away
    hovered = [rec(False, None) for _ in range(3)]
    for r, xy in zip(hovered, (0.015, 0.02, 0.06)):
        r["grasp"]["approach"] = {"min_xy_m": xy, "dz_m": 0.0, "grip_max": -0.8}
    row = summarise(hovered)["grasp"][0]
    assert row["counts"]["no_close"] == 3 and row["no_close_near"] == 2
    assert row["no_close_nearest_median_cm"] == pytest.approx(2.0)
    assert "| 0 | – | 2 (2.0 cm) | – |" in grasp_markdown(summarise(hovered))
    closed = rec(False, first(0.01))
    closed["grasp"]["approach"] = {"min_xy_m": 0.01, "dz_m": 0.0, "grip_max": 1.0}
    assert summarise([closed])["grasp"][0]["no_close_near"] == 0  # kept, none never closed: 0, not "–"
    # the release of lifted-and-opened failures: 6 and 2 cm from the place site → median 4 cm; a held
    # episode (never opened) and a success do not count
    let_go = [rec(False, first(0.01), 0.12) for _ in range(2)] + [rec(True, first(0.01), 0.12)]
    for r, xy in zip(let_go, (0.06, 0.02, 0.005)):
        r["grasp"]["opens_after_lift"] = 1
        r["grasp"]["first_release"] = {"step": 80, "site_xy_m": xy, "target_dz_m": 0.03}
    held = rec(False, first(0.01), 0.12)
    held["grasp"].update(opens_after_lift=0, first_release=None)
    row = summarise([*let_go, held])["grasp"][0]
    assert row["counts"]["lifted"] == 2 and row["counts"]["held"] == 1
    assert row["lifted_release_site_median_cm"] == pytest.approx(4.0)
    assert grasp_markdown(summarise([*let_go, held])).splitlines()[2].endswith("| 4.0 cm | – |")  # no carry kept
    # the release's bias, per axis (site − target), and the held episodes' nearest pass by the site
    for r, off in zip(let_go, ([0.06, 0.0], [0.0, -0.02], [0.005, 0.0])):
        r["grasp"]["first_release"]["offset_xy_m"] = off
    held2 = rec(False, first(0.01), 0.12)
    held2["grasp"].update(opens_after_lift=0, first_release=None)
    for r, xy in zip((held, held2), (0.01, 0.05)):
        r["grasp"]["carry"] = {"min_site_xy_m": xy, "step": 60, "target_dz_m": 0.1}
    let_go[0]["grasp"]["carry"] = {"min_site_xy_m": 0.2, "step": 60, "target_dz_m": 0.1}  # released: not counted
    row = summarise([*let_go, held, held2])["grasp"][0]
    assert row["release_offset_median_cm"] == pytest.approx([3.0, -1.0])
    assert row["held_carry_site_median_cm"] == pytest.approx(3.0)
    assert grasp_markdown(summarise([*let_go, held, held2])).splitlines()[2].endswith(
        "| 4.0 cm (site − target x +3.0, y -1.0) | 3.0 cm |")
    # the misses' bias, per axis: target − hand (-2, 1) and (-4, 3) cm → medians -3, 2
    biased = [rec(False, dict(first(0.05), offset_xy_m=xy)) for xy in ([-0.02, 0.01], [-0.04, 0.03])]
    row = summarise(biased)["grasp"][0]
    assert row["missed_offset_median_cm"] == pytest.approx([-3.0, 2.0])
    assert "| 5.0 cm (misses: target − hand x -3.0, y +2.0) |" in grasp_markdown(summarise(biased))
    assert summarise(recs)["grasp"][0]["missed_offset_median_cm"] is None  # records made before it
    assert grasp_markdown(summarise(_recs("cloudedge", "spatial", 0, 0, [True]))) == ""


def test_table2a_fills_both_default_rows_from_cloudedge_and_prefers_ablate_both_where_it_ran(tmp_path) -> None:
    """`ablate_both` is the `cloudedge` recipe: a sweep that ran only `cloudedge` fills the
    default-encoder row and the both-losses row with it; an older store that ran `ablate_both`
    keeps it in the default-encoder row. Rows that did not run say so."""
    from evaluation.report import ablation_markdown, write_report

    recs = (_recs("cloudedge", "spatial", 10, 0, [True, False]) + _recs("cloudedge", "spatial", 10, 1, [True, True])
            + _recs("ablate_stale_only", "spatial", 10, 0, [False, False]))
    rows = {line.split(" | ")[0].lstrip("| "): line for line in ablation_markdown(summarise(recs)).splitlines()[2:]}
    assert "75.0 ± 25.0 | `cloudedge` | spatial | 4" in rows["Lite0 edge encoder (default)"]
    assert "75.0 ± 25.0 | `cloudedge` | spatial | 4" in rows["L_fresh + L_stale (CloudEdge)"]
    assert "0.0 | `ablate_stale_only` | spatial | 2" in rows["L_stale only"]
    assert "not run" in rows["No vision encoder"] and "not run" in rows["Lite2 edge encoder"]
    recs += _recs("ablate_both", "spatial", 10, 0, [False, False, False, True])
    rows = {line.split(" | ")[0].lstrip("| "): line for line in ablation_markdown(summarise(recs)).splitlines()[2:]}
    assert "25.0 | `ablate_both` | spatial | 4" in rows["Lite0 edge encoder (default)"]
    assert "`cloudedge`" in rows["L_fresh + L_stale (CloudEdge)"]
    files = write_report(recs, tmp_path)["files"]
    assert "ablation.md" in files and "table2a_ablation.png" in files
    assert (tmp_path / "table2a_ablation.png").stat().st_size > 0
