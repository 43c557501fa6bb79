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


def _read_int(path: str) -> int | None:
    try:
        text = Path(path).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _stat_value(path: str, key: str) -> int:
    try:
        for line in Path(path).read_text().splitlines():
            name, _, value = line.partition(" ")
            if name == key and value.strip().isdigit():
                return int(value)
    except OSError:
        pass
    return 0


def _status_kib(key: str) -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def available_memory() -> tuple[int, str] | None:
    """The bytes this process may still allocate, and what sets that, or None where nothing can be read.

    The least of: the kernel's ``MemAvailable`` (/proc/meminfo), the cgroup's limit less its non-cache use (v2
    ``memory.max``, v1 ``memory.limit_in_bytes``: a container's or a job's), and the address-space and data limits
    (``RLIMIT_AS``, ``RLIMIT_DATA``, ``ulimit -v``) less what the process holds.
    """
    found: list[tuple[int, str]] = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append((int(line.split()[1]) * 1024, "available memory (MemAvailable)"))
    except (OSError, ValueError, IndexError):
        pass
    limit = _read_int("/sys/fs/cgroup/memory.max")
    if limit is not None:
        used = (_read_int("/sys/fs/cgroup/memory.current") or 0) - _stat_value("/sys/fs/cgroup/memory.stat", "file")
        found.append((limit - max(used, 0), "the cgroup's memory.max"))
    limit = _read_int("/sys/fs/cgroup/memory/memory.limit_in_bytes")
    if limit is not None and limit < 1 << 60:
        used = (_read_int("/sys/fs/cgroup/memory/memory.usage_in_bytes") or 0) - _stat_value(
            "/sys/fs/cgroup/memory/memory.stat", "total_cache")
        found.append((limit - max(used, 0), "the cgroup's memory.limit_in_bytes"))
    try:
        import resource
    except ImportError:  # not POSIX
        resource = None  # type: ignore[assignment]
    if resource is not None:
        for name, held in (("RLIMIT_AS", "VmSize"), ("RLIMIT_DATA", "VmData")):
            soft = resource.getrlimit(getattr(resource, name))[0]
            if soft != resource.RLIM_INFINITY:
                found.append((soft - _status_kib(held) * 1024, f"the process's {name} (ulimit)"))
    return min(found) if found else None
