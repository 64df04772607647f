"""`cloudedge eval compare`: paired counts, McNemar's exact p, groups of training seeds, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from evaluation.compare import compare_groups, format_comparison, mcnemar_exact_p, parse_group
from evaluation.errors import EvalConfigError, ResultsStoreError


def _write(d: Path, successes: list[bool], method: str = "cloudedge", d_max: int = 0, start: int = 0,
           suite: str = "goal") -> Path:
    d.mkdir(parents=True, exist_ok=True)
    with open(d / "results.jsonl", "a") as fh:
        for e, ok in enumerate(successes, start):
            fh.write(json.dumps({"method": method, "suite": suite, "task": f"{suite}/t", "d_max": d_max,
                                 "seed": 0, "episode": e, "success": ok}) + "\n")
    return d


def test_mcnemar_exact_p_matches_the_binomial_tail() -> None:
    assert mcnemar_exact_p(0, 0) == 1.0
    assert mcnemar_exact_p(0, 6) == pytest.approx(2 / 64)
    assert mcnemar_exact_p(6, 0) == pytest.approx(2 / 64)
    assert mcnemar_exact_p(1, 4) == pytest.approx(2 * (1 + 5) / 32)
    assert mcnemar_exact_p(5, 5) == 1.0


def test_pairs_episodes_and_groups_head_by_head(tmp_path: Path) -> None:
    a = _write(tmp_path / "a", [True, True, False, False, True])
    b = _write(tmp_path / "b", [True, False, True, True, True, True])  # one episode more: not common
    a2 = _write(tmp_path / "a2", [False, False, False, False, True])
    b2 = _write(tmp_path / "b2", [True, True, True, True, True])
    rows = compare_groups([parse_group(str(a)), parse_group(str(b))])
    assert rows[1].episodes == 5 and rows[0].successes == (3,) and rows[1].successes == (4,)
    assert (rows[1].only_base, rows[1].only_this) == (1, 2)
    assert rows[1].z == pytest.approx(1 / 3 ** 0.5)
    groups = compare_groups([parse_group(f"A={a},{a2}"), parse_group(f"B={b},{b2}"), parse_group(f"C={b}")])
    assert groups[0].successes == (3, 1) and groups[0].mean == 2.0
    assert (groups[1].only_base, groups[1].only_this) == (1 + 0, 2 + 4)  # a vs b, a2 vs b2
    assert groups[2].z is None and groups[0].z is None  # sizes differ / the base itself: no pairing
    table = format_comparison(groups)
    assert "| A | 2 | 3 / 1 | 2.0 ± 1.4 |" in table and "group sizes differ" in table
    assert "| C | 1 | 4 | 4.0 |" in table and groups[2].std is None  # one head: no spread to give


def test_bad_inputs_name_the_problem(tmp_path: Path) -> None:
    a = _write(tmp_path / "a", [True])
    _write(a, [False], method="single_path")
    c = _write(tmp_path / "c", [True], d_max=10)
    with pytest.raises(EvalConfigError, match="cloudedge.*single_path"):
        compare_groups([parse_group(str(a)), parse_group(str(c))])
    with pytest.raises(EvalConfigError, match="share no episode"):
        compare_groups([parse_group(str(a)), parse_group(str(c))], method="cloudedge")
    with pytest.raises(EvalConfigError, match="valid: cloudedge, single_path"):
        compare_groups([parse_group(str(a)), parse_group(str(a))], method="vlash")
    with pytest.raises(ResultsStoreError, match="no results file"):
        compare_groups([parse_group(str(a)), parse_group(str(tmp_path / "missing"))], method="cloudedge")
    with pytest.raises(EvalConfigError, match="NAME=HEAD"):
        parse_group("=x")
    with pytest.raises(EvalConfigError, match="a base and at least one"):
        compare_groups([parse_group(str(a))])
    torn = tmp_path / "t"
    torn.mkdir()
    (torn / "results.jsonl").write_text(json.dumps({"method": "cloudedge", "suite": "goal", "task": "goal/t",
                                                    "d_max": 0, "seed": 0, "episode": 0}) + "\n")
    with pytest.raises(ResultsStoreError, match="boolean 'success'"):
        compare_groups([parse_group(str(torn)), parse_group(str(c))])


def test_cli_json_and_exit_codes(tmp_path: Path) -> None:
    a = _write(tmp_path / "a", [False] * 6)
    b = _write(tmp_path / "b", [True] * 6)
    cmd = [sys.executable, "-m", "cloudedge", "eval", "compare", str(a), f"new={b}", "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert rows[1]["name"] == "new" and rows[1]["only_this"] == 6 and rows[1]["p_value"] == pytest.approx(2 / 64)
    bad = subprocess.run(cmd[:5] + [str(a)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "at least one" in bad.stderr


def test_paired_counts_per_d_max_add_up_to_the_overall_pairing(tmp_path: Path) -> None:
    base = _write(tmp_path / "base", [True, False, False, True], d_max=0)
    _write(base, [True, True, False, False], d_max=10)
    other = _write(tmp_path / "other", [True, True, True, False], d_max=0)  # only base 1, only other 2
    _write(other, [False, True, False, False], d_max=10)  # only base 1, only other 0
    rows = compare_groups([parse_group(str(base)), parse_group(str(other))])
    assert rows[0].paired_per_d_max is None
    assert rows[1].paired_per_d_max == {0: (1, 2, pytest.approx(mcnemar_exact_p(1, 2))),
                                        10: (1, 0, pytest.approx(1.0))}
    assert (rows[1].only_base, rows[1].only_this) == (2, 2)
    table = format_comparison(rows)
    assert "per d_max" in table and "| 1 / 2, p 1.000 | 1 / 0, p 1.000 |" in table
    assert rows[1].to_dict()["paired_per_d_max"]["0"] == {"only_base": 1, "only_this": 2, "p_value": 1.0}


def test_a_d_max_filter_compares_only_those_episodes(tmp_path: Path) -> None:
    from evaluation.compare import parse_d_max_filter

    base = _write(tmp_path / "base", [True, False, False, True], d_max=0)
    _write(base, [True, True, False, False], d_max=10)
    other = _write(tmp_path / "other", [True, True, True, False], d_max=0)
    _write(other, [False, True, False, False], d_max=10)
    rows = compare_groups([parse_group(str(base)), parse_group(str(other))], d_max=parse_d_max_filter("10"))
    assert rows[1].episodes == 4 and set(rows[1].per_d_max) == {10}
    assert (rows[0].successes, rows[1].successes, rows[1].only_base, rows[1].only_this) == ((2,), (1,), 1, 0)
    with pytest.raises(EvalConfigError, match="share no episode at d_max 5"):
        compare_groups([parse_group(str(base)), parse_group(str(other))], d_max={5})
    for bad in ("x", "", "-1"):
        with pytest.raises(EvalConfigError, match="--d-max"):
            parse_d_max_filter(bad)
    out = subprocess.run([sys.executable, "-m", "cloudedge", "eval", "compare", "--d-max", "0", str(base), str(other),
                          "--json"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert [r["successes"] for r in json.loads(out.stdout)] == [[2], [3]]


def test_paired_counts_per_suite_add_up_and_list_in_suite_order(tmp_path: Path) -> None:
    base = _write(tmp_path / "base", [True, False, False, True], suite="long")
    _write(base, [True, True, False], suite="spatial")
    _write(base, [False, False], suite="spatial", d_max=10, start=3)
    other = _write(tmp_path / "other", [True, True, True, False], suite="long")  # only base 1, only other 2
    _write(other, [False, True, True], suite="spatial")  # only base 1, only other 1
    _write(other, [True, True], suite="spatial", d_max=10, start=3)  # only other 2
    rows = compare_groups([parse_group(str(base)), parse_group(str(other))])
    assert rows[0].paired_per_suite is None and rows[0].per_suite == {"spatial": (2,), "long": (2,)}
    assert list(rows[1].per_suite) == ["spatial", "long"]  # sim.tasks' order, not the alphabet's
    assert rows[1].per_suite == {"spatial": (4,), "long": (3,)}
    assert rows[1].paired_per_suite == {"spatial": (1, 3, pytest.approx(mcnemar_exact_p(1, 3))),
                                        "long": (1, 2, pytest.approx(mcnemar_exact_p(1, 2)))}
    assert (rows[1].only_base, rows[1].only_this) == (2, 5)  # the suites' counts add up
    table = format_comparison(rows)
    assert "| results | spatial | long |" in table and "| 4 (1 / 3, p 0.625) | 3 (1 / 2, p 1.000) |" in table
    assert rows[1].to_dict()["paired_per_suite"]["long"] == {"only_base": 1, "only_this": 2, "p_value": 1.0}
    # one suite: no per-suite table
    assert "Per suite" not in format_comparison(compare_groups([parse_group(str(_write(tmp_path / "a", [True]))),
                                                                parse_group(str(_write(tmp_path / "b", [False])))]))


def _write_sha(d: Path, successes: list[bool], sha: str, d_max: int = 0, file_sha: str | None = None) -> Path:
    """Records of `sha`; with `file_sha`, as written since the seventeenth session (both digests)."""
    d.mkdir(parents=True, exist_ok=True)
    extra = {} if file_sha is None else {"weights_file_sha": file_sha}
    with open(d / "results.jsonl", "a") as fh:
        for e, ok in enumerate(successes):
            fh.write(json.dumps({"method": "cloudedge", "suite": "goal", "task": "goal/t", "d_max": d_max,
                                 "seed": 0, "episode": e, "success": ok, "weights_sha": sha, **extra}) + "\n")
    return d


def test_a_head_spread_over_sweeps_is_merged_and_checked(tmp_path: Path) -> None:
    a0 = _write_sha(tmp_path / "a0", [True, False], "aaa", d_max=0)
    a10 = _write_sha(tmp_path / "a10", [False, False], "aaa", d_max=10)
    b0 = _write_sha(tmp_path / "b0", [True, True], "bbb", d_max=0)
    b10 = _write_sha(tmp_path / "b10", [True, False], "bbb", d_max=10)
    assert parse_group(f"A={a0}+{a10}").heads == ((a0, a10),)
    rows = compare_groups([parse_group(f"A={a0}+{a10}"), parse_group(f"B={b0} + {b10}")])
    assert rows[1].episodes == 4 and rows[0].successes == (1,) and rows[1].successes == (3,)
    assert rows[1].per_d_max == {0: (2,), 10: (1,)} and (rows[1].only_base, rows[1].only_this) == (0, 2)
    with pytest.raises(EvalConfigError, match="ran different weights.*aaa.*bbb"):
        compare_groups([parse_group(f"{a0}+{b10}"), parse_group(str(b0))])
    again = _write_sha(tmp_path / "again", [False, False], "aaa", d_max=0)  # episode 0 solved in a0, not here
    with pytest.raises(EvalConfigError, match="disagree on the episode.*d_max 0.*episode 0"):
        compare_groups([parse_group(f"{a0}+{again}"), parse_group(str(b0))])
    # records made before the tensors' digest (the file's sha as weights_sha) merge with new ones
    # through the file's sha; a re-saved file of the same tensors merges with new records only
    old = _write_sha(tmp_path / "old", [True, False], "f1", d_max=0)
    new = _write_sha(tmp_path / "new", [False, False], "t1", d_max=10, file_sha="f1")
    resaved = _write_sha(tmp_path / "resaved", [True], "t1", d_max=20, file_sha="f2")
    merged = compare_groups([parse_group(f"{old}+{new}+{resaved}"), parse_group(str(b0))])[0]
    assert merged.episodes == 2 and merged.successes == (1,)  # the episodes b0 also holds (d_max 0)
    with pytest.raises(EvalConfigError, match=r"ran different weights \(f1 \(file\) in .*old, t1 in .*resaved\)"):
        compare_groups([parse_group(f"{old}+{resaved}"), parse_group(str(b0))])
    for bad in ("A=x+", "A=+x", "x++y"):
        with pytest.raises(EvalConfigError, match=r"DIR\[\+DIR"):
            parse_group(bad)


def _set_host(d: Path, capability: str | None, threads: int = 1) -> None:
    lines = (d / "results.jsonl").read_text().splitlines()
    recs = [json.loads(x) for x in lines]
    for r in recs:
        if capability is not None:
            r["host"] = {"cpu_capability": capability, "cpu_model": "AMD EPYC", "torch_threads": threads}
    (d / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))


def test_records_from_two_kinds_of_host_are_compared_with_a_warning(tmp_path: Path) -> None:
    from common.machine import NO_HOST
    from evaluation.compare import comparison_hosts, host_warning

    def hosts(*groups: str) -> dict[str, list[str]]:
        return comparison_hosts(compare_groups([parse_group(g) for g in groups]))

    a, b, c = (_write(tmp_path / n, [True, False] * 3) for n in ("a", "b", "c"))
    _set_host(a, "AVX2")
    _set_host(b, "AVX512")
    _set_host(c, "AVX2")
    assert host_warning(hosts(str(a), f"c={c}")) is None
    mixed = hosts(str(a), f"b={b}")
    assert mixed["b"] == ["AMD EPYC (AVX512, 1 torch thread)"]  # common.machine.host_label, as eval report's
    warning = host_warning(mixed)
    assert warning is not None and "2 kinds of host" in warning and "AVX512" in warning
    unknown = _write(tmp_path / "old", [True] * 6)  # records from before `host` was kept
    assert hosts(str(a), f"old={unknown}")["old"] == [NO_HOST]
    assert host_warning(hosts(str(a), str(unknown))) is None
    # the torch thread count decides the bits too (the sweep's resume check counts it): another kind of host
    _set_host(c, "AVX2", threads=2)
    assert "2 kinds of host" in (host_warning(hosts(str(a), f"c={c}")) or "")
    _set_host(c, "AVX2")
    # only the compared episodes count: c's extra episodes, run on another host, are not paired with a's
    far = _write(tmp_path / "far", [True] * 2, d_max=40)
    _set_host(far, "AVX512")
    assert host_warning(hosts(str(a), f"c={c}+{far}")) is None
    assert host_warning(hosts(f"{a}+{far}", f"c={c}")) is None
    cmd = [sys.executable, "-m", "cloudedge", "eval", "compare", str(a), f"b={b}", "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "warning: the compared records ran on 2 kinds of host" in out.stderr
    assert json.loads(out.stdout)[1]["only_this"] == 0  # the comparison itself is unchanged


def test_training_permutation_p_counts_the_splits_of_the_pooled_heads(tmp_path: Path) -> None:
    from evaluation.compare import training_permutation_p

    # 4 heads, 6 splits into 2 + 2: {1,2}|{3,4} and its mirror are as extreme as the observed one
    assert training_permutation_p([1, 2], [3, 4]) == (pytest.approx(2 / 6), pytest.approx(2 / 6))
    assert training_permutation_p([1, 2, 3], [4, 5, 6]) == (pytest.approx(2 / 20), pytest.approx(2 / 20))
    # {3,4,5} and {1,2,3} as "other" are both 2.5 apart (evenly spaced), so 2 of 10; 1 of 10 is reachable
    assert training_permutation_p([1, 2], [3, 4, 5]) == (pytest.approx(2 / 10), pytest.approx(1 / 10))
    assert training_permutation_p([0, 0], [100, 100, 100]) == (pytest.approx(1 / 10), pytest.approx(1 / 10))
    assert training_permutation_p([3, 1], [2, 2])[0] == 1.0  # no difference of means: every split is as far
    with pytest.raises(EvalConfigError, match="at least 2 heads in each group"):
        training_permutation_p([1], [2, 3])
    # in compare: groups of >= 2 heads get it, a one-head group does not
    a1, a2 = _write(tmp_path / "a1", [False] * 4), _write(tmp_path / "a2", [True, False, False, False])
    b1, b2 = _write(tmp_path / "b1", [True] * 4), _write(tmp_path / "b2", [True, True, True, False])
    rows = compare_groups([parse_group(f"A={a1},{a2}"), parse_group(f"B={b1},{b2}"), parse_group(f"C={b1}")])
    assert rows[0].permutation is None and rows[2].permutation is None
    assert rows[1].permutation == (pytest.approx(1 / 3), pytest.approx(1 / 3))
    assert "* B: p 0.333 (the smallest 2 and 2 heads can give: 0.333)" in format_comparison(rows)
    assert rows[1].to_dict()["training_permutation_p"] == pytest.approx(1 / 3)


def test_per_task_counts_and_table(tmp_path: Path) -> None:
    base = _write(tmp_path / "base", [True, False, False, True], suite="goal")  # task goal/t
    _write(base, [True, True, False], suite="spatial")  # task spatial/t
    other = _write(tmp_path / "other", [True, True, True, False], suite="goal")  # only base 1, only other 2
    _write(other, [False, True, True], suite="spatial")  # only base 1, only other 1
    rows = compare_groups([parse_group(str(base)), parse_group(f"new={other}")])
    assert rows[0].per_task == {"goal/t": (2,), "spatial/t": (2,)} and rows[0].paired_per_task is None
    assert rows[1].per_task == {"goal/t": (3,), "spatial/t": (2,)}
    assert rows[1].paired_per_task == {"goal/t": (1, 2, pytest.approx(1.0)), "spatial/t": (1, 1, pytest.approx(1.0))}
    assert "Per task" not in format_comparison(rows)  # only when asked
    table = format_comparison(rows, per_task=True)
    assert "| goal/t | 2 | 3 (1 / 2, p 1.000) |" in table and "| spatial/t | 2 | 2 (1 / 1, p 1.000) |" in table
    assert rows[1].to_dict()["per_task"] == {"goal/t": [3], "spatial/t": [2]}


def test_training_permutation_p_per_d_max(tmp_path: Path) -> None:
    heads = {}
    for name, at0, at10 in (("a1", [False, False], [False, False]), ("a2", [True, False], [False, False]),
                            ("b1", [True, False], [True, True]), ("b2", [False, False], [True, True])):
        heads[name] = _write(tmp_path / name, at0)
        _write(heads[name], at10, d_max=10, start=2)
    rows = compare_groups([parse_group(f"A={heads['a1']},{heads['a2']}"),
                           parse_group(f"B={heads['b1']},{heads['b2']}")])
    per_d = rows[1].permutation_per_d_max
    assert per_d is not None and per_d[0][0] == 1.0  # 0, 1 against 1, 0: no difference
    assert per_d[10] == (pytest.approx(1 / 3), pytest.approx(1 / 3))  # 0, 0 against 2, 2: the extreme split
    assert "per d_max: 0: 1.000, 10: 0.333" in format_comparison(rows)
    assert rows[1].to_dict()["training_permutation_p_per_d_max"] == {"0": 1.0, "10": pytest.approx(1 / 3)}
