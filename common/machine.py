"""What a measurement ran on: CPU model, cores, Python and OS, for benchmark and evaluation records.

Timings and even bits differ between machines (the same training step took 3× longer on one
session's AMD EPYC than on another's Intel Xeon, and their GEMM kernels round differently), so a
stored number says where it came from.
"""

from __future__ import annotations

import functools
import os
import platform
from collections.abc import Mapping
from pathlib import Path
from typing import Any

CPUINFO = Path("/proc/cpuinfo")
NO_HOST = "host not recorded"  # host_label of a record made before records kept their host


@functools.cache
def cpu_model(cpuinfo: Path = CPUINFO) -> str:
    """The first "model name" of /proc/cpuinfo, else `platform.processor()`, else "unknown" (read
    once per path: it does not change while a process runs)."""
    try:
        for line in cpuinfo.read_text(errors="replace").splitlines():
            key, sep, value = line.partition(":")
            if sep and key.strip() == "model name" and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info() -> dict[str, Any]:
    """{"cpu_model", "cpus", "python", "platform"}: plain JSON values."""
    return {"cpu_model": cpu_model(), "cpus": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform()}


def host_label(host: Mapping[str, Any] | None) -> str:
    """One line for an evaluation record's `host` ({"cpu_model", "cpu_capability", "torch_threads"}):
    "AMD EPYC (AVX2, 1 torch thread)"; "host not recorded" for records made before it existed."""
    if not host:
        return NO_HOST
    threads = host.get("torch_threads")
    detail = [str(host["cpu_capability"])] if host.get("cpu_capability") else []
    if threads is not None:
        detail.append(f"{threads} torch thread{'s' if threads != 1 else ''}")
    return f"{host.get('cpu_model', 'unknown CPU')}" + (f" ({', '.join(detail)})" if detail else "")
