"""What a vision head reads: the cloud's plan h, or the edge's current image z_t (offline, held-out demos).

For each checkpoint, on every state (step ≥ the largest delay) of the held-out demonstration of each
task of a suite (the demo `cloudedge eval diagnose` reads), the head's normalised chunk
â(h_{t-d}, z_t, proprio_t, age d) is computed, h_{t-d} from frame t − d's image with the current
proprio (as diagnose's chunk-drift map), and again with one input taken from another state of the
same task (a fixed derangement: each task's states shifted by half their number):

  S_h(d) = mean |â(h', z) − â(h, z)|   the chunk's dependence on the cloud feature
  S_z(d) = mean |â(h, z') − â(h, z)|   its dependence on the edge's current image features

in normalised action units, averaged over states, then over tasks (95% t-intervals across task
means, as diagnose's).  A head that reads z_t less at d = 0 relies on the plan where the current
image should steer the grasp (docs/training.md, "The feature's age as a head input").  A head with
model.feature_age_max_steps gets age d; others ignore it."""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.diagnose import mean_ci95, select_states
from evaluation.errors import EvalConfigError

logger = logging.getLogger(__name__)

DELAYS: tuple[int, ...] = (0, 20, 40)
SUITES: tuple[str, ...] = ("spatial", "goal")
MEASURES: tuple[str, ...] = ("s_h", "s_z")


