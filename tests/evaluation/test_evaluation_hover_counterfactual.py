"""bench/hover_counterfactual.py: which steps are hover steps, and the head asked again with the
feature of the frame k steps old while z_t and proprio stay the current step's."""

from __future__ import annotations

import numpy as np
import pytest

from bench_support import load_bench


def _entry(t: int, dxy: float, dz: float = 0.0, fingers: float = 0.08, grip: float = -1.0) -> dict:
    return {"t": t, "ee_m": [0.0, 0.0, 0.1], "target_m": [dxy, 0.0, 0.1 + dz], "grip": grip, "fingers_m": fingers}


def test_hover_steps_until_the_first_close() -> None:
    hc = load_bench("hover_counterfactual")
    log = [_entry(1, 0.10), _entry(2, 0.02), _entry(3, 0.02, dz=0.05), _entry(4, 0.01, fingers=0.01),
           _entry(5, 0.024), _entry(6, 0.0, grip=0.5), _entry(7, 0.0)]
    assert hc.hover_steps(log, radius_m=0.025, dz_m=0.03, open_fingers_m=0.03) == [2, 5]
    assert hc.hover_steps(log, radius_m=0.2, dz_m=0.1, open_fingers_m=0.0) == [1, 2, 3, 4, 5]


class _Stub:
    """Chunks of 2 steps whose gripper entry 0 is h's mean minus z's, entry 1 proprio's first value;
    keeps the ages it is given."""

    def __init__(self) -> None:
        self.ages: list[list[int]] = []

    def act(self, h, z, proprio, age_steps=None):
        self.ages.append(list(age_steps) if age_steps is not None else [])
        g0 = np.asarray(h).mean(axis=(1, 2)) - np.asarray(z).mean(axis=1)
        out = np.zeros((len(g0), 2, 7))
        out[:, 0, 6] = g0
        out[:, 1, 6] = [p[0] for p in proprio]
        return out


def test_counterfactual_takes_h_from_t_minus_k_and_the_rest_from_t() -> None:
    hc = load_bench("hover_counterfactual")
    # query 6's own feature is one step old (src 5, as a delayed query's is), the others' fresh
    trace = [{"t": t, "src": t - (t == 6), "h": np.full((3, 4), float(t)), "z": np.full(5, 1.0),
              "proprio": np.array([-0.5 + t / 100])} for t in range(8)]
    for q in trace:
        q["chunk"] = _Stub().act(q["h"][None], [q["z"]], [q["proprio"]])[0]
    stub = _Stub()
    out = hc.counterfactual(stub, trace, steps=[2, 5, 6], ks=[3])
    assert stub.ages == [[0, 0, 1], [3, 3]]  # h's age at t: its query's own age plus k
    assert out[0]["steps"] == 3 and out[0]["same_as_trace"]
    assert out[0]["grip0_mean"] == pytest.approx(np.mean([1.0, 4.0, 5.0]))  # h(t) − z = t − 1
    assert out[3]["steps"] == 2  # t = 2 has no frame 3 steps old
    assert out[3]["grip0_mean"] == pytest.approx(np.mean([2.0, 3.0]) - 1.0)  # h(t − 3) − z(t), t = 5, 6
    assert out[3]["close_now"] == 2 and out[3]["close_in_chunk"] == 2
    trace[5]["chunk"] = trace[5]["chunk"] + 1.0  # k = 0 no longer what the trace says
    assert not hc.counterfactual(_Stub(), trace, steps=[5], ks=[1])[0]["same_as_trace"]


def test_k0_reproduces_a_real_trace(tiny_checkpoints) -> None:
    hc = load_bench("hover_counterfactual")
    from evaluation.methods import MethodSpec
    from evaluation.rollout import EnvPool, EpisodeJob, PolicyRunner, run_episodes

    runner = PolicyRunner(MethodSpec("cloudedge", str(tiny_checkpoints["cloudedge"]), "vision"))
    with EnvPool() as pool:
        rec = next(run_episodes(runner, [EpisodeJob("pilot", "pilot/bear_in_box_static", 0, 0, 0)], pool,
                                n_envs=1, max_steps=6, trace=True))
    out = hc.counterfactual(runner, rec["trace"], steps=[1, 3, 5], ks=[2])
    assert out[0]["steps"] == 3 and out[0]["same_as_trace"] and out[2]["steps"] == 2


def test_cli_names_a_bad_category_and_a_checkpoint_without_a_vision_head(tiny_checkpoints, tmp_path, capsys) -> None:
    import json

    hc = load_bench("hover_counterfactual")
    rec = {"method": "cloudedge", "suite": "pilot", "task": "pilot/bear_in_box_static", "d_max": 0, "seed": 0,
           "episode": 0, "success": False, "grasp": {"target_lift_max_m": 0.0, "first_close": None}}
    (tmp_path / "results.jsonl").write_text(json.dumps(rec) + "\n")
    with pytest.raises(SystemExit) as err:
        hc.main(["--ckpt", "x", "--results", str(tmp_path), "--category", "nope"])
    assert err.value.code == 2 and "choose from 'success', 'no_close'" in capsys.readouterr().err
    assert hc.main(["--ckpt", str(tiny_checkpoints["single_path"]), "--results", str(tmp_path)]) == 2
    assert "needs a vision-head checkpoint" in capsys.readouterr().err
    assert hc.main(["--ckpt", "x", "--results", str(tmp_path), "--category", "held"]) == 1  # none of that kind


def test_geometry_env_logs_the_state_each_query_sees(tiny_checkpoints) -> None:
    from evaluation.geometry_log import geometry_env
    from evaluation.methods import MethodSpec
    from evaluation.rollout import EnvPool, EpisodeJob, PolicyRunner, run_episodes

    log: list[dict] = []
    runner = PolicyRunner(MethodSpec("cloudedge", str(tiny_checkpoints["cloudedge"]), "vision"))
    with EnvPool(env_factory=geometry_env(log)) as pool:
        rec = next(run_episodes(runner, [EpisodeJob("pilot", "pilot/bear_in_box_static", 0, 0, 0)], pool,
                                n_envs=1, max_steps=4, trace=True))
    assert [e["t"] for e in log] == [1, 2, 3, 4]  # the state after step t - 1: what the query at t sees
    executed = [q["action"][6] for q in rec["trace"]]
    assert [e["grip"] for e in log] == pytest.approx(executed)
    assert all(len(e["ee_m"]) == len(e["target_m"]) == len(e["site_m"]) == 3 and e["fingers_m"] >= 0 for e in log)
