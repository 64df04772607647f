"""The methods a sweep compares: which checkpoint, and how it is queried under delay.

  mode "vision": the CloudEdge edge loop — every step the head fuses the (stale) cloud feature
                 h_{t−k} with z_t = v_ψ(o_t) of the current frame and executes the chunk's first action.
  mode "chunk":  a single-path model — at a query step it gets h_{t−k} and plays its action chunk;
                 `exec_horizon` actions are executed before the next query (8 = OFT's normal
                 open-loop chunk, 1 = re-planning every step).
`backbone_proprio`: "frame" feeds the backbone the proprio of the delayed frame (what a cloud
receiving o_{t−k} would see); "current" feeds the proprio at execution time (VLASH's
future-state-aware input; our state is known exactly at the edge, so "rolled forward" = current).
`ensemble_decay` M: temporal ensembling (ACT's, by age): the executed action is the weighted mean,
over every chunk still covering this step, of what it planned for this step, a chunk predicted
`age` steps ago weighing M**age; 0 = the newest chunk alone (no ensembling), 1 = a plain mean.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from evaluation.errors import EvalConfigError

MODES: tuple[str, ...] = ("vision", "chunk")
PROPRIO_SOURCES: tuple[str, ...] = ("frame", "current")
DEFAULT_ENSEMBLE_DECAY = 0.5  # the cloudedge_ensemble method's M unless --ensemble-decay says otherwise


@dataclass(frozen=True)
class MethodSpec:
    """One evaluated method."""

    name: str  # row label in tables and plots; part of the results key
    checkpoint: str  # checkpoint dir (policy/checkpoint.py format)
    mode: str  # "vision" (CloudEdge edge loop) or "chunk" (single-path chunk execution)
    exec_horizon: int = 1  # chunk mode: actions executed per query (1 ..= chunk length)
    backbone_proprio: str = "frame"  # "frame": proprio of o_{t-k}; "current": proprio at execution time
    seeds: tuple[int, ...] = (0,)  # evaluation seeds (env initial states and delay streams)
    label: str = ""  # display name (default: name)
    ensemble_decay: float = 0.0  # temporal ensembling weight per step of age, in [0, 1]; 0 = off

    def __post_init__(self) -> None:
        if not self.name or any(c in self.name for c in " ,="):
            raise EvalConfigError(f"method name {self.name!r} must be non-empty without spaces, ',' or '='")
        if self.mode not in MODES:
            raise EvalConfigError(f"method {self.name}: mode={self.mode!r} is invalid; valid: {list(MODES)}")
        if self.backbone_proprio not in PROPRIO_SOURCES:
            raise EvalConfigError(f"method {self.name}: backbone_proprio={self.backbone_proprio!r} is invalid; "
                                  f"valid: {list(PROPRIO_SOURCES)}")
        if self.exec_horizon < 1:
            raise EvalConfigError(f"method {self.name}: exec_horizon={self.exec_horizon} must be >= 1")
        if self.mode == "vision" and self.exec_horizon != 1:
            raise EvalConfigError(f"method {self.name}: mode 'vision' executes one action per step (exec_horizon=1)")
        if isinstance(self.ensemble_decay, bool) or not 0.0 <= self.ensemble_decay <= 1.0:
            raise EvalConfigError(f"method {self.name}: ensemble_decay={self.ensemble_decay!r} must lie in [0, 1] "
                                  f"(0 = the newest chunk alone)")
        if not self.seeds or any(s < 0 for s in self.seeds):
            raise EvalConfigError(f"method {self.name}: seeds={self.seeds!r} must be a non-empty tuple of ints >= 0")

    @property
    def display(self) -> str:
        return self.label or self.name

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["seeds"] = list(self.seeds)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MethodSpec":
        d = dict(d)
        d["seeds"] = tuple(d.get("seeds", (0,)))
        return cls(**d)


ABLATION_LABELS: dict[str, str] = {  # the ablation methods' display names
    "ablate_no_vision": "No vision encoder",
    "ablate_both": "Lite0 edge encoder (default)",
    "ablate_large_encoder": "Lite2 edge encoder",
    "ablate_fresh_only": "L_fresh only",
    "ablate_stale_only": "L_stale only",
}

# Table 2a's rows: (methods, row label), the first method that ran fills the row. The default-encoder
# row and the both-losses row are one model, as in the paper: `ablate_both` is the `cloudedge` recipe,
# so a sweep runs `cloudedge` once for both (older stores ran `ablate_both` as well).
ABLATIONS: tuple[tuple[tuple[str, ...], str], ...] = (
    *((names, ABLATION_LABELS[names[0]]) for names in (("ablate_no_vision",), ("ablate_both", "cloudedge"),
                                                        ("ablate_large_encoder",), ("ablate_fresh_only",),
                                                        ("ablate_stale_only",))),
    (("cloudedge", "ablate_both"), "L_fresh + L_stale (CloudEdge)"),
)


def _builtin(ckpt_root: str, overrides: dict[str, str], ce_seeds: tuple[int, ...],
             ensemble_decay: float = DEFAULT_ENSEMBLE_DECAY) -> dict[str, MethodSpec]:
    def ck(name: str, default: str) -> str:
        return overrides.get(name, f"{ckpt_root}/{default}")

    specs = [
        MethodSpec("cloudedge", ck("cloudedge", "cloudedge"), "vision", seeds=ce_seeds, label="CloudEdge"),
        MethodSpec("cloudedge_ensemble", ck("cloudedge_ensemble", "cloudedge"), "vision", seeds=ce_seeds,
                   ensemble_decay=ensemble_decay, label=f"CloudEdge + temporal ensemble ({ensemble_decay:g})"),
        MethodSpec("single_path", ck("single_path", "single_path"), "chunk", exec_horizon=8,
                   label="Single-path (chunk 8)"),
        MethodSpec("single_path_replan", ck("single_path_replan", "single_path"), "chunk", exec_horizon=1,
                   label="Single-path (re-plan)"),
        MethodSpec("vlash", ck("vlash", "vlash"), "chunk", exec_horizon=1,
                   backbone_proprio="current", label="VLASH-like"),
    ]
    for name, label in ABLATION_LABELS.items():  # evaluated at CloudEdge's seeds, as Table 2a compares them
        specs.append(MethodSpec(name, ck(name, name), "vision", seeds=ce_seeds, label=label))
    return {s.name: s for s in specs}


def resolve_methods(names: list[str], ckpt_root: str = "checkpoints", overrides: dict[str, str] | None = None,
                    cloudedge_seeds: tuple[int, ...] = (0, 1, 2),
                    ensemble_decay: float = DEFAULT_ENSEMBLE_DECAY) -> list[MethodSpec]:
    """Built-in method specs by name (checkpoint paths overridable per name; `ensemble_decay` is
    cloudedge_ensemble's)."""
    table = _builtin(ckpt_root, overrides or {}, cloudedge_seeds, ensemble_decay)
    out = []
    for n in names:
        if n not in table:
            raise EvalConfigError(f"method {n!r} unknown; valid: {sorted(table)}")
        out.append(table[n])
    return out


def builtin_method_names() -> list[str]:
    return sorted(_builtin("checkpoints", {}, (0,)))