def partner(groups: np.ndarray) -> np.ndarray:
    """Per row, the index of another row of the same group: each group's rows (in order) shifted by
    half the group's size, so no row is its own partner (a group of one is left out: -1)."""
    out = np.full(len(groups), -1)
    for g in dict.fromkeys(groups.tolist()):
        rows = np.flatnonzero(groups == g)
        if len(rows) > 1:
            out[rows] = np.roll(rows, -(len(rows) // 2))
    return out


def sensitivities(model: Any, data: Any, frames: np.ndarray, tasks: np.ndarray, delays: Sequence[int],
                  batch: int = 256) -> dict[int, dict[str, Any]]:
    """Per d: S_h and S_z per task ({"s_h", "s_z", "states"}) and over tasks (mean and 95% CI
    half-width across the task means).  Tasks with a single state have no partner and are left out."""
    import torch

    from policy.training import make_batch

    single = [t for t, n in zip(*np.unique(tasks, return_counts=True)) if n == 1]
    keep = ~np.isin(tasks, single)
    frames, tasks = frames[keep], tasks[keep]
    if len(frames) == 0:
        raise EvalConfigError("no task has two or more states to swap between")
    mate = torch.as_tensor(partner(tasks))
    out: dict[int, dict[str, Any]] = {}
    with torch.inference_mode():
        fresh = make_batch(data, model.cfg, frames, None)
        p_now = model.normalize_proprio(fresh.proprio)
        z = model.edge_z(fresh.z, fresh.edge_images)
        for d in delays:
            stale = make_batch(data, model.cfg, frames - d, None)
            h = torch.cat([model.encode(stale.tokens[s:s + batch], fresh.lang[s:s + batch], p_now[s:s + batch],
                                        model.keypoints(None if stale.images is None else stale.images[s:s + batch]))
                           for s in range(0, len(frames), batch)])
            age = torch.full((len(frames),), int(d))
            a = model.act(h, z, p_now, age)
            s_h = (model.act(h[mate], z, p_now, age) - a).abs().mean(dim=(1, 2)).numpy()
            s_z = (model.act(h, z[mate], p_now, age) - a).abs().mean(dim=(1, 2)).numpy()
            per_task = {t: {"s_h": float(s_h[tasks == t].mean()), "s_z": float(s_z[tasks == t].mean()),
                            "states": int((tasks == t).sum())} for t in dict.fromkeys(tasks.tolist())}
            cell: dict[str, Any] = {"per_task": per_task}
            for k in MEASURES:
                mean, ci = mean_ci95([v[k] for v in per_task.values()])
                cell[k], cell[f"{k}_ci95"] = mean, ci
            out[int(d)] = cell
    return out


def load_vision_heads(checkpoints: Sequence[Path]) -> list[Any]:
    """The checkpoints' models in eval mode; refuses (naming it) one without edge vision, which has no z_t."""
    from policy.checkpoint import load_checkpoint

    models = []
    for c in checkpoints:
        model = load_checkpoint(Path(c))[0].eval()
        if not model.cfg.uses_edge_vision:
            raise EvalConfigError(f"--checkpoints {c}: not a vision head with edge vision "
                                  f"(head={model.cfg.head!r}); S_z needs the edge's image features")
        models.append(model)
    return models


def reliance(checkpoints: Sequence[Path], data_by_suite: dict[str, Any], delays: Sequence[int] = DELAYS,
             labels: Sequence[str] | None = None, models: Sequence[Any] | None = None) -> dict[str, Any]:
    """S_h(d) and S_z(d) of each vision-head checkpoint on each suite's held-out demo states, and
    their mean over the suites.  `data_by_suite`: suite → TrainData (evaluation.diagnose.load_suite_data);
    `labels`: one row name per checkpoint (default: the training preset's name, made unique); `models`:
    the checkpoints already loaded by load_vision_heads (default: loaded here)."""
    from evaluation.diagnose import unique_labels
    from policy.checkpoint import read_config

    delays = [int(d) for d in delays]
    if not delays or min(delays) < 0:
        raise EvalConfigError(f"delays {delays}: need at least one, each >= 0")
    if not data_by_suite:
        raise EvalConfigError("no suite to measure on: give at least one suite's data")
    models = list(models) if models is not None else load_vision_heads(checkpoints)
    if len(models) != len(checkpoints):
        raise EvalConfigError(f"{len(models)} models for {len(checkpoints)} checkpoints")
    if labels is None:
        labels = unique_labels([(read_config(Path(c)).get("train", {}).get("name"), str(c)) for c in checkpoints])
    elif len(labels) != len(checkpoints):
        raise EvalConfigError(f"{len(labels)} labels for {len(checkpoints)} checkpoints")
    per_model: list[dict[str, Any]] = [{} for _ in models]
    states_by_suite = {}
    for suite, data in data_by_suite.items():
        states = select_states(data, 10 ** 6, max(delays))  # every state of each task's held-out demo
        frames = np.concatenate(list(states.values()))
        tasks = np.concatenate([[t] * len(f) for t, f in states.items()])
        states_by_suite[suite] = int(len(frames))
        for i, m in enumerate(models):
            per_model[i][suite] = sensitivities(m, data, frames, tasks, delays)
            logger.info("%s on %s: %s", labels[i], suite,
                        {d: (round(v["s_h"], 4), round(v["s_z"], 4)) for d, v in per_model[i][suite].items()})
    out_models = []
    for c, label, suites in zip(checkpoints, labels, per_model):
        mean = {str(d): {k: float(np.mean([suites[s][d][k] for s in suites])) for k in MEASURES} for d in delays}
        out_models.append({"checkpoint": str(c), "name": label, "mean": mean,
                           "suites": {s: {str(d): v for d, v in r.items()} for s, r in suites.items()}})
    return {"delays": delays, "suites": list(data_by_suite), "states": states_by_suite, "models": out_models}


def table_markdown(result: dict[str, Any]) -> str:
    """One row per checkpoint: S_h(d) and S_z(d) per d, the mean over the suites (per-suite values
    with their 95% CIs across tasks are in reliance.json)."""
    ds = result["delays"]
    head = "| head | " + " | ".join(f"S_h({d}) | S_z({d})" for d in ds) + " |"
    rows = [head, "|---|" + "---|---|" * len(ds)]
    for m in result["models"]:
        rows.append(f"| {m['name']} | " + " | ".join(f"{m['mean'][str(d)]['s_h']:.3f} | {m['mean'][str(d)]['s_z']:.3f}"
                                                     for d in ds) + " |")
    states = ", ".join(f"{s} {n}" for s, n in result["states"].items())
    rows.append("")
    rows.append(f"Mean |Δ normalised chunk| when h (S_h) or z_t (S_z) is swapped for another held-out state's of "
                f"the same task, at delay d; mean over suites ({states} states).")
    return "\n".join(rows)


def plot_reliance(result: dict[str, Any], path: Path) -> Path:
    """S_h and S_z against d, one line per checkpoint, per suite's mean (two panels)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.4))
    ds = result["delays"]
    colours = plt.get_cmap("tab20" if len(result["models"]) > 10 else "tab10")
    for ax, k, title in zip(axes, MEASURES, ("S_h: reliance on the cloud's h", "S_z: reliance on the current image")):
        for i, m in enumerate(result["models"]):
            ax.plot(ds, [m["mean"][str(d)][k] for d in ds], marker="o", label=m["name"], color=colours(i % colours.N))
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("delay d (steps)")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean |Δ normalised chunk|")
    axes[1].legend(fontsize=6, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_reliance(result: dict[str, Any], out_dir: Path) -> list[str]:
    """reliance.json, reliance_table.md and reliance.png in `out_dir`; returns their names."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "reliance.json").write_text(json.dumps(result, indent=1))
    (out_dir / "reliance_table.md").write_text(table_markdown(result) + "\n")
    plot_reliance(result, out_dir / "reliance.png")
    return ["reliance.json", "reliance_table.md", "reliance.png"]
