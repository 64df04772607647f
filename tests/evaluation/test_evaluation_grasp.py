"""The first-grasp diagnostic: ground truth of where the gripper first closed, and the category."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.grasp import CATEGORIES, LIFTED_M, NEAR_M, GraspMonitor, classify, first_close_wrong
from evaluation.methods import MethodSpec
from evaluation.rollout import CameraEnv, EnvPool, EpisodeJob, PolicyRunner, run_episodes
from sim.expert import ScriptedExpert

TASK = "spatial/pick_cube_left_of_bowl_onto_plate"


def test_the_expert_closes_on_its_target_and_lifts_it() -> None:
    env = CameraEnv(TASK)
    try:
        env.reset(0)
        expert = ScriptedExpert(env.env)
        target = env.env.task.goals[0].obj
        rest = [o.name for o in env.env.task.objects if o.kind == "cube" and o.name != target]
        info: dict = {}
        for _ in range(env.max_steps):
            _, _, terminated, truncated, info = env.step(np.clip(expert.act(), -1.0, 1.0))
            if terminated or truncated:
                break
        g = env.grasp.summary()
        assert info["success"]
        assert g["target"] == target and g["goal"] == "PlaceOn" and g["closes"] >= 1
        first = g["first_close"]
        assert first["nearest"] == target and first["target_xy_m"] < NEAR_M and first["step"] > 0
        # target − EE in world xy: its length is the distance
        assert np.hypot(*first["offset_xy_m"]) == pytest.approx(first["target_xy_m"], abs=2e-4)
        assert g["target_lift_max_m"] >= LIFTED_M and g["opens_after_lift"] >= 1  # it lets go at the plate
        a = g["approach"]  # up to and including the first close command
        assert a["min_xy_m"] <= first["target_xy_m"] and a["grip_max"] >= 0.0
        assert abs(a["dz_m"]) < 0.03  # it closed at grasp height, not at the hover height above
        release = g["first_release"]  # at the plate, lowered: the cube over its centre, near the table
        assert release["step"] > first["step"] and release["site_xy_m"] < 0.02
        assert 0.0 <= release["target_dz_m"] < LIFTED_M
        assert np.hypot(*release["offset_xy_m"]) == pytest.approx(release["site_xy_m"], abs=2e-4)
        carry = g["carry"]  # held and lifted on the way: it passed over the plate before lowering
        assert first["step"] < carry["step"] < release["step"] and carry["target_dz_m"] >= LIFTED_M
        assert carry["min_site_xy_m"] < 0.03
        assert classify(True, g) == "success" and classify(False, g) == "lifted"
        assert rest  # the other red cube is a candidate for "nearest", the bowl and plate are not
        env.reset(1)  # a new episode starts from nothing
        assert env.grasp.summary()["first_close"] is None and env.grasp.summary()["closes"] == 0
        assert env.grasp.summary()["approach"] == {"min_xy_m": None, "dz_m": None, "grip_max": None}
        assert env.grasp.summary()["first_release"] is None and env.grasp.summary()["carry"] is None
    finally:
        env.close()


def _g(first=None, lift=0.0, target="cube_a", opens=1) -> dict:
    return {"target": target, "goal": "PlaceOn", "closes": int(first is not None), "first_close": first,
            "target_lift_max_m": lift, "opens_after_lift": opens}


def test_classify_covers_every_category() -> None:
    near = {"step": 5, "ee_m": [0, 0, 0], "target_xy_m": NEAR_M / 2, "nearest": "cube_a"}
    far = dict(near, target_xy_m=NEAR_M * 2)
    wrong = dict(far, nearest="cube_b")
    got = [classify(True, _g(near, 0.2)), classify(False, _g()), classify(False, _g(wrong)),
           classify(False, _g(far)), classify(False, _g(near)), classify(False, _g(near, LIFTED_M, opens=0)),
           classify(False, _g(far, LIFTED_M))]
    assert got == list(CATEGORIES)
    old = _g(near, LIFTED_M)
    del old["opens_after_lift"]
    assert classify(False, old) == "lifted"  # a record from before the open count


def test_first_close_wrong_counts_every_episode_classify_counts_failures() -> None:
    near = {"step": 5, "ee_m": [0, 0, 0], "target_xy_m": NEAR_M / 2, "nearest": "cube_a"}
    wrong = dict(near, nearest="cube_b")
    assert [first_close_wrong(g) for g in (_g(), _g(near), _g(wrong), None)] == [False, False, True, False]
    # a wrong first close the policy recovered from: still a wrong close, but not a failure category
    assert first_close_wrong(_g(wrong, 0.2)) and classify(True, _g(wrong, 0.2)) == "success"
    assert classify(False, _g(wrong, LIFTED_M)) == "lifted"


def test_the_approach_stops_at_the_first_close() -> None:
    env = CameraEnv(TASK)
    try:
        env.reset(0)
        open_, close = np.zeros(7), np.zeros(7)
        open_[6], close[6] = -0.4, 1.0
        for _ in range(3):
            env.step(open_)
        a = env.grasp.summary()["approach"]
        assert a["grip_max"] == -0.4 and a["min_xy_m"] > 0.0
        env.step(close)
        after = env.grasp.summary()["approach"]
        assert after["grip_max"] == 1.0  # the first close command is part of the approach
        moved = close.copy()
        moved[0] = 1.0  # later steps, wherever they go, change nothing
        for _ in range(5):
            env.step(moved)
            env.step(open_)
        assert env.grasp.summary()["approach"] == after
    finally:
        env.close()


def test_observe_before_reset_is_an_error() -> None:
    env = CameraEnv(TASK)
    try:
        with pytest.raises(RuntimeError, match="before reset"):
            GraspMonitor(env.env).observe(np.zeros(7))
    finally:
        env.close()


def test_rollout_records_carry_the_grasp_summary(tiny_checkpoints) -> None:
    runner = PolicyRunner(MethodSpec("ce", str(tiny_checkpoints["cloudedge"]), "vision"))
    with EnvPool() as pool:
        recs = list(run_episodes(runner, [EpisodeJob("spatial", TASK, 0, 0, 0)], pool, max_steps=4))
    g = recs[0]["grasp"]
    assert g["target"] == "cube_a" or g["target"] == "cube_b"
    assert classify(recs[0]["success"], g) in CATEGORIES
