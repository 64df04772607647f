"""Benchmark the policy's two inference steps on CPU.

  edge step    : v_ψ (EfficientNet-Lite on the edge camera(s)) + g_φ(h, z_t), batch 1
  backbone step: frozen trunk on both cameras + MiniLM (cached per instruction) + transformer, batch 1

Usage: .venv/bin/python bench/bench_policy.py [--checkpoint checkpoints/cloudedge] [--threads 1] [--iters 300] [--json]
Without a trained checkpoint (--untrained) it times a freshly initialised model of the same config.
--vs-unfolded also times the edge step with the encoder's BatchNorms left unfolded (the module as
shipped by its weights), interleaved iteration by iteration with the folded one, and reports the ratio.
--vs-checkpoint DIR times DIR's edge step interleaved with --checkpoint's (e.g. another edge
feature: "map16" stops both trunk passes at stride 16) and reports DIR's p50 over --checkpoint's.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _stats(ns: list[int]) -> dict[str, float]:
    ms = np.array(ns) / 1e6
    return {"p50_ms": round(float(np.percentile(ms, 50)), 3), "p95_ms": round(float(np.percentile(ms, 95)), 3),
            "p99_ms": round(float(np.percentile(ms, 99)), 3), "max_ms": round(float(ms.max()), 3), "n": len(ms)}


def _time(fn, iters: int, warmup: int = 20) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    ns = []
    for _ in range(iters):
        t0 = time.perf_counter_ns()
        fn()
        ns.append(time.perf_counter_ns() - t0)
    return _stats(ns)


def _time_interleaved(fns: list, iters: int, warmup: int = 20) -> list[dict[str, float]]:
    """Time several callables alternately (A B A B …) so machine noise hits them alike."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    ns: list[list[int]] = [[] for _ in fns]
    for _ in range(iters):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter_ns()
            fn()
            ns[i].append(time.perf_counter_ns() - t0)
    return [_stats(n) for n in ns]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default="checkpoints/cloudedge", help="checkpoint dir (vision or single head)")
    ap.add_argument("--untrained", default=None, choices=["cloudedge", "single_path"],
                    help="time a freshly initialised model of this preset instead of a checkpoint")
    ap.add_argument("--edge-cameras", default=None,
                    help="with --untrained: comma-separated edge cameras (e.g. agentview,wrist)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for the edge step (default 1)")
    ap.add_argument("--backbone-threads", type=int, default=2, help="torch threads for the backbone step")
    ap.add_argument("--iters", type=int, default=300, help="timed iterations per measurement")
    ap.add_argument("--vs-unfolded", action="store_true",
                    help="also time the edge step with an unfolded-BatchNorm encoder, interleaved, "
                         "and report the ratio")
    ap.add_argument("--vs-checkpoint", default=None, metavar="DIR",
                    help="also time DIR's edge step, interleaved with --checkpoint's, and report the ratio")
    ap.add_argument("--json", action="store_true", help="machine-readable output")
    args = ap.parse_args(argv)
    if args.vs_checkpoint and (args.vs_unfolded or args.untrained):
        ap.error("--vs-checkpoint times two checkpoints: not with --vs-unfolded or --untrained")

    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from common.machine import machine_info
    from policy.config import preset
    from policy.inference import EdgePolicy, TokenCloudBackbone, load_cloud_backbone, load_edge_policy
    from policy.model import PolicyModel

    if args.untrained:
        import dataclasses

        mcfg = preset(args.untrained).model
        if args.edge_cameras:
            mcfg = dataclasses.replace(mcfg, edge_cameras=tuple(args.edge_cameras.split(",")))
        model = PolicyModel(mcfg)
        edge, backbone = EdgePolicy(model), TokenCloudBackbone(model, "untrained")
        source = f"untrained:{args.untrained}" + (f"[{args.edge_cameras}]" if args.edge_cameras else "")
    else:
        edge, backbone = load_edge_policy(args.checkpoint), load_cloud_backbone(args.checkpoint)
        source = args.checkpoint
    rng = np.random.default_rng(0)
    av = rng.integers(0, 255, (128, 128, 3), dtype=np.uint8)
    wr = rng.integers(0, 255, (128, 128, 3), dtype=np.uint8)
    proprio = rng.standard_normal(8).astype(np.float32)
    instr = ["put the red cube in the bowl"]

    torch.set_num_threads(args.backbone_threads)
    h = backbone.encode({"agentview": av[None], "wrist": wr[None]}, instr, proprio[None])
    backbone_stats = _time(lambda: backbone.encode({"agentview": av[None], "wrist": wr[None]}, instr, proprio[None]),
                           max(50, args.iters // 3))
    torch.set_num_threads(args.threads)
    h16 = h[0].astype(np.float16)  # as it arrives over the wire
    unfolded_stats = other_stats = None
    if args.vs_checkpoint:
        other = load_edge_policy(args.vs_checkpoint)
        if other.cfg.d_model != edge.cfg.d_model or other.cfg.n_action_tokens != edge.cfg.n_action_tokens:
            ap.error(f"--vs-checkpoint {args.vs_checkpoint}: its features are not --checkpoint's shape")
        edge_stats, other_stats = _time_interleaved(
            [lambda: edge.act(h16, av, wr, proprio), lambda: other.act(h16, av, wr, proprio)], args.iters)
    elif args.vs_unfolded and edge.encoder is not None:
        import copy

        from policy.efficientnet_lite import load_efficientnet_lite

        unfolded = copy.copy(edge)
        unfolded.encoder = load_efficientnet_lite(edge.cfg.edge_encoder, fold_batchnorm=False)
        edge_stats, unfolded_stats = _time_interleaved(
            [lambda: edge.act(h16, av, wr, proprio), lambda: unfolded.act(h16, av, wr, proprio)], args.iters)
    else:
        edge_stats = _time(lambda: edge.act(h16, av, wr, proprio), args.iters)
    head_stats = None
    if edge.encoder is not None:
        from policy.heads import edge_feature_dim, edge_keypoint_dim

        z_enc = torch.zeros(1, edge_feature_dim(edge.cfg))
        z_kp = torch.zeros(1, edge_keypoint_dim(edge.cfg))  # keypoints: made by edge_z
        tail = edge.model.head.edge_tail  # the head's encoder tail (model.edge_tail_blocks) is head work
        ht = torch.from_numpy(h[:1])
        age = torch.zeros(1, dtype=torch.long)  # read by a head with model.feature_age_max_steps only

        def head_only() -> None:
            with torch.inference_mode():
                edge.model.act(ht, torch.cat([z_enc if tail is None else tail(z_enc), z_kp], dim=1), None, age)

        head_stats = _time(head_only, args.iters)
    result = {"machine": machine_info(), "source": source, "head": edge.cfg.head, "edge_encoder": edge.cfg.edge_encoder,
              "edge_cameras": list(edge.cfg.edge_cameras), "edge_feature": edge.cfg.edge_feature, "image_px": 128,
              "edge_step": {"threads": args.threads, **edge_stats},
              "edge_head_only": head_stats and {"threads": args.threads, **head_stats},
              "edge_step_unfolded": unfolded_stats and {"threads": args.threads, **unfolded_stats},
              "unfolded_over_folded_p50": unfolded_stats and round(unfolded_stats["p50_ms"] / edge_stats["p50_ms"], 3),
              "vs_checkpoint": other_stats and {"source": args.vs_checkpoint, "edge_feature": other.cfg.edge_feature,
                                                "threads": args.threads, **other_stats,
                                                "p50_over_checkpoint": round(other_stats["p50_ms"] / edge_stats["p50_ms"], 3)},
              "backbone_step": {"threads": args.backbone_threads, **backbone_stats},
              "feature_shape": list(backbone.feature_shape)}
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        e, b = result["edge_step"], result["backbone_step"]
        print(f"{source}: edge step ({edge.cfg.head} head, encoder {edge.cfg.edge_encoder} on "
              f"{list(edge.cfg.edge_cameras)}, {args.threads} thread) p50 {e['p50_ms']} ms p95 {e['p95_ms']} ms "
              f"p99 {e['p99_ms']} ms")
        if unfolded_stats:
            print(f"  unfolded BatchNorm (interleaved) p50 {unfolded_stats['p50_ms']} ms "
                  f"p95 {unfolded_stats['p95_ms']} ms → folded is {result['unfolded_over_folded_p50']}× faster at p50")
        if other_stats:
            v = result["vs_checkpoint"]
            print(f"  {args.vs_checkpoint} (edge feature {v['edge_feature']}, interleaved) p50 {v['p50_ms']} ms "
                  f"p95 {v['p95_ms']} ms → {v['p50_over_checkpoint']}× --checkpoint's p50")
        if head_stats:
            print(f"  head only p50 {head_stats['p50_ms']} ms p95 {head_stats['p95_ms']} ms")
        print(f"  backbone step ({args.backbone_threads} threads) p50 {b['p50_ms']} ms p95 {b['p95_ms']} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
