"""Mechanism diagnostics (paper §5 and supplement): D_h, D_a, κ, E_demo at fixed offsets d over
`states_per_task` states of one held-out demonstration per task of a suite, proprio kept current
(the paper's probe), with 95% confidence intervals across task means.

The per-state metrics are policy.offline_eval.evaluate_model's (run once per task); this module
adds the per-task split, the CIs, the per-chunk-position drift map and the figures."""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.errors import EvalConfigError

logger = logging.getLogger(__name__)

DELAYS: tuple[int, ...] = (0, 1, 3, 5, 8, 10, 15, 20)
METRICS: tuple[str, ...] = ("d_h", "kappa", "d_a", "e_demo")
# two-sided 95% Student-t quantiles t_{0.975, dof}, dof = 1..30 (beyond: 1.96)
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042)


def mean_ci95(values: Sequence[float]) -> tuple[float, float]:
    """(mean, half-width of the 95% t-interval) of independent values; half-width 0 for n = 1."""
    v = np.asarray([x for x in values if x is not None], float)
    if len(v) == 0:
        return float("nan"), float("nan")
    if len(v) == 1:
        return float(v[0]), 0.0
    t = _T975[len(v) - 2] if len(v) - 1 <= len(_T975) else 1.96
    return float(v.mean()), float(t * v.std(ddof=1) / math.sqrt(len(v)))


def select_states(data: Any, states_per_task: int, max_delay: int) -> dict[str, np.ndarray]:
    """Per task: `states_per_task` frames, evenly spaced over steps ≥ max_delay, of one held-out
    demonstration (the first held-out episode of the task; the task's first episode if none)."""
    idx = data.index
    out: dict[str, np.ndarray] = {}
    tasks = list(data.demos.task_id)
    for task in dict.fromkeys(tasks):
        eps = [e for e, t in enumerate(tasks) if t == task]
        held = [e for e in eps if data.heldout_episode[e]]
        e = (held or eps)[0]
        start, length = int(idx.start[e]), int(idx.length[e])
        valid = np.arange(max_delay, length)
        if len(valid) == 0:
            raise EvalConfigError(f"task {task}: its demo has {length} steps, fewer than max delay {max_delay}")
        pick = valid[np.unique(np.linspace(0, len(valid) - 1, min(states_per_task, len(valid))).round().astype(int))]
        out[task] = start + pick
    return out


def load_suite_data(demos: Path, suite: str, checkpoints: Sequence[Path], cache_dir: Path | None = None) -> Any:
    """The TrainData of one suite's demos for `checkpoints` (they must share holdout_every): the first
    `holdout_every` episodes per task, so each task holds out the same episode its training did.
    `demos`: a root holding <suite>/ or the suite's task dirs."""
    from policy.checkpoint import load_checkpoint, read_config
    from policy.training import prepare_data
    from sim.demos import load_demos
    from sim.tasks import suite_tasks

    tasks = [t.task_id for t in suite_tasks(suite)]
    holdouts = {read_config(Path(c))["train"]["holdout_every"] for c in checkpoints}
    if len(holdouts) != 1:
        raise EvalConfigError(f"--checkpoints were trained with different holdout_every {sorted(holdouts)}")
    every = holdouts.pop()
    root = Path(demos)
    src = root / suite if (root / suite).is_dir() else root
    if not src.is_dir():
        raise EvalConfigError(f"--demos {demos}: no such directory")
    # the first `holdout_every` episodes per task hold out the same rank-(every-1) episode as training did
    loaded = load_demos(src, tasks=tasks, max_episodes_per_task=every)
    cfgs = [load_checkpoint(Path(c))[0].cfg for c in checkpoints]
    return prepare_data(loaded, cfgs, every, cache_dir)


def chunk_drift(checkpoint: Path, data: Any, frames: np.ndarray, delays: Sequence[int]) -> dict[int, np.ndarray]:
    """Per d: mean |â(d) − â(0)| over `frames` per chunk position and action dim, (T, A), normalised
    units, proprio current (same inputs as evaluate_model with current_proprio=True)."""
    import torch

    from policy.checkpoint import load_checkpoint
    from policy.training import make_batch

    model, _ = load_checkpoint(checkpoint)
    out = {}
    with torch.inference_mode():
        fresh = make_batch(data, model.cfg, frames, None)
        p_now = model.normalize_proprio(fresh.proprio)
        z = model.edge_z(fresh.z, fresh.edge_images)
        a0 = model.act(model.encode(fresh.tokens, fresh.lang, p_now, model.keypoints(fresh.images)), z, p_now,
                       torch.zeros(len(frames), dtype=torch.long))
        for d in delays:
            stale = make_batch(data, model.cfg, frames - d, None)
            a = model.act(model.encode(stale.tokens, fresh.lang, p_now, model.keypoints(stale.images)), z, p_now,
                          torch.full((len(frames),), int(d)))  # h's age: d (select_states keeps step >= max delay)
            out[int(d)] = (a - a0).abs().mean(0).numpy()
    return out


