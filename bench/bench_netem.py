"""Benchmark of the netem release scheduler: release error and KS distance per profile.

For each profile, samples arrive on both directions at `--rate-hz` (deadline-paced) and go
through a real `NetemEngine` (the same shaper, heap + condition-variable scheduler and final
spin the proxy uses) whose publish step only records the time.  Reported per direction:
release error (released - due) percentiles, requested and achieved delay percentiles, and
the Kolmogorov-Smirnov distance of the achieved delays to the requested model's CDF (plain,
and with a 1 ms lateness tolerance, which is the meaningful one for constant / step models).

The grid (profiles x spin windows) runs `--repeat` times in rotating order and the samples
of all repeats are pooled, so load from other processes on this shared machine falls on
every configuration alike.  The load average is recorded with the results.

`--order` runs each profile as configured (`profile`), or forces `reorder` / `fifo`: FIFO
holds a sample behind any earlier one still pending, so a jittery profile's achieved delays
are then, by design, not the requested distribution (head-of-line blocking, as on TCP).

    .venv/bin/python bench/bench_netem.py --json > bench_netem.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from common.machine import machine_info  # noqa: E402
from netem.engine import NetemEngine  # noqa: E402
from netem.profiles import DIRECTIONS, Profile, named_profile  # noqa: E402
from netem.stats import KS_TOLERANCE_MS, ks_critical_value, ks_statistic, percentiles_ms  # noqa: E402

DEFAULT_PROFILES = "rtt0,rtt400,rtt1000,wifi,lte,5g,cloud-xregion,steps-dmax10,steps-dmax40"
UP_BYTES = 5_000  # a 128x128 JPEG frame
DOWN_BYTES = 28_672  # a 56x256 fp16 feature


def with_order(profile: Profile, order: str) -> Profile:
    if order == "profile":
        return profile
    return dataclasses.replace(
        profile,
        up=dataclasses.replace(profile.up, order=order),
        down=dataclasses.replace(profile.down, order=order),
    )


def run_once(profile: Profile, *, samples: int, rate_hz: float, spin_us: float, seed: int) -> dict[str, tuple[np.ndarray, ...]]:
    """One paced run; returns per direction (requested, achieved, error) arrays in ns."""

    def publish(target: object, payload: object, decision: object) -> None:
        return None

    up_payload = b"\0" * UP_BYTES
    down_payload = b"\0" * DOWN_BYTES
    period_ns = int(1e9 / rate_hz)
    with NetemEngine(profile, publish, seed=seed, spin_ns=int(spin_us * 1000)) as engine:
        next_ns = time.monotonic_ns()
        for _ in range(samples):
            engine.submit("up", up_payload, None)
            engine.submit("down", down_payload, None)
            next_ns += period_ns
            delay_s = (next_ns - time.monotonic_ns()) / 1e9
            if delay_s > 0:
                time.sleep(delay_s)
        deadline = time.monotonic() + 10.0
        while engine.pending and time.monotonic() < deadline:
            time.sleep(0.01)
        return {d: engine.direction_stats(d).arrays_ns() for d in DIRECTIONS}


def run_zenoh_once(profile: Profile, *, samples: int, rate_hz: float, spin_us: float, seed: int) -> dict[str, Any]:
    """The same paced load through a real `NetemProxy` on loopback zenoh (three sessions in this
    process: edge, proxy, cloud; the cloud echoes each frame as a feature).  Returns the proxy's
    own arrays plus end-to-end delays (edge put -> cloud callback, cloud put -> edge callback)."""
    import struct
    import threading

    from common.keys import KeySpace
    from common.session import SessionConfig, free_tcp_port, open_session
    from netem.proxy import NetemProxy

    index = struct.Struct("<q")
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = KeySpace(root=f"benchnetem{port}")
    sent: dict[int, int] = {}
    at_cloud: dict[int, int] = {}
    at_edge: dict[int, int] = {}
    done = threading.Event()
    with open_session(SessionConfig(listen=(endpoint,))) as proxy_session, \
            open_session(SessionConfig(connect=(endpoint,))) as edge, \
            open_session(SessionConfig(connect=(endpoint,))) as cloud:
        with NetemProxy(proxy_session, profile, keys=keys, seed=seed, spin_ns=int(spin_us * 1000)) as proxy:
            feature_pub = cloud.declare_publisher(keys.features("cloud", "r0"))

            def on_frame(sample: Any) -> None:
                now = time.monotonic_ns()
                payload = sample.payload.to_bytes()
                at_cloud[index.unpack_from(payload)[0]] = now
                feature_pub.put(payload[: index.size] + b"\0" * DOWN_BYTES)

            def on_feature(sample: Any) -> None:
                at_edge[index.unpack_from(sample.payload.to_bytes())[0]] = time.monotonic_ns()
                if len(at_edge) >= samples + 1 and all(i in at_edge for i in range(samples)):
                    done.set()

            subs = [cloud.declare_subscriber(keys.frames("cloud", "r0"), on_frame),
                    edge.declare_subscriber(keys.features("edge", "r0"), on_feature)]
            frame_pub = edge.declare_publisher(keys.frames("edge", "r0"))
            warm_deadline = time.monotonic() + 10.0
            while -1 not in at_edge and time.monotonic() < warm_deadline:  # declarations propagate
                frame_pub.put(index.pack(-1) + b"\0" * UP_BYTES)
                time.sleep(0.05)
            time.sleep(0.3)
            proxy.engine.set_profile(profile)  # fresh stats without the warm-up samples
            filler = b"\0" * UP_BYTES
            period_ns = int(1e9 / rate_hz)
            next_ns = time.monotonic_ns()
            for i in range(samples):
                sent[i] = time.monotonic_ns()
                frame_pub.put(index.pack(i) + filler)
                next_ns += period_ns
                delay_s = (next_ns - time.monotonic_ns()) / 1e9
                if delay_s > 0:
                    time.sleep(delay_s)
            done.wait(15.0)
            arrays = {d: proxy.engine.direction_stats(d).arrays_ns() for d in DIRECTIONS}
            for sub in subs:
                sub.undeclare()
    up = np.array([at_cloud[i] - sent[i] for i in range(samples) if i in at_cloud], dtype=np.int64)
    down = np.array([at_edge[i] - at_cloud[i] for i in range(samples) if i in at_edge and i in at_cloud],
                    dtype=np.int64)
    return {"proxy": arrays, "end_to_end": {"up": up, "down": down}, "lost": samples - int(down.size)}


def summarise(
    profile: Profile,
    direction: str,
    spin_us: float,
    arrays: list[tuple[np.ndarray, ...]],
    end_to_end: list[np.ndarray] | None = None,
) -> dict[str, Any]:
    requested, achieved, error = (np.concatenate([a[i] for a in arrays]) for i in range(3))
    model = getattr(profile, direction).delay
    achieved_ms = achieved / 1e6
    extra: dict[str, Any] = {}
    if end_to_end is not None:
        e2e = np.concatenate(end_to_end)
        e2e_ms = e2e / 1e6
        extra["end_to_end"] = {
            "n": int(e2e.size),
            "delay_ms": percentiles_ms(e2e),
            "ks": ks_statistic(e2e_ms, model.cdf, cdf_left=model.cdf_left),
            "ks_tol_1ms": ks_statistic(e2e_ms, model.cdf, cdf_left=model.cdf_left, tolerance=KS_TOLERANCE_MS),
        }
    return {
        "profile": profile.name,
        "direction": direction,
        "order": getattr(profile, direction).order,
        "spin_us": spin_us,
        "model": model.describe(),
        "n": int(achieved.size),
        "release_error_ms": percentiles_ms(error),
        "requested_delay_ms": percentiles_ms(requested),
        "achieved_delay_ms": percentiles_ms(achieved),
        "ks_achieved": ks_statistic(achieved_ms, model.cdf, cdf_left=model.cdf_left),
        "ks_achieved_tol_1ms": ks_statistic(achieved_ms, model.cdf, cdf_left=model.cdf_left, tolerance=KS_TOLERANCE_MS),
        "ks_requested": ks_statistic(requested / 1e6, model.cdf, cdf_left=model.cdf_left),
        "ks_critical_5pct": ks_critical_value(int(achieved.size)),
        **extra,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profiles", default=DEFAULT_PROFILES, help=f"comma-separated (default {DEFAULT_PROFILES})")
    parser.add_argument("--samples", type=int, default=300, help="samples per direction per repeat (default 300)")
    parser.add_argument("--repeat", type=int, default=4, help="interleaved repeats, pooled (default 4)")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="arrivals per second per direction (default 100)")
    parser.add_argument("--spin-us", default="200", help="comma-separated spin windows to compare (default 200)")
    parser.add_argument("--order", default="profile", choices=["profile", "reorder", "fifo"],
                        help="ordering: as each profile says, or forced (default profile)")
    parser.add_argument("--seed", type=int, default=0, help="seed of repeat 0; repeat r uses seed + r (default 0)")
    parser.add_argument("--rt-priority", type=int, default=0,
                        help="run the whole bench under SCHED_FIFO priority N, as `cloudedge netem --rt-priority` (default 0 = off)")
    parser.add_argument("--zenoh", action="store_true",
                        help="go through a real NetemProxy on loopback zenoh and add end-to-end delays")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)
    try:
        profiles = [with_order(named_profile(n.strip()), args.order) for n in args.profiles.split(",") if n.strip()]
        spins = [float(v) for v in args.spin_us.split(",")]
    except Exception as exc:  # bad names list the valid ones
        parser.error(str(exc))
    if args.samples < 10 or args.rate_hz <= 0 or args.repeat < 1 or any(s < 0 for s in spins):
        parser.error("--samples must be >= 10, --repeat >= 1, --rate-hz > 0, --spin-us >= 0")

    from tqdm import tqdm

    from common.os_scheduling import current_policy, enter_realtime

    if args.rt_priority:
        enter_realtime(args.rt_priority)

    grid = [(p, s) for p in profiles for s in spins]
    pooled: dict[tuple[int, str], list[tuple[np.ndarray, ...]]] = {}
    pooled_e2e: dict[tuple[int, str], list[np.ndarray]] = {}
    lost = 0
    loads = [os.getloadavg()[0]]
    with tqdm(total=len(grid) * args.repeat, file=sys.stderr, desc="netem bench") as progress:
        for rep in range(args.repeat):
            shift = rep % len(grid)
            for index in [*range(shift, len(grid)), *range(shift)]:  # rotate the order each repeat
                profile, spin_us = grid[index]
                progress.set_postfix_str(f"{profile.name} spin {spin_us:g}us")
                runner = run_zenoh_once if args.zenoh else run_once
                out = runner(profile, samples=args.samples, rate_hz=args.rate_hz, spin_us=spin_us, seed=args.seed + rep)
                if args.zenoh:
                    arrays = out["proxy"]
                    lost += out["lost"]
                    for direction, values in out["end_to_end"].items():
                        pooled_e2e.setdefault((index, direction), []).append(values)
                else:
                    arrays = out
                for direction, values in arrays.items():
                    pooled.setdefault((index, direction), []).append(values)
                progress.update()
            loads.append(os.getloadavg()[0])
    rows = [
        summarise(grid[i][0], d, grid[i][1], pooled[(i, d)], pooled_e2e.get((i, d)) if args.zenoh else None)
        for i in range(len(grid))
        for d in DIRECTIONS
    ]
    result = {
        "command": " ".join(["python", *sys.argv]),
        "machine": {**machine_info(),
                    "loadavg_1min_per_repeat": loads, "scheduling": current_policy()},
        "samples_per_repeat": args.samples,
        "repeat": args.repeat,
        "rate_hz": args.rate_hz,
        "through_zenoh": args.zenoh,
        "lost_end_to_end": lost if args.zenoh else None,
        "rows": rows,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{'profile':<14}{'dir':<5}{'order':<8}{'spin':>5}{'n':>6}{'err p50':>9}{'err p99':>9}{'err max':>9}"
          f"{'req p50':>9}{'ach p50':>9}{'ach p99':>9}{'KS':>7}{'KS1ms':>7}{'crit':>7}")
    for r in rows:
        e, a, q = r["release_error_ms"], r["achieved_delay_ms"], r["requested_delay_ms"]
        print(f"{r['profile']:<14}{r['direction']:<5}{r['order']:<8}{r['spin_us']:>5g}{r['n']:>6}"
              f"{e['p50']:>9.3f}{e['p99']:>9.3f}{e['max']:>9.3f}{q['p50']:>9.2f}{a['p50']:>9.2f}{a['p99']:>9.2f}"
              f"{r['ks_achieved']:>7.3f}{r['ks_achieved_tol_1ms']:>7.3f}{r['ks_critical_5pct']:>7.3f}"
              + (f"   e2e p50 {r['end_to_end']['delay_ms']['p50']:.2f} p99 {r['end_to_end']['delay_ms']['p99']:.2f}"
                 f" KS1ms {r['end_to_end']['ks_tol_1ms']:.3f}" if "end_to_end" in r else ""))
    if args.zenoh:
        print(f"samples lost end to end: {lost}")
    print(f"load average (1 min) before / after each repeat: {', '.join(f'{v:.2f}' for v in loads)}; "
          f"scheduling {current_policy()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
