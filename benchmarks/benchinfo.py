"""The machine line every benchmark prints beside its table (numbers mean little without it)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """CPU model name from /proc/cpuinfo (Linux), else what platform knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine_line(*extra: str) -> str:
    """'CPU, N cores visible, Python X, load average L[, extra...]'."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    parts = [cpu_model(), f"{os.cpu_count()} cores visible", f"Python {platform.python_version()}",
             f"load average {load:.1f}", *extra]
    return ", ".join(parts)
