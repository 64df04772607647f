"""Tables and plots from a results store: summary CSV/JSON, the paper's Table 1 layout,
Figure 3 (success vs d_max), Figure 4 (normalised AUC, retention at the largest d_max) and
Table 2a (ablations at one d_max).  Everything is recomputed from results.jsonl."""

from __future__ import annotations

import csv
import io
import json
import logging
import math
from collections import Counter, defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.methods import ABLATION_LABELS, ABLATIONS

logger = logging.getLogger(__name__)

TABLE1_D_MAX: tuple[int, ...] = (0, 10, 20, 40)
SUITE_ORDER: tuple[str, ...] = ("spatial", "object", "goal", "long", "pilot")
METHOD_ORDER: tuple[str, ...] = ("single_path", "single_path_replan", "vlash", "cloudedge", "cloudedge_ensemble")
LABELS: dict[str, str] = {"cloudedge": "CloudEdge", "single_path": "Single-path (chunk 8)",
                          "single_path_replan": "Single-path (re-plan)", "vlash": "VLASH-like",
                          "cloudedge_ensemble": "CloudEdge + temporal ensemble",
                          **ABLATION_LABELS}


def _order(names: Iterable[str], order: Sequence[str]) -> list[str]:
    names = set(names)
    return [n for n in order if n in names] + sorted(names - set(order))


