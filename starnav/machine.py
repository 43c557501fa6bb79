"""One line naming the machine a figure was measured on (benchmarks, manifests, reports)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """The CPU model from /proc/cpuinfo, else what platform reports."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def describe_machine() -> str:
    """CPU model, logical CPU count, OS and Python version, on one line."""
    return f"{cpu_model()}, {os.cpu_count()} logical CPUs, {platform.platform()}, Python {platform.python_version()}"
