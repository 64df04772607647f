"""CLI: `cloudedge train` and `cloudedge policy offline-eval`.  Cheap to import: torch and the
policy modules load inside the handlers."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from policy.config import (CAMERAS, EDGE_FEATURES, FEATURE_AGE_SCOPES, GRIPPER_OUTPUTS,
                           SHIPPED_GROUNDING_SUITES)
from sim.errors import SimError

GROUNDING_SUITE_CHOICES = ("spatial", "object", "goal", "long", "pilot")  # sim.tasks.SUITES (tested)

if TYPE_CHECKING:
    from policy.grounding import GroundingData

logger = logging.getLogger(__name__)

PRESET_NAMES = ("single_path", "cloudedge", "ablate_no_vision", "ablate_large_encoder",
                "ablate_fresh_only", "ablate_stale_only", "ablate_both", "cloudedge_edge_proprio",
                "single_path_spatial", "cloudedge_spatial", "cloudedge_tail", "single_path_ground",
                "cloudedge_tail_ground", "cloudedge_tail_ground_age", "cloudedge_tail_ground_age_gripper")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train", help="train a policy (stage 1 single-path or stage 2 CloudEdge dual-path)",
        description="Train a named policy config on demonstrations (see docs/training.md). Frozen-module "
                    "outputs are cached under $CLOUDEDGE_CACHE (default data/cache/policy).")
    p.add_argument("--config", required=True, nargs="+", choices=PRESET_NAMES, metavar="NAME",
                   help=f"named training config(s), trained in order; valid: {', '.join(PRESET_NAMES)}")
    _add_demo_args(p)
    p.add_argument("--out", default=None,
                   help="output checkpoint dir for one config; with several, their parent "
                        "(each in <out>/<config>; default runs/train/<config>)")
    p.add_argument("--init", default=None, help="stage 2: stage-1 checkpoint dir (default: the config's)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the train state in --out (saved every ckpt_every steps, and at the end of "
                        "the step under way on Ctrl-C/SIGTERM)")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the config's, 0)")
    p.add_argument("--steps", type=int, nargs="+", default=None,
                   help="override optimiser steps: one value, or one per --config")
    p.add_argument("--eval", action="store_true",
                   help="after training, run the offline stale-vs-fresh eval on the trained checkpoints "
                        "(written to <out>/offline_eval.json)")
    p.add_argument("--batch-size", type=int, default=None, help="override the config's batch size")
    p.add_argument("--holdout-every", type=int, default=None,
                   help="override the held-out split: per task every N-th episode by seed (default 10)")
    p.add_argument("--window", type=int, default=None, metavar="W",
                   help="stage 2: the paired-frame window W; the stale frame is o_{t-d} with d ~ U{1..W-1} "
                        "(default: the config's: 21 as in the paper, 41 for the shipped cloudedge_tail_ground; a delay "
                        "past W-1 steps is extrapolation)")
    p.add_argument("--lambda-max", type=float, default=None, metavar="LAMBDA",
                   help="stage 2: override λ_max of L = (1-λ) L_fresh + λ L_stale, in [0, 1] (preset: 0.5)")
    p.add_argument("--waypoint-weight", type=float, default=None, metavar="W",
                   help="stage 2: add W × the L1 of an auxiliary waypoint output read from z_t (the offset of the "
                        "expert's next gripper-switch EE position from the current one; training only, "
                        "docs/training.md). 0 / absent: off, as in the paper")
    p.add_argument("--grounding-weight", type=float, default=None, metavar="W",
                   help="add W × the L1 of an auxiliary output read from h: the world xy of the instruction's goal "
                        "object and place site, on rendered reset scenes where every instruction of a scene's "
                        "suite names its own object (training only; the *_ground presets: 0.5; docs/training.md, "
                        "'Grounding scenes'). 0: off, as in the paper")
    p.add_argument("--grounding-scenes", type=int, default=None, metavar="N",
                   help="reset layouts rendered per scene group for the grounding auxiliary (default 1500; "
                        "cached under <cache-dir>/grounding)")
    p.add_argument("--grounding-suites", default=None, metavar="SUITES",
                   help=f"comma-separated suites whose tasks label the grounding scenes (each with its first goal's "
                        f"object and site), from "
                        f"{','.join(GROUNDING_SUITE_CHOICES)} (default: the config's; the *_ground presets: "
                        f"{','.join(SHIPPED_GROUNDING_SUITES)})")
    p.add_argument("--ema-decay", type=float, default=None, metavar="D",
                   help="keep an exponential moving average of the trainable weights, decay D per step (e.g. "
                        "0.995: about the last 200 steps); the checkpoint in --out holds the average and "
                        "<out>/raw the last step's weights. 0 / absent: off (docs/training.md)")
    p.add_argument("--ema-extra", default=None, metavar="D[,D...]",
                   help="further decays averaged in the same run, each written as a checkpoint of its own to "
                        "<out>/ema_<D> (needs --ema-decay): compares decays without training again")
    p.add_argument("--edge-keypoints", type=int, default=None, metavar="K",
                   help="stage 2: give the vision head a trainable keypoint pathway (a small conv net with a "
                        "spatial soft-argmax) on the raw current wrist image, K keypoints, trained end to end; "
                        "0 / absent: off (docs/training.md)")
    p.add_argument("--edge-tail-blocks", type=int, default=None, metavar="N",
                   help="stage 2: run a copy of the edge encoder's stride-32 stages on the frozen stride-16 maps "
                        "and fine-tune its last N blocks with the head (needs --edge-feature map16; the "
                        "cloudedge_tail preset: 1); 0: off (docs/training.md)")
    p.add_argument("--feature-age-max-steps", type=int, default=None, metavar="N",
                   help="stage 2: the vision head also reads the cloud feature's age in control steps, clamped "
                        "to N (at most W - 1; the cloudedge_tail_ground_age preset: 40); 0: off, as in the paper "
                        "(docs/training.md)")
    p.add_argument("--feature-age-scope", default=None, choices=FEATURE_AGE_SCOPES,
                   help="stage 2, with the age input: what it reaches, the whole head (head, the default) or only "
                        "an offset of the gripper entry, so positions cannot depend on it (gripper; the "
                        "cloudedge_tail_ground_age_gripper preset)")
    p.add_argument("--edge-tail-lr-scale", type=float, default=None, metavar="F",
                   help="learning rate of that tail as a fraction of the head's (default 0.1)")
    p.add_argument("--backbone-cameras", default=None, metavar="CAMS",
                   help="override the cameras the cloud backbone sees, comma-separated from "
                        f"{','.join(CAMERAS)} (stage 2 must match its stage-1 checkpoint)")
    p.add_argument("--edge-cameras", default=None, metavar="CAMS",
                   help=f"override the cameras the edge encoder v_psi sees each step, comma-separated from "
                        f"{','.join(CAMERAS)} (each costs one encoder pass per edge step)")
    p.add_argument("--edge-feature", default=None, choices=EDGE_FEATURES,
                   help="override what z_t keeps of each edge camera: the pooled 1280-d embedding, the "
                        "flattened stride-32 trunk map ('map', the cloudedge preset's; keeps where things are), or "
                        "the flattened stride-16 map of the stage before it ('map16': a 4x finer grid, 112 channels), or "
                        "both ('map16+32')")
    p.add_argument("--gripper-output", default=None, choices=GRIPPER_OUTPUTS,
                   help="override how the checkpoint's gripper command is executed at inference: as predicted "
                        "('continuous') or by its sign, +-1, as the scripted expert's ('binary'); training is "
                        "unchanged (`cloudedge policy gripper-output` changes it on a trained checkpoint)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: on this shared 2-core box 1 thread ran 2.5-3.5x "
                        "faster per step than 2 under load)")
    p.add_argument("--cache-dir", default=None, help="feature cache root (default $CLOUDEDGE_CACHE or data/cache/policy)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar: a log line with the step count, rate and ETA every 5 min instead")
    p.add_argument("--json", action="store_true", help="print the training summaries as JSON")
    p.set_defaults(handler=_train)

    pol = subparsers.add_parser("policy", help="policy diagnostics",
                                description="Policy diagnostics on demonstrations.")
    sub = pol.add_subparsers(dest="policy_command", metavar="<policy command>", required=True)
    ev = sub.add_parser(
        "offline-eval", help="stale-vs-fresh action L1 on held-out demo states",
        description="Feed the backbone o_{t-d} for fixed d while the edge head sees o_t; report demo action "
                    "L1 E_demo(d), action drift D_a, feature drift D_h and transfer gain kappa per checkpoint.")
    ev.add_argument("--checkpoints", nargs="+", default=["checkpoints/single_path", "checkpoints/cloudedge"],
                    help="checkpoint dirs to compare (default: the shipped two)")
    _add_demo_args(ev)
    ev.add_argument("--delays", default="0,1,3,5,8,10,15,20", help="comma-separated offsets d in steps (must include 0)")
    ev.add_argument("--max-states", type=int, default=2000, help="held-out states evaluated at most")
    ev.add_argument("--current-proprio", action="store_true",
                    help="keep the backbone's proprio current (the paper's probe) instead of proprio of t-d")
    ev.add_argument("--cache-dir", default=None, help="feature cache root")
    ev.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ev.add_argument("--json", action="store_true", help="machine-readable output")
    ev.set_defaults(handler=_offline_eval)

    gr = sub.add_parser(
        "gripper-output", help="show or set how a checkpoint's gripper command is executed",
        description="Print a checkpoint's gripper_output (how the gripper entry of its action chunks is "
                    "executed by the edge and the evaluator: 'continuous' as predicted, 'binary' by its sign, "
                    "+-1), or change it with --set.  Only config.json changes; the weights are untouched, so "
                    "sweeps resumed into results of the other setting refuse to mix them.")
    gr.add_argument("checkpoint", help="checkpoint dir")
    gr.add_argument("--set", dest="mode", default=None, choices=GRIPPER_OUTPUTS, help="the new setting")
    gr.add_argument("--json", action="store_true", help="machine-readable output")
    gr.set_defaults(handler=_gripper_output)

    ca = sub.add_parser(
        "cache", help="precompute the frozen-module feature cache for a demo set",
        description="Encode every not-yet-cached demo episode with the frozen EfficientNet-Lite trunk(s) "
                    "(per-episode files under $CLOUDEDGE_CACHE, default data/cache/policy). Training does this "
                    "itself; run it early while demos are still being collected.")
    _add_demo_args(ca)
    ca.add_argument("--encoders", default="lite0", help="comma-separated Lite variants to cache (lite0,lite1,lite2)")
    ca.add_argument("--cameras", default="agentview", help="comma-separated cameras to cache (agentview,wrist)")
    ca.add_argument("--map16", action="store_true",
                    help="also store the stride-16 map tokens of these cameras, which `--edge-feature map16` "
                         "and `map16+32` read (folder <variant>-s16_<camera>; 1.1 GB per camera for 76.5k "
                         "Lite0 frames)")
    ca.add_argument("--cache-dir", default=None, help="feature cache root")
    ca.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ca.set_defaults(handler=_cache)


DEFAULT_MAX_EPISODES_PER_TASK = 0  # all: the shipped checkpoints used every demo (40 per task)


def _add_demo_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--demos", nargs="+", default=["data/demos"], metavar="DIR",
                   help="demo dir(s): a suite dir or a parent of several; several dirs are concatenated, "
                        "e.g. clean demos and a chunk-labelled DART set (default data/demos)")
    p.add_argument("--max-episodes-per-task", type=int, default=DEFAULT_MAX_EPISODES_PER_TASK,
                   help=f"use the first N episodes (by file name) of each task from each --demos dir, "
                        f"0 = all (default {DEFAULT_MAX_EPISODES_PER_TASK})")


def load_demo_arrays(args: argparse.Namespace):  # -> sim.demos.DemoArrays
    from policy.errors import DemoDataError

    for path in args.demos:
        if not Path(path).exists():
            raise DemoDataError(f"--demos {path}: no such directory (write demos with `cloudedge demos`)")
    if args.max_episodes_per_task < 0:
        raise DemoDataError("--max-episodes-per-task must be >= 0")
    from sim.demos import load_demos

    demos = load_demos(args.demos, max_episodes_per_task=args.max_episodes_per_task or None)
    if len(demos.actions) == 0:
        raise DemoDataError(f"--demos {' '.join(args.demos)}: no episodes found")
    return demos


def load_grounding_data(variant: str, cameras: tuple[str, ...], suites: tuple[str, ...], scenes_per_group: int,
                        cache_root: Path | None = None, progress: bool = True) -> "GroundingData":
    """The grounding scenes of `suites` (`scenes_per_group` per scene group) as backbone trunk
    `variant` sees them through `cameras`: read from the cache, or rendered (sim.grounding_scenes),
    encoded and cached."""
    from tqdm import tqdm

    from policy.feature_cache import default_cache_root
    from policy.grounding import cache_path, encode_scenes, load_grounding, save_grounding
    from sim.grounding_scenes import GROUNDING_SEED_START, render_grounding_scenes, scene_groups

    path = cache_path(cache_root or default_cache_root(), variant, cameras, suites, scenes_per_group,
                      GROUNDING_SEED_START)
    if path.is_file():
        logger.info("grounding scenes from %s", path)
        return load_grounding(path)
    total = len(scene_groups(suites)) * scenes_per_group
    with tqdm(total=total, desc="render grounding scenes", unit="scene", disable=not progress,
              dynamic_ncols=True) as bar:
        scenes = render_grounding_scenes(suites, scenes_per_group, GROUNDING_SEED_START, cameras,
                                         progress=bar.update)
    data = encode_scenes(scenes, variant, cameras)
    save_grounding(path, data)
    logger.info("grounding scenes: %d scenes, %d pairs → %s", scenes.num_scenes, len(data.pair_scene), path)
    return data


def _train(args: argparse.Namespace) -> int:
    """Train one config, or several in sequence in one process (one demo load, one cache pass)."""
    import dataclasses

    import torch

    from policy.config import preset
    from policy.errors import PolicyError, TrainingInterrupted
    from policy.offline_eval import offline_eval
    from policy.training import Trainer, prepare_data

    torch.set_num_threads(args.threads)
    names = list(dict.fromkeys(args.config))
    overrides = {k: v for k, v in (("seed", args.seed), ("batch_size", args.batch_size),
                                   ("holdout_every", args.holdout_every), ("lambda_max", args.lambda_max),
                                   ("ema_decay", args.ema_decay), ("window", args.window))
                 if v is not None}
    if args.ema_extra is not None:
        try:
            overrides["ema_extra_decays"] = tuple(float(d) for d in args.ema_extra.split(",") if d.strip())
        except ValueError:
            print(f"--ema-extra {args.ema_extra!r}: expected comma-separated decays in (0, 1), e.g. 0.99,0.999",
                  file=sys.stderr)
            return 2
    steps = args.steps or []
    if len(steps) not in (0, 1, len(names)):
        print(f"--steps: give one value or one per --config ({len(names)}), got {len(steps)}", file=sys.stderr)
        return 2
    if args.resume and len(names) > 1:
        print("--resume: resume one config at a time", file=sys.stderr)
        return 2
    model_overrides = {k: tuple(c.strip() for c in v.split(",") if c.strip())
                       for k, v in (("backbone_cameras", args.backbone_cameras),
                                    ("edge_cameras", args.edge_cameras)) if v is not None}
    if args.edge_feature is not None:
        model_overrides["edge_feature"] = args.edge_feature
    if args.edge_keypoints is not None:
        model_overrides["edge_keypoints"] = args.edge_keypoints
    if args.gripper_output is not None:
        model_overrides["gripper_output"] = args.gripper_output
    if args.edge_tail_blocks is not None:
        model_overrides["edge_tail_blocks"] = args.edge_tail_blocks
    if args.feature_age_max_steps is not None:
        model_overrides["feature_age_max_steps"] = args.feature_age_max_steps
    if args.feature_age_scope is not None:
        model_overrides["feature_age_scope"] = args.feature_age_scope
    if args.edge_tail_lr_scale is not None:
        overrides["edge_tail_lr_scale"] = args.edge_tail_lr_scale
    if args.waypoint_weight is not None:
        overrides["waypoint_weight"] = args.waypoint_weight
        model_overrides["waypoint_aux"] = args.waypoint_weight > 0
    if args.grounding_weight is not None:
        overrides["grounding_weight"] = args.grounding_weight
        model_overrides["grounding_aux"] = args.grounding_weight > 0
    if args.grounding_scenes is not None:
        overrides["grounding_scenes"] = args.grounding_scenes
    if args.grounding_suites is not None:
        suites = tuple(x.strip() for x in args.grounding_suites.split(",") if x.strip())
        bad = [x for x in suites if x not in GROUNDING_SUITE_CHOICES]
        if bad or not suites:
            print(f"--grounding-suites {args.grounding_suites!r}: unknown {bad}; valid: "
                  f"{', '.join(GROUNDING_SUITE_CHOICES)}", file=sys.stderr)
            return 2
        overrides["grounding_suites"] = suites
    cfgs = []
    try:
        for i, name in enumerate(names):
            o = dict(overrides)
            if steps:
                o["steps"] = steps[i] if len(steps) > 1 else steps[0]
            base = preset(name)
            if model_overrides:
                o["model"] = dataclasses.replace(base.model, **model_overrides)
            cfgs.append(dataclasses.replace(base, **o))
    except PolicyError as exc:
        print(f"cloudedge train: {exc}", file=sys.stderr)
        return 2
    if len({c.holdout_every for c in cfgs}) != 1:
        print("--config: the configs use different holdout_every", file=sys.stderr)
        return 2
    many = len(cfgs) > 1
    root = Path(args.out or "runs/train")
    outs = {c.name: (root / c.name if many or not args.out else root) for c in cfgs}
    summaries = {}
    try:
        demos = load_demo_arrays(args)
        data = prepare_data(demos, [c.model for c in cfgs], cfgs[0].holdout_every,
                            Path(args.cache_dir) if args.cache_dir else None, progress=not args.no_progress,
                            release_images=True)
        del demos  # data holds the labels only: the decoded images (most of the memory) are freed
        for cfg in cfgs:
            init = None
            if cfg.stage == "dualpath":
                # stage 2 starts from the stage-1 model trained in this same invocation, if any
                stage1 = Path(cfg.init_from).name if cfg.init_from else ""
                init = Path(args.init or (outs[stage1] if stage1 in outs else cfg.init_from))
            grounding = (load_grounding_data(cfg.model.image_trunk, tuple(cfg.model.backbone_cameras),
                                             tuple(cfg.grounding_suites), cfg.grounding_scenes,
                                             Path(args.cache_dir) if args.cache_dir else None,
                                             progress=not args.no_progress)
                         if cfg.grounding_weight > 0 else None)
            trainer = Trainer(cfg, data, outs[cfg.name], init_from=init,
                              demos_path=f"{' '.join(args.demos)} (max {args.max_episodes_per_task or 'all'} "
                                                         f"episodes/task)", grounding=grounding)
            if args.resume:
                trainer.load_state()
            summaries[cfg.name] = summary = trainer.run(progress=not args.no_progress)
            s = summary["summary"]
            print(f"{cfg.name}: {s['steps']} steps in {s['train_time_s']} s, final loss "
                  f"{s['final_loss_last100']:.4f} → {outs[cfg.name]}", file=sys.stderr)
        if args.eval:
            result = offline_eval([outs[c.name] for c in cfgs], data)
            (root / "offline_eval.json").write_text(json.dumps(result, indent=1))
            summaries["offline_eval"] = result
    except (PolicyError, SimError) as exc:  # SimError: a demo file that does not parse
        print(f"cloudedge train: {exc}", file=sys.stderr)
        return 2
    except TrainingInterrupted as stop:
        import signal

        again = f"cloudedge train --config {cfg.name} --out {stop.out_dir}" + (f" --init {init}" if init else "")
        print(f"cloudedge train: {cfg.name} stopped by {signal.Signals(stop.signum).name} at step {stop.step} of "
              f"{stop.steps}, its state saved; resume with `{again} --resume` and the same other flags",
              file=sys.stderr)
        later = [c.name for c in cfgs[cfgs.index(cfg) + 1:]]
        if later:
            print(f"cloudedge train: not started: {', '.join(later)}", file=sys.stderr)
        return 128 + stop.signum
    if args.json:
        print(json.dumps(summaries, indent=1))
    return 0


def _offline_eval(args: argparse.Namespace) -> int:
    import torch

    from policy.checkpoint import load_checkpoint, read_config
    from policy.errors import PolicyError
    from policy.offline_eval import offline_eval
    from policy.training import prepare_data

    torch.set_num_threads(args.threads)
    try:
        delays = [int(x) for x in args.delays.split(",")]
    except ValueError:
        print(f"--delays {args.delays!r}: expected comma-separated integers, e.g. 0,5,10,20", file=sys.stderr)
        return 2
    if 0 not in delays or min(delays) < 0:
        print("--delays must include 0 and be >= 0", file=sys.stderr)
        return 2
    try:
        holdouts = {read_config(Path(c))["train"]["holdout_every"] for c in args.checkpoints}
        if len(holdouts) != 1:
            print(f"--checkpoints were trained with different holdout_every {sorted(holdouts)}", file=sys.stderr)
            return 2
        cfgs = [load_checkpoint(Path(c))[0].cfg for c in args.checkpoints]
        demos = load_demo_arrays(args)
        data = prepare_data(demos, cfgs, holdouts.pop(), Path(args.cache_dir) if args.cache_dir else None)
        result = offline_eval([Path(c) for c in args.checkpoints], data, delays, args.max_states,
                              current_proprio=args.current_proprio)
    except (PolicyError, SimError, ValueError) as exc:
        print(f"cloudedge policy offline-eval: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"{result['states']} held-out states from {result['heldout_episodes']} episodes "
          f"(backbone proprio: {'current' if result['current_proprio'] else 'of t-d'})")
    print("model".ljust(24) + "".join(f"d={d}".rjust(8) for d in delays) + "   E(dmax)/E(0)"
          + "   E(0) on closing states   gripper E(0)")
    for m in result["models"]:
        row = "".join(f"{m['per_delay'][str(d)]['e_demo']:8.4f}" for d in delays)
        zero = m["per_delay"]["0"]
        close = ("–" if zero["e_demo_closing"] is None else
                 f"{zero['e_demo_closing']:.4f} (n={m['closing_states']})")
        print(f"{str(m['name'])[:23]:<24}{row}   {m['ratio_stale_max_over_fresh']:13.2f}   {close:>22}   "
              f"{zero['e_demo_per_dim'][-1]:12.4f}")
    return 0


def _gripper_output(args: argparse.Namespace) -> int:
    from policy.checkpoint import read_model_config, set_gripper_output
    from policy.errors import PolicyError

    try:
        if args.mode is None:
            before = after = read_model_config(Path(args.checkpoint)).gripper_output
        else:
            before, after = set_gripper_output(Path(args.checkpoint), args.mode), args.mode
    except (PolicyError, OSError, ValueError) as exc:
        print(f"cloudedge policy gripper-output: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"checkpoint": args.checkpoint, "gripper_output": after, "previous": before}))
    elif before == after:
        print(f"{args.checkpoint}: gripper_output {after}")
    else:
        print(f"{args.checkpoint}: gripper_output {before} -> {after}")
    return 0


def _cache(args: argparse.Namespace) -> int:
    import torch

    from policy.config import ENCODERS
    from policy.errors import PolicyError
    from policy.feature_cache import build_cache

    torch.set_num_threads(args.threads)
    variants = [v for v in args.encoders.split(",") if v]
    bad = [v for v in variants if v not in ENCODERS]
    if bad or not variants:
        print(f"--encoders {args.encoders!r}: valid variants are {list(ENCODERS)}", file=sys.stderr)
        return 2
    try:
        demos = load_demo_arrays(args)
        cameras = [c for c in args.cameras.split(",") if c]
        if not cameras or any(c not in ("agentview", "wrist") for c in cameras):
            print(f"--cameras {args.cameras!r}: valid cameras are agentview, wrist", file=sys.stderr)
            return 2
        cache = build_cache(demos, variants, variants, cameras=cameras,
                            root=Path(args.cache_dir) if args.cache_dir else None,
                            map16_variants=variants if args.map16 else (),
                            map16_cameras=cameras if args.map16 else ())
    except (PolicyError, SimError) as exc:
        print(f"cloudedge policy cache: {exc}", file=sys.stderr)
        return 2
    print(f"cached {len(demos.actions)} frames of {len(demos.instruction)} episodes for {variants}"
          f"{' (with the stride-16 maps)' if args.map16 else ''} in {cache.path}")
    return 0