def summarise(records: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """Success rates per (method, suite, d_max): mean ± std across evaluation seeds (each seed's
    rate over its episodes), and the suite macro-average curve per method with AUC and retention."""
    per_seed: dict[tuple[str, str, int], dict[int, list[bool]]] = defaultdict(lambda: defaultdict(list))
    steps: dict[tuple[str, str, int], list[int]] = defaultdict(list)
    for r in records:
        key = (r["method"], r["suite"], int(r["d_max"]))
        per_seed[key][int(r["seed"])].append(bool(r["success"]))
        steps[key].append(int(r["steps"]))
    cells = []
    for (m, s, d), seeds in sorted(per_seed.items()):
        rates = [100.0 * float(np.mean(v)) for _, v in sorted(seeds.items())]
        cells.append({"method": m, "suite": s, "d_max": d, "episodes": sum(len(v) for v in seeds.values()),
                      "seeds": len(rates), "success_pct": float(np.mean(rates)),
                      "success_std_pct": float(np.std(rates)) if len(rates) > 1 else None,
                      "per_seed_pct": rates, "mean_steps": float(np.mean(steps[(m, s, d)]))})
    methods = _order({c["method"] for c in cells}, METHOD_ORDER)
    curves = {}
    for m in methods:
        mine = [c for c in cells if c["method"] == m]
        suites = sorted({c["suite"] for c in mine})
        ds = sorted({c["d_max"] for c in mine})
        # macro average only over d_max values that every suite of this method has
        full = [d for d in ds if all(any(c["suite"] == s and c["d_max"] == d for c in mine) for s in suites)]
        macro = [float(np.mean([c["success_pct"] for c in mine if c["d_max"] == d])) for d in full]
        curve: dict[str, Any] = {"suites": suites, "d_max": full, "success_pct": macro}
        if full and full[0] == 0 and len(full) > 1 and macro[0] > 0:
            rel = np.array(macro) / macro[0]
            span = full[-1] - full[0]
            curve["auc_norm_pct"] = 100.0 * float(np.trapezoid(rel, full) / span)
            curve["retention_pct"] = 100.0 * float(rel[-1])
            curve["retention_at_d_max"] = full[-1]
        curves[m] = curve
    return {"cells": cells, "methods": methods, "curves": curves, "grasp": summarise_grasps(records),
            "hosts": summarise_hosts(records)}


def summarise_hosts(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """[{"host": label, "records": n}], most records first: which machines the results came from
    (evaluation.rollout records `host`; kernels, and so borderline episodes, differ between CPUs)."""
    from common.machine import host_label

    counts = Counter(host_label(r.get("host")) for r in records)
    return [{"host": h, "records": n} for h, n in counts.most_common()]


def hosts_line(summary: dict[str, Any]) -> str:
    """"Records from: …" for a table's footnote ('' for a summary made before hosts were kept)."""
    hosts = summary.get("hosts") or []
    if not hosts:
        return ""
    text = "Records from: " + "; ".join(f"{h['host']} ×{h['records']}" for h in hosts) + "."
    if len(hosts) > 1:
        text += " Mixed hosts: borderline episodes can differ between them."
    return text


def summarise_grasps(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (method, suite), over every d_max: how many episodes fell in each evaluation.grasp
    category, and the median distance of the first close from the target in failed episodes; of
    the episodes that never closed, how many came within NEAR_M of the target in xy (hovered by
    it; None when no record of the group has the approach, made before it existed) and their
    median nearest approach; of the episodes that lifted the target, let go and did not finish, the
    median distance from the target to the place site at the first release (None when no record of
    the group has the release, made before it existed); of the misses, the per-axis median of the
    target's offset from the hand (target − EE, world x and y; None before it existed); of the
    released ones, the per-axis median of the site's offset from the target at the release (site −
    target); of the episodes that lifted the target and never opened, the median of the nearest the
    held target came to the place site (None before the carry was kept).
    Only records that carry a `grasp` summary (made since it exists) and whose first goal is a
    pick (a push closes the gripper in the air on purpose) count."""
    from evaluation.grasp import CATEGORIES, NEAR_M, classify

    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in records:
        g = r.get("grasp")
        if g and g.get("goal") != "PushTo":
            groups[(r["method"], r["suite"])].append(r)
    rows = []
    for (m, s), recs in groups.items():
        counts = dict.fromkeys(CATEGORIES, 0)
        misses, hover, released, offsets, release_offsets, carried = [], [], [], [], [], []
        kept = any(r["grasp"].get("approach") for r in recs)  # records made since the approach exists
        for r in recs:
            category = classify(bool(r["success"]), r["grasp"])
            counts[category] += 1
            first = r["grasp"]["first_close"]
            if not r["success"] and first is not None:
                misses.append(first["target_xy_m"])
            if category == "missed" and "offset_xy_m" in first:
                offsets.append(first["offset_xy_m"])
            approach = r["grasp"].get("approach")
            if category == "no_close" and approach and approach["min_xy_m"] is not None:
                hover.append(approach["min_xy_m"])
            release = r["grasp"].get("first_release")
            if category == "lifted" and release:
                released.append(release["site_xy_m"])
                if "offset_xy_m" in release:
                    release_offsets.append(release["offset_xy_m"])
            carry = r["grasp"].get("carry")
            if category == "held" and carry:
                carried.append(carry["min_site_xy_m"])
        rows.append({"method": m, "suite": s, "episodes": len(recs), "d_max": sorted({int(r["d_max"]) for r in recs}),
                     "counts": counts,
                     "failed_first_close_median_cm": 100.0 * float(np.median(misses)) if misses else None,
                     "no_close_near": sum(x <= NEAR_M for x in hover) if kept else None,
                     "no_close_nearest_median_cm": 100.0 * float(np.median(hover)) if hover else None,
                     "lifted_release_site_median_cm": 100.0 * float(np.median(released)) if released else None,
                     "missed_offset_median_cm": _median_cm(offsets),
                     "release_offset_median_cm": _median_cm(release_offsets),
                     "held_carry_site_median_cm": 100.0 * float(np.median(carried)) if carried else None})
    order_m = _order({r["method"] for r in rows}, METHOD_ORDER)
    order_s = _order({r["suite"] for r in rows}, SUITE_ORDER)
    return sorted(rows, key=lambda r: (order_m.index(r["method"]), order_s.index(r["suite"])))


def _median_cm(offsets: list[list[float]]) -> list[float] | None:
    """Per-axis median of (x, y) offsets in metres, in cm; None for none."""
    return [round(100.0 * float(v), 2) for v in np.median(offsets, axis=0)] if offsets else None


def grasp_markdown(summary: dict[str, Any]) -> str:
    """The first-grasp breakdown (summarise_grasps) as a markdown table; '' when no record has one."""
    from evaluation.grasp import CATEGORIES, CATEGORY_LABELS, NEAR_M

    rows = summary.get("grasp") or []
    if not rows:
        return ""
    head = ("| Method | suite | episodes | " + " | ".join(CATEGORY_LABELS[c] for c in CATEGORIES)
            + " | failed: first close from target, median "
            + f"| never closed: came within {NEAR_M * 100:.1f} cm (nearest, median) "
            + "| lifted, opened: target from the place site at the first release, median "
            + "| lifted, never opened: nearest the held target came to the place site, median |")
    lines = [head, "|" + "---|" * (len(CATEGORIES) + 7)]

    def cm(v: float | None) -> str:
        return "–" if v is None else f"{v:.1f} cm"

    def bias(r: dict[str, Any]) -> str:
        off = r.get("missed_offset_median_cm")
        return "" if off is None else f" (misses: target − hand x {off[0]:+.1f}, y {off[1]:+.1f})"

    def release_bias(r: dict[str, Any]) -> str:
        off = r.get("release_offset_median_cm")
        return "" if off is None else f" (site − target x {off[0]:+.1f}, y {off[1]:+.1f})"

    for r in rows:
        near = r.get("no_close_near")
        hover = "–" if near is None else f"{near} ({cm(r['no_close_nearest_median_cm'])})"
        lines.append(f"| {LABELS.get(r['method'], r['method'])} | {r['suite']} | {r['episodes']} | "
                     + " | ".join(str(r["counts"][c]) for c in CATEGORIES)
                     + f" | {cm(r['failed_first_close_median_cm'])}{bias(r)} | {hover} "
                     + f"| {cm(r.get('lifted_release_site_median_cm'))}{release_bias(r)} "
                     + f"| {cm(r.get('held_carry_site_median_cm'))} |")
    lines.append("")
    lines.append("Episodes per category, pooled over d_max " + ", ".join(
        sorted({str(d) for r in rows for d in r["d_max"]}, key=int)) + "; pick tasks only (a push closes the "
        "gripper in the air on purpose), from the simulator's ground truth at the first close command "
        "(evaluation/grasp.py). In brackets after the failed-close median, the misses' per-axis median of the "
        "target's offset from the hand in cm (world x points away from the robot's base, y to its left), for "
        "records that keep it. The never-closed column "
        "counts the episodes whose end effector came that near the target in xy ('–' for records made before "
        "the approach was kept); the release column, how far from the place site's centre the target was "
        "when the gripper first opened after lifting it, in the episodes that then did not finish ('–': none, "
        "or records made before the release was kept), with the per-axis median of the site's offset from the "
        "target then in brackets; the last column, in the episodes that lifted the target and never opened, how "
        "near the held target came to the place site's centre in xy ('–': none, or records made before the carry "
        "was kept).")
    return "\n".join(lines)


def write_csv(summary: dict[str, Any], path: Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["method", "suite", "d_max", "episodes", "seeds", "success_pct", "success_std_pct", "per_seed_pct",
                    "mean_steps"])
        for c in summary["cells"]:
            w.writerow([c["method"], c["suite"], c["d_max"], c["episodes"], c["seeds"], f"{c['success_pct']:.1f}",
                        "" if c["success_std_pct"] is None else f"{c['success_std_pct']:.2f}",
                        " ".join(f"{x:.1f}" for x in c["per_seed_pct"]), f"{c['mean_steps']:.1f}"])


def _cell(summary: dict[str, Any], m: str, s: str, d: int) -> dict[str, Any] | None:
    return next((c for c in summary["cells"] if (c["method"], c["suite"], c["d_max"]) == (m, s, d)), None)


def _fmt(c: dict[str, Any] | None) -> str:
    if c is None:
        return "not run"
    txt = f"{c['success_pct']:.1f}"
    if c["success_std_pct"] is not None:
        txt += f" ± {c['success_std_pct']:.1f}"
    return txt


def table1_markdown(summary: dict[str, Any], d_values: Sequence[int] = TABLE1_D_MAX,
                    methods: Sequence[str] | None = None) -> str:
    """The paper's Table 1 layout: rows = methods, columns = d_max × suite, success %."""
    methods = [m for m in (methods or summary["methods"]) if not m.startswith("ablate_")]
    suites = _order({c["suite"] for c in summary["cells"] if c["method"] in methods}, SUITE_ORDER)
    ds = [d for d in d_values if any(c["d_max"] == d for c in summary["cells"])]
    short = {"spatial": "Spat.", "object": "Obj.", "goal": "Goal", "long": "Long", "pilot": "Pilot"}
    head = "| Method | " + " | ".join(f"d_max={d} {short.get(s, s)}" for d in ds for s in suites) + " |"
    lines = [head, "|" + "---|" * (1 + len(ds) * len(suites))]
    for m in methods:
        lines.append(f"| {LABELS.get(m, m)} | " + " | ".join(_fmt(_cell(summary, m, s, d)) for d in ds for s in suites)
                     + " |")
    n = sorted({c["episodes"] // max(1, c["seeds"]) for c in summary["cells"] if c["method"] in methods})
    hosts = hosts_line(summary)
    lines.append("")
    lines.append(f"Success % per suite; episodes per cell per seed: {', '.join(map(str, n))}; "
                 "CloudEdge cells with several evaluation seeds show mean ± std across seeds."
                 + (" " + hosts if hosts else ""))
    return "\n".join(lines)


def curves_markdown(summary: dict[str, Any]) -> str:
    """Macro-average curve per method, with normalised AUC and retention (Figure 3/4 numbers)."""
    ds = sorted({d for c in summary["curves"].values() for d in c["d_max"]})
    lines = ["| Method | " + " | ".join(f"d={d}" for d in ds) + " | norm. AUC % | retention % |",
             "|" + "---|" * (len(ds) + 3)]
    for m in summary["methods"]:
        c = summary["curves"][m]
        vals = dict(zip(c["d_max"], c["success_pct"]))
        auc = f"{c['auc_norm_pct']:.1f}" if "auc_norm_pct" in c else "n/a"
        ret = f"{c['retention_pct']:.1f} (d={c['retention_at_d_max']})" if "retention_pct" in c else "n/a"
        lines.append(f"| {LABELS.get(m, m)} | " + " | ".join(f"{vals[d]:.1f}" if d in vals else "not run" for d in ds)
                     + f" | {auc} | {ret} |")
    suites = sorted({s for c in summary["curves"].values() for s in c["suites"]})
    lines += ["", f"Macro average over suites {', '.join(suites)}; normalised AUC = mean over the d_max range of "
              "success(d)/success(0) (trapezoid rule); retention = success(d_max largest)/success(0)."]
    return "\n".join(lines)


def has_ablations(summary: dict[str, Any]) -> bool:
    """Whether any ablate_* method ran (Table 2a's block, file and figure are written only then)."""
    return any(m.startswith("ablate_") for m in summary["methods"])


def ablation_rows(summary: dict[str, Any], d_max: int = 10) -> list[tuple[str, str | None, list[dict[str, Any]]]]:
    """Table 2a's rows at one d_max: (label, the method that filled the row or None, its cells)."""
    rows = []
    for names, label in ABLATIONS:
        for name in names:
            cs = [c for c in summary["cells"] if c["method"] == name and c["d_max"] == d_max]
            if cs:
                rows.append((label, name, cs))
                break
        else:
            rows.append((label, None, []))
    return rows


def ablation_markdown(summary: dict[str, Any], d_max: int = 10) -> str:
    """Table 2a: each ablation config at one d_max (mean over the suites it ran on; ± std across
    evaluation seeds when it has one suite and several seeds)."""
    lines = [f"| Variant | Success % (d_max={d_max}) | method | suites | episodes |", "|---|---|---|---|---|"]
    for label, name, cs in ablation_rows(summary, d_max):
        if name is None:
            lines.append(f"| {label} | not run | | | |")
            continue
        txt = _fmt(cs[0]) if len(cs) == 1 else f"{np.mean([c['success_pct'] for c in cs]):.1f}"
        lines.append(f"| {label} | {txt} | `{name}` | {', '.join(c['suite'] for c in cs)} | "
                     f"{sum(c['episodes'] for c in cs)} |")
    return "\n".join(lines)


def _plot_curves(summary: dict[str, Any], main: list[str], out_dir: Path, plt: Any) -> Path:
    """Figure 3: success vs d_max, the macro average and one panel per suite."""
    suites = _order({c["suite"] for c in summary["cells"] if c["method"] in main}, SUITE_ORDER)
    fig, axes = plt.subplots(1, 1 + len(suites), figsize=(4 * (1 + len(suites)), 3.4), sharey=True, squeeze=False)
    for m in main:
        c = summary["curves"][m]
        (macro,) = axes[0, 0].plot(c["d_max"], c["success_pct"], marker="o", label=LABELS.get(m, m))
        colour = macro.get_color()  # the same colour for the method in every panel
        for ax, s in zip(axes[0, 1:], suites):
            cs = sorted((x for x in summary["cells"] if x["method"] == m and x["suite"] == s), key=lambda x: x["d_max"])
            if not cs:
                continue
            y = np.array([x["success_pct"] for x in cs])
            ax.plot([x["d_max"] for x in cs], y, marker="o", color=colour)
            sd = np.array([x["success_std_pct"] or 0.0 for x in cs])
            if sd.any():  # ± std across evaluation seeds
                ax.fill_between([x["d_max"] for x in cs], y - sd, y + sd, color=colour, alpha=0.2)
    axes[0, 0].set_title("macro average (Fig. 3)")
    for ax, s in zip(axes[0, 1:], suites):
        ax.set_title(s)
    for ax in axes[0]:
        ax.set_xlabel("d_max (steps @ 20 Hz)")
        ax.axvspan(20, 40, color="0.9", zorder=0)  # beyond the training window W-1 = 20
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("success %")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    p = out_dir / "fig3_success_vs_dmax.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return p


def bar_top_pct(values: Sequence[float]) -> float:
    """Upper y limit of a percentage bar chart: 110, or room above the tallest bar when a value
    exceeds 100 (normalised AUC and retention do for a method that succeeds more often delayed)."""
    return max(110.0, 1.12 * max(values, default=0.0))


def plot_all(summary: dict[str, Any], out_dir: Path, ablation_d_max: int = 10) -> list[Path]:
    """fig3_success_vs_dmax.png (when some method has a curve: two or more d_max), fig4_auc_retention.png,
    table2a_ablation.png (when ablations ran)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    main = [m for m in summary["methods"] if not m.startswith("ablate_")]
    if any(len(summary["curves"][m]["d_max"]) > 1 for m in main):  # one point per method is no curve
        paths.append(_plot_curves(summary, main, out_dir, plt))

    have = [m for m in main if "auc_norm_pct" in summary["curves"][m]]
    if have:
        fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
        labels = [LABELS.get(m, m) for m in have]
        for ax, key, title in ((axes[0], "auc_norm_pct", "(a) normalised AUC %"),
                               (axes[1], "retention_pct", "(b) retention at largest d_max %")):
            vals = [summary["curves"][m][key] for m in have]
            ax.bar(range(len(have)), vals)
            ax.set_xticks(range(len(have)), labels, rotation=20, ha="right", fontsize=7)
            ax.set_title(title)
            ax.set_ylim(0, bar_top_pct(vals))
            ax.axhline(100.0, color="grey", lw=0.6, ls="--")  # a method that does better delayed goes above
            for i, v in enumerate(vals):
                ax.text(i, v + 2, f"{v:.1f}", ha="center", fontsize=7)
        fig.tight_layout()
        p = out_dir / "fig4_auc_retention.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)

    rows = [(label, float(np.mean([c["success_pct"] for c in cs])),
             (cs[0]["success_std_pct"] or 0.0) if len(cs) == 1 else 0.0)  # ± std across seeds, one suite
            for label, name, cs in ablation_rows(summary, ablation_d_max) if name is not None]
    if has_ablations(summary) and rows:
        fig, ax = plt.subplots(figsize=(6, 3))
        ax.barh([r[0] for r in rows], [r[1] for r in rows], xerr=[r[2] for r in rows], capsize=3)
        ax.set_xlabel(f"success % at d_max={ablation_d_max}")
        ax.set_xlim(0, 100)
        ax.invert_yaxis()
        fig.tight_layout()
        p = out_dir / "table2a_ablation.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    return paths


def write_report(records: list[dict[str, Any]], out_dir: Path, ablation_d_max: int = 10) -> dict[str, Any]:
    """Write summary.csv, summary.json, table1.md, curves.md, ablation.md and the PNGs to out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarise(records)
    write_csv(summary, out_dir / "summary.csv")
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    (out_dir / "table1.md").write_text(table1_markdown(summary) + "\n")
    (out_dir / "curves.md").write_text(curves_markdown(summary) + "\n")
    files = ["summary.csv", "summary.json", "table1.md", "curves.md"]
    if summary["grasp"]:
        (out_dir / "grasp.md").write_text(grasp_markdown(summary) + "\n")
        files.append("grasp.md")
    if has_ablations(summary):
        (out_dir / "ablation.md").write_text(ablation_markdown(summary, ablation_d_max) + "\n")
        files.append("ablation.md")
    files += [p.name for p in plot_all(summary, out_dir, ablation_d_max)]
    return {"summary": summary, "files": files}


def update_doc(doc: Path, blocks: dict[str, str]) -> None:
    """Replace the text between `<!-- BEGIN name -->` and `<!-- END name -->` markers in `doc`
    (so the tables in docs/results.md are regenerated, never hand-edited)."""
    text = doc.read_text()
    for name, body in blocks.items():
        begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
        i, j = text.find(begin), text.find(end)
        if i < 0 or j < i:
            logger.warning("%s: no %s ... %s markers; block %r not written", doc, begin, end, name)
            continue
        text = text[:i + len(begin)] + "\n" + body.rstrip() + "\n" + text[j:]
    doc.write_text(text)


def publish(doc: Path, blocks: dict[str, str], pngs: Sequence[Path], prefix: str) -> list[Path]:
    """Rewrite `blocks` in `doc` and copy `pngs` to <doc dir>/results/<prefix>_<name>.png."""
    import shutil

    update_doc(doc, blocks)
    out = []
    for p in pngs:
        dest = doc.parent / "results" / f"{prefix}_{Path(p).name}"
        dest.parent.mkdir(parents=True, exist_ok=True)
        if Path(p).resolve() != dest.resolve():
            shutil.copyfile(p, dest)
        out.append(dest)
    return out
