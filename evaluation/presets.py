"""Named sweep presets (`cloudedge eval sweep --preset NAME`; `--quick` = `--preset quick`)."""

from __future__ import annotations

from dataclasses import dataclass

from evaluation.delay import D_MAX_VALUES
from evaluation.errors import EvalConfigError

BASELINES: tuple[str, ...] = ("single_path", "single_path_replan", "vlash")


@dataclass(frozen=True)
class SweepPreset:
    """Defaults a preset gives the sweep CLI (each is overridable by its flag)."""

    methods: tuple[str, ...]  # built-in method names (evaluation/methods.py)
    suites: tuple[str, ...]  # task suites
    d_max: tuple[int, ...]  # delay windows in steps
    episodes_per_task: int  # episodes per (method, task, d_max, seed)
    cloudedge_seeds: tuple[int, ...]  # evaluation seeds of CloudEdge and the ablations (mean ± std across them)
    description: str  # one line for --help


PRESETS: dict[str, SweepPreset] = {
    "quick": SweepPreset(("cloudedge",) + BASELINES, ("spatial", "object", "goal", "long"), (0, 10, 20, 40), 1, (0,),
                         "4 methods × 4 suites × d_max {0,10,20,40} × 1 episode per task (16 per cell)"),
    "full": SweepPreset(("cloudedge",) + BASELINES, ("spatial", "object", "goal", "long"), D_MAX_VALUES, 5, (0, 1, 2),
                        "CloudEdge (3 eval seeds) + 3 baselines × 4 suites × 8 d_max × 5 episodes per task "
                        "(20 per suite per point)"),
    # the recipe gate of docs/training.md: 160 CloudEdge episodes per head on the two suites where
    # heads succeed often enough to differ; sweep each head with --ckpt cloudedge=DIR, then
    # `cloudedge eval compare` (several training seeds per recipe: NAME=DIR,DIR,DIR)
    "gate": SweepPreset(("cloudedge",), ("spatial", "goal"), (0, 10), 5, (0, 1),
                        "CloudEdge only × spatial, goal × d_max {0,10} × 5 episodes per task × eval seeds {0,1} "
                        "(160 episodes: the recipe gate of docs/training.md; compare heads with `eval compare`)"),
    # the delay gate of docs/training.md ("A wider paired-frame window"): 480 CloudEdge episodes per
    # head, the gate's suites with the far end of the curve, on which the W = 21 and W = 41 recipes were
    # ranked; the same episodes as `--preset full --suites spatial,goal --methods cloudedge --d-max
    # 0,10,20,40 --seeds 0,1,2`, so its stores pair with those of the full sweep too
    "delay_gate": SweepPreset(("cloudedge",), ("spatial", "goal"), (0, 10, 20, 40), 5, (0, 1, 2),
                              "CloudEdge only × spatial, goal × d_max {0,10,20,40} × 5 episodes per task × eval "
                              "seeds {0,1,2} (480 episodes: the delay gate of docs/training.md; about 28 min)"),
    # Table 2a. The paper runs it on LIBERO-Object; CloudEdge succeeds in 5 % of our object episodes
    # (it goes for the wrong object: docs/results.md), too few for the rows to differ, so the preset
    # runs the spatial suite (`--suites object` gives the paper's). `cloudedge` fills both the
    # default-encoder and the both-losses row (`ablate_both` is its recipe).
    "ablation": SweepPreset(("cloudedge", "ablate_no_vision", "ablate_large_encoder", "ablate_fresh_only",
                             "ablate_stale_only"), ("spatial",), (10,), 5, (0, 1, 2),
                            "Table 2a: every ablation config on the spatial suite at d_max=10, 5 episodes per task "
                            "× eval seeds {0,1,2} (60 per row)"),
}


def get_preset(name: str) -> SweepPreset:
    if name not in PRESETS:
        raise EvalConfigError(f"--preset {name!r} unknown; valid: {sorted(PRESETS)}")
    return PRESETS[name]
