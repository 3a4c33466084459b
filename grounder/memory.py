"""Process memory readings for the reports that state their footprint (Linux ``/proc``)."""

from __future__ import annotations

import gc
from pathlib import Path


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def rss_mb(field: str = "VmRSS") -> float:
    """A ``/proc/self/status`` memory field in MB (``VmRSS`` now, ``VmHWM`` the peak since
    :func:`reset_peak`); the peak when ``/proc`` is not there."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return peak_rss_mb()


def reset_peak() -> None:
    """Reset the kernel's peak-RSS counter (``VmHWM``) to the current RSS."""
    gc.collect()
    Path("/proc/self/clear_refs").write_text("5")