def diagnose(checkpoints: Sequence[Path], data: Any, states_per_task: int = 8,
             delays: Sequence[int] = DELAYS) -> dict[str, Any]:
    """Per model: per-task metrics, the across-task mean ± 95% CI per d, and the chunk drift map."""
    from policy.offline_eval import evaluate_model

    if 0 not in delays:
        raise EvalConfigError(f"delays {list(delays)} must include 0")
    states = select_states(data, states_per_task, max(delays))
    models = []
    for ck in checkpoints:
        per_task = {}
        name = None
        for task, frames in states.items():
            r = evaluate_model(Path(ck), data, frames, delays, current_proprio=True)
            name = r["name"]
            per_task[task] = r["per_delay"]
        agg = {}
        for d in delays:
            agg[str(d)] = {}
            for m in METRICS:
                vals = [per_task[t][str(d)][m] for t in states]
                if any(v is None for v in vals):
                    agg[str(d)][m] = None
                    continue
                mu, hw = mean_ci95(vals)
                agg[str(d)][m] = {"mean": mu, "ci95": hw}
        drift = chunk_drift(Path(ck), data, np.concatenate(list(states.values())), delays)
        models.append({"checkpoint": str(ck), "name": name, "per_task": per_task, "mean": agg,
                       "chunk_drift": {str(d): v.tolist() for d, v in drift.items()}})
    for m, label in zip(models, unique_labels([(m["name"], m["checkpoint"]) for m in models])):
        m["name"] = label
    return {"delays": list(delays), "tasks": list(states), "states_per_task": states_per_task,
            "states": int(sum(len(v) for v in states.values())), "current_proprio": True, "models": models}


def unique_labels(models: Sequence[tuple[str | None, str]]) -> list[str]:
    """Column and legend labels for (preset name, checkpoint dir) pairs: the preset name, or where two
    checkpoints share one (two seeds of a recipe, a candidate beside its shipped head), "name (dir)";
    the checkpoint path where even that repeats."""
    names = [n or Path(c).name for n, c in models]
    labels = [n if names.count(n) == 1 else f"{n} ({Path(c).name})" for n, (_, c) in zip(names, models)]
    return [lab if labels.count(lab) == 1 else c for lab, (_, c) in zip(labels, models)]


def _zero(x: float) -> float:
    """-0.000 from float noise prints as 0.000."""
    return 0.0 if abs(x) < 5e-4 else x


def table_markdown(result: dict[str, Any]) -> str:
    """The supplement's Table: D_h, κ, D_a, E_demo per d per model (mean ± 95% CI across tasks)."""
    names = [m["name"] for m in result["models"]]
    head = "| d | " + " | ".join(f"{k} {n}" for k in ("D_h", "κ", "D_a", "E_demo") for n in names) + " |"
    lines = [head, "|" + "---|" * (1 + 4 * len(names))]
    for d in result["delays"]:
        cells = []
        for m in METRICS:
            for mod in result["models"]:
                v = mod["mean"][str(d)][m]
                cells.append("–" if v is None else f"{_zero(v['mean']):.3f} ± {v['ci95']:.3f}")
        lines.append(f"| {d} | " + " | ".join(cells) + " |")
    lines += ["", f"{result['states']} states ({result['states_per_task']} per task × {len(result['tasks'])} tasks, "
              "one held-out demo each); proprio current; normalised action units; ± = 95% CI across task means."]
    return "\n".join(lines)


def reductions(result: dict[str, Any], d: int = 20) -> dict[str, float] | None:
    """% reduction of each metric at d from the first model (baseline) to the last (CloudEdge)."""
    if len(result["models"]) < 2 or str(d) not in result["models"][0]["mean"]:
        return None
    base, ours = result["models"][0]["mean"][str(d)], result["models"][-1]["mean"][str(d)]
    return {m: 100.0 * (1 - ours[m]["mean"] / base[m]["mean"]) for m in METRICS
            if base[m] is not None and ours[m] is not None and base[m]["mean"] > 0}


