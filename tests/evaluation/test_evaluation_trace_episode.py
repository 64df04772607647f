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
