"""What a measurement ran on: CPU model, cores, Python and OS, for benchmark and evaluation records.

Timings and even bits differ between machines (the same training step took 3× longer on one
session's AMD EPYC than on another's Intel Xeon, and their GEMM kernels round differently), so a
stored number says where it came from.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

CPUINFO = Path("/proc/cpuinfo")


def cpu_model(cpuinfo: Path = CPUINFO) -> str:
    """The first "model name" of /proc/cpuinfo, else `platform.processor()`, else "unknown"."""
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