def plot_diagnostics(result: dict[str, Any], out_dir: Path, d_ref: int = 20) -> list[Path]:
    """Drift/MAE curves with CI bands, feature-to-action geometry, per-task error and gain at d_ref,
    action-chunk drift heatmaps and the suppression map (1 − D_a^last / D_a^first per chunk cell)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    ds = result["delays"]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.3))
    titles = {"d_h": "D_h (backbone drift)", "kappa": "κ (transfer gain)", "d_a": "D_a (action drift)",
              "e_demo": "E_demo (demo MAE)"}
    for ax, m in zip(axes, METRICS):
        for mod in result["models"]:
            pts = [(d, mod["mean"][str(d)][m]) for d in ds if mod["mean"][str(d)][m] is not None]
            x = np.array([p[0] for p in pts])
            y = np.array([p[1]["mean"] for p in pts])
            e = np.array([p[1]["ci95"] for p in pts])
            ax.plot(x, y, marker="o", label=mod["name"])
            ax.fill_between(x, y - e, y + e, alpha=0.2)
        ax.set_title(titles[m])
        ax.set_xlabel("offset d (steps)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    paths.append(out_dir / "diag_curves.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(4.5, 3.5))
    for mod in result["models"]:
        xs = [mod["per_task"][t][str(d)]["d_h"] for t in result["tasks"] for d in ds if d]
        ys = [mod["per_task"][t][str(d)]["d_a"] for t in result["tasks"] for d in ds if d]
        ax.scatter(xs, ys, s=10, label=mod["name"])
    ax.set_xlabel("D_h")
    ax.set_ylabel("D_a")
    ax.set_title("feature-to-action geometry")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(out_dir / "diag_geometry.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    if str(d_ref) in result["models"][0]["per_task"][result["tasks"][0]]:
        short = [t.split("/")[-1][:28] for t in result["tasks"]]
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
        w = 0.8 / len(result["models"])
        for i, mod in enumerate(result["models"]):
            vals = [mod["per_task"][t][str(d_ref)]["e_demo"] for t in result["tasks"]]
            axes[0].bar(np.arange(len(short)) + i * w, vals, w, label=mod["name"])
        axes[0].set_title(f"per-task E_demo at d={d_ref}")
        axes[0].legend(fontsize=7)
        if len(result["models"]) >= 2:
            b, o = result["models"][0], result["models"][-1]
            gain = [b["per_task"][t][str(d_ref)]["e_demo"] - o["per_task"][t][str(d_ref)]["e_demo"] for t in result["tasks"]]
            axes[1].bar(np.arange(len(short)), gain)
            axes[1].axhline(0, color="k", lw=0.5)
            axes[1].set_title(f"gain at d={d_ref}: E_demo {b['name']} − {o['name']}")
        for ax in axes:
            ax.set_xticks(np.arange(len(short)), short, rotation=25, ha="right", fontsize=6)
        fig.tight_layout()
        paths.append(out_dir / "diag_per_task.png")
        fig.savefig(paths[-1], dpi=90)
        plt.close(fig)

        maps = [np.array(mod["chunk_drift"][str(d_ref)]) for mod in result["models"]]
        n = len(maps) + (1 if len(maps) >= 2 else 0)
        fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.2), squeeze=False)
        vmax = max(float(m.max()) for m in maps) or 1.0
        for ax, mod, mp in zip(axes[0], result["models"], maps):
            im = ax.imshow(mp, vmin=0, vmax=vmax, cmap="viridis", aspect="auto")
            ax.set_title(f"|â(d)−â(0)| {mod['name']} d={d_ref}", fontsize=8)
            ax.set_xlabel("action dim")
            ax.set_ylabel("chunk step")
            fig.colorbar(im, ax=ax)
        if len(maps) >= 2:
            sup = 1.0 - maps[-1] / np.maximum(maps[0], 1e-9)
            im = axes[0][-1].imshow(sup, vmin=-1, vmax=1, cmap="RdBu", aspect="auto")
            axes[0][-1].set_title("suppression 1 − D_a(last)/D_a(first)", fontsize=8)
            axes[0][-1].set_xlabel("action dim")
            fig.colorbar(im, ax=axes[0][-1])
        fig.tight_layout()
        paths.append(out_dir / "diag_chunk_drift.png")
        fig.savefig(paths[-1], dpi=90)
        plt.close(fig)
    return paths


def write_diagnostics(result: dict[str, Any], out_dir: Path) -> list[str]:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "diagnose.json").write_text(json.dumps(result, indent=1))
    md = table_markdown(result)
    red = reductions(result)
    if red:
        md += "\n\nReduction at d=20 (first → last model): " + ", ".join(f"{k} {v:.1f}%" for k, v in red.items())
    (out_dir / "diag_table.md").write_text(md + "\n")
    return ["diagnose.json", "diag_table.md"] + [p.name for p in plot_diagnostics(result, out_dir)]
