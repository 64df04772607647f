"""How far off the grasp point can the hand close and still hold the object?

The scripted expert closes only within 5 mm of its grasp point (`ExpertConfig.fine_tol_m`), a
distance a learned head cannot see; on-policy demos showed what labels that gives near the cube
(docs/training.md, "The policy's own states").  This measures the grasp's real tolerance: for the
first grasp of each episode the expert's target is shifted by OFFSET in one of `--directions`
world-frame directions, and an episode counts as held when the expert reaches 'carry' with no
retry.  No rendering; ≈ 80 s for the defaults on one core.

    .venv/bin/python bench/expert_close_tolerance.py [--offsets-cm 0,1,1.5,2,2.5] [--seeds 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.env import EnvConfig, FrankaEnv  # noqa: E402
from sim.expert import ScriptedExpert  # noqa: E402
from sim.tasks import Goal  # noqa: E402

TASKS = ("spatial/pick_cube_left_of_bowl_onto_plate", "spatial/pick_cube_behind_bowl_onto_plate",
         "goal/put_red_cube_in_bowl", "goal/put_red_cube_on_plate")


class OffsetExpert(ScriptedExpert):
    """The scripted expert whose first grasp aims `offset_m` (world xy) off the object."""

    def __init__(self, env: FrankaEnv, offset_m: np.ndarray) -> None:
        self._offset = np.r_[offset_m, 0.0]
        super().__init__(env)

    def _pick_place(self, goal: Goal) -> np.ndarray:
        if self.phase not in ("approach", "descend", "close") or self.retries or self._goal_index:
            return super()._pick_place(goal)
        world = self.env.world
        true_pos = type(world).pos.__get__(world)
        world.pos = lambda name: true_pos(name) + (self._offset if name == goal.obj else 0.0)  # type: ignore[method-assign]
        try:
            return super()._pick_place(goal)
        finally:
            del world.pos


def held_at_first_close(env: FrankaEnv, seed: int, offset_m: np.ndarray, max_steps: int = 120) -> bool:
    env.reset(seed)
    expert = OffsetExpert(env, offset_m)
    for _ in range(max_steps):
        env.step(np.clip(expert.act(), -1.0, 1.0))
        if expert.retries:
            return False
        if expert.phase == "carry":
            return True
    return False


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--offsets-cm", default="0,1,1.5,2,2.5", help="comma-separated xy offsets in cm")
    p.add_argument("--directions", type=int, default=8, help="directions per offset, evenly spaced (default 8)")
    p.add_argument("--seeds", type=int, default=5, help="env seeds 0..N-1 per task and direction (default 5)")
    p.add_argument("--json", action="store_true", help="print the counts as JSON")
    args = p.parse_args(argv)
    try:
        offsets_cm = [float(x) for x in args.offsets_cm.split(",") if x.strip()]
    except ValueError:
        p.error(f"--offsets-cm {args.offsets_cm!r}: expected comma-separated numbers")
    if args.directions < 1 or args.seeds < 1:
        p.error("--directions and --seeds must be >= 1")
    held = {off: 0 for off in offsets_cm}
    runs = {off: 0 for off in offsets_cm}
    for task in TASKS:
        with FrankaEnv(task, EnvConfig(render=False)) as env:
            for off in offsets_cm:
                for k in range(args.directions):
                    angle = 2 * math.pi * k / args.directions
                    direction = np.array([math.cos(angle), math.sin(angle)])
                    for seed in range(args.seeds):
                        held[off] += held_at_first_close(env, seed, off / 100 * direction)
                        runs[off] += 1
    rows = [{"offset_cm": off, "held": held[off], "runs": runs[off]} for off in offsets_cm]
    if args.json:
        print(json.dumps({"tasks": list(TASKS), "rows": rows}, indent=1))
    else:
        for r in rows:
            print(f"offset {r['offset_cm']:.1f} cm: held at the first close in {r['held']} of {r['runs']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
