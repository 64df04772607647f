"""bench/trace_episode.py: whether a re-run episode is its sweep record."""

from __future__ import annotations

from bench_support import load_bench

_APPROACH = {"min_xy_m": 0.0143, "dz_m": -0.0106, "grip_max": -1.0}


def test_record_match_names_what_differs() -> None:
    te = load_bench("trace_episode")
    stored = {"success": False, "steps": 250, "grasp": {"approach": dict(_APPROACH)}}
    assert te.record_match(stored, {"success": False, "steps": 250, "grasp": {"approach": dict(_APPROACH)}}) \
        == "record: matches (outcome, steps, approach)"
    other = {"success": True, "steps": 110, "grasp": {"approach": {**_APPROACH, "min_xy_m": 0.0043}}}
    line = te.record_match(stored, other)
    assert line.startswith("record differs: success False stored, True now; steps 250 stored, 110 now; approach")
    assert "record: none in --results" in te.record_match(None, other)


def test_carry_opens_counts_open_commands_while_the_lifted_target_is_away_from_the_site() -> None:
    te = load_bench("trace_episode")

    def step(z: float, site_x: float, grip: float) -> dict:
        return {"target_m": [0.5, 0.0, z], "site_m": [0.5 + site_x, 0.0, 0.0], "grip": grip}

    log = [step(0.02, 0.3, -1.0),  # on the table: not carried
           step(0.12, 0.3, -1.0), step(0.12, 0.3, 1.0), step(0.12, 0.3, -1.0),  # carried, far from the site
           step(0.12, 0.02, -1.0)]  # over the site: an open there is the release, not a drop
    ages = [30, 5, 30, 30, 30]
    assert te.carry_opens(log, ages) == {"k<=20": [1, 1], "k>20": [1, 2]}
    assert te.carry_opens(log, ages, split_k=30) == {"k<=30": [2, 3], "k>30": [0, 0]}
    assert te.carry_opens([], []) == {"k<=20": [0, 0], "k>20": [0, 0]}
